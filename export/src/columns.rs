//! Row → column buffering shared by the Parquet and CSV writers.

use polars::prelude::*;

use crate::{ColumnSet, Row};

/// Buffers up to a chunk of rows column by column and turns them into a [`DataFrame`].
pub(crate) struct ColumnBuffer {
    columns: ColumnSet,
    /// Names in [`ColumnSet::column_names`] order (the CSV writer passes its header).
    names: Vec<PlSmallStr>,
    index: Vec<u64>,
    segment: Vec<u64>,
    predicted: Vec<bool>,
    /// Per row, an index into `modes`.
    mode: Vec<u32>,
    /// The distinct modes seen (a handful per replay).
    modes: Vec<String>,
    target: Vec<Option<f64>>,
    saturated: Vec<bool>,
    /// `time`, then `current, position, velocity, disturbance, reaction_force,
    /// command_replayed`.
    measured: Vec<Vec<f64>>,
    /// The logged command (NaN without one) and its saturation flag.
    command_logged: Vec<f64>,
    saturated_logged: Vec<Option<bool>>,
    /// The estimate.
    floats: Vec<Vec<f64>>,
    /// With aux: truth, error, reference velocities, reference reaction force (null where
    /// not known).
    aux: Vec<Vec<Option<f64>>>,
    capacity: usize,
}

/// `time` and the six measured/estimated actuator columns.
const MEASURED: usize = 7;

/// Data types in [`ColumnSet::column_names`] order.
fn dtype(name: &str) -> DataType {
    match name {
        "index" | "segment" => DataType::UInt64,
        "mode" => DataType::String,
        "predicted" | "command_saturated_replayed" | "command_saturated_logged" => {
            DataType::Boolean
        }
        _ => DataType::Float64,
    }
}

/// The `*_ref` values of `row` (`v0_ref..vn_ref, reaction_force_ref`): its reference
/// when that is of the row's own sample.
pub(crate) fn own_reference<'a>(row: &'a Row<'_>) -> Option<&'a crate::Reference<'a>> {
    row.reference.as_ref().filter(|r| r.index == row.index)
}

impl ColumnBuffer {
    /// A buffer writing columns named `names` (one per [`ColumnSet::column_names`], in
    /// its order).
    pub(crate) fn new(columns: ColumnSet, capacity: usize, names: Vec<String>) -> Self {
        let names = names.into_iter().map(PlSmallStr::from).collect();
        let n_float = columns.estimate_len();
        let n_aux = if columns.has_aux {
            3 * columns.n + 2
        } else {
            0
        };
        Self {
            columns,
            names,
            index: Vec::with_capacity(capacity),
            segment: Vec::with_capacity(capacity),
            predicted: Vec::with_capacity(capacity),
            mode: Vec::with_capacity(capacity),
            modes: Vec::new(),
            target: Vec::with_capacity(capacity),
            saturated: Vec::with_capacity(capacity),
            measured: (0..MEASURED)
                .map(|_| Vec::with_capacity(capacity))
                .collect(),
            command_logged: Vec::with_capacity(capacity),
            saturated_logged: Vec::with_capacity(capacity),
            floats: (0..n_float).map(|_| Vec::with_capacity(capacity)).collect(),
            aux: (0..n_aux).map(|_| Vec::with_capacity(capacity)).collect(),
            capacity,
        }
    }

    /// The schema of every chunk.
    pub(crate) fn schema(&self) -> Schema {
        self.names
            .iter()
            .zip(self.columns.column_names())
            .map(|(name, plain)| Field::new(name.clone(), dtype(&plain)))
            .collect()
    }

    pub(crate) fn len(&self) -> usize {
        self.index.len()
    }

    pub(crate) fn is_full(&self) -> bool {
        self.index.len() >= self.capacity
    }

    /// Append a row already checked against the column set.
    pub(crate) fn push(&mut self, row: &Row<'_>) {
        self.index.push(row.index);
        self.segment.push(row.segment);
        self.predicted.push(row.predicted);
        let mode = match self.modes.iter().position(|m| m == row.mode) {
            Some(i) => i,
            None => {
                self.modes.push(row.mode.to_string());
                self.modes.len() - 1
            }
        };
        self.mode.push(u32::try_from(mode).unwrap_or(u32::MAX));
        self.target.push(row.target);
        self.saturated.push(row.saturated);
        let measured = [
            row.time_s,
            row.current,
            row.position,
            row.velocity,
            row.disturbance,
            row.reaction_force,
            row.command,
        ];
        for (col, v) in self.measured.iter_mut().zip(measured) {
            col.push(v);
        }
        self.command_logged
            .push(row.command_logged.map_or(f64::NAN, |(c, _)| c));
        self.saturated_logged
            .push(row.command_logged.map(|(_, s)| s));
        for (col, v) in self.floats.iter_mut().zip(row.estimate) {
            col.push(*v);
        }
        if self.columns.has_aux {
            let n = self.columns.n;
            let (truth, rest) = self.aux.split_at_mut(n);
            let (err, refs) = rest.split_at_mut(n);
            for j in 0..n {
                let t = row.aux.map(|aux| aux[j]);
                truth[j].push(t);
                err[j].push(t.map(|t| t - row.estimate[j + 1]));
            }
            let reference = own_reference(row);
            for (j, col) in refs.iter_mut().enumerate() {
                col.push(reference.and_then(|r| match r.velocity.get(j) {
                    Some(v) => Some(*v),
                    None => r.reaction_force,
                }));
            }
        }
    }

    /// Move the buffered rows into a single-chunk [`DataFrame`] (one Parquet row group),
    /// leaving the buffer empty with its capacity.
    pub(crate) fn take_frame(&mut self) -> PolarsResult<DataFrame> {
        let height = self.index.len();
        let cap = self.capacity;
        let mut out = Vec::with_capacity(self.names.len());
        let mut names = self.names.iter().cloned();
        let mut next_name = || names.next().unwrap_or_default();
        let take_f64 = |col: &mut Vec<f64>| std::mem::replace(col, Vec::with_capacity(cap));
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.index, Vec::with_capacity(cap)),
        ));
        let mut measured = self.measured.iter_mut();
        if let Some(time) = measured.next() {
            out.push(Column::new(next_name(), take_f64(time)));
        }
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.segment, Vec::with_capacity(cap)),
        ));
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.predicted, Vec::with_capacity(cap)),
        ));
        let modes: Vec<&str> = self
            .mode
            .iter()
            .map(|&i| self.modes.get(i as usize).map_or("", String::as_str))
            .collect();
        out.push(Column::new(next_name(), modes));
        self.mode.clear();
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.target, Vec::with_capacity(cap)),
        ));
        for col in measured {
            out.push(Column::new(next_name(), take_f64(col)));
        }
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.saturated, Vec::with_capacity(cap)),
        ));
        out.push(Column::new(next_name(), take_f64(&mut self.command_logged)));
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.saturated_logged, Vec::with_capacity(cap)),
        ));
        for col in self.floats.iter_mut() {
            out.push(Column::new(next_name(), take_f64(col)));
        }
        for col in self.aux.iter_mut() {
            out.push(Column::new(
                next_name(),
                std::mem::replace(col, Vec::with_capacity(cap)),
            ));
        }
        DataFrame::new(height, out)
    }
}
