//! Write a synthetic lab-like session (every topic at 1 kHz) for the interop check:
//!
//! ```sh
//! cargo run -p flexlab-recorder --example synthetic -- /tmp/session.mcap [seconds] [rig-id]
//! python tests/interop/check_mcap.py /tmp/session.mcap
//! ```

use flexlab_recorder::synthetic;
use flexlab_recorder::SessionInfo;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args
        .next()
        .ok_or("usage: synthetic OUT.mcap [seconds] [rig-id]")?;
    let seconds: f64 = args.next().map_or(Ok(3.0), |s| s.parse())?;
    let rig = args.next().unwrap_or_else(|| "lab1".into());
    let samples = (seconds * 1000.0).round() as u64;
    let info = SessionInfo::new("synthetic", 0);
    let summary = synthetic::write_session(&path, &rig, samples, info)?;
    println!(
        "{path}: {} messages in {} chunks, {} bytes",
        summary.messages, summary.chunks, summary.bytes
    );
    for c in &summary.channels {
        println!("  {:<40} {:>8} messages", c.key, c.messages);
    }
    Ok(())
}
