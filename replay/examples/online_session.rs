//! Writes an in-process online LQR session on the simulated `lab` rig, logged exactly as
//! online control logs it: `cargo run -p flexlab-replay --example online_session -- OUT.mcap [SECONDS]`.

use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_recorder::SessionInfo;
use flexlab_replay::log::SessionLog;
use flexlab_rig::{Rig, RigOptions};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args
        .next()
        .ok_or("usage: online_session OUT.mcap [SECONDS]")?;
    let seconds: f64 = args.next().map_or(Ok(3.0), |s| s.parse())?;
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg))?;
    let mut pipe = design.pipeline(LawKind::Lqr, cfg.target)?;
    let coefficients = pipe.coefficients();
    let mut log = SessionLog::create(
        std::path::Path::new(&out),
        "lab1",
        &cfg.to_toml(),
        "regulate",
        &format!("{{\"target\":{}}}", cfg.target),
        Some(&coefficients),
        SessionInfo::new("example", 0),
    )?;
    let mut rig = Rig::new(&cfg, RigOptions::default())?;
    let samples = (seconds / cfg.ts).round() as u64;
    for k in 0..samples {
        let frame = rig.frame().clone();
        let o = pipe.step(&frame.actuator);
        log.sample(
            &frame,
            k * 1_000_000,
            Some((&o, pipe.estimate(), "lqr")),
            Some((o.command.current, o.command.saturated)),
        )?;
        rig.step(o.command.current);
    }
    let s = log.finish()?;
    println!("{out}: {} messages", s.messages);
    Ok(())
}
