//! Replay benchmark: writes a zstd MCAP session of N samples logged like online
//! control (current, encoder, aux, command, estimate), then replays it end to end on one
//! core and prints samples/s and the peak RSS (`REPS` replays, default 3: each, the best and
//! the median).
//!
//! `cargo run --release -p flexlab-replay --example replay_bench -- [SAMPLES] [FILE]`
//! (default 10 000 000 samples in target/replay-bench.mcap; the file is reused if present).

use std::path::PathBuf;
use std::time::Instant;

use flexlab_replay::session::{replay_file, ReplayOptions};
use flexlab_replay::simulated::SimulatedSession;

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|v| v.parse::<f64>().ok())
            })
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let samples: u64 = args.next().map_or(Ok(10_000_000), |s| s.parse())?;
    let path = PathBuf::from(
        args.next()
            .unwrap_or_else(|| "target/replay-bench.mcap".into()),
    );
    if !path.exists() {
        let t0 = Instant::now();
        let session = SimulatedSession::lab("bench", "bench");
        // A regulation move repeated: the set-point toggles every 2 s.
        let target = session.cfg.target;
        session
            .set_points(|k| {
                (k % 2000 == 0).then_some(if (k / 2000) % 2 == 0 { target } else { 0.0 })
            })
            .write(&path, samples)?;
        eprintln!(
            "wrote {} ({} samples, {:.1} MB) in {:.1} s",
            path.display(),
            samples,
            std::fs::metadata(&path)?.len() as f64 / 1e6,
            t0.elapsed().as_secs_f64()
        );
    }
    // Replays of the same file, one after the other (REPS, default 3): this VM's timings
    // vary by ±15 % from run to run, so each is printed with the best and the median.
    let reps: usize = std::env::var("REPS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(3)
        .max(1);
    let rss_before = peak_rss_mb();
    let mut rates = Vec::with_capacity(reps);
    for rep in 0..reps {
        let t0 = Instant::now();
        let mut n = 0u64;
        let report = replay_file(&path, &ReplayOptions::default(), |_| n += 1)?;
        let dt = t0.elapsed().as_secs_f64();
        rates.push(n as f64 / dt / 1e6);
        println!(
            "replay {} (run {}/{reps}): {} samples in {:.2} s = {:.2} M samples/s ({:.0}× real \
             time at 1 kHz); verified {} samples, first difference {:?}; peak RSS {:.1} MB \
             (before replay {:.1} MB)",
            path.display(),
            rep + 1,
            n,
            dt,
            n as f64 / dt / 1e6,
            n as f64 / dt / 1000.0,
            report.summary.verified_samples,
            report
                .summary
                .first_difference
                .as_ref()
                .map(|d| d.to_string()),
            peak_rss_mb(),
            rss_before
        );
    }
    rates.sort_by(f64::total_cmp);
    println!(
        "replay: best {:.2} M samples/s, median {:.2} M samples/s over {reps} runs",
        rates[reps - 1],
        rates[reps / 2]
    );
    Ok(())
}
