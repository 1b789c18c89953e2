//! Rows/s of each writer and the process's peak RSS, on synthetic rows (n = 3, with aux).
//!
//! ```sh
//! cargo run --release -p flexlab-export --example throughput -- parquet 10000000 /tmp/out
//! ```
//! Writers: `none` (row generation only), `parquet`, `csv`, `rrd`, `plot`. Prints one line:
//! writer, rows, seconds, rows/s, output bytes, VmHWM (peak RSS) from /proc/self/status,
//! the files written and the seconds per file (per PNG for `plot`).

#[path = "../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use flexlab_export::{
    csv_writer, parquet_writer, plot_files, plot_writer, rrd_writer, ColumnSet, ExportError,
    PlotOptions, RowSink,
};

fn run(writer: &str, rows: u64, out: PathBuf) -> Result<(), ExportError> {
    let columns = ColumnSet {
        n: 3,
        has_aux: true,
    };
    std::fs::create_dir_all(&out).map_err(|source| ExportError::Io {
        path: out.clone(),
        source,
    })?;
    let (sink, files): (Option<Box<dyn RowSink>>, Vec<PathBuf>) = match writer {
        "none" => (None, vec![]),
        "parquet" => {
            let p = out.join("throughput.parquet");
            (Some(parquet_writer(&p, &columns)?), vec![p])
        }
        "csv" => {
            let p = out.join("throughput.csv");
            (Some(csv_writer(&p, &columns)?), vec![p])
        }
        "rrd" => {
            let p = out.join("throughput.rrd");
            (
                Some(rrd_writer(&p, "flexlab_throughput", &columns)?),
                vec![p],
            )
        }
        "plot" => (
            Some(plot_writer(
                &out,
                "throughput",
                &columns,
                PlotOptions::default(),
            )?),
            plot_files(&out, "throughput", &columns),
        ),
        other => {
            eprintln!("unknown writer {other:?}: none, parquet, csv, rrd, plot");
            std::process::exit(2);
        }
    };
    let mut synth = common::Synthetic::new(columns);
    let start = Instant::now();
    match sink {
        Some(mut sink) => {
            for k in 0..rows {
                sink.push(&synth.row(k))?;
            }
            sink.finish()?;
        }
        None => {
            let mut acc = 0.0;
            for k in 0..rows {
                acc += synth.row(k).estimate[1];
            }
            std::hint::black_box(acc);
        }
    }
    let secs = start.elapsed().as_secs_f64();
    let bytes: u64 = files
        .iter()
        .filter_map(|f| std::fs::metadata(f).ok())
        .map(|m| m.len())
        .sum();
    let hwm = common::peak_rss_kb().unwrap_or(0);
    println!(
        "writer={writer} rows={rows} secs={secs:.3} rows_per_s={:.0} bytes={bytes} peak_rss_mb={:.1} files={} secs_per_file={:.3}",
        rows as f64 / secs,
        hwm as f64 / 1024.0,
        files.len(),
        secs / files.len().max(1) as f64
    );
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let writer = args.first().map_or("parquet", String::as_str).to_string();
    let rows = args
        .get(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let out = args.get(2).map_or_else(
        || std::env::temp_dir().join("flexlab-export-throughput"),
        PathBuf::from,
    );
    match run(&writer, rows, out) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
