//! Parquet and CSV through polars' batched writers: rows are buffered into chunks of
//! [`CHUNK_ROWS`] and each chunk is written (one Parquet row group per chunk), so memory
//! stays bounded whatever the length of the replay.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use polars::io::parquet::write::KeyValueMetadata;
use polars::prelude::*;

use crate::columns::ColumnBuffer;
use crate::{check_row, ColumnSet, ExportError, Row, RowSink, UNITS_METADATA};

/// Rows per chunk (and per Parquet row group).
pub const CHUNK_ROWS: usize = 1 << 16;

/// A `Write` handle shared with the polars writer, so that the final flush of the
/// buffered file is ours to check (polars' writers own their `W` and give it no way back).
#[derive(Clone)]
struct SharedFile(Arc<Mutex<BufWriter<File>>>);

impl SharedFile {
    fn create(path: &Path) -> Result<Self, ExportError> {
        let file = File::create(path).map_err(|source| ExportError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(Self(Arc::new(Mutex::new(BufWriter::with_capacity(
            1 << 20,
            file,
        )))))
    }

    fn with<R>(
        &self,
        f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<R>,
    ) -> std::io::Result<R> {
        let mut guard = self
            .0
            .lock()
            .map_err(|_| std::io::Error::other("file writer lock poisoned"))?;
        f(&mut guard)
    }
}

impl Write for SharedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.with(|w| w.write(buf))
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.with(|w| w.write_all(buf))
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.with(|w| w.flush())
    }
}

/// The two polars batched writers behind one interface.
enum Batched {
    Parquet(Box<polars::io::parquet::write::BatchedWriter<SharedFile>>),
    Csv(polars::io::csv::write::BatchedWriter<SharedFile>),
}

impl Batched {
    fn write(&mut self, df: &DataFrame) -> PolarsResult<()> {
        match self {
            Self::Parquet(w) => w.write_batch(df),
            Self::Csv(w) => w.write_batch(df),
        }
    }

    fn finish(&mut self) -> PolarsResult<()> {
        match self {
            Self::Parquet(w) => w.finish().map(|_| ()),
            Self::Csv(w) => w.finish(),
        }
    }
}

struct TableSink {
    path: PathBuf,
    columns: ColumnSet,
    buffer: ColumnBuffer,
    writer: Batched,
    file: SharedFile,
    poisoned: bool,
}

impl TableSink {
    fn polars_err(&self, source: PolarsError) -> ExportError {
        ExportError::Polars {
            path: self.path.clone(),
            source,
        }
    }

    fn write_chunk(&mut self) -> Result<(), ExportError> {
        if self.buffer.len() == 0 {
            return Ok(());
        }
        let result = self
            .buffer
            .take_frame()
            .and_then(|df| self.writer.write(&df));
        result.map_err(|e| {
            self.poisoned = true;
            self.polars_err(e)
        })
    }
}

impl RowSink for TableSink {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        if self.poisoned {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        }
        check_row(&self.path, &self.columns, row)?;
        self.buffer.push(row);
        if self.buffer.is_full() {
            self.write_chunk()?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        if self.poisoned {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        }
        self.write_chunk()?;
        self.writer.finish().map_err(|e| self.polars_err(e))?;
        let path = self.path.clone();
        self.file
            .flush()
            .map_err(|source| ExportError::Io { path, source })
    }
}

fn table_sink(
    path: &Path,
    columns: &ColumnSet,
    names: Vec<String>,
    make: impl FnOnce(SharedFile, &Schema) -> PolarsResult<Batched>,
) -> Result<Box<dyn RowSink>, ExportError> {
    let buffer = ColumnBuffer::new(*columns, CHUNK_ROWS, names);
    let file = SharedFile::create(path)?;
    let writer = make(file.clone(), &buffer.schema()).map_err(|source| ExportError::Polars {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(Box::new(TableSink {
        path: path.to_path_buf(),
        columns: *columns,
        buffer,
        writer,
        file,
        poisoned: false,
    }))
}

/// The units as the JSON object of [`UNITS_METADATA`] (names and units are plain ASCII
/// identifiers and SI symbols: nothing to escape).
pub(crate) fn units_json(columns: &ColumnSet) -> String {
    let body: Vec<String> = columns
        .columns()
        .iter()
        .map(|(name, unit)| format!("\"{name}\": \"{unit}\""))
        .collect();
    format!("{{{}}}", body.join(", "))
}

/// The Arrow schema of `schema` with `metadata` as its custom metadata, encoded as the
/// Parquet key `ARROW:schema` holds it (length-prefixed IPC schema message, base64): what
/// polars writes there itself, plus the metadata, so that Arrow readers (pyarrow's
/// `pq.read_schema(f).metadata`) find it in the schema.
fn arrow_schema_key(schema: &Schema, metadata: &[(&str, String)]) -> String {
    use base64::Engine;
    use polars_arrow::datatypes::Metadata;
    use polars_arrow::io::ipc::write::{default_ipc_fields, schema_to_bytes};
    let arrow = schema.to_arrow(CompatLevel::newest());
    let md: Metadata = metadata
        .iter()
        .map(|(k, v)| (PlSmallStr::from(*k), PlSmallStr::from(v.as_str())))
        .collect();
    let bytes = schema_to_bytes(&arrow, &default_ipc_fields(arrow.iter_values()), Some(&md));
    let mut prefixed = Vec::with_capacity(bytes.len() + 8);
    prefixed.extend_from_slice(&[255u8, 255, 255, 255]);
    prefixed.extend_from_slice(&u32::try_from(bytes.len()).unwrap_or(u32::MAX).to_le_bytes());
    prefixed.extend_from_slice(&bytes);
    base64::engine::general_purpose::STANDARD.encode(&prefixed)
}

/// A Parquet file (zstd, statistics, one row group of [`CHUNK_ROWS`] rows per chunk) with
/// the columns of [`ColumnSet::column_names`]: `index` and `segment` u64, `mode` string,
/// the saturation flags boolean (`command_saturated_logged` null without a logged command),
/// the rest f64 (`target` null without a control law; `command_logged` NaN without a logged
/// command; truth, error and references null where not known). [`UNITS_METADATA`] holds
/// every column's unit, both in the file's key-value metadata and in the Arrow schema's
/// metadata (pyarrow: `pq.read_schema(f).metadata[b"flexlab.units"]`).
pub fn parquet_writer(
    path: impl AsRef<Path>,
    columns: &ColumnSet,
) -> Result<Box<dyn RowSink>, ExportError> {
    table_sink(
        path.as_ref(),
        columns,
        columns.column_names(),
        |file, schema| {
            let units = units_json(columns);
            let arrow = arrow_schema_key(schema, &[(UNITS_METADATA, units.clone())]);
            let units = KeyValueMetadata::from_static(vec![
                ("ARROW:schema".to_string(), arrow),
                (UNITS_METADATA.to_string(), units),
            ]);
            ParquetWriter::new(file)
                .with_row_group_size(Some(CHUNK_ROWS))
                .with_key_value_metadata(Some(units))
                .batched(schema)
                .map(|w| Batched::Parquet(Box::new(w)))
        },
    )
}

/// A CSV file: one header line with the units in it ([`ColumnSet::csv_header`]:
/// `time [s]`, `x3_hat [m]`, bare `index`, `segment`, `mode` and the saturation flags), then
/// comma-separated rows: floats in the shortest form that reads back to the same `f64`,
/// the flags as `true`/`false`, `command_logged` without a logged command as `NaN`, a
/// missing target, flag, truth or reference as an empty field. pandas and
/// polars read it as it is (`pd.read_csv(f)["x3_hat [m]"]`).
pub fn csv_writer(
    path: impl AsRef<Path>,
    columns: &ColumnSet,
) -> Result<Box<dyn RowSink>, ExportError> {
    table_sink(
        path.as_ref(),
        columns,
        columns.csv_header(),
        |file, schema| {
            CsvWriter::new(file)
                .include_header(true)
                .with_float_precision(None)
                .with_float_scientific(None)
                .batched(schema)
                .map(Batched::Csv)
        },
    )
}
