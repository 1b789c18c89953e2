//! Synthetic replay rows for the tests and the `throughput` example.
#![allow(dead_code)]

use flexlab_export::{ColumnSet, Reference, Row};

/// Deterministic rows: smooth signals with full-precision noise, and at a few samples
/// awkward values (extremes, subnormals, −0, infinities) that must survive round trips.
pub struct Synthetic {
    pub columns: ColumnSet,
    state: u64,
    estimate: Vec<f64>,
    aux: Vec<f64>,
    velocity: Vec<f64>,
}

/// The segment of sample `k` (a new one every 30 000 samples).
pub fn segment(k: u64) -> u64 {
    1 + k / 30_000
}

/// The mode of sample `k` (changes with the segment).
pub fn mode(k: u64) -> &'static str {
    ["lqr", "pid", "track"][(segment(k) % 3) as usize]
}

/// The set-point of sample `k`: none (null) at a few samples, else steps.
pub fn target(k: u64) -> Option<f64> {
    (k % 1009 != 5).then_some(if k < 50_000 { 0.015 } else { 0.0075 })
}

/// Samples where aux is missing (to exercise nulls).
pub fn aux_missing(index: u64) -> bool {
    index % 997 == 500
}

const SPECIALS: [f64; 8] = [
    f64::MAX,
    f64::MIN_POSITIVE,
    5e-324,
    -0.0,
    1e-300,
    -1.234_567_890_123_456_7e300,
    f64::INFINITY,
    f64::NEG_INFINITY,
];

impl Synthetic {
    pub fn new(columns: ColumnSet) -> Self {
        Self {
            columns,
            state: 0x9E37_79B9_7F4A_7C15,
            estimate: vec![0.0; columns.estimate_len()],
            aux: vec![0.0; columns.n],
            velocity: vec![0.0; columns.n + 1],
        }
    }

    fn noise(&mut self) -> f64 {
        // xorshift64*: a full 53-bit mantissa in [-0.5, 0.5).
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        let r = self.state.wrapping_mul(0x2545_F491_4F6C_DD1D);
        (r >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }

    /// The value of every float field at sample `k` (fills the estimate and aux buffers);
    /// `special` (k % 10_007 == 3) puts the awkward values in.
    pub fn row(&mut self, k: u64) -> Row<'_> {
        let t = k as f64 * 1e-3;
        let special = k % 10_007 == 3;
        let n = self.columns.n;
        for j in 0..=n {
            self.estimate[j] =
                0.1 * (1.0 - (-t / (0.2 + j as f64 * 0.1)).exp()) + 1e-6 * self.noise();
            self.estimate[n + 1 + j] = 0.05 * (t * (j + 1) as f64).cos() + 1e-5 * self.noise();
        }
        for j in 0..n {
            self.aux[j] = self.estimate[j + 1] + 1e-5 * self.noise();
        }
        let mut f = [
            (t * 3.0).sin() + 1e-3 * self.noise(),
            0.1 * (1.0 - (-t / 0.2).exp()) + 1e-7 * self.noise(),
            (-t / 0.2).exp() * 0.5 + 1e-4 * self.noise(),
            0.3 * self.noise(),
            2.0 * (t * 5.0).sin() + 1e-3 * self.noise(),
            (t * 3.0).sin().clamp(-0.8, 0.8),
        ];
        if special {
            let s = (k / 10_007) as usize;
            for (i, v) in f.iter_mut().enumerate() {
                *v = SPECIALS[(s + i) % SPECIALS.len()];
            }
            self.estimate[0] = SPECIALS[(s + 6) % SPECIALS.len()];
        }
        let aux = if self.columns.has_aux && !aux_missing(k) {
            Some(&self.aux[..])
        } else {
            None
        };
        for j in 0..=n {
            self.velocity[j] = self.estimate[n + 1 + j] + 1e-4 * (t * 7.0).sin();
        }
        let reference = aux.map(|_| Reference {
            index: k,
            time_s: t,
            velocity: &self.velocity,
            velocity_estimate: &self.estimate[n + 1..],
            reaction_force: Some(f[4] + 0.01),
            reaction_force_estimate: f[4],
        });
        Row {
            index: k,
            time_s: t,
            current: f[0],
            position: f[1],
            velocity: f[2],
            disturbance: f[3],
            reaction_force: f[4],
            command: f[5],
            saturated: f[5].abs() >= 0.8,
            command_logged: (k % 5 != 3).then_some((0.9 * f[5], f[5].abs() >= 0.7)),
            estimate: &self.estimate,
            aux,
            segment: segment(k),
            predicted: k % 11 == 4,
            mode: mode(k),
            target: target(k),
            reference,
        }
    }
}

/// One cell of a table.
#[derive(Debug, Clone, PartialEq)]
pub enum Cell {
    /// `index`, `segment`.
    U(u64),
    /// `mode`.
    S(String),
    /// The saturation flags (`None`: null).
    B(Option<bool>),
    /// Every other column (`None`: null).
    F(Option<f64>),
}

/// The expected value of every column at a row, in `ColumnSet::column_names` order.
pub fn expected(columns: &ColumnSet, row: &Row<'_>) -> Vec<Cell> {
    let f = |v: f64| Cell::F(Some(v));
    let mut v = vec![
        Cell::U(row.index),
        f(row.time_s),
        Cell::U(row.segment),
        Cell::B(Some(row.predicted)),
        Cell::S(row.mode.to_string()),
        Cell::F(row.target),
        f(row.current),
        f(row.position),
        f(row.velocity),
        f(row.disturbance),
        f(row.reaction_force),
        f(row.command),
        Cell::B(Some(row.saturated)),
        f(row.command_logged.map_or(f64::NAN, |(c, _)| c)),
        Cell::B(row.command_logged.map(|(_, s)| s)),
    ];
    v.extend(row.estimate.iter().map(|x| f(*x)));
    if columns.has_aux {
        let n = columns.n;
        match row.aux {
            Some(aux) => {
                v.extend(aux.iter().map(|x| f(*x)));
                v.extend((0..n).map(|j| f(aux[j] - row.estimate[j + 1])));
            }
            None => v.extend((0..2 * n).map(|_| Cell::F(None))),
        }
        match row.reference.filter(|r| r.index == row.index) {
            Some(r) => {
                v.extend(r.velocity.iter().map(|x| f(*x)));
                v.push(Cell::F(r.reaction_force));
            }
            None => v.extend((0..n + 2).map(|_| Cell::F(None))),
        }
    }
    v
}

/// Peak resident set size of this process (kB), from `/proc/self/status` `VmHWM`.
pub fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
