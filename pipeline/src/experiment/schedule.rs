//! Set-points over time: the targets of a closed-loop run (docs/method.md §8), one
//! set-point or a sequence read from a CSV file.

/// A set-point file that does not parse (the message names the file and the line).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ScheduleError(String);

/// Set-points over time: `initial` until the first entry's time, then each entry's target
/// from its time on (a set-point sequence; a finely sampled trajectory works the same way).
#[derive(Debug, Clone, PartialEq)]
pub struct TargetSchedule {
    /// Set-point before the first entry (m).
    pub initial: f64,
    /// `(time s, target m)`, time strictly increasing.
    pub points: Vec<(f64, f64)>,
}

impl TargetSchedule {
    /// One set-point for the whole run.
    pub fn constant(target: f64) -> Self {
        Self {
            initial: target,
            points: Vec::new(),
        }
    }

    /// Parse a CSV `time_s,target` (a header line and `#` comments allowed); `initial`
    /// holds before the first row.
    pub fn from_csv(text: &str, initial: f64, name: &str) -> Result<Self, ScheduleError> {
        let mut points: Vec<(f64, f64)> = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut it = line.split([',', ';', '\t', ' ']).filter(|s| !s.is_empty());
            let (Some(a), Some(b)) = (it.next(), it.next()) else {
                return Err(ScheduleError(format!(
                    "{name}:{}: expected `time_s,target`, got `{line}`",
                    i + 1
                )));
            };
            let (Ok(t), Ok(r)) = (a.trim().parse::<f64>(), b.trim().parse::<f64>()) else {
                if points.is_empty() && i == 0 {
                    continue; // header
                }
                return Err(ScheduleError(format!(
                    "{name}:{}: `{line}` is not two numbers `time_s,target`",
                    i + 1
                )));
            };
            if !(t.is_finite() && r.is_finite() && t >= 0.0) {
                return Err(ScheduleError(format!(
                    "{name}:{}: time must be finite and ≥ 0 and the target finite",
                    i + 1
                )));
            }
            if points.last().is_some_and(|&(p, _)| t <= p) {
                return Err(ScheduleError(format!(
                    "{name}:{}: times must increase ({t} s after {} s)",
                    i + 1,
                    points.last().map_or(0.0, |p| p.0)
                )));
            }
            points.push((t, r));
        }
        if points.is_empty() {
            return Err(ScheduleError(format!("{name}: no `time_s,target` rows")));
        }
        Ok(Self { initial, points })
    }

    /// The set-point at `t` seconds.
    pub fn at(&self, t: f64) -> f64 {
        match self.points.iter().rposition(|&(pt, _)| pt <= t) {
            Some(i) => self.points[i].1,
            None => self.initial,
        }
    }

    /// The set-point at the start.
    pub fn start(&self) -> f64 {
        self.at(0.0)
    }

    /// Largest |set-point| (for bounds).
    pub fn max_abs(&self) -> f64 {
        self.points
            .iter()
            .map(|p| p.1.abs())
            .fold(self.initial.abs(), f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn set_point_sequences_from_csv() {
        let s = TargetSchedule::from_csv(
            "time_s,target\n# comment\n0.0,0.015\n1.5, 0.0075\n2.0\t0\n",
            0.0,
            "t.csv",
        )
        .unwrap();
        assert_eq!(s.points.len(), 3);
        assert_eq!(s.at(0.0), 0.015);
        assert_eq!(s.at(1.499), 0.015);
        assert_eq!(s.at(1.5), 0.0075);
        assert_eq!(s.at(10.0), 0.0);
        assert_eq!(s.max_abs(), 0.015);
        let late = TargetSchedule::from_csv("0.5,0.01\n", 0.002, "t.csv").unwrap();
        assert_eq!(late.start(), 0.002);
        assert_eq!(late.at(0.5), 0.01);
        for bad in [
            "",
            "time_s,target\n",
            "0,0.01\n0,0.02\n",
            "1,2\n3,abc\n",
            "-1,0\n",
        ] {
            let e = TargetSchedule::from_csv(bad, 0.0, "bad.csv");
            assert!(e.is_err(), "{bad:?} accepted");
        }
        let e = TargetSchedule::from_csv("0,0.01\n1,x\n", 0.0, "bad.csv").unwrap_err();
        assert!(e.to_string().contains("bad.csv:2"), "{e}");
    }
}
