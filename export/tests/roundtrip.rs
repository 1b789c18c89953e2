//! Each writer on a synthetic 100k-row replay: Parquet read back with polars and CSV parsed
//! back bit for bit, the `.rrd` written (verified with `rerun rrd verify` when
//! `FLEXLAB_RERUN_BIN` names the Rerun CLI, and read back with `tools/verify_rrd.py` when
//! `FLEXLAB_RERUN_PYTHON` names a Python with `rerun-sdk==0.36.3`), the PNG plots written,
//! the MAT-file, CSV and Parquet read back by scipy, pandas and pyarrow
//! (`tests/interop/check_exports.py`, in the interop venv).
//!
//! `FLEXLAB_EXPORT_KEEP_DIR=DIR` keeps the outputs in `DIR` (for looking at the plots or
//! checking the `.rrd` with other tools).

mod common;

use std::path::{Path, PathBuf};

use common::{expected, Cell, Synthetic};
use flexlab_export::{
    csv_writer, mat_writer, parquet_writer, plot_writer, rrd_writer, ColumnSet, ExportError,
    Fanout, PlotOptions, Row, RowSink,
};
use polars::prelude::*;

const ROWS: u64 = 100_000;
const COLUMNS: ColumnSet = ColumnSet {
    n: 3,
    has_aux: true,
};

/// A fresh output folder for one test.
fn out_dir(test: &str) -> PathBuf {
    let base = match std::env::var_os("FLEXLAB_EXPORT_KEEP_DIR") {
        Some(d) => PathBuf::from(d),
        None => std::env::temp_dir().join(format!("flexlab-export-{}", std::process::id())),
    };
    let dir = base.join(test);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create the test folder");
    dir
}

fn cleanup(dir: &Path) {
    if std::env::var_os("FLEXLAB_EXPORT_KEEP_DIR").is_none() {
        let _ = std::fs::remove_dir_all(dir);
    }
}

fn write_rows(mut sink: Box<dyn RowSink>, columns: ColumnSet, rows: u64) {
    let mut synth = Synthetic::new(columns);
    for k in 0..rows {
        sink.push(&synth.row(k)).expect("push");
    }
    sink.finish().expect("finish");
}

fn bits(v: Option<f64>) -> Option<u64> {
    v.map(f64::to_bits)
}

#[test]
fn parquet_reads_back_bit_exactly() {
    let dir = out_dir("parquet");
    let path = dir.join("replay.parquet");
    write_rows(parquet_writer(&path, &COLUMNS).unwrap(), COLUMNS, ROWS);

    let file = std::fs::File::open(&path).unwrap();
    let df = ParquetReader::new(file).finish().unwrap();
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(names, COLUMNS.column_names());
    assert_eq!(df.height() as u64, ROWS);

    let mut synth = Synthetic::new(COLUMNS);
    let mut nulls = 0;
    let cols: Vec<&Column> = names.iter().map(|n| df.column(n).unwrap()).collect();
    for k in 0..ROWS {
        let row = synth.row(k);
        let want = expected(&COLUMNS, &row);
        let i = k as usize;
        for ((col, w), name) in cols.iter().zip(&want).zip(&names) {
            match w {
                Cell::U(u) => assert_eq!(col.u64().unwrap().get(i), Some(*u), "{name} at {k}"),
                Cell::S(m) => assert_eq!(col.str().unwrap().get(i), Some(m.as_str()), "{name}"),
                Cell::B(b) => assert_eq!(col.bool().unwrap().get(i), *b, "{name} at {k}"),
                Cell::F(w) => {
                    assert_eq!(bits(col.f64().unwrap().get(i)), bits(*w), "{name} at {k}");
                    nulls += usize::from(w.is_none());
                }
            }
        }
    }
    // Rows without truth are nulls, not NaN.
    assert!(nulls > 0);
    cleanup(&dir);
}

#[test]
fn parquet_carries_the_units_and_the_new_columns() {
    let dir = out_dir("parquet-units");
    let path = dir.join("replay.parquet");
    write_rows(parquet_writer(&path, &COLUMNS).unwrap(), COLUMNS, 70_000);
    let mut reader = ParquetReader::new(std::fs::File::open(&path).unwrap());
    let md = reader.get_metadata().unwrap().clone();
    let kv = md.key_value_metadata().clone().unwrap_or_default();
    let units = kv
        .iter()
        .find(|kv| kv.key == flexlab_export::UNITS_METADATA)
        .and_then(|kv| kv.value.clone())
        .expect("units metadata");
    for (name, unit) in COLUMNS.columns() {
        assert!(
            units.contains(&format!("\"{name}\": \"{unit}\"")),
            "{name} [{unit}] not in {units}"
        );
    }
    assert!(units.contains("\"x3_hat\": \"m\""), "{units}");
    assert!(units.contains("\"v2_hat\": \"m/s\""), "{units}");
    assert!(units.contains("\"reaction_force\": \"N\""), "{units}");
    // Read back with polars: the set-point, mode and segment columns, and the column names
    // CI's pyarrow check relies on, unchanged.
    let df = ParquetReader::new(std::fs::File::open(&path).unwrap())
        .finish()
        .unwrap();
    for name in [
        "index",
        "time",
        "current",
        "position",
        "command_replayed",
        "command_logged",
        "x3_hat",
        "x3_true",
        "x3_err",
        "v0_ref",
        "reaction_force_ref",
    ] {
        assert!(df.column(name).is_ok(), "{name}");
    }
    let segment = df.column("segment").unwrap().u64().unwrap();
    assert_eq!(segment.get(0), Some(1));
    assert_eq!(segment.get(69_999), Some(common::segment(69_999)));
    assert_eq!(segment.n_unique().unwrap(), 3);
    let mode = df.column("mode").unwrap().str().unwrap();
    assert_eq!(mode.get(30_000), Some(common::mode(30_000)));
    let target = df.column("target").unwrap().f64().unwrap();
    assert_eq!(target.get(0), Some(0.015));
    assert_eq!(target.get(5), None);
    assert_eq!(target.get(60_000), Some(0.0075));
    cleanup(&dir);
}

#[test]
fn parquet_without_aux_has_no_truth_columns() {
    let dir = out_dir("parquet-no-aux");
    let path = dir.join("replay.parquet");
    let columns = ColumnSet {
        n: 1,
        has_aux: false,
    };
    write_rows(parquet_writer(&path, &columns).unwrap(), columns, 1000);
    let df = ParquetReader::new(std::fs::File::open(&path).unwrap())
        .finish()
        .unwrap();
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(names, columns.column_names());
    assert!(!names
        .iter()
        .any(|n| n.ends_with("_true") || n.ends_with("_err")));
    assert_eq!(df.height(), 1000);
    cleanup(&dir);
}

#[test]
fn empty_parquet_has_the_schema() {
    let dir = out_dir("parquet-empty");
    let path = dir.join("replay.parquet");
    write_rows(parquet_writer(&path, &COLUMNS).unwrap(), COLUMNS, 0);
    let df = ParquetReader::new(std::fs::File::open(&path).unwrap())
        .finish()
        .unwrap();
    assert_eq!(df.height(), 0);
    assert_eq!(df.width(), COLUMNS.column_names().len());
    cleanup(&dir);
}

#[test]
fn csv_parses_back_to_the_same_f64s() {
    let dir = out_dir("csv");
    let path = dir.join("replay.csv");
    write_rows(csv_writer(&path, &COLUMNS).unwrap(), COLUMNS, ROWS);

    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    // One header line, with the units.
    assert_eq!(lines.next(), Some(COLUMNS.csv_header().join(",").as_str()));
    let mut synth = Synthetic::new(COLUMNS);
    let mut count = 0u64;
    for (k, line) in lines.enumerate() {
        let k = k as u64;
        let row = synth.row(k);
        let want = expected(&COLUMNS, &row);
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), want.len(), "fields at sample {k}: {line}");
        for (i, (f, w)) in fields.iter().zip(&want).enumerate() {
            let w = match w {
                Cell::U(u) => {
                    assert_eq!(f.parse::<u64>().ok(), Some(*u), "column {i} at {k}");
                    continue;
                }
                Cell::S(m) => {
                    assert_eq!(f, m, "column {i} at {k}");
                    continue;
                }
                Cell::B(b) => {
                    let want = b.map_or("", |b| if b { "true" } else { "false" });
                    assert_eq!(*f, want, "column {i} at {k}");
                    continue;
                }
                Cell::F(w) => w,
            };
            let got = if f.is_empty() {
                None
            } else {
                Some(
                    f.parse::<f64>()
                        .unwrap_or_else(|e| panic!("{f:?} at {k}: {e}")),
                )
            };
            assert_eq!(bits(got), bits(*w), "column {i} ({f}) at sample {k}");
            if let Some(v) = w.filter(|v| v.is_finite()) {
                // Shortest round-trip: no longer than Rust's own shortest form.
                let shortest = format!("{v:e}").len().min(format!("{v}").len());
                assert!(f.len() <= shortest + 2, "{f} for {v:e}");
            }
        }
        count += 1;
    }
    assert_eq!(count, ROWS);
    cleanup(&dir);
}

#[test]
fn parquet_and_csv_outputs_are_byte_identical_across_runs() {
    let dir = out_dir("determinism");
    let columns = ColumnSet {
        n: 2,
        has_aux: true,
    };
    let mut outputs = Vec::new();
    for run in 0..2 {
        let p = dir.join(format!("run{run}.parquet"));
        let c = dir.join(format!("run{run}.csv"));
        let sink = Fanout::new(vec![
            parquet_writer(&p, &columns).unwrap(),
            csv_writer(&c, &columns).unwrap(),
        ]);
        write_rows(Box::new(sink), columns, 70_000);
        outputs.push((std::fs::read(&p).unwrap(), std::fs::read(&c).unwrap()));
    }
    assert!(outputs[0].0 == outputs[1].0, "parquet differs between runs");
    assert!(outputs[0].1 == outputs[1].1, "csv differs between runs");
    cleanup(&dir);
}

#[test]
fn rrd_is_written_and_verifies() {
    let dir = out_dir("rrd");
    let path = dir.join("replay.rrd");
    write_rows(
        rrd_writer(&path, "flexlab_replay_test", &COLUMNS).unwrap(),
        COLUMNS,
        ROWS,
    );
    let len = std::fs::metadata(&path).unwrap().len();
    assert!(len > 100_000, "{} has {len} bytes", path.display());
    match std::env::var_os("FLEXLAB_RERUN_BIN") {
        Some(bin) => {
            let out = std::process::Command::new(&bin)
                .args(["rrd", "verify"])
                .arg(&path)
                .output()
                .expect("run the rerun CLI");
            assert!(
                out.status.success(),
                "rerun rrd verify failed:\n{}\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        None => eprintln!("FLEXLAB_RERUN_BIN not set: .rrd not checked with `rerun rrd verify`"),
    }
    match std::env::var_os("FLEXLAB_RERUN_PYTHON") {
        Some(python) => {
            let aux_rows = (0..ROWS).filter(|k| !common::aux_missing(*k)).count();
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/verify_rrd.py");
            let out = std::process::Command::new(&python)
                .arg(&script)
                .arg(&path)
                .args([
                    COLUMNS.n.to_string(),
                    ROWS.to_string(),
                    aux_rows.to_string(),
                ])
                .output()
                .expect("run the Python check");
            assert!(
                out.status.success(),
                "verify_rrd.py failed:\n{}\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        None => eprintln!("FLEXLAB_RERUN_PYTHON not set: .rrd not read back with rerun-sdk"),
    }
    cleanup(&dir);
}

#[test]
fn plots_are_written() {
    let dir = out_dir("plots");
    let options = PlotOptions {
        title: "synthetic".into(),
        ..PlotOptions::default()
    };
    write_rows(
        plot_writer(&dir, "replay", &COLUMNS, options).unwrap(),
        COLUMNS,
        ROWS,
    );
    let files = flexlab_export::plot_files(&dir, "replay", &COLUMNS);
    assert_eq!(files.len(), 2 * COLUMNS.n + 2);
    for f in &files {
        let bytes = std::fs::read(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(
            bytes.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{} is not a PNG",
            f.display()
        );
        assert!(
            bytes.len() > 20_000,
            "{} is only {} bytes",
            f.display(),
            bytes.len()
        );
    }
    cleanup(&dir);
}

#[test]
fn plots_without_aux() {
    let dir = out_dir("plots-no-aux");
    let columns = ColumnSet {
        n: 1,
        has_aux: false,
    };
    write_rows(
        plot_writer(&dir, "p", &columns, PlotOptions::default()).unwrap(),
        columns,
        5_000,
    );
    for f in flexlab_export::plot_files(&dir, "p", &columns) {
        assert!(f.exists(), "{}", f.display());
    }
    cleanup(&dir);
}

#[test]
fn errors_name_the_file() {
    let dir = out_dir("errors");
    // A file in a folder that does not exist.
    let missing = dir.join("no-such-folder").join("replay.parquet");
    let e = parquet_writer(&missing, &COLUMNS).err().expect("an error");
    assert!(matches!(e, ExportError::Io { .. }), "{e}");
    assert_eq!(e.path(), missing);
    assert!(
        e.to_string().contains("no-such-folder/replay.parquet"),
        "{e}"
    );

    // A row that does not match the column set.
    let path = dir.join("shape.csv");
    let mut sink = csv_writer(&path, &COLUMNS).unwrap();
    let estimate = [0.0; 3];
    let row = Row {
        index: 42,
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
    let e = sink.push(&row).expect_err("a shape error");
    let msg = e.to_string();
    assert!(
        msg.contains("shape.csv") && msg.contains("sample 42"),
        "{msg}"
    );
    let aux = [0.0; 2];
    let estimate = [0.0; 8];
    let e = sink
        .push(&Row {
            estimate: &estimate,
            aux: Some(&aux),
            ..row
        })
        .expect_err("an aux shape error");
    assert!(e.to_string().contains("aux has 2 entries"), "{e}");
    sink.finish().unwrap();

    let e = rrd_writer(dir.join("no-such-folder/x.rrd"), "flexlab_test", &COLUMNS)
        .err()
        .expect("an rrd error");
    assert!(e.to_string().contains("no-such-folder/x.rrd"), "{e}");
    cleanup(&dir);
}

/// A Python for the interop readers: `FLEXLAB_INTEROP_PYTHON` or `FLEXLAB_RERUN_PYTHON`
/// (`.ci/run` sets it to its venv), else the venv CI creates, `target/interop-venv`. `None`
/// only when `FLEXLAB_NO_INTEROP_VENV` says there is none; otherwise a missing reader is a
/// failure, not a silent pass.
fn interop_python() -> Option<std::path::PathBuf> {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/interop-venv/bin/python");
    let found = std::env::var_os("FLEXLAB_INTEROP_PYTHON")
        .or_else(|| std::env::var_os("FLEXLAB_RERUN_PYTHON"))
        .map(std::path::PathBuf::from)
        .or_else(|| venv.exists().then_some(venv));
    if found.is_none() && std::env::var_os("FLEXLAB_NO_INTEROP_VENV").is_some() {
        eprintln!(
            "FLEXLAB_NO_INTEROP_VENV set: the exports are not read back with scipy/pandas/pyarrow"
        );
        return None;
    }
    Some(found.expect(
        "no Python with scipy, pandas and pyarrow: run .ci/run (it creates target/interop-venv \
         from tests/interop/requirements.txt), set FLEXLAB_INTEROP_PYTHON, or set \
         FLEXLAB_NO_INTEROP_VENV=1 to skip this check",
    ))
}

#[test]
fn mat_csv_and_parquet_read_back_with_scipy_pandas_and_pyarrow() {
    let dir = out_dir("mat");
    let (mat, csv, parquet) = (
        dir.join("replay.mat"),
        dir.join("replay.csv"),
        dir.join("replay.parquet"),
    );
    let sink = Fanout::new(vec![
        mat_writer(&mat, &COLUMNS).unwrap(),
        csv_writer(&csv, &COLUMNS).unwrap(),
        parquet_writer(&parquet, &COLUMNS).unwrap(),
    ]);
    write_rows(Box::new(sink), COLUMNS, 3000);
    assert!(
        !dir.join("replay.mat.columns").exists(),
        "spool left behind"
    );
    let bytes = std::fs::read(&mat).unwrap();
    assert!(bytes.starts_with(b"MATLAB 5.0 MAT-file"));
    assert_eq!(&bytes[124..128], &[0x00, 0x01, b'I', b'M']);
    let Some(python) = interop_python() else {
        cleanup(&dir);
        return;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/interop/check_exports.py");
    let o = std::process::Command::new(&python)
        .arg(script)
        .arg("--csv")
        .arg(&csv)
        .arg("--mat")
        .arg(&mat)
        .arg("--parquet")
        .arg(&parquet)
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", python.display()));
    assert!(
        o.status.success(),
        "check_exports.py: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    cleanup(&dir);
}
