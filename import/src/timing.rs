//! Sample timing: every input row is placed on the rig's grid (slot `round(t / Ts)` from the
//! first row), and what does not fit is counted — a row more than `jitter_tolerance · Ts`
//! off its slot (jitter), slots without a row (missing samples), rows whose time does not
//! advance past the previous slot (duplicates, time going backwards), rows without a value
//! for a required signal. Then the policy, which the mapping states:
//!
//! * `reject`: the first defect fails the import, naming its row;
//! * `keep`: each row becomes the sample of its slot with its measured time; missing
//!   samples stay gaps (the session's gap report lists them; replay predicts through a
//!   short one and restarts after a long one, docs/method.md §7.2), defective rows are
//!   dropped and counted;
//! * `resample` (`linear` or `hold`): the session gets one sample per grid time
//!   `k · Ts` from the first row to the last, computed from the input rows either side,
//!   and the report says how many were interpolated (not at an input time) and how many
//!   lay in gaps of the input (filled).
//!
//! A state machine: rows in, samples out through a callback, nothing kept but the
//! previous row.

use serde::Serialize;

use crate::mapping::{Method, TimingPolicy};
use crate::source::RawRow;

/// The most samples resampling fills into one gap of the input (2^20: 17 minutes at
/// 1 kHz); a longer gap is an error (docs/import.md, "Time base and timing").
pub const MAX_RESAMPLED_GAP: u64 = 1 << 20;

/// One session sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub index: u64,
    pub time_ns: u64,
    /// The values in [`crate::mapping::Mapping::signals`] order (NaN: missing truth).
    pub values: Vec<f64>,
}

/// What the timing check found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TimingReport {
    /// The policy applied.
    pub policy: String,
    /// The rig's sampling period (s).
    pub period_s: f64,
    /// Jitter tolerance (fraction of the period).
    pub jitter_tolerance: f64,
    /// Input rows read.
    pub rows: u64,
    /// Samples written to the session.
    pub samples: u64,
    /// Mean interval between consecutive rows (s).
    pub mean_interval_s: f64,
    /// Largest distance of a row's time from its slot (s).
    pub max_deviation_s: f64,
    /// Rows more than the tolerance off their slot.
    pub jittered: u64,
    /// Slots of the grid without a row, between the first row and the last.
    pub missing: u64,
    /// Runs of missing slots (sample index ranges, first 100).
    pub missing_ranges: Vec<(u64, u64)>,
    /// Rows whose time did not advance past the previous row's slot (dropped).
    pub not_advancing: u64,
    /// Rows without a value for a required signal (dropped).
    pub missing_values: u64,
    /// Resampling: grid samples not at an input row's time.
    pub interpolated: u64,
    /// Resampling: grid samples inside a gap of the input (more than 1.5 periods between
    /// the rows either side).
    pub filled: u64,
    /// The first defective rows, named (first 10).
    pub first_defects: Vec<String>,
}

impl TimingReport {
    /// Whether the input had any timing defect.
    pub fn has_defects(&self) -> bool {
        self.jittered + self.missing + self.not_advancing + self.missing_values > 0
    }
}

/// A row the `reject` policy refuses: its position and what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub row: u64,
    pub what: String,
}

/// The timing state machine.
pub struct Timing {
    policy: TimingPolicy,
    period_ns: f64,
    tol: f64,
    /// Number of signals that must have a value (current, position, velocity, command).
    required: usize,
    /// The names of the signals, for messages.
    names: Vec<String>,
    first_index: u64,
    first_t: Option<f64>,
    last_t: f64,
    last_slot: Option<u64>,
    /// Resampling: the previous accepted row and the next grid slot to emit.
    prev: Option<(f64, Vec<f64>)>,
    next_slot: u64,
    out: Sample,
    pub report: TimingReport,
}

impl Timing {
    /// A checker on a grid of `period_ns`; the first `required` signals need a value.
    pub fn new(
        policy: TimingPolicy,
        period_ns: f64,
        jitter_tolerance: f64,
        required: usize,
        names: Vec<String>,
    ) -> Self {
        Self {
            policy,
            period_ns,
            tol: jitter_tolerance,
            required,
            names,
            first_index: 0,
            first_t: None,
            last_t: 0.0,
            last_slot: None,
            prev: None,
            next_slot: 0,
            out: Sample {
                index: 0,
                time_ns: 0,
                values: Vec::new(),
            },
            report: TimingReport {
                policy: policy.to_string(),
                period_s: period_ns * 1e-9,
                jitter_tolerance,
                ..TimingReport::default()
            },
        }
    }

    /// The index of the first sample (a sample counter's first value).
    pub fn set_first_index(&mut self, k: u64) {
        self.first_index = k;
    }

    fn defect(
        &mut self,
        row: u64,
        name: impl FnOnce() -> String,
        what: String,
    ) -> Result<(), Rejection> {
        if self.policy == TimingPolicy::Reject {
            return Err(Rejection { row, what });
        }
        if self.report.first_defects.len() < 10 {
            self.report
                .first_defects
                .push(format!("{}: {what}", name()));
        }
        Ok(())
    }

    fn period_text(&self) -> String {
        format!("{} ms", self.period_ns * 1e-6)
    }

    /// One input row; `name` names it in messages; `emit` receives the samples it gives.
    pub fn push<E>(
        &mut self,
        row: &RawRow,
        name: impl Fn() -> String,
        emit: &mut impl FnMut(&Sample) -> Result<(), E>,
    ) -> Result<(), Pushed<E>> {
        self.report.rows += 1;
        if let Some(j) = row.values[..self.required]
            .iter()
            .position(|v| !v.is_finite())
        {
            self.report.missing_values += 1;
            let what = format!(
                "no value for `{}` ({})",
                self.names.get(j).map_or("?", String::as_str),
                row.values[j]
            );
            return self.defect(row.row, &name, what).map_err(Pushed::Rejected);
        }
        let t = row.t_ns;
        let first = *self.first_t.get_or_insert(t);
        // Whole nanoseconds: a time read back from seconds (`0.003 · 1e9`) lands on its
        // grid time exactly.
        let rel = (t - first).round();
        let slot_f = (rel / self.period_ns).round();
        let slot = if slot_f.is_finite() && (0.0..9.0e15).contains(&slot_f) {
            slot_f as u64
        } else {
            0
        };
        if let Some(last) = self.last_slot {
            if slot <= last || rel < self.last_t {
                self.report.not_advancing += 1;
                let what = format!(
                    "time {:.6} s does not advance past the previous row's ({:.6} s) by a \
                     period ({})",
                    rel * 1e-9,
                    self.last_t * 1e-9,
                    self.period_text()
                );
                return self.defect(row.row, &name, what).map_err(Pushed::Rejected);
            }
            let gap = slot - last - 1;
            if gap > 0 {
                self.report.missing += gap;
                let a = self.first_index.saturating_add(last + 1);
                let b = self.first_index.saturating_add(slot - 1);
                if self.report.missing_ranges.len() < 100 {
                    self.report.missing_ranges.push((a, b));
                }
                let what = format!(
                    "{gap} sample(s) missing before it (indexes {a}..={b}: time jumps from \
                     {:.6} s to {:.6} s, period {})",
                    self.last_t * 1e-9,
                    rel * 1e-9,
                    self.period_text()
                );
                self.defect(row.row, &name, what)
                    .map_err(Pushed::Rejected)?;
            }
            let n = self
                .report
                .rows
                .saturating_sub(1 + self.report.missing_values + self.report.not_advancing);
            if n > 0 {
                self.report.mean_interval_s = rel * 1e-9 / n as f64;
            }
        }
        let dev = (rel - slot as f64 * self.period_ns).abs();
        if dev * 1e-9 > self.report.max_deviation_s {
            self.report.max_deviation_s = dev * 1e-9;
        }
        if dev > self.tol * self.period_ns {
            self.report.jittered += 1;
            let what = format!(
                "time {:.6} s is {:.1} µs off its slot on the {} grid (tolerance {:.1} µs)",
                rel * 1e-9,
                dev * 1e-3,
                self.period_text(),
                self.tol * self.period_ns * 1e-3
            );
            self.defect(row.row, &name, what)
                .map_err(Pushed::Rejected)?;
        }
        self.last_slot = Some(slot);
        self.last_t = rel;
        match self.policy {
            TimingPolicy::Reject | TimingPolicy::Keep => {
                self.out.index = self.first_index.saturating_add(slot);
                let base = (self.first_index as f64) * self.period_ns;
                self.out.time_ns = (base + rel).round().max(0.0) as u64;
                self.out.values.clear();
                self.out.values.extend_from_slice(&row.values);
                self.report.samples += 1;
                emit(&self.out).map_err(Pushed::Sink)
            }
            TimingPolicy::Resample(method) => self.resample(method, rel, &row.values, emit),
        }
    }

    fn resample<E>(
        &mut self,
        method: Method,
        t_b: f64,
        v_b: &[f64],
        emit: &mut impl FnMut(&Sample) -> Result<(), E>,
    ) -> Result<(), Pushed<E>> {
        if let Some((t_a, v_a)) = self.prev.take() {
            let span = t_b - t_a;
            let gap = span > 1.5 * self.period_ns;
            loop {
                let g = self.next_slot as f64 * self.period_ns;
                if g >= t_b {
                    break;
                }
                self.out.values.clear();
                if g == t_a {
                    self.out.values.extend_from_slice(&v_a);
                } else {
                    self.report.interpolated += 1;
                    if gap {
                        self.report.filled += 1;
                    }
                    match method {
                        Method::Hold => self.out.values.extend_from_slice(&v_a),
                        Method::Linear => {
                            let w = (g - t_a) / span;
                            self.out
                                .values
                                .extend(v_a.iter().zip(v_b).map(|(a, b)| a + (b - a) * w));
                        }
                    }
                }
                self.emit_grid(emit)?;
            }
            let mut v = v_a;
            v.clear();
            v.extend_from_slice(v_b);
            self.prev = Some((t_b, v));
        } else {
            self.prev = Some((t_b, v_b.to_vec()));
        }
        Ok(())
    }

    fn emit_grid<E>(
        &mut self,
        emit: &mut impl FnMut(&Sample) -> Result<(), E>,
    ) -> Result<(), Pushed<E>> {
        let k = self.first_index.saturating_add(self.next_slot);
        self.out.index = k;
        self.out.time_ns = (k as f64 * self.period_ns).round() as u64;
        self.next_slot += 1;
        self.report.samples += 1;
        emit(&self.out).map_err(Pushed::Sink)
    }

    /// The end of the input: resampling emits the grid samples up to the last row.
    pub fn finish<E>(&mut self, emit: &mut impl FnMut(&Sample) -> Result<(), E>) -> Result<(), E> {
        if let (TimingPolicy::Resample(_), Some((t_a, v_a))) = (self.policy, self.prev.take()) {
            let g = self.next_slot as f64 * self.period_ns;
            if g <= t_a + self.tol * self.period_ns {
                if g != t_a {
                    self.report.interpolated += 1;
                }
                self.out.values.clear();
                self.out.values.extend_from_slice(&v_a);
                match self.emit_grid(emit) {
                    Ok(()) => {}
                    Err(Pushed::Sink(e)) => return Err(e),
                    Err(Pushed::Rejected(_)) => {}
                }
            }
        }
        Ok(())
    }
}

/// Why a row stopped the import.
#[derive(Debug)]
pub enum Pushed<E> {
    /// The `reject` policy refused it.
    Rejected(Rejection),
    /// The sink failed.
    Sink(E),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(times_ms: &[f64]) -> Vec<RawRow> {
        times_ms
            .iter()
            .enumerate()
            .map(|(i, &t)| RawRow {
                row: i as u64 + 2,
                t_ns: t * 1e6,
                values: vec![t, 2.0 * t, 0.0],
            })
            .collect()
    }

    fn run(
        policy: TimingPolicy,
        times_ms: &[f64],
    ) -> (Result<(), Rejection>, Vec<Sample>, TimingReport) {
        let mut t = Timing::new(
            policy,
            1e6,
            0.1,
            3,
            vec!["a".into(), "b".into(), "c".into()],
        );
        let mut out = Vec::new();
        let mut emit = |s: &Sample| -> Result<(), ()> {
            out.push(s.clone());
            Ok(())
        };
        for r in rows(times_ms) {
            match t.push(&r, || format!("line {}", r.row), &mut emit) {
                Ok(()) => {}
                Err(Pushed::Rejected(x)) => return (Err(x), out, t.report),
                Err(Pushed::Sink(())) => unreachable!(),
            }
        }
        t.finish(&mut emit).unwrap();
        (Ok(()), out, t.report)
    }

    #[test]
    fn a_regular_input_passes_bit_for_bit() {
        let (r, out, rep) = run(TimingPolicy::Reject, &[0.0, 1.0, 2.0, 3.0]);
        assert!(r.is_ok());
        assert_eq!(out.len(), 4);
        assert_eq!(out[3].index, 3);
        assert_eq!(out[3].time_ns, 3_000_000);
        assert!(!rep.has_defects());
        let (_, res, rep) = run(
            TimingPolicy::Resample(Method::Linear),
            &[0.0, 1.0, 2.0, 3.0],
        );
        assert_eq!(res, out);
        assert_eq!(rep.interpolated, 0);
    }

    #[test]
    fn missing_rows_and_jitter_are_counted_and_rejected() {
        let times = [0.0, 1.0, 2.3, 5.0, 6.0];
        let (r, _, rep) = run(TimingPolicy::Keep, &times);
        assert!(r.is_ok());
        assert_eq!(rep.jittered, 1);
        assert_eq!(rep.missing, 2);
        assert_eq!(rep.missing_ranges, vec![(3, 4)]);
        assert!((rep.max_deviation_s - 0.3e-3).abs() < 1e-12);
        let (r, out, _) = run(TimingPolicy::Reject, &times);
        let x = r.unwrap_err();
        assert_eq!(x.row, 4, "the row 0.3 ms off its slot");
        assert!(x.what.contains("off its slot"), "{}", x.what);
        assert_eq!(out.len(), 2);
        let (r, _, _) = run(TimingPolicy::Reject, &[0.0, 1.0, 2.0, 5.0]);
        assert!(r.unwrap_err().what.contains("2 sample(s) missing"));
        let (r, _, rep) = run(TimingPolicy::Keep, &[0.0, 1.0, 1.0, 0.5, 2.0]);
        assert!(r.is_ok());
        assert_eq!(rep.not_advancing, 2);
    }

    #[test]
    fn resampling_fills_the_grid_and_says_how() {
        let (_, out, rep) = run(
            TimingPolicy::Resample(Method::Linear),
            &[0.0, 1.0, 3.0, 4.4, 5.0],
        );
        let idx: Vec<u64> = out.iter().map(|s| s.index).collect();
        assert_eq!(idx, [0, 1, 2, 3, 4, 5]);
        // Linear between 1 ms and 3 ms at 2 ms: the mean; between 3 and 4.4 at 4.
        assert_eq!(out[2].values[0], 2.0);
        assert!((out[4].values[0] - 4.0).abs() < 1e-12);
        assert_eq!(rep.interpolated, 2);
        assert_eq!(rep.filled, 1);
        let (_, out, _) = run(
            TimingPolicy::Resample(Method::Hold),
            &[0.0, 1.0, 3.0, 4.4, 5.0],
        );
        assert_eq!(out[2].values[0], 1.0);
        assert_eq!(out[4].values[0], 3.0);
        assert!(out
            .iter()
            .enumerate()
            .all(|(k, s)| s.time_ns == k as u64 * 1_000_000));
    }
}
