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
    /// Per row, an index into `modes`.
    mode: Vec<u32>,
    /// The distinct modes seen (a handful per replay).
    modes: Vec<String>,
    target: Vec<Option<f64>>,
    saturated: Vec<bool>,
    /// `time_s`, then `current, position, velocity, disturbance, reaction_force, command`.
    measured: Vec<Vec<f64>>,
    /// The estimate, then (with aux) truth and error.
    floats: Vec<Vec<f64>>,
    /// Per row: whether the truth was known (only kept with aux).
    aux_valid: Vec<bool>,
    any_missing_aux: bool,
    capacity: usize,
}

/// `time_s` and the six measured/estimated actuator columns.
const MEASURED: usize = 7;

/// Data types in [`ColumnSet::column_names`] order.
fn dtype(name: &str) -> DataType {
    match name {
        "index" | "segment" => DataType::UInt64,
        "mode" => DataType::String,
        "saturated" => DataType::Boolean,
        _ => DataType::Float64,
    }
}

impl ColumnBuffer {
    /// A buffer writing columns named `names` (one per [`ColumnSet::column_names`], in
    /// its order).
    pub(crate) fn new(columns: ColumnSet, capacity: usize, names: Vec<String>) -> Self {
        let names = names.into_iter().map(PlSmallStr::from).collect();
        let n_float = columns.estimate_len() + if columns.has_aux { 2 * columns.n } else { 0 };
        Self {
            columns,
            names,
            index: Vec::with_capacity(capacity),
            segment: Vec::with_capacity(capacity),
            mode: Vec::with_capacity(capacity),
            modes: Vec::new(),
            target: Vec::with_capacity(capacity),
            saturated: Vec::with_capacity(capacity),
            measured: (0..MEASURED)
                .map(|_| Vec::with_capacity(capacity))
                .collect(),
            floats: (0..n_float).map(|_| Vec::with_capacity(capacity)).collect(),
            aux_valid: Vec::with_capacity(if columns.has_aux { capacity } else { 0 }),
            any_missing_aux: false,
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
        let (est, aux_cols) = self.floats.split_at_mut(self.columns.estimate_len());
        for (col, v) in est.iter_mut().zip(row.estimate) {
            col.push(*v);
        }
        if self.columns.has_aux {
            let n = self.columns.n;
            let (truth, err) = aux_cols.split_at_mut(n);
            match row.aux {
                Some(aux) => {
                    self.aux_valid.push(true);
                    for j in 0..n {
                        truth[j].push(aux[j]);
                        err[j].push(aux[j] - row.estimate[j + 1]);
                    }
                }
                None => {
                    self.aux_valid.push(false);
                    self.any_missing_aux = true;
                    for j in 0..n {
                        truth[j].push(f64::NAN);
                        err[j].push(f64::NAN);
                    }
                }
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
        let aux_start = self.columns.estimate_len();
        for (i, col) in self.floats.iter_mut().enumerate() {
            let name = next_name();
            let values = take_f64(col);
            if i >= aux_start && self.any_missing_aux {
                let ca = Float64Chunked::from_iter_options(
                    name,
                    values
                        .into_iter()
                        .zip(&self.aux_valid)
                        .map(|(v, ok)| ok.then_some(v)),
                );
                out.push(ca.into_column());
            } else {
                out.push(Column::new(name, values));
            }
        }
        self.aux_valid.clear();
        self.any_missing_aux = false;
        DataFrame::new(height, out)
    }
}
