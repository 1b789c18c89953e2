//! Writes an in-process online LQR session on the simulated `lab` rig, logged exactly as
//! online control logs it: `cargo run -p flexlab-replay --example online_session -- OUT.mcap [SECONDS]`.

use flexlab_replay::simulated::SimulatedSession;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args
        .next()
        .ok_or("usage: online_session OUT.mcap [SECONDS]")?;
    let seconds: f64 = args.next().map_or(Ok(3.0), |s| s.parse())?;
    let mut session = SimulatedSession::lab("lab1", "example");
    session.experiment_json = format!(
        "{{\"controller\":\"lqr\",\"target\":{}}}",
        session.cfg.target
    );
    let samples = (seconds / session.cfg.ts).round() as u64;
    let s = session.write(std::path::Path::new(&out), samples)?;
    println!("{out}: {} messages", s.messages);
    Ok(())
}
