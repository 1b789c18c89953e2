//! Import throughput and memory: generate an N-sample Parquet and CSV file (the columns of
//! `flexlab replay --out`: index, time, current, position, velocity, the chain masses'
//! positions), import each into a session, and print samples/s and the peak resident
//! memory of the import alone (VmHWM, reset before each import through
//! `/proc/self/clear_refs`).
//!
//! `cargo run --release -p flexlab-import --example import_bench -- --samples 10000000
//! [--dir DIR]` (figures in BENCHMARKS.md).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use flexlab_import::mapping::{ExperimentSpec, Mapping};
use flexlab_import::{import, ImportOptions, Rig};
use polars::prelude::*;

const BATCH: usize = 1 << 16;

fn vm(key: &str) -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with(key)).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn reset_peak() {
    // "5" resets the peak resident set size (Linux ≥ 4.0).
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Row k's values: index, time (s), current, position, velocity, x1..xn.
fn row(k: usize, ts: f64, n: usize, out: &mut Vec<f64>) {
    out.clear();
    // As `flexlab replay --out` writes it: the sample time in ns, times 1e-9.
    let t = (k as f64 * (ts * 1e9).round()) * 1e-9;
    out.push(k as f64);
    out.push(t);
    out.push(0.3 * (7.0 * t).sin() + 0.05 * (131.0 * t).cos());
    out.push(0.01 * (0.5 * t).sin());
    out.push(0.005 * (0.5 * t).cos());
    for j in 0..n {
        out.push(0.01 * (0.5 * t - 0.1 * j as f64).sin());
    }
}

fn names(n: usize) -> Vec<String> {
    let mut v: Vec<String> = ["index", "time_s", "current", "position", "velocity"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.extend((1..=n).map(|j| format!("x{j}_true")));
    v
}

fn write_parquet(path: &Path, samples: usize, ts: f64, n: usize) -> PolarsResult<()> {
    let names = names(n);
    let schema: Schema = names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            Field::new(
                name.as_str().into(),
                if i == 0 {
                    DataType::UInt64
                } else {
                    DataType::Float64
                },
            )
        })
        .collect();
    let file = std::fs::File::create(path)?;
    let mut w = ParquetWriter::new(file)
        .with_row_group_size(Some(BATCH))
        .batched(&schema)?;
    let mut r = Vec::new();
    let mut k = 0;
    while k < samples {
        let len = BATCH.min(samples - k);
        let mut cols: Vec<Vec<f64>> = vec![Vec::with_capacity(len); names.len()];
        for i in k..k + len {
            row(i, ts, n, &mut r);
            for (c, v) in cols.iter_mut().zip(&r) {
                c.push(*v);
            }
        }
        let mut columns = Vec::new();
        for (i, (c, name)) in cols.into_iter().zip(&names).enumerate() {
            if i == 0 {
                let idx: Vec<u64> = c.iter().map(|v| *v as u64).collect();
                columns.push(Column::new(name.as_str().into(), idx));
            } else {
                columns.push(Column::new(name.as_str().into(), c));
            }
        }
        let df = DataFrame::new(len, columns)?;
        w.write_batch(&df)?;
        k += len;
    }
    w.finish()?;
    Ok(())
}

fn write_csv(path: &Path, samples: usize, ts: f64, n: usize) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
    writeln!(w, "{}", names(n).join(","))?;
    let mut r = Vec::new();
    for k in 0..samples {
        row(k, ts, n, &mut r);
        write!(w, "{k}")?;
        for v in &r[1..] {
            write!(w, ",{v}")?;
        }
        writeln!(w)?;
    }
    w.flush()
}

fn mapping(n: usize) -> String {
    let mut m = String::from(
        "[time]\ncolumn = \"time_s\"\n[timing]\npolicy = \"reject\"\n[experiment]\nkind = \"excite\"\n\
         [signals.current]\ncolumn = \"current\"\n[signals.position]\ncolumn = \"position\"\n\
         [signals.velocity]\ncolumn = \"velocity\"\n",
    );
    for j in 1..=n {
        m.push_str(&format!("[[signals.truth]]\ncolumn = \"x{j}_true\"\n"));
    }
    m
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut samples = 1_000_000usize;
    let mut dir = std::env::temp_dir().join(format!("flexlab-import-bench-{}", std::process::id()));
    let mut keep = false;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--samples" => samples = args.next().ok_or("--samples N")?.parse()?,
            "--dir" => {
                dir = PathBuf::from(args.next().ok_or("--dir DIR")?);
                keep = true;
            }
            "--bench" => {}
            other => return Err(format!("unknown argument `{other}`").into()),
        }
    }
    std::fs::create_dir_all(&dir)?;
    let rig = Rig::preset("lab")?;
    let (ts, n) = (rig.config.ts, rig.config.n());
    let profile = if cfg!(debug_assertions) {
        "dev"
    } else {
        "release"
    };
    println!("import bench: {samples} samples, rig lab ({n} chain masses), {profile} profile, one thread");
    let map = Mapping::parse(&mapping(n), "bench mapping")?;
    let opts = ImportOptions {
        rig,
        rig_id: None,
        experiment: ExperimentSpec::default(),
    };
    let pq = dir.join("bench.parquet");
    let csv = dir.join("bench.csv");
    let t = Instant::now();
    write_parquet(&pq, samples, ts, n)?;
    write_csv(&csv, samples, ts, n)?;
    println!("generated in {:.1} s", t.elapsed().as_secs_f64());
    for input in [&pq, &csv] {
        let out = dir.join("bench.mcap");
        let size = std::fs::metadata(input)?.len() as f64 / 1e6;
        reset_peak();
        let before = vm("VmRSS:");
        let t = Instant::now();
        let r = import(input, &map, &opts, &out)?;
        let s = t.elapsed().as_secs_f64();
        println!(
            "{:8} {:7.1} MB → {:7.1} MB session: {} samples in {:.2} s = {:.2} M samples/s; \
             peak RSS {:.0} MB (RSS before {:.0} MB)",
            r.format,
            size,
            std::fs::metadata(&out)?.len() as f64 / 1e6,
            r.timing.samples,
            s,
            r.timing.samples as f64 / s / 1e6,
            vm("VmHWM:"),
            before
        );
        let _ = std::fs::remove_file(&out);
    }
    if !keep {
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}
