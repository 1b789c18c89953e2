//! CSV logs: a header row naming the columns, then one row per sample, read line by line
//! (constant memory whatever the file's length). Only the mapped columns are parsed, as
//! `f64` with Rust's correctly rounded parser, so a value written in its shortest
//! round-trip form (as `flexlab replay --out` writes them) reads back bit for bit. A field
//! may be quoted (`"1.5"`); a quoted field holding the delimiter or a line break is not
//! supported (a lab log of numbers has none). Lines starting with the comment character
//! (`#`) and blank lines are skipped. An empty field (or `NaN`, `null`, `NA`) is a missing
//! value.
//!
//! A line is at most [`MAX_LINE_BYTES`] (1 MiB, so is any field): a longer one is an error
//! naming the line and quoting its first [`crate::QUOTE_CHARS`] characters, read no further
//! than the limit — the memory a file costs is the reader's buffer and one line, whatever
//! the file holds (docs/import.md, "What holds on hostile input"). Errors quote fields and
//! header names the same way.
//!
//! polars 0.55's eager API (the one this workspace builds) reads a CSV file whole; its
//! batched CSV reading lives in the lazy engine, which costs minutes more to build. This
//! reader streams, and names the line and column of every bad value.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use crate::mapping::Mapping;
use crate::source::{RawRow, Source, TableClock};
use crate::{quote, ImportError};

/// Longest line a CSV file may have, in bytes, without its line break (docs/import.md,
/// "Sources"); a field is within a line, so this bounds fields too.
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// How many header names an error lists at most.
const NAMES_LISTED: usize = 20;

/// A CSV file being read.
pub struct CsvSource {
    file: String,
    reader: BufReader<File>,
    line: Vec<u8>,
    line_no: u64,
    delimiter: u8,
    comment: Option<u8>,
    /// Column of each mapped signal, and of the time (if any).
    columns: Vec<usize>,
    names: Vec<String>,
    time_column: Option<usize>,
    time_name: String,
    /// Highest column needed.
    last_column: usize,
    clock: TableClock,
    fields: Vec<(usize, usize)>,
    converters: Vec<crate::mapping::SignalSpec>,
}

impl CsvSource {
    /// Open `path` and match its header against the mapping's columns.
    pub fn open(path: &Path, mapping: &Mapping, rig_period_ns: f64) -> Result<Self, ImportError> {
        let file = path.display().to_string();
        let f = File::open(path).map_err(|source| ImportError::Io {
            file: file.clone(),
            source,
        })?;
        let (clock, time_name) =
            TableClock::new(&mapping.time, rig_period_ns).map_err(|what| ImportError::Format {
                file: file.clone(),
                what,
            })?;
        let mut s = Self {
            file,
            reader: BufReader::with_capacity(1 << 20, f),
            line: Vec::with_capacity(1024),
            line_no: 0,
            delimiter: mapping.delimiter,
            comment: mapping.comment,
            columns: Vec::new(),
            names: Vec::new(),
            time_column: None,
            time_name: time_name.clone().unwrap_or_default(),
            last_column: 0,
            clock,
            fields: Vec::new(),
            converters: mapping.signals.iter().map(|s| s.spec.clone()).collect(),
        };
        if !s.read_line()? {
            return Err(ImportError::Format {
                file: s.file.clone(),
                what: "empty: no header row".into(),
            });
        }
        let header = std::mem::take(&mut s.line);
        let names: Vec<(usize, usize)> = split(&header, s.delimiter).collect();
        let name_of = |r: &(usize, usize)| field_text(&header[r.0..r.1]);
        let find = |name: &str, key: &str| {
            names
                .iter()
                .position(|r| name_of(r) == name)
                .or_else(|| names.iter().position(|r| names_column(name_of(r), name)))
                .ok_or_else(|| {
                    let mut listed: Vec<String> = names
                        .iter()
                        .take(NAMES_LISTED)
                        .map(|r| quote(name_of(r)))
                        .collect();
                    if names.len() > NAMES_LISTED {
                        listed.push(format!("… ({} columns in all)", names.len()));
                    }
                    ImportError::Format {
                        file: s.file.clone(),
                        what: format!(
                            "no column `{name}` (mapping `{key}`); the header has: {}",
                            listed.join(", ")
                        ),
                    }
                })
        };
        let mut columns = Vec::new();
        for sig in &mapping.signals {
            let name = sig.spec.column.as_deref().unwrap_or_default();
            columns.push(find(name, &format!("{}.column", sig.key))?);
            s.names.push(name.to_string());
        }
        s.time_column = match &time_name {
            Some(t) => Some(find(t, "time")?),
            None => None,
        };
        s.last_column = columns
            .iter()
            .chain(s.time_column.iter())
            .copied()
            .max()
            .unwrap_or(0);
        s.columns = columns;
        s.line = header;
        Ok(s)
    }

    /// The next non-blank, non-comment line into `self.line` (without its line break).
    fn read_line(&mut self) -> Result<bool, ImportError> {
        loop {
            self.line.clear();
            if !self.read_bounded()? {
                return Ok(false);
            }
            self.line_no += 1;
            while matches!(self.line.last(), Some(b'\n' | b'\r')) {
                self.line.pop();
            }
            if self.line.len() > MAX_LINE_BYTES {
                return Err(self.too_long());
            }
            let blank = self.line.iter().all(u8::is_ascii_whitespace);
            let comment = self.comment.is_some() && self.line.first() == self.comment.as_ref();
            if !blank && !comment {
                return Ok(true);
            }
        }
    }

    /// One line (with its break) appended to `self.line`, reading at most
    /// [`MAX_LINE_BYTES`] + 2 bytes of it: `Ok(false)` at the end of the file. A longer line
    /// is an error as soon as the limit is passed (the rest is never read).
    fn read_bounded(&mut self) -> Result<bool, ImportError> {
        let mut any = false;
        loop {
            let buf = match self.reader.fill_buf() {
                Ok(b) => b,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(source) => {
                    return Err(ImportError::Io {
                        file: self.file.clone(),
                        source,
                    })
                }
            };
            if buf.is_empty() {
                return Ok(any);
            }
            any = true;
            let (upto, done) = match buf.iter().position(|&b| b == b'\n') {
                Some(i) => (i + 1, true),
                None => (buf.len(), false),
            };
            // Room for the longest line, a `\r` and the `\n`.
            let room = (MAX_LINE_BYTES + 2).saturating_sub(self.line.len());
            if upto > room {
                self.line.extend_from_slice(&buf[..room]);
                self.reader.consume(room);
                self.line_no += 1;
                return Err(self.too_long());
            }
            self.line.extend_from_slice(&buf[..upto]);
            self.reader.consume(upto);
            if done {
                return Ok(true);
            }
        }
    }

    /// The error for the line `self.line_no`, longer than the limit.
    fn too_long(&self) -> ImportError {
        let start = &self.line[..self.line.len().min(4 * crate::QUOTE_CHARS)];
        ImportError::Format {
            file: self.file.clone(),
            what: format!(
                "line {} is longer than {MAX_LINE_BYTES} bytes, the limit of a CSV line \
                 (docs/import.md): `{}`",
                self.line_no,
                quote(&String::from_utf8_lossy(start))
            ),
        }
    }
}

/// The fields of a line as byte ranges.
fn split(line: &[u8], delimiter: u8) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut start = 0usize;
    let mut done = false;
    std::iter::from_fn(move || {
        if done {
            return None;
        }
        match line[start..].iter().position(|&b| b == delimiter) {
            Some(p) => {
                let r = (start, start + p);
                start += p + 1;
                Some(r)
            }
            None => {
                done = true;
                Some((start, line.len()))
            }
        }
    })
}

/// A field's text: trimmed, quotes removed (invalid UTF-8 reads as empty, then fails to
/// parse with the bytes shown).
fn field_text(b: &[u8]) -> &str {
    let s = std::str::from_utf8(b).unwrap_or("\u{fffd}").trim();
    s.strip_prefix('"')
        .and_then(|s| s.strip_suffix('"'))
        .unwrap_or(s)
        .trim()
}

/// A number, or NaN for a missing value; `Err` for text that is neither.
#[inline]
fn parse_value(text: &str) -> Result<f64, ()> {
    match text {
        "" | "NaN" | "nan" | "NA" | "null" | "NULL" => Ok(f64::NAN),
        t => t.parse::<f64>().map_err(|_| ()),
    }
}

impl Source for CsvSource {
    fn next_row(&mut self, row: &mut RawRow) -> Result<bool, ImportError> {
        if !self.read_line()? {
            return Ok(false);
        }
        self.fields.clear();
        self.fields
            .extend(split(&self.line, self.delimiter).take(self.last_column + 1));
        let at = self.line_no;
        if self.fields.len() <= self.last_column {
            return Err(ImportError::Row {
                file: self.file.clone(),
                at: format!("line {at}"),
                column: "(row)".into(),
                what: format!(
                    "{} fields, the mapped columns need {}",
                    self.fields.len(),
                    self.last_column + 1
                ),
            });
        }
        row.row = at;
        row.values.clear();
        for (i, &c) in self.columns.iter().enumerate() {
            let (a, b) = self.fields[c];
            let text = field_text(&self.line[a..b]);
            let v = parse_value(text).map_err(|()| ImportError::Row {
                file: self.file.clone(),
                at: format!("line {at}"),
                column: self.names[i].clone(),
                what: format!("`{}` is not a number", quote(text)),
            })?;
            row.values.push(self.converters[i].convert(v));
        }
        let raw_t = match self.time_column {
            Some(c) => {
                let (a, b) = self.fields[c];
                let text = field_text(&self.line[a..b]);
                text.parse::<f64>().map_err(|_| ImportError::Row {
                    file: self.file.clone(),
                    at: format!("line {at}"),
                    column: self.time_name.clone(),
                    what: format!("time `{}` is not a number", quote(text)),
                })?
            }
            None => 0.0,
        };
        row.t_ns = self.clock.t_ns(raw_t).map_err(|what| ImportError::Row {
            file: self.file.clone(),
            at: format!("line {at}"),
            column: self.time_name.clone(),
            what,
        })?;
        Ok(true)
    }

    fn first_index(&self) -> u64 {
        self.clock.first_index()
    }

    fn row_name(&self, row: u64) -> String {
        format!("line {row}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_split_and_unquote() {
        let line = b"1, \"2.5\" ,,x";
        let f: Vec<&str> = split(line, b',')
            .map(|(a, b)| field_text(&line[a..b]))
            .collect();
        assert_eq!(f, ["1", "2.5", "", "x"]);
        assert!(parse_value("").unwrap().is_nan());
        assert_eq!(parse_value("-0").unwrap().to_bits(), (-0.0f64).to_bits());
        assert!(parse_value("x").is_err());
        // Shortest round-trip text reads back bit for bit.
        let v = 0.1f64 + 0.2;
        assert_eq!(parse_value(&v.to_string()).unwrap().to_bits(), v.to_bits());
    }
}

/// Whether the header `h` names column `name` with its unit, `name [unit]` (as flexlab's
/// own CSV exports and many loggers write it). An exact match is preferred to this.
fn names_column(h: &str, name: &str) -> bool {
    h.strip_prefix(name)
        .and_then(|rest| rest.strip_prefix(" ["))
        .is_some_and(|unit| unit.ends_with(']'))
}

#[cfg(test)]
mod header_tests {
    use super::names_column;

    #[test]
    fn a_column_is_found_by_its_name_with_a_unit() {
        assert!(names_column("current [A]", "current"));
        assert!(names_column("velocity [m/s]", "velocity"));
        assert!(!names_column("current_ref [A]", "current"));
        assert!(!names_column("current [A", "current"));
        assert!(!names_column("current", "current"));
    }
}
