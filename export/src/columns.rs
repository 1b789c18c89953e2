//! Row → column buffering shared by the Parquet and CSV writers.

use polars::prelude::*;

use crate::{ColumnSet, Row};

/// Buffers up to a chunk of rows column by column and turns them into a [`DataFrame`].
pub(crate) struct ColumnBuffer {
    columns: ColumnSet,
    names: Vec<PlSmallStr>,
    index: Vec<u64>,
    saturated: Vec<bool>,
    /// `time_s, current, position, velocity, disturbance, reaction_force, command`, the
    /// estimate, then (with aux) truth and error, in [`ColumnSet::column_names`] order.
    floats: Vec<Vec<f64>>,
    /// Per row: whether the truth was known (only kept with aux).
    aux_valid: Vec<bool>,
    any_missing_aux: bool,
    capacity: usize,
}

/// Float columns before the estimate.
const MEASURED: usize = 7;

impl ColumnBuffer {
    pub(crate) fn new(columns: ColumnSet, capacity: usize) -> Self {
        let names = columns
            .column_names()
            .into_iter()
            .map(PlSmallStr::from)
            .collect();
        let n_float =
            MEASURED + columns.estimate_len() + if columns.has_aux { 2 * columns.n } else { 0 };
        Self {
            columns,
            names,
            index: Vec::with_capacity(capacity),
            saturated: Vec::with_capacity(capacity),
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
            .enumerate()
            .map(|(i, name)| {
                let dtype = match i {
                    0 => DataType::UInt64,
                    8 => DataType::Boolean,
                    _ => DataType::Float64,
                };
                Field::new(name.clone(), dtype)
            })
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
        let (head, rest) = self.floats.split_at_mut(MEASURED);
        for (col, v) in head.iter_mut().zip(measured) {
            col.push(v);
        }
        let (est, aux_cols) = rest.split_at_mut(self.columns.estimate_len());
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
        let mut out = Vec::with_capacity(self.names.len());
        let mut names = self.names.iter().cloned();
        let mut next_name = || names.next().unwrap_or_default();
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.index, Vec::with_capacity(self.capacity)),
        ));
        let aux_start = MEASURED + self.columns.estimate_len();
        let mut floats = self.floats.iter_mut().enumerate();
        let float_column = |name: PlSmallStr, (i, col): (usize, &mut Vec<f64>)| {
            let values = std::mem::replace(col, Vec::with_capacity(self.capacity));
            if i >= aux_start && self.any_missing_aux {
                let ca = Float64Chunked::from_iter_options(
                    name,
                    values
                        .into_iter()
                        .zip(&self.aux_valid)
                        .map(|(v, ok)| ok.then_some(v)),
                );
                ca.into_column()
            } else {
                Column::new(name, values)
            }
        };
        for _ in 0..MEASURED {
            if let Some(c) = floats.next() {
                out.push(float_column(next_name(), c));
            }
        }
        out.push(Column::new(
            next_name(),
            std::mem::replace(&mut self.saturated, Vec::with_capacity(self.capacity)),
        ));
        for c in floats {
            out.push(float_column(next_name(), c));
        }
        self.aux_valid.clear();
        self.any_missing_aux = false;
        DataFrame::new(height, out)
    }
}
