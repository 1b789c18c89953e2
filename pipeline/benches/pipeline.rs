//! Per-sample online pipeline (DOB, RFOB, state observer, control law) on the 3-mass
//! `lab` chain: samples per second on one core. Run with `cargo bench -p flexlab-pipeline`.

use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::{ActuatorSample, RigConfig};
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

/// A recorded input stream: 10 000 actuator samples of a closed-loop run.
fn samples(cfg: &RigConfig) -> Vec<ActuatorSample> {
    let mut rig = Rig::new(cfg, RigOptions::default()).expect("rig");
    (0..10_000)
        .map(|k| {
            let s = rig.frame().actuator;
            rig.step(0.3 * (k as f64 * 0.02).sin());
            s
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let cfg = RigConfig::lab();
    let input = samples(&cfg);
    let mut group = c.benchmark_group("pipeline");
    group.throughput(Throughput::Elements(input.len() as u64));
    for (variant, law, compensate) in [
        (ObserverVariant::Encoder, LawKind::Lqr, true),
        (ObserverVariant::Encoder, LawKind::Lqr, false),
        (ObserverVariant::Arso, LawKind::Lqr, true),
        (ObserverVariant::ArsoExact, LawKind::Lqr, true),
        (ObserverVariant::Encoder, LawKind::LqrFinite, true),
        (ObserverVariant::Encoder, LawKind::Pid, true),
    ] {
        let mut p = PipelineParams::from_truth(&cfg);
        p.observer = variant;
        p.compensate = compensate;
        let design = Design::new(p).expect("design");
        let name = format!(
            "{variant}+{law:?}{}",
            if compensate {
                ""
            } else {
                " (no friction/cogging compensation)"
            }
        );
        group.bench_function(&name, |b| {
            b.iter_batched_ref(
                || design.pipeline(law, 0.015).expect("pipeline"),
                |pipe| {
                    for s in &input {
                        black_box(pipe.step(black_box(s)));
                    }
                },
                criterion::BatchSize::LargeInput,
            )
        });
        // A plain figure, printed the same way every run: 2 M samples, best of 3.
        let mut best = f64::INFINITY;
        for _ in 0..3 {
            let mut pipe = design.pipeline(law, 0.015).expect("pipeline");
            let t0 = Instant::now();
            for _ in 0..200 {
                for s in &input {
                    black_box(pipe.step(black_box(s)));
                }
            }
            best = best.min(t0.elapsed().as_secs_f64());
        }
        let rate = 200.0 * input.len() as f64 / best;
        println!(
            "pipeline {name}: {:.1} M samples/s ({:.1} ns/sample)",
            rate / 1e6,
            1e9 / rate
        );
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
