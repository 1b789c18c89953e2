//! Checks of values read from files (a rig configuration, a `params.toml`): every number
//! finite and inside a range that makes physical sense, each refusal naming the field by
//! its TOML path (`chain.stiffness[2]`), the value and the allowed range.
//!
//! [`Checker`] collects every problem of a file, so that one run of the command lists them
//! all; [`Range`] is an interval with its unit; [`ranges`] holds the ranges shared by the
//! rig configuration and the pipeline parameters. [`from_toml_listing_unknown`] parses a
//! TOML text and also returns the keys that the target type does not know (a typo in a
//! hand-edited file), whatever the nesting.

use std::fmt;

use serde::de::DeserializeOwned;
use serde::Serialize;

/// The TOML parser's error (for callers that have no `toml` dependency of their own).
pub use toml::de::Error as TomlError;

/// One end of a [`Range`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    /// The end value is allowed.
    Included(f64),
    /// The end value is not allowed.
    Excluded(f64),
}

/// An interval of allowed values with its unit, e.g. `(0, 1000] A`. A value must also be
/// finite: NaN and ±∞ are outside every range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Lower end.
    pub lo: Bound,
    /// Upper end.
    pub hi: Bound,
    /// Unit, as written after the interval (`"s"`, `"N/m"`; empty for none).
    pub unit: &'static str,
}

impl Range {
    /// `[lo, hi]`.
    pub const fn closed(lo: f64, hi: f64, unit: &'static str) -> Self {
        Self {
            lo: Bound::Included(lo),
            hi: Bound::Included(hi),
            unit,
        }
    }

    /// `(lo, hi]`: for quantities that must be strictly positive (`lo = 0`).
    pub const fn above(lo: f64, hi: f64, unit: &'static str) -> Self {
        Self {
            lo: Bound::Excluded(lo),
            hi: Bound::Included(hi),
            unit,
        }
    }

    /// True when `v` is finite and inside.
    pub fn contains(&self, v: f64) -> bool {
        if !v.is_finite() {
            return false;
        }
        let lo = match self.lo {
            Bound::Included(l) => v >= l,
            Bound::Excluded(l) => v > l,
        };
        let hi = match self.hi {
            Bound::Included(h) => v <= h,
            Bound::Excluded(h) => v < h,
        };
        lo && hi
    }
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (open, lo) = match self.lo {
            Bound::Included(l) => ('[', l),
            Bound::Excluded(l) => ('(', l),
        };
        let (close, hi) = match self.hi {
            Bound::Included(h) => (']', h),
            Bound::Excluded(h) => (')', h),
        };
        write!(f, "{open}{}, {}{close}", bound(lo), bound(hi))?;
        if !self.unit.is_empty() {
            write!(f, " {}", self.unit)?;
        }
        Ok(())
    }
}

/// A range's end for a message: [`number`], at most 7 significant digits.
fn bound(v: f64) -> String {
    let plain = number(v);
    if plain.len() <= 10 || !v.is_finite() {
        return plain;
    }
    let short = format!("{v:.7e}");
    match short.parse::<f64>() {
        Ok(r) => number(r),
        Err(_) => plain,
    }
}

/// A number for a message: plain for ordinary magnitudes, in exponent form for very large
/// or very small ones (`1e300`, not three hundred digits), `NaN`, `inf`.
pub fn number(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "inf" } else { "-inf" }.into()
    } else if v != 0.0 && !(1e-4..1e4).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Collects the problems of one file or value set.
#[derive(Debug, Default)]
pub struct Checker {
    problems: Vec<String>,
}

impl Checker {
    /// An empty checker.
    pub fn new() -> Self {
        Self::default()
    }

    /// `field = v` must lie in `range`.
    pub fn real(&mut self, field: &str, v: f64, range: Range) {
        if !range.contains(v) {
            self.problems.push(format!(
                "{field} = {} is outside {range}{}",
                number(v),
                if v.is_finite() { "" } else { " (not finite)" }
            ));
        }
    }

    /// Each `field[j] = v[j]` must lie in `range`.
    pub fn reals(&mut self, field: &str, v: &[f64], range: Range) {
        for (j, &x) in v.iter().enumerate() {
            self.real(&format!("{field}[{j}]"), x, range);
        }
    }

    /// An integer `field = v` must lie in `[lo, hi]`.
    pub fn integer(&mut self, field: &str, v: u64, lo: u64, hi: u64, unit: &str) {
        if !(lo..=hi).contains(&v) {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            self.problems
                .push(format!("{field} = {v} is outside {lo}..={hi}{unit}"));
        }
    }

    /// A problem that is not a range (sizes that disagree, a rule between fields).
    pub fn fail(&mut self, what: impl Into<String>) {
        self.problems.push(what.into());
    }

    /// True when nothing was found so far.
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }

    /// The problems found, in the order they were checked.
    pub fn problems(&self) -> &[String] {
        &self.problems
    }

    /// `Ok` when clean, else every problem joined with `; `.
    pub fn finish(self) -> Result<(), String> {
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(self.problems.join("; "))
        }
    }
}

/// Physical ranges shared by the rig configuration and the pipeline parameters. They are
/// wide: they refuse what no laboratory rig can be (a mass of 1e300 kg, a sampling period
/// of a picosecond), not unusual designs.
pub mod ranges {
    use super::Range;

    /// Sampling period `Ts`: 1 µs to 1 s.
    pub const TS: Range = Range::closed(1e-6, 1.0, "s");
    /// Any mass (mover, nominal, chain): `(0, 1e4]` kg.
    pub const MASS: Range = Range::above(0.0, 1e4, "kg");
    /// Force constant: `(0, 1000]` N/A.
    pub const FORCE_CONSTANT: Range = Range::above(0.0, 1e3, "N/A");
    /// Link stiffness `k_j`: `(0, 1e9]` N/m.
    pub const STIFFNESS: Range = Range::above(0.0, 1e9, "N/m");
    /// Link damping `b_j`: `[0, 1e6]` N·s/m.
    pub const DAMPING: Range = Range::closed(0.0, 1e6, "N·s/m");
    /// Current limit: `(0, 1000]` A.
    pub const CURRENT_LIMIT: Range = Range::above(0.0, 1e3, "A");
    /// A friction or cogging force level: `[0, 1e4]` N.
    pub const FORCE: Range = Range::closed(0.0, 1e4, "N");
    /// A signed force amplitude (cogging coefficients): `[-1e4, 1e4]` N.
    pub const SIGNED_FORCE: Range = Range::closed(-1e4, 1e4, "N");
    /// Viscous friction: `[0, 1e4]` N·s/m.
    pub const VISCOUS: Range = Range::closed(0.0, 1e4, "N·s/m");
    /// Magnet pitch of the cogging force: `(0, 1]` m.
    pub const PITCH: Range = Range::above(0.0, 1.0, "m");
    /// Smoothing velocity of the Coulomb sign: `(0, 10]` m/s.
    pub const SIGN_VELOCITY: Range = Range::above(0.0, 10.0, "m/s");
    /// Cogging phase: `[-2π, 2π]` rad (one turn either way).
    pub const PHASE: Range = Range::closed(
        -2.0 * std::f64::consts::PI,
        2.0 * std::f64::consts::PI,
        "rad",
    );
    /// Encoder resolution: `(0, 0.01]` m.
    pub const ENCODER_RESOLUTION: Range = Range::above(0.0, 1e-2, "m");
    /// A position set-point: `[-10, 10]` m.
    pub const POSITION: Range = Range::closed(-10.0, 10.0, "m");
    /// Largest number of chain masses `n` (the state has `2(n+1)` entries; the designs are
    /// dense).
    pub const MAX_CHAIN_MASSES: usize = 100;

    /// A filter corner `g` (rad/s) at sampling period `ts`: `(0, π/Ts]`, up to the Nyquist
    /// frequency (`(0, π·1e6]` when `ts` is itself out of range).
    pub fn corner(ts: f64) -> Range {
        // With `ts` itself out of range (refused on its own), the widest Nyquist bound.
        let ts = if TS.contains(ts) { ts } else { 1e-6 };
        let nyquist = std::f64::consts::PI / ts;
        Range::above(0.0, nyquist, "rad/s (up to π/Ts, the Nyquist frequency)")
    }
}

/// Parse `text` as a `T` and list the keys of the text that `T` does not have, as TOML paths
/// (`weights.tip_wieght`, `chain.extra`): the keys that do not survive a round trip
/// through `T`. An empty list means every key was used.
pub fn from_toml_listing_unknown<T>(text: &str) -> Result<(T, Vec<String>), TomlError>
where
    T: DeserializeOwned + Serialize,
{
    // Parsed from the text (not from the table) so that errors point at line and column.
    let value: T = toml::from_str(text)?;
    let given: toml::Table = toml::from_str(text)?;
    let mut unknown = Vec::new();
    // A type whose serialisation TOML cannot hold has no key list to compare with; its
    // deserialisation already refused what it does not know where it denies unknown fields.
    if let Ok(known) = toml::Table::try_from(&value) {
        unknown_keys(&given, &known, "", &mut unknown);
    }
    Ok((value, unknown))
}

fn unknown_keys(given: &toml::Table, known: &toml::Table, prefix: &str, out: &mut Vec<String>) {
    for (key, g) in given {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        match (g, known.get(key)) {
            (_, None) => out.push(path),
            (toml::Value::Table(g), Some(toml::Value::Table(k))) => {
                unknown_keys(g, k, &path, out);
            }
            (toml::Value::Array(g), Some(toml::Value::Array(k))) => {
                for (j, (g, k)) in g.iter().zip(k).enumerate() {
                    if let (toml::Value::Table(g), toml::Value::Table(k)) = (g, k) {
                        unknown_keys(g, k, &format!("{path}[{j}]"), out);
                    }
                }
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_refuse_non_finite_values_and_respect_open_ends() {
        let r = Range::above(0.0, 1.0, "m");
        assert!(!r.contains(0.0) && r.contains(1e-300) && r.contains(1.0));
        assert!(!r.contains(f64::NAN) && !r.contains(f64::INFINITY));
        assert_eq!(r.to_string(), "(0, 1] m");
        let r = Range::closed(-1e4, 1e-6, "");
        assert_eq!(r.to_string(), "[-1e4, 1e-6]");
        assert!(r.contains(-1e4) && !r.contains(-1e4 - 1.0));
    }

    #[test]
    fn the_checker_names_field_value_and_range() {
        let mut c = Checker::new();
        c.real("current_limit", 1e300, ranges::CURRENT_LIMIT);
        c.reals("chain.k", &[1.0, f64::NAN], ranges::STIFFNESS);
        c.integer("substeps", 100_000_000, 10, 1000, "");
        let text = c.finish().unwrap_err();
        assert!(
            text.contains("current_limit = 1e300 is outside (0, 1000] A"),
            "{text}"
        );
        assert!(text.contains("chain.k[1] = NaN"), "{text}");
        assert!(!text.contains("chain.k[0]"), "{text}");
        assert!(
            text.contains("substeps = 100000000 is outside 10..=1000"),
            "{text}"
        );
    }

    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct Inner {
        a: f64,
    }
    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct Outer {
        x: f64,
        inner: Inner,
        list: Vec<Inner>,
        mode: Option<String>,
    }

    #[test]
    fn unknown_keys_are_listed_with_their_paths() {
        let text = "x = 1.0\nxx = 2\n[inner]\na = 1.0\nb = 3\n[[list]]\na = 1.0\n[[list]]\na = 2.0\nc = 1\n";
        let (v, unknown): (Outer, _) = from_toml_listing_unknown(text).unwrap();
        assert_eq!(v.inner.a, 1.0);
        assert_eq!(unknown, vec!["inner.b", "list[1].c", "xx"]);
        let (_, none): (Outer, _) =
            from_toml_listing_unknown("x = 1.0\nmode = \"m\"\nlist = []\n[inner]\na = 2.0\n")
                .unwrap();
        assert!(none.is_empty(), "{none:?}");
        assert!(from_toml_listing_unknown::<Outer>("x = [").is_err());
    }
}
