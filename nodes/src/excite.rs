//! The rig's built-in open-loop inputs (`flexlab rig --excite …`): they run inside the rig
//! process, so a recording needs no controller and no lockstep, and a test can replay the
//! same input through an in-process [`Rig`](flexlab_rig::Rig) and compare bit for bit.

use std::fmt;
use std::str::FromStr;

use flexlab_model::excitation::Multisine;

/// An open-loop current input `u(k)` (A), a pure function of the sample index.
#[derive(Debug, Clone, PartialEq)]
pub enum Excitation {
    /// No current.
    Zero,
    /// A Schroeder multisine, 1–14 Hz on a 1 Hz grid, peak [`Excitation::MULTISINE_PEAK`] A.
    Multisine(Multisine),
    /// A current step of [`Excitation::STEP_CURRENT`] A from sample 100 on.
    Step,
}

impl Excitation {
    /// Peak current of the built-in multisine (A).
    pub const MULTISINE_PEAK: f64 = 0.4;
    /// Height of the built-in step (A).
    pub const STEP_CURRENT: f64 = 0.2;
    /// The names accepted by [`FromStr`].
    pub const NAMES: [&'static str; 3] = ["zero", "multisine", "step"];

    /// The built-in multisine.
    pub fn multisine() -> Self {
        Self::Multisine(Multisine::new(1.0, 14.0, 14, Self::MULTISINE_PEAK, 1.0))
    }

    /// The command applied over `[t_k, t_{k+1})`, with `ts` the sampling period (s).
    pub fn command(&self, k: u64, ts: f64) -> f64 {
        match self {
            Self::Zero => 0.0,
            Self::Multisine(m) => m.value(k as f64 * ts),
            Self::Step => {
                if k >= 100 {
                    Self::STEP_CURRENT
                } else {
                    0.0
                }
            }
        }
    }

    /// Its name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Zero => "zero",
            Self::Multisine(_) => "multisine",
            Self::Step => "step",
        }
    }
}

impl fmt::Display for Excitation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Excitation {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "zero" => Ok(Self::Zero),
            "multisine" => Ok(Self::multisine()),
            "step" => Ok(Self::Step),
            other => Err(format!(
                "unknown excitation `{other}` (one of {})",
                Self::NAMES.join(", ")
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_multisine_is_bounded() {
        for n in Excitation::NAMES {
            assert_eq!(n.parse::<Excitation>().unwrap().name(), n);
        }
        assert!("ramp".parse::<Excitation>().is_err());
        let m = Excitation::multisine();
        let peak = (0..1000)
            .map(|k| m.command(k, 1e-3).abs())
            .fold(0.0, f64::max);
        assert!((peak - Excitation::MULTISINE_PEAK).abs() < 1e-9);
    }
}
