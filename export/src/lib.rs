//! Streaming export of a replay's per-sample results: Parquet and CSV through
//! polars, a MAT-file (Level 5, written here), a Rerun `.rrd` recording, and PNG plots of estimate against ground truth in the
//! spirit of the paper's Figs. 6–9.
//!
//! Every writer is a [`RowSink`]: rows are pushed one at a time and buffered in bounded
//! chunks (Parquet/CSV: [`CHUNK_ROWS`] rows, one Parquet row group each; `.rrd`:
//! [`RRD_BATCH_ROWS`] rows per `send_columns` batch; plots: min/max decimation into a fixed
//! number of buckets), so memory does not grow with the length of the replay.
//!
//! [`live`] is the one stream that is not a file: a Rerun recording stream to a viewer as
//! the samples come (with an `.rrd` beside it if asked), fed column-wise by its caller.
//!
//! ```no_run
//! use flexlab_export::{csv_writer, parquet_writer, ColumnSet, Fanout, Row, RowSink};
//! # fn main() -> Result<(), flexlab_export::ExportError> {
//! let columns = ColumnSet { n: 2, has_aux: true };
//! let mut sink = Fanout::new(vec![
//!     parquet_writer("out/replay.parquet", &columns)?,
//!     csv_writer("out/replay.csv", &columns)?,
//! ]);
//! let estimate = [0.0; 6];
//! let aux = [0.0; 2];
//! sink.push(&Row {
//!     index: 0,
//!     time_s: 0.0,
//!     current: 0.0,
//!     position: 0.0,
//!     velocity: 0.0,
//!     disturbance: 0.0,
//!     reaction_force: 0.0,
//!     command: 0.0,
//!     saturated: false,
//!     command_logged: Some((0.5, false)),
//!     estimate: &estimate,
//!     aux: Some(&aux),
//!     segment: 1,
//!     predicted: false,
//!     mode: "lqr",
//!     target: Some(0.015),
//!     reference: None,
//! })?;
//! Box::new(sink).finish()?;
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};

mod align;
mod arrow;
mod columns;
pub mod live;
mod mat;
mod plot;
mod rrd;
mod table;

pub use align::align_references;
pub use arrow::{arrow_writer, ArrowHandle, ArrowTable};
pub use mat::mat_writer;

pub use plot::{
    chart_png, decimate_per_column, plot_files, plot_writer, split_at_gaps, Look, Panel,
    PlotOptions, Series,
};
pub use rrd::{rrd_writer, RRD_BATCH_ROWS};
pub use table::{csv_writer, parquet_writer, CHUNK_ROWS};

/// Which columns a replay produces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ColumnSet {
    /// Chain masses `n` (the estimate has `2(n + 1)` entries: `x0..xn, v0..vn`).
    pub n: usize,
    /// Whether the auxiliary encoders (ground truth `x1..xn`) were logged: adds the
    /// `x{j}_true` and `x{j}_err` columns.
    pub has_aux: bool,
}

impl ColumnSet {
    /// Length of [`Row::estimate`]: `2(n + 1)`.
    pub fn estimate_len(&self) -> usize {
        2 * (self.n + 1)
    }

    /// Column names of the Parquet, CSV and `.mat` files, in order (documented in
    /// docs/replay.md, "Outputs"): `index, time, segment, predicted, mode, target, current,
    /// position, velocity, disturbance, reaction_force, command_replayed,
    /// command_saturated_replayed, command_logged, command_saturated_logged,
    /// x0_hat..xn_hat, v0_hat..vn_hat` and, with
    /// `has_aux`, `x1_true..xn_true, x1_err..xn_err` (error = truth − estimate),
    /// `v0_ref..vn_ref, reaction_force_ref` (the references the replay's metrics and plots
    /// judge the estimates against). Units: [`ColumnSet::columns`].
    pub fn column_names(&self) -> Vec<String> {
        self.columns().into_iter().map(|(name, _)| name).collect()
    }

    /// Every column with its unit (SI; empty for a count, a flag or a label), in
    /// [`ColumnSet::column_names`] order. The Parquet file carries them as metadata
    /// ([`UNITS_METADATA`]), the CSV header as `name [unit]`.
    pub fn columns(&self) -> Vec<(String, &'static str)> {
        let mut cols: Vec<(String, &'static str)> = [
            ("index", ""),
            ("time", "s"),
            ("segment", ""),
            ("predicted", ""),
            ("mode", ""),
            ("target", "m"),
            ("current", "A"),
            ("position", "m"),
            ("velocity", "m/s"),
            ("disturbance", "N"),
            ("reaction_force", "N"),
            ("command_replayed", "A"),
            ("command_saturated_replayed", ""),
            ("command_logged", "A"),
            ("command_saturated_logged", ""),
        ]
        .iter()
        .map(|(s, u)| ((*s).to_string(), *u))
        .collect();
        cols.extend((0..=self.n).map(|j| (format!("x{j}_hat"), "m")));
        cols.extend((0..=self.n).map(|j| (format!("v{j}_hat"), "m/s")));
        if self.has_aux {
            cols.extend((1..=self.n).map(|j| (format!("x{j}_true"), "m")));
            cols.extend((1..=self.n).map(|j| (format!("x{j}_err"), "m")));
            cols.extend((0..=self.n).map(|j| (format!("v{j}_ref"), "m/s")));
            cols.push(("reaction_force_ref".to_string(), "N"));
        }
        cols
    }

    /// The CSV header: `name [unit]`, or the bare name for a column without a unit
    /// (`index`, `segment`, `mode`, the saturation flags). No name carries its unit.
    pub fn csv_header(&self) -> Vec<String> {
        self.columns()
            .into_iter()
            .map(|(name, unit)| {
                if unit.is_empty() {
                    name
                } else {
                    format!("{name} [{unit}]")
                }
            })
            .collect()
    }
}

/// Key of the Parquet metadata holding the units, in the file's key-value metadata and in
/// the Arrow schema stored there: a JSON object from column name to unit
/// (`{"index": "", "time": "s", …, "reaction_force_ref": "N"}`).
pub const UNITS_METADATA: &str = "flexlab.units";

/// The reference velocities and reaction force of one sample (formed by the replay from
/// the encoders; it lags the row it comes with by a few samples), with the estimates at
/// that sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference<'a> {
    /// Sample index.
    pub index: u64,
    /// Sample time (s).
    pub time_s: f64,
    /// Reference velocities `v0..vn` (m/s), `n + 1` entries.
    pub velocity: &'a [f64],
    /// Estimated velocities `v̂0..v̂n` (m/s), `n + 1` entries.
    pub velocity_estimate: &'a [f64],
    /// Reference reaction force (N), if formed.
    pub reaction_force: Option<f64>,
    /// Reaction-force estimate (N).
    pub reaction_force_estimate: f64,
}

/// One replayed sample, borrowed from the replay engine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row<'a> {
    /// Sample index.
    pub index: u64,
    /// Sample time (s).
    pub time_s: f64,
    /// Measured motor current (A).
    pub current: f64,
    /// Measured actuator encoder position (m).
    pub position: f64,
    /// Measured drive velocity (m/s).
    pub velocity: f64,
    /// Disturbance estimate (N).
    pub disturbance: f64,
    /// Reaction-force estimate (N).
    pub reaction_force: f64,
    /// The replayed law's current command for the next interval (A; 0 with the law off).
    pub command: f64,
    /// Whether the replayed command saturated.
    pub saturated: bool,
    /// The logged command and whether it saturated, when the session logged one (an
    /// identification run's excitation, a closed-loop run's law): `command_logged`,
    /// `command_saturated_logged`, NaN / null without one.
    pub command_logged: Option<(f64, bool)>,
    /// State estimate `[x0..xn, v0..vn]` (m, m/s), `2(n + 1)` entries.
    pub estimate: &'a [f64],
    /// Ground truth `x1..xn` (m) from the auxiliary encoders, when logged for this sample.
    /// Written as null (Parquet/CSV) or left out (`.rrd`, plots) when `None` and the
    /// [`ColumnSet`] has aux; ignored when it has not.
    pub aux: Option<&'a [f64]>,
    /// Contiguous segment (1-based): a gap or a rig restart begins the next one. The
    /// plots never draw a line across two segments or an index jump.
    pub segment: u64,
    /// The sample was not measured: a short gap the observer predicted through
    /// (docs/method.md §7.2). Its measured columns (`current`, `position`, `velocity`,
    /// the force estimates, the commands) are NaN and it has no truth or reference; its
    /// estimate is the observer's prediction.
    pub predicted: bool,
    /// Controller mode (the logged one, else the replayed law; may be empty).
    pub mode: &'a str,
    /// Set-point the law used (m); `None` (null) without a control law.
    pub target: Option<f64>,
    /// Reference velocities and reaction force, when formed. The replay forms a sample's
    /// reference a few samples after it, so it comes with a later row: the plots take it as
    /// it comes; the `*_ref` columns (Parquet, CSV, `.mat`, `.rrd`) take it only when its
    /// index is the row's own, which [`align_references`] arranges.
    pub reference: Option<Reference<'a>>,
}

/// A streaming destination of rows.
pub trait RowSink: Send {
    /// Append one row.
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError>;
    /// Write what is buffered and close the output (footers, flush). Must be called: a
    /// sink dropped without it leaves an incomplete file.
    fn finish(self: Box<Self>) -> Result<(), ExportError>;
}

/// Every row to several sinks (e.g. Parquet, CSV, `.rrd` and plots from one replay).
pub struct Fanout {
    sinks: Vec<Box<dyn RowSink>>,
}

impl Fanout {
    /// Fan out to `sinks`, in order.
    pub fn new(sinks: Vec<Box<dyn RowSink>>) -> Self {
        Self { sinks }
    }
}

impl RowSink for Fanout {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        self.sinks.iter_mut().try_for_each(|s| s.push(row))
    }

    /// Finishes every sink, even after one failed; returns the first error.
    fn finish(self: Box<Self>) -> Result<(), ExportError> {
        let mut first = Ok(());
        for sink in self.sinks {
            let r = sink.finish();
            if first.is_ok() {
                first = r;
            }
        }
        first
    }
}

/// Errors of the writers; each names the output file.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Creating, writing or flushing the file.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// polars (Parquet or CSV encoding).
    #[error("{}: {source}", path.display())]
    Polars {
        path: PathBuf,
        #[source]
        source: polars::error::PolarsError,
    },
    /// The Rerun recording stream.
    #[error("{}: rerun: {message}", path.display())]
    Rerun { path: PathBuf, message: String },
    /// Drawing or encoding a plot.
    #[error("{}: plot: {message}", path.display())]
    Plot { path: PathBuf, message: String },
    /// A row that does not match the [`ColumnSet`].
    #[error("{}: sample {index}: {what}", path.display())]
    Shape {
        path: PathBuf,
        index: u64,
        what: String,
    },
    /// A sink used after an earlier error left it unusable.
    #[error("{}: writer unusable after an earlier error", path.display())]
    Poisoned { path: PathBuf },
}

impl ExportError {
    /// The output file (or plot) the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Polars { path, .. }
            | Self::Rerun { path, .. }
            | Self::Plot { path, .. }
            | Self::Shape { path, .. }
            | Self::Poisoned { path } => path,
        }
    }
}

/// Check a row against the column set.
pub(crate) fn check_row(
    path: &Path,
    columns: &ColumnSet,
    row: &Row<'_>,
) -> Result<(), ExportError> {
    let shape = |what: String| ExportError::Shape {
        path: path.to_path_buf(),
        index: row.index,
        what,
    };
    if row.estimate.len() != columns.estimate_len() {
        return Err(shape(format!(
            "estimate has {} entries, expected 2(n+1) = {}",
            row.estimate.len(),
            columns.estimate_len()
        )));
    }
    if let Some(r) = &row.reference {
        if r.velocity.len() != columns.n + 1 || r.velocity_estimate.len() != columns.n + 1 {
            return Err(shape(format!(
                "reference has {} and {} velocities, expected n + 1 = {}",
                r.velocity.len(),
                r.velocity_estimate.len(),
                columns.n + 1
            )));
        }
    }
    if columns.has_aux {
        if let Some(aux) = row.aux {
            if aux.len() != columns.n {
                return Err(shape(format!(
                    "aux has {} entries, expected n = {}",
                    aux.len(),
                    columns.n
                )));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn column_names_follow_the_contract() {
        let names = ColumnSet {
            n: 2,
            has_aux: true,
        }
        .column_names();
        assert_eq!(
            names,
            [
                "index",
                "time",
                "segment",
                "predicted",
                "mode",
                "target",
                "current",
                "position",
                "velocity",
                "disturbance",
                "reaction_force",
                "command_replayed",
                "command_saturated_replayed",
                "command_logged",
                "command_saturated_logged",
                "x0_hat",
                "x1_hat",
                "x2_hat",
                "v0_hat",
                "v1_hat",
                "v2_hat",
                "x1_true",
                "x2_true",
                "x1_err",
                "x2_err",
                "v0_ref",
                "v1_ref",
                "v2_ref",
                "reaction_force_ref"
            ]
        );
        assert_eq!(
            ColumnSet {
                n: 3,
                has_aux: false
            }
            .column_names()
            .len(),
            15 + 8
        );
    }

    #[test]
    fn every_physical_column_has_its_unit_in_the_csv_header() {
        let c = ColumnSet {
            n: 3,
            has_aux: true,
        };
        let header = c.csv_header();
        assert_eq!(header.len(), c.column_names().len());
        for h in &header {
            let (name, unit) = h.split_once(" [").unwrap_or((h, ""));
            let unit = unit.trim_end_matches(']');
            assert!(
                unit.is_empty() || !name.ends_with(&format!("_{unit}")),
                "{h}: the unit twice"
            );
            assert!(!name.ends_with("_s"), "{h}: the unit twice");
        }
        for want in [
            "index",
            "time [s]",
            "segment",
            "predicted",
            "mode",
            "target [m]",
            "current [A]",
            "velocity [m/s]",
            "reaction_force [N]",
            "command_saturated_logged",
            "command_logged [A]",
            "x3_hat [m]",
            "v0_hat [m/s]",
            "x3_true [m]",
            "x3_err [m]",
            "v3_ref [m/s]",
            "reaction_force_ref [N]",
        ] {
            assert!(header.iter().any(|h| h == want), "{want} not in {header:?}");
        }
    }
}
