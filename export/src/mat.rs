//! A MAT-file, Level 5 (MATLAB's `-v7` format without compression; the format of
//! MathWorks' "MAT-File Format" document), written here: no crate needed for a handful of
//! real double arrays and one struct of strings.
//!
//! Contents: one `N×1` double column vector per column of [`ColumnSet::column_names`],
//! named as the column — the counts `index` and `segment` as exact doubles, the saturation
//! flags as 0/1, NaN where the Parquet file has a null or the log had no command; `mode`
//! (a label) as its 1-based row in `mode_names`, a `K×L` char matrix of the distinct
//! labels in order of appearance, padded with spaces (MATLAB: `strtrim(mode_names(mode,
//! :))`; at most [`MAX_MODES`] labels, a later new one is NaN) — and a 1×1 struct `units`
//! with one char field per column: its unit (`units.time` is `'s'`; empty for a count, a
//! flag or `mode`).
//!
//! The rows are spooled column by column into a folder beside the file
//! (`<file>.columns/`, removed at [`RowSink::finish`]), so memory stays flat; the file is
//! assembled at the end (each array's length must be known before its data).

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::columns::own_reference;
use crate::{check_row, ColumnSet, ExportError, Row, RowSink};

const MI_INT8: u32 = 1;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_DOUBLE: u32 = 9;
const MI_MATRIX: u32 = 14;
const MX_STRUCT: u32 = 2;
const MX_CHAR: u32 = 4;
const MX_DOUBLE: u32 = 6;
/// Bytes per field name in the `units` struct (names up to 63 characters, MATLAB's limit).
const FIELD_NAME_LEN: usize = 64;

/// Distinct `mode` labels `mode_names` holds (a replay has a handful; a hostile log no
/// more than this many).
pub const MAX_MODES: usize = 256;

/// The columns of the file, with their units.
fn mat_columns(columns: &ColumnSet) -> Vec<(String, &'static str)> {
    columns.columns()
}

/// The values of `row` in [`mat_columns`] order, into `out`; `mode` is the code given.
fn row_values(columns: &ColumnSet, row: &Row<'_>, mode: f64, out: &mut Vec<f64>) {
    let flag = |b: bool| if b { 1.0 } else { 0.0 };
    out.clear();
    out.extend([
        row.index as f64,
        row.time_s,
        row.segment as f64,
        flag(row.predicted),
        mode,
        row.target.unwrap_or(f64::NAN),
        row.current,
        row.position,
        row.velocity,
        row.disturbance,
        row.reaction_force,
        row.command,
        flag(row.saturated),
        row.command_logged.map_or(f64::NAN, |(c, _)| c),
        row.command_logged.map_or(f64::NAN, |(_, s)| flag(s)),
    ]);
    out.extend_from_slice(row.estimate);
    if columns.has_aux {
        let n = columns.n;
        match row.aux {
            Some(aux) => {
                out.extend_from_slice(aux);
                out.extend((0..n).map(|j| aux[j] - row.estimate[j + 1]));
            }
            None => out.extend(std::iter::repeat_n(f64::NAN, 2 * n)),
        }
        match own_reference(row) {
            Some(r) => {
                out.extend_from_slice(r.velocity);
                out.push(r.reaction_force.unwrap_or(f64::NAN));
            }
            None => out.extend(std::iter::repeat_n(f64::NAN, n + 2)),
        }
    }
}

fn tag(out: &mut Vec<u8>, ty: u32, bytes: usize) -> Result<(), String> {
    let bytes = u32::try_from(bytes).map_err(|_| "an array beyond 4 GiB".to_string())?;
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&bytes.to_le_bytes());
    Ok(())
}

fn pad8(out: &mut Vec<u8>) {
    while !out.len().is_multiple_of(8) {
        out.push(0);
    }
}

/// The array flags, dimensions and name subelements of an array.
fn array_head(class: u32, dims: &[usize], name: &str) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    tag(&mut out, MI_UINT32, 8)?;
    out.extend_from_slice(&class.to_le_bytes());
    out.extend_from_slice(&0u32.to_le_bytes());
    tag(&mut out, MI_INT32, 4 * dims.len())?;
    for &d in dims {
        let d = i32::try_from(d).map_err(|_| format!("{name}: {d} rows: too many"))?;
        out.extend_from_slice(&d.to_le_bytes());
    }
    pad8(&mut out);
    tag(&mut out, MI_INT8, name.len())?;
    out.extend_from_slice(name.as_bytes());
    pad8(&mut out);
    Ok(out)
}

/// A complete char array element (a row vector; 0×0 when empty).
fn char_array(name: &str, text: &str) -> Result<Vec<u8>, String> {
    let units: Vec<u16> = text.encode_utf16().collect();
    let dims = if units.is_empty() {
        [0, 0]
    } else {
        [1, units.len()]
    };
    let mut body = array_head(MX_CHAR, &dims, name)?;
    tag(&mut body, MI_UINT16, 2 * units.len())?;
    for u in units {
        body.extend_from_slice(&u.to_le_bytes());
    }
    pad8(&mut body);
    let mut out = Vec::with_capacity(body.len() + 8);
    tag(&mut out, MI_MATRIX, body.len())?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// A complete `K×L` char matrix element: one row per label, padded with spaces (0×0 when
/// there is none).
fn char_matrix(name: &str, rows: &[String]) -> Result<Vec<u8>, String> {
    let units: Vec<Vec<u16>> = rows.iter().map(|r| r.encode_utf16().collect()).collect();
    let width = units.iter().map(Vec::len).max().unwrap_or(0);
    let mut body = array_head(MX_CHAR, &[units.len(), width], name)?;
    tag(&mut body, MI_UINT16, 2 * units.len() * width)?;
    // Column-major: every label's first character, then every label's second, …
    for c in 0..width {
        for r in &units {
            body.extend_from_slice(&r.get(c).copied().unwrap_or(u16::from(b' ')).to_le_bytes());
        }
    }
    pad8(&mut body);
    let mut out = Vec::with_capacity(body.len() + 8);
    tag(&mut out, MI_MATRIX, body.len())?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// The 1×1 struct `units`: one char field per column.
fn units_struct(cols: &[(String, &'static str)]) -> Result<Vec<u8>, String> {
    let mut body = array_head(MX_STRUCT, &[1, 1], "units")?;
    // Field name length: a small data element (4 bytes packed into its tag).
    body.extend_from_slice(&(MI_INT32 | (4 << 16)).to_le_bytes());
    body.extend_from_slice(&(FIELD_NAME_LEN as u32).to_le_bytes());
    tag(&mut body, MI_INT8, FIELD_NAME_LEN * cols.len())?;
    for (name, _) in cols {
        if name.len() >= FIELD_NAME_LEN {
            return Err(format!("column name {name} too long for a MATLAB field"));
        }
        body.extend_from_slice(name.as_bytes());
        body.extend(std::iter::repeat_n(0u8, FIELD_NAME_LEN - name.len()));
    }
    pad8(&mut body);
    for (_, unit) in cols {
        body.extend_from_slice(&char_array("", unit)?);
    }
    let mut out = Vec::with_capacity(body.len() + 8);
    tag(&mut out, MI_MATRIX, body.len())?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// The 128-byte file header: text, no subsystem data, version 0x0100, little-endian.
fn header() -> Vec<u8> {
    let mut text =
        b"MATLAB 5.0 MAT-file, Platform: any, Created by: flexlab-export (flexlab replay)".to_vec();
    text.resize(116, b' ');
    text.extend_from_slice(&[0u8; 8]);
    text.extend_from_slice(&0x0100u16.to_le_bytes());
    text.extend_from_slice(b"IM");
    text
}

struct MatSink {
    path: PathBuf,
    spool_dir: PathBuf,
    columns: ColumnSet,
    names: Vec<(String, &'static str)>,
    spools: Vec<BufWriter<File>>,
    values: Vec<f64>,
    /// The distinct `mode` labels so far, in order of appearance.
    modes: Vec<String>,
    rows: usize,
    poisoned: bool,
}

impl MatSink {
    fn io(&self, source: std::io::Error) -> ExportError {
        ExportError::Io {
            path: self.path.clone(),
            source,
        }
    }

    fn spool_path(dir: &Path, i: usize) -> PathBuf {
        dir.join(format!("{i}.f64"))
    }

    fn assemble(&mut self) -> Result<(), ExportError> {
        let format_err = |message: String| ExportError::Io {
            path: self.path.clone(),
            source: std::io::Error::other(message),
        };
        for s in &mut self.spools {
            s.flush().map_err(|source| ExportError::Io {
                path: self.path.clone(),
                source,
            })?;
        }
        self.spools.clear();
        let file = File::create(&self.path).map_err(|e| self.io(e))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        out.write_all(&header()).map_err(|e| self.io(e))?;
        for (i, (name, _)) in self.names.iter().enumerate() {
            let mut head = array_head(MX_DOUBLE, &[self.rows, 1], name).map_err(format_err)?;
            let data = 8 * self.rows;
            tag(&mut head, MI_DOUBLE, data).map_err(format_err)?;
            let mut element = Vec::with_capacity(head.len() + 8);
            tag(&mut element, MI_MATRIX, head.len() + data).map_err(format_err)?;
            element.extend_from_slice(&head);
            out.write_all(&element).map_err(|e| self.io(e))?;
            let spool = File::open(Self::spool_path(&self.spool_dir, i)).map_err(|e| self.io(e))?;
            let copied =
                std::io::copy(&mut BufReader::new(spool), &mut out).map_err(|e| self.io(e))?;
            if copied != data as u64 {
                return Err(format_err(format!(
                    "{name}: spooled {copied} bytes, expected {data}"
                )));
            }
        }
        let modes = char_matrix("mode_names", &self.modes).map_err(format_err)?;
        out.write_all(&modes).map_err(|e| self.io(e))?;
        let units = units_struct(&self.names).map_err(format_err)?;
        out.write_all(&units).map_err(|e| self.io(e))?;
        out.flush().map_err(|e| self.io(e))?;
        std::fs::remove_dir_all(&self.spool_dir).map_err(|e| self.io(e))
    }
}

impl RowSink for MatSink {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        if self.poisoned {
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        }
        check_row(&self.path, &self.columns, row)?;
        let code = match self.modes.iter().position(|m| m == row.mode) {
            Some(i) => (i + 1) as f64,
            None if self.modes.len() < MAX_MODES => {
                self.modes.push(row.mode.to_string());
                self.modes.len() as f64
            }
            None => f64::NAN,
        };
        let mut values = std::mem::take(&mut self.values);
        row_values(&self.columns, row, code, &mut values);
        let written = self
            .spools
            .iter_mut()
            .zip(&values)
            .try_for_each(|(s, v)| s.write_all(&v.to_le_bytes()));
        self.values = values;
        if let Err(e) = written {
            self.poisoned = true;
            return Err(self.io(e));
        }
        self.rows += 1;
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        if self.poisoned {
            let _ = std::fs::remove_dir_all(&self.spool_dir);
            return Err(ExportError::Poisoned {
                path: self.path.clone(),
            });
        }
        let r = self.assemble();
        if r.is_err() {
            let _ = std::fs::remove_dir_all(&self.spool_dir);
        }
        r
    }
}

/// A MAT-file (Level 5) at `path`: every column as a double column vector of its name
/// (`mode` coded into `mode_names`), and the struct `units` (see the module documentation; scipy:
/// `loadmat(f, simplify_cells=True)`, MATLAB/Octave: `load(f)`).
pub fn mat_writer(
    path: impl AsRef<Path>,
    columns: &ColumnSet,
) -> Result<Box<dyn RowSink>, ExportError> {
    let path = path.as_ref().to_path_buf();
    let mut spool_dir = path.clone().into_os_string();
    spool_dir.push(".columns");
    let spool_dir = PathBuf::from(spool_dir);
    let io = |source| ExportError::Io {
        path: spool_dir.clone(),
        source,
    };
    std::fs::create_dir_all(&spool_dir).map_err(io)?;
    let names = mat_columns(columns);
    let spools = (0..names.len())
        .map(|i| File::create(MatSink::spool_path(&spool_dir, i)).map(BufWriter::new))
        .collect::<Result<Vec<_>, _>>()
        .map_err(io)?;
    Ok(Box::new(MatSink {
        path,
        spool_dir,
        columns: *columns,
        values: Vec::with_capacity(names.len()),
        modes: Vec::new(),
        names,
        spools,
        rows: 0,
        poisoned: false,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_follow_the_columns() {
        let columns = ColumnSet {
            n: 2,
            has_aux: true,
        };
        let estimate = [0.0; 6];
        let row = Row {
            index: 0,
            time_s: 0.0,
            current: 0.0,
            position: 0.0,
            velocity: 0.0,
            disturbance: 0.0,
            reaction_force: 0.0,
            command: 0.0,
            saturated: false,
            command_logged: None,
            estimate: &estimate,
            aux: None,
            segment: 1,
            predicted: false,
            mode: "",
            target: None,
            reference: None,
        };
        let mut v = Vec::new();
        row_values(&columns, &row, 1.0, &mut v);
        assert_eq!(v.len(), mat_columns(&columns).len());
        assert_eq!(header().len(), 128);
    }
}
