//! Runs the online pipeline over a recorded input many times, for profiling
//! (`perf record target/release/examples/pipeline_loop`).

use std::hint::black_box;

use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

fn main() {
    let cfg = RigConfig::lab();
    let mut rig = Rig::new(&cfg, RigOptions::default()).expect("rig");
    let input: Vec<_> = (0..10_000)
        .map(|k| {
            let s = rig.frame().actuator;
            rig.step(0.3 * (k as f64 * 0.02).sin());
            s
        })
        .collect();
    let mut params = PipelineParams::from_truth(&cfg);
    // COMPENSATE=0: without the friction/cogging compensation.
    params.compensate = std::env::var("COMPENSATE").map_or(true, |v| v != "0");
    let design = Design::new(params).expect("design");
    let mut pipe = design.pipeline(LawKind::Lqr, 0.015).expect("pipeline");
    let t0 = std::time::Instant::now();
    let reps: usize = std::env::var("REPS")
        .ok()
        .and_then(|r| r.parse().ok())
        .unwrap_or(2000);
    for _ in 0..reps {
        for s in &input {
            black_box(pipe.step(black_box(s)));
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    println!("{:.1} ns/sample", 1e9 * dt / (reps * input.len()) as f64);
}
