//! Rows kept in memory as Arrow record batches, for a caller in the same process (the
//! Python package): the columns, types and units of [`parquet_writer`](crate::parquet_writer)'s
//! file, built by the same [`ColumnBuffer`] chunk by chunk ([`CHUNK_ROWS`] rows each), and
//! handed over through the Arrow C stream interface without a copy.

use std::sync::{Arc, Mutex};

use polars::prelude::{CompatLevel, PlSmallStr, SchemaExt};
use polars_arrow::array::{Array, StructArray};
use polars_arrow::datatypes::{ArrowDataType, Field, Metadata};
use polars_arrow::ffi::{export_iterator, ArrowArrayStream};

use crate::columns::ColumnBuffer;
use crate::table::units_json;
use crate::{check_row, ColumnSet, ExportError, Row, RowSink, CHUNK_ROWS, UNITS_METADATA};

/// A finished table: the record batches (each a struct array of the columns, in
/// [`ColumnSet::column_names`] order) and their schema, a struct field whose metadata holds
/// the units ([`UNITS_METADATA`]), as the Parquet file's Arrow schema does.
#[derive(Debug, Clone)]
pub struct ArrowTable {
    field: Field,
    batches: Vec<Box<dyn Array>>,
    rows: usize,
}

impl ArrowTable {
    /// The schema: a struct field of the columns, the units in its metadata.
    pub fn field(&self) -> &Field {
        &self.field
    }

    /// Rows over all batches.
    pub fn num_rows(&self) -> usize {
        self.rows
    }

    /// The record batches (struct arrays).
    pub fn batches(&self) -> &[Box<dyn Array>] {
        &self.batches
    }

    /// The table as an Arrow C stream (the Arrow C stream interface): the consumer
    /// (pyarrow, polars) takes the batches' buffers as they are, shared, not copied.
    pub fn to_c_stream(&self) -> ArrowArrayStream {
        let batches = self.batches.clone().into_iter().map(Ok);
        export_iterator(Box::new(batches), self.field.clone())
    }
}

/// What [`arrow_writer`]'s sink hands over when it is finished.
#[derive(Debug, Clone, Default)]
pub struct ArrowHandle(Arc<Mutex<Option<ArrowTable>>>);

impl ArrowHandle {
    /// The table, once the sink was finished (`None` before, or after an error).
    pub fn take(&self) -> Option<ArrowTable> {
        self.0.lock().ok().and_then(|mut t| t.take())
    }
}

struct ArrowSink {
    columns: ColumnSet,
    buffer: ColumnBuffer,
    batches: Vec<Box<dyn Array>>,
    dtype: Option<ArrowDataType>,
    rows: usize,
    out: ArrowHandle,
}

/// Where an in-memory table's errors point (no file).
const IN_MEMORY: &str = "<in-memory Arrow table>";

impl ArrowSink {
    fn error(source: polars::error::PolarsError) -> ExportError {
        ExportError::Polars {
            path: IN_MEMORY.into(),
            source,
        }
    }

    /// The schema's struct type, from the polars schema as Arrow (the Parquet writer's).
    fn struct_dtype(&self) -> ArrowDataType {
        let schema = self.buffer.schema().to_arrow(CompatLevel::newest());
        ArrowDataType::Struct(schema.iter_values().cloned().collect())
    }

    fn take_chunk(&mut self) -> Result<(), ExportError> {
        if self.buffer.len() == 0 {
            return Ok(());
        }
        if self.dtype.is_none() {
            self.dtype = Some(self.struct_dtype());
        }
        let dtype = self.dtype.clone().unwrap_or(ArrowDataType::Null);
        let df = self.buffer.take_frame().map_err(Self::error)?;
        for batch in df.iter_chunks(CompatLevel::newest(), false) {
            let length = batch.height();
            let array = StructArray::try_new(dtype.clone(), length, batch.into_arrays(), None)
                .map_err(Self::error)?;
            self.rows += length;
            self.batches.push(array.boxed());
        }
        Ok(())
    }
}

impl RowSink for ArrowSink {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        check_row(std::path::Path::new(IN_MEMORY), &self.columns, row)?;
        self.buffer.push(row);
        if self.buffer.is_full() {
            self.take_chunk()?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        self.take_chunk()?;
        let dtype = self.dtype.clone().unwrap_or_else(|| self.struct_dtype());
        let metadata: Metadata = [(
            PlSmallStr::from(UNITS_METADATA),
            PlSmallStr::from(units_json(&self.columns)),
        )]
        .into_iter()
        .collect();
        let table = ArrowTable {
            field: Field::new(PlSmallStr::EMPTY, dtype, false).with_metadata(metadata),
            batches: std::mem::take(&mut self.batches),
            rows: self.rows,
        };
        if let Ok(mut slot) = self.out.0.lock() {
            *slot = Some(table);
        }
        Ok(())
    }
}

/// A sink keeping the rows in memory as Arrow record batches of [`CHUNK_ROWS`] rows: the
/// columns, types, nulls and units of [`parquet_writer`](crate::parquet_writer)'s file
/// (the same [`ColumnBuffer`] builds both). The table is in the returned handle once the
/// sink is finished.
pub fn arrow_writer(columns: &ColumnSet) -> (Box<dyn RowSink>, ArrowHandle) {
    let out = ArrowHandle::default();
    let sink = ArrowSink {
        columns: *columns,
        buffer: ColumnBuffer::new(*columns, CHUNK_ROWS, columns.column_names()),
        batches: Vec::new(),
        dtype: None,
        rows: 0,
        out: out.clone(),
    };
    (Box::new(sink), out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use polars::prelude::*;
    use polars_arrow::ffi::ArrowArrayStreamReader;

    fn row<'a>(i: u64, estimate: &'a [f64], aux: &'a [f64]) -> Row<'a> {
        Row {
            index: i,
            time_s: i as f64 * 1e-3,
            current: 0.25 * i as f64,
            position: 1e-6 * i as f64,
            velocity: -0.5,
            disturbance: 0.1,
            reaction_force: 0.2,
            command: 0.3,
            saturated: i.is_multiple_of(2),
            command_logged: (!i.is_multiple_of(3)).then_some((0.4, false)),
            estimate,
            aux: (!i.is_multiple_of(5)).then_some(aux),
            segment: 1,
            predicted: false,
            mode: if i < 3 { "lqr" } else { "pid" },
            target: Some(0.015),
            reference: None,
        }
    }

    /// The table read back through the C stream holds what the Parquet writer wrote for
    /// the same rows, value for value, with the units; across more than one batch.
    #[test]
    fn the_c_stream_gives_the_parquet_files_columns_and_units() {
        let columns = ColumnSet {
            n: 1,
            has_aux: true,
        };
        let rows = CHUNK_ROWS as u64 + 7;
        let dir = std::env::temp_dir().join(format!("flexlab-arrow-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.parquet");
        let mut parquet = crate::parquet_writer(&path, &columns).unwrap();
        let (mut sink, handle) = arrow_writer(&columns);
        assert!(handle.take().is_none());
        for i in 0..rows {
            let estimate = [i as f64, 2.0, 3.0, 4.0];
            let aux = [i as f64 + 0.5];
            let r = row(i, &estimate, &aux);
            parquet.push(&r).unwrap();
            sink.push(&r).unwrap();
        }
        parquet.finish().unwrap();
        sink.finish().unwrap();
        let table = handle.take().unwrap();
        assert_eq!(table.num_rows(), rows as usize);
        assert_eq!(table.batches().len(), 2);
        let units = table.field().metadata.as_ref().unwrap();
        assert_eq!(
            units.get(UNITS_METADATA).map(|s| s.as_str()),
            Some(units_json(&columns).as_str())
        );

        let stream = Box::new(table.to_c_stream());
        let mut reader = unsafe { ArrowArrayStreamReader::try_new(stream) }.unwrap();
        let ArrowDataType::Struct(fields) = reader.field().dtype().clone() else {
            panic!("not a struct schema");
        };
        let names: Vec<&str> = fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, columns.column_names());
        let mut frames = Vec::new();
        while let Some(batch) = unsafe { reader.next() } {
            let batch = batch.unwrap();
            let s = batch.as_any().downcast_ref::<StructArray>().unwrap();
            let cols: Vec<Column> = fields
                .iter()
                .zip(s.values())
                .map(|(f, a)| {
                    Series::from_arrow(f.name.clone(), a.clone())
                        .unwrap()
                        .into_column()
                })
                .collect();
            frames.push(DataFrame::new(s.len(), cols).unwrap());
        }
        let mut streamed = frames.remove(0);
        for f in &frames {
            streamed.vstack_mut(f).unwrap();
        }
        let file = std::fs::File::open(&path).unwrap();
        let written = ParquetReader::new(file).finish().unwrap();
        // NaN in `command_logged` compares unequal: compare with nulls for NaN.
        assert!(streamed.equals_missing(&written));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
