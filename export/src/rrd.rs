//! A Rerun recording saved to an `.rrd` file. Scalars are sent column-wise in batches of
//! [`RRD_BATCH_ROWS`] rows (`send_columns` with `Scalars` columns) on two timelines:
//! `sample` (sequence, the sample index) and `time` (duration, the sample time).
//!
//! Entities (one scalar series each; the units are in the series names):
//! - `/actuator/{current,command,saturated,position,velocity}`: measured current, the
//!   replayed law's command, its saturation as 0/1, encoder position and drive velocity;
//! - `/actuator/{command_logged,saturated_logged}`: the logged command and its saturation
//!   (NaN, drawn as a gap, at samples that logged none);
//! - `/observer/{disturbance,reaction_force}`: the force estimates;
//! - `/observer/predicted`: 1 at a sample the observer predicted through a short gap (no
//!   measurement: the measured series are NaN there, drawn as a gap), else 0;
//! - `/mass{j}/position/estimate`, `/mass{j}/velocity/estimate` for `j = 0..=n`;
//! - with aux, `/mass{j}/position/{truth,error}` for `j = 1..=n` (error = truth −
//!   estimate), only at the samples whose truth was logged;
//! - with aux, `/mass{j}/velocity/reference` for `j = 0..=n` and
//!   `/observer/reaction_force_reference`: the references the replay judges the estimates
//!   against, only at the samples where they were formed.

use std::path::{Path, PathBuf};

use rerun::{RecordingStream, RecordingStreamBuilder, Scalars, SeriesLines, TimeColumn};

use crate::{check_row, ColumnSet, ExportError, Row, RowSink};

/// Rows per `send_columns` batch.
pub const RRD_BATCH_ROWS: usize = 1 << 14;

/// Batches between blocking flushes: bounds what is in flight between the caller, the
/// SDK's batcher and the file-writer thread (the SDK's own queues allow far more).
const FLUSH_EVERY_BATCHES: usize = 2;

/// One group of series sharing their time columns: the every-sample series, the truth and
/// error series (samples with truth), the references (samples with a reference).
#[derive(Debug, Default)]
pub(crate) struct Group {
    /// Sample indexes.
    pub index: Vec<i64>,
    /// Sample times (s).
    pub time: Vec<f64>,
    /// Each series' entity and its values at those samples.
    pub series: Vec<(String, Vec<f64>)>,
}

impl Group {
    fn new(names: Entities, capacity: usize) -> Self {
        Self {
            index: Vec::with_capacity(capacity),
            time: Vec::with_capacity(capacity),
            series: names
                .into_iter()
                .map(|(entity, _)| (entity, Vec::with_capacity(capacity)))
                .collect(),
        }
    }

    /// This group's rows so far, the buffers left empty with `capacity` reserved.
    fn take(&mut self, capacity: usize) -> Group {
        Group {
            index: std::mem::replace(&mut self.index, Vec::with_capacity(capacity)),
            time: std::mem::replace(&mut self.time, Vec::with_capacity(capacity)),
            series: self
                .series
                .iter_mut()
                .map(|(e, v)| {
                    (
                        e.clone(),
                        std::mem::replace(v, Vec::with_capacity(capacity)),
                    )
                })
                .collect(),
        }
    }

    /// Send every series of the group on the `sample` and `time` timelines.
    pub(crate) fn send(&self, rec: &RecordingStream) -> Result<(), String> {
        if self.index.is_empty() {
            return Ok(());
        }
        let sample = TimeColumn::new_sequence("sample", self.index.iter().copied());
        let seconds = TimeColumn::new_duration_secs("time", self.time.iter().copied());
        for (entity, values) in &self.series {
            let cols = Scalars::new(values.iter().copied())
                .columns_of_unit_batches()
                .map_err(|e| format!("{entity}: {e}"))?;
            rec.send_columns(entity.as_str(), [sample.clone(), seconds.clone()], cols)
                .map_err(|e| format!("{entity}: {e}"))?;
        }
        Ok(())
    }
}

/// A replay's rows as Rerun columns (the entities of the module's documentation), buffered
/// until taken: what the `.rrd` writer and the live view of a replay send.
pub(crate) struct RowColumns {
    columns: ColumnSet,
    capacity: usize,
    every: Group,
    aux: Group,
    refs: Group,
}

impl RowColumns {
    /// Buffers for rows of `columns`, `capacity` rows reserved per batch.
    pub(crate) fn new(columns: &ColumnSet, capacity: usize) -> Self {
        let (every, aux, refs) = entity_names(columns);
        Self {
            columns: *columns,
            capacity,
            every: Group::new(every, capacity),
            aux: Group::new(aux, capacity),
            refs: Group::new(refs, capacity),
        }
    }

    /// Name every series (static, shown in the viewer's legend).
    pub(crate) fn declare(columns: &ColumnSet, rec: &RecordingStream) -> Result<(), String> {
        let (every, aux, refs) = entity_names(columns);
        for (entity, label) in every.iter().chain(&aux).chain(&refs) {
            rec.log_static(
                entity.as_str(),
                &SeriesLines::new().with_names([label.as_str()]),
            )
            .map_err(|e| format!("{entity}: {e}"))?;
        }
        Ok(())
    }

    /// Rows buffered.
    pub(crate) fn len(&self) -> usize {
        self.every.index.len()
    }

    /// The rows buffered, as the three groups; the buffers left empty.
    pub(crate) fn take(&mut self) -> [Group; 3] {
        let c = self.capacity;
        [self.every.take(c), self.aux.take(c), self.refs.take(c)]
    }

    /// Buffer one row (checked against the columns by the caller).
    pub(crate) fn push(&mut self, row: &Row<'_>) {
        let index = i64::try_from(row.index).unwrap_or(i64::MAX);
        self.every.index.push(index);
        self.every.time.push(row.time_s);
        let fixed = [
            row.current,
            row.command,
            if row.saturated { 1.0 } else { 0.0 },
            row.command_logged.map_or(f64::NAN, |(c, _)| c),
            row.command_logged
                .map_or(f64::NAN, |(_, s)| if s { 1.0 } else { 0.0 }),
            row.position,
            row.velocity,
            row.disturbance,
            row.reaction_force,
            if row.predicted { 1.0 } else { 0.0 },
        ];
        for ((_, s), v) in self
            .every
            .series
            .iter_mut()
            .zip(fixed.iter().chain(row.estimate))
        {
            s.push(*v);
        }
        if !self.columns.has_aux {
            return;
        }
        if let Some(aux) = row.aux {
            let n = self.columns.n;
            self.aux.index.push(index);
            self.aux.time.push(row.time_s);
            let (truth, err) = self.aux.series.split_at_mut(n);
            for j in 0..n {
                truth[j].1.push(aux[j]);
                err[j].1.push(aux[j] - row.estimate[j + 1]);
            }
        }
        if let Some(r) = crate::columns::own_reference(row) {
            self.refs.index.push(index);
            self.refs.time.push(row.time_s);
            let values = r
                .velocity
                .iter()
                .copied()
                .chain([r.reaction_force.unwrap_or(f64::NAN)]);
            for ((_, s), v) in self.refs.series.iter_mut().zip(values) {
                s.push(v);
            }
        }
    }
}

struct RrdSink {
    path: PathBuf,
    columns: ColumnSet,
    rec: Option<RecordingStream>,
    rows: RowColumns,
    batches: usize,
    poisoned: bool,
}

/// Entity paths with their series names.
type Entities = Vec<(String, String)>;

/// The every-sample entities, the truth/error ones and the reference ones.
fn entity_names(columns: &ColumnSet) -> (Entities, Entities, Entities) {
    let mut every: Entities = [
        ("/actuator/current", "current (A)"),
        ("/actuator/command", "command, replayed law (A)"),
        ("/actuator/saturated", "saturated, replayed law (0/1)"),
        ("/actuator/command_logged", "command, logged (A)"),
        ("/actuator/saturated_logged", "saturated, logged (0/1)"),
        ("/actuator/position", "encoder position (m)"),
        ("/actuator/velocity", "drive velocity (m/s)"),
        ("/observer/disturbance", "disturbance estimate (N)"),
        ("/observer/reaction_force", "reaction force estimate (N)"),
        (
            "/observer/predicted",
            "predicted through a gap, not measured (0/1)",
        ),
    ]
    .iter()
    .map(|(e, l)| ((*e).to_string(), (*l).to_string()))
    .collect();
    for j in 0..=columns.n {
        every.push((
            format!("/mass{j}/position/estimate"),
            format!("x{j} estimate (m)"),
        ));
    }
    for j in 0..=columns.n {
        every.push((
            format!("/mass{j}/velocity/estimate"),
            format!("v{j} estimate (m/s)"),
        ));
    }
    let mut aux = Vec::new();
    if columns.has_aux {
        for j in 1..=columns.n {
            aux.push((
                format!("/mass{j}/position/truth"),
                format!("x{j} truth (m)"),
            ));
        }
        for j in 1..=columns.n {
            aux.push((
                format!("/mass{j}/position/error"),
                format!("x{j} error, truth - estimate (m)"),
            ));
        }
    }
    let mut refs = Vec::new();
    if columns.has_aux {
        for j in 0..=columns.n {
            refs.push((
                format!("/mass{j}/velocity/reference"),
                format!("v{j} reference (m/s)"),
            ));
        }
        refs.push((
            "/observer/reaction_force_reference".to_string(),
            "reaction force reference (N)".to_string(),
        ));
    }
    (every, aux, refs)
}

impl RrdSink {
    fn rerun_err(&self, e: impl std::fmt::Display) -> ExportError {
        ExportError::Rerun {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    fn send_batch(&mut self) -> Result<(), ExportError> {
        let Some(rec) = self.rec.as_ref() else {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        };
        let groups = self.rows.take();
        if let Err(e) = groups.iter().try_for_each(|g| g.send(rec)) {
            self.poisoned = true;
            return Err(self.rerun_err(e));
        }
        self.batches += 1;
        if self.batches.is_multiple_of(FLUSH_EVERY_BATCHES) {
            if let Err(e) = rec.flush_blocking() {
                self.poisoned = true;
                return Err(self.rerun_err(e));
            }
        }
        Ok(())
    }
}

impl RowSink for RrdSink {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        if self.poisoned {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        }
        check_row(&self.path, &self.columns, row)?;
        self.rows.push(row);
        if self.rows.len() >= RRD_BATCH_ROWS {
            self.send_batch()?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        if self.poisoned {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        }
        self.send_batch()?;
        let Some(rec) = self.rec.take() else {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        };
        rec.flush_blocking().map_err(|e| self.rerun_err(e))?;
        // The last handle: dropping it ends the file-writer thread, which writes the footer.
        drop(rec);
        // The SDK's file sink reports write errors only in its log: check the result.
        match std::fs::metadata(&self.path) {
            Ok(m) if m.len() > 0 => Ok(()),
            Ok(_) => Err(self.rerun_err("the recording file is empty")),
            Err(source) => Err(ExportError::Io {
                path: self.path.clone(),
                source,
            }),
        }
    }
}

/// A Rerun recording of every row, saved to `path` (`.rrd`), with application id `app_id`.
/// Rerun's `RERUN=off` environment switch is overridden: the file is always written.
pub fn rrd_writer(
    path: impl AsRef<Path>,
    app_id: &str,
    columns: &ColumnSet,
) -> Result<Box<dyn RowSink>, ExportError> {
    let path = path.as_ref().to_path_buf();
    let err = |message: String| ExportError::Rerun {
        path: path.clone(),
        message,
    };
    let app = rerun::ApplicationId::try_new(app_id)
        .map_err(|e| err(format!("application id {app_id:?}: {e}")))?;
    let rec = RecordingStreamBuilder::new(app)
        .enabled(true)
        .save(&path)
        .map_err(|e| err(e.to_string()))?;
    RowColumns::declare(columns, &rec).map_err(err)?;
    Ok(Box::new(RrdSink {
        columns: *columns,
        rec: Some(rec),
        rows: RowColumns::new(columns, RRD_BATCH_ROWS),
        batches: 0,
        poisoned: false,
        path,
    }))
}
