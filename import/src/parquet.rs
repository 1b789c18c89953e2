//! Parquet logs through polars, a batch at a time: the file's metadata is read once, then
//! each batch of at most [`BATCH_ROWS`] rows (within one row group) is read with only the
//! mapped columns, cast to `f64`, and handed out row by row. Memory is bounded by a batch
//! (and by the column chunks of one row group, which polars decodes to slice it: a file
//! written as one huge row group costs its column chunks' size).
//!
//! A null is a missing value (the `x*_true` columns of `flexlab replay --out` are null
//! where a sample had no auxiliary encoders).

use std::fs::File;
use std::path::{Path, PathBuf};

use polars::prelude::*;

use crate::mapping::{Mapping, SignalSpec};
use crate::source::{RawRow, Source, TableClock};
use crate::ImportError;

/// Rows per batch.
pub const BATCH_ROWS: usize = 1 << 16;

/// A Parquet file being read.
pub struct ParquetSource {
    path: PathBuf,
    file: String,
    metadata: polars::io::parquet::metadata::FileMetadataRef,
    /// Row groups as (first row, rows), cut into batches.
    batches: Vec<(usize, usize)>,
    next_batch: usize,
    /// Projected column names: the signals', then the time's (if any).
    columns: Vec<String>,
    has_time: bool,
    /// The current batch, column by column (NaN for null).
    data: Vec<Vec<f64>>,
    first_row: usize,
    pos: usize,
    clock: TableClock,
    time_name: String,
    converters: Vec<SignalSpec>,
}

fn polars_err(file: &str, e: PolarsError) -> ImportError {
    ImportError::Format {
        file: file.to_string(),
        what: e.to_string(),
    }
}

impl ParquetSource {
    /// Open `path`, read its metadata and check that the mapped columns exist.
    pub fn open(path: &Path, mapping: &Mapping, rig_period_ns: f64) -> Result<Self, ImportError> {
        let file = path.display().to_string();
        let f = File::open(path).map_err(|source| ImportError::Io {
            file: file.clone(),
            source,
        })?;
        let mut reader = ParquetReader::new(f);
        let metadata = reader
            .get_metadata()
            .map_err(|e| polars_err(&file, e))?
            .clone();
        let schema = reader.schema().map_err(|e| polars_err(&file, e))?;
        let (clock, time_name) =
            TableClock::new(&mapping.time, rig_period_ns).map_err(|what| ImportError::Format {
                file: file.clone(),
                what,
            })?;
        let names: Vec<String> = schema.iter_names().map(|n| n.to_string()).collect();
        let mut columns = Vec::new();
        let check = |name: &str, key: &str| {
            if names.iter().any(|n| n == name) {
                Ok(())
            } else {
                Err(ImportError::Format {
                    file: file.clone(),
                    what: format!(
                        "no column `{name}` (mapping `{key}`); the file has: {}{}",
                        names
                            .iter()
                            .take(20)
                            .map(|n| crate::quote(n))
                            .collect::<Vec<_>>()
                            .join(", "),
                        if names.len() > 20 {
                            format!(", … ({} columns in all)", names.len())
                        } else {
                            String::new()
                        }
                    ),
                })
            }
        };
        for sig in &mapping.signals {
            let name = sig.spec.column.clone().unwrap_or_default();
            check(&name, &format!("{}.column", sig.key))?;
            columns.push(name);
        }
        if let Some(t) = &time_name {
            check(t, "time")?;
            columns.push(t.clone());
        }
        let mut batches = Vec::new();
        let mut start = 0usize;
        for rg in &metadata.row_groups {
            let rows = rg.num_rows();
            let mut off = 0;
            while off < rows {
                let len = (rows - off).min(BATCH_ROWS);
                batches.push((start + off, len));
                off += len;
            }
            start += rows;
        }
        Ok(Self {
            path: path.to_path_buf(),
            file,
            metadata,
            batches,
            next_batch: 0,
            has_time: time_name.is_some(),
            data: vec![Vec::new(); columns.len()],
            columns,
            first_row: 0,
            pos: 0,
            clock,
            time_name: time_name.unwrap_or_default(),
            converters: mapping.signals.iter().map(|s| s.spec.clone()).collect(),
        })
    }

    /// Read the next batch; `false` when there is none.
    fn load(&mut self) -> Result<bool, ImportError> {
        let Some(&(first, len)) = self.batches.get(self.next_batch) else {
            return Ok(false);
        };
        self.next_batch += 1;
        let f = File::open(&self.path).map_err(|source| ImportError::Io {
            file: self.file.clone(),
            source,
        })?;
        let mut unique: Vec<String> = Vec::with_capacity(self.columns.len());
        for c in &self.columns {
            if !unique.contains(c) {
                unique.push(c.clone());
            }
        }
        let mut reader = ParquetReader::new(f)
            .with_columns(Some(unique))
            .with_slice(Some((first, len)))
            .read_parallel(ParallelStrategy::None);
        reader.set_metadata(self.metadata.clone());
        let df = reader.finish().map_err(|e| polars_err(&self.file, e))?;
        for (i, name) in self.columns.iter().enumerate() {
            let col = df
                .column(name)
                .and_then(|c| c.cast(&DataType::Float64))
                .map_err(|e| ImportError::Row {
                    file: self.file.clone(),
                    at: format!("rows {}..{}", first + 1, first + len),
                    column: name.clone(),
                    what: format!("not numbers: {e}"),
                })?;
            let ca = col.f64().map_err(|e| polars_err(&self.file, e))?;
            let out = &mut self.data[i];
            out.clear();
            out.reserve(len);
            if ca.null_count() == 0 {
                for arr in ca.downcast_iter() {
                    out.extend_from_slice(arr.values());
                }
            } else {
                for arr in ca.downcast_iter() {
                    out.extend(arr.iter().map(|v| v.copied().unwrap_or(f64::NAN)));
                }
            }
            if out.len() != len {
                return Err(ImportError::Format {
                    file: self.file.clone(),
                    what: format!(
                        "rows {}..{}: column `{name}` has {} values, expected {len}",
                        first + 1,
                        first + len,
                        out.len()
                    ),
                });
            }
        }
        self.first_row = first;
        self.pos = 0;
        Ok(true)
    }
}

impl Source for ParquetSource {
    #[inline]
    fn next_row(&mut self, row: &mut RawRow) -> Result<bool, ImportError> {
        while self.pos >= self.data.first().map_or(0, Vec::len) {
            if !self.load()? {
                return Ok(false);
            }
        }
        let p = self.pos;
        self.pos += 1;
        let n_sig = self.converters.len();
        row.row = (self.first_row + p + 1) as u64;
        row.values.clear();
        for (col, conv) in self.data[..n_sig].iter().zip(&self.converters) {
            row.values.push(conv.convert(col[p]));
        }
        let raw_t = if self.has_time {
            self.data[n_sig][p]
        } else {
            0.0
        };
        row.t_ns = self.clock.t_ns(raw_t).map_err(|what| ImportError::Row {
            file: self.file.clone(),
            at: format!("row {}", row.row),
            column: self.time_name.clone(),
            what,
        })?;
        Ok(true)
    }

    fn first_index(&self) -> u64 {
        self.clock.first_index()
    }

    fn row_name(&self, row: u64) -> String {
        format!("row {row}")
    }
}
