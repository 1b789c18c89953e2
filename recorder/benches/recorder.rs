//! Log-layer figures (`cargo bench -p flexlab-recorder`): writer throughput for 64-byte
//! payloads, read-back throughput, and MCAP bytes per sample of a 1 kHz `lab` session.

use std::time::Instant;

use flexlab_model::RigConfig;
use flexlab_recorder::{read_session, SessionInfo, SessionWriter, Topic};
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
};
use prost::Message;

fn payload_64(index: u64) -> Vec<u8> {
    let mut detail = String::new();
    loop {
        let p = SessionEvent::new(index, index * 1000, "bench", detail.clone()).encode_to_vec();
        if p.len() >= 64 {
            return p;
        }
        detail.push('x');
    }
}

fn throughput(dir: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    let n: u64 = 3_000_000;
    let path = dir.join("throughput.mcap");
    let mut w = SessionWriter::create(&path, SessionInfo::new("bench", 0))?;
    let p = payload_64(1_000_000);
    assert_eq!(p.len(), 64);
    let start = Instant::now();
    for k in 0..n {
        // Received at 300 k msg/s: 3.33 µs apart.
        let t = k * 10 / 3 * 1000;
        w.write(Topic::ActuatorCurrent, "bench", t, t, k, &p)?;
    }
    let s = w.finish()?;
    let dt = start.elapsed().as_secs_f64();
    println!(
        "writer, 64-byte payloads: {n} messages in {dt:.2} s = {:.0} k msg/s, {:.1} MB/s of payload, \
         {:.1} MB/s to disk ({} chunks, {:.1} bytes/message on disk)",
        n as f64 / dt / 1e3,
        (n * 64) as f64 / dt / 1e6,
        s.bytes as f64 / dt / 1e6,
        s.chunks,
        s.bytes as f64 / n as f64
    );
    let start = Instant::now();
    let session = read_session(&path)?;
    let dt = start.elapsed().as_secs_f64();
    println!(
        "reader (read_session, whole file): {} messages in {dt:.2} s = {:.0} k msg/s",
        session.messages.len(),
        session.messages.len() as f64 / dt / 1e3
    );
    Ok(())
}

fn lab_session(dir: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    let cfg = RigConfig::lab();
    let mut rig = Rig::new(&cfg, RigOptions::default())?;
    let seconds = 30u64;
    let samples = seconds * 1000;
    let path = dir.join("lab.mcap");
    let mut info = SessionInfo::new("bench", 0);
    info.rig_id = Some("lab1".into());
    let mut w = SessionWriter::create(&path, info)?;
    w.set_rig_config(&cfg.to_toml())?;
    let mut payload = 0u64;
    let start = Instant::now();
    let mut command = 0.0;
    for k in 0..samples {
        let frame = rig.frame().clone();
        let a = frame.actuator;
        let t = a.time_ns;
        let recv = t + 50_000;
        // A step-and-hold excitation with a crude damping law, like an identification run.
        let target = if (k / 2000).is_multiple_of(2) {
            0.01
        } else {
            0.0
        };
        command =
            (0.9 * command + 20.0 * (target - a.position) - 0.5 * a.velocity).clamp(-2.5, 2.5);
        let state: Vec<f64> = rig.true_state().to_vec();
        let msgs: [(Topic, Vec<u8>); 5] = [
            (
                Topic::ActuatorCurrent,
                MotorCurrent::new(a.index, t, a.current).encode_to_vec(),
            ),
            (
                Topic::ActuatorEncoder,
                ActuatorEncoder::new(a.index, t, a.position, a.velocity).encode_to_vec(),
            ),
            (
                Topic::AuxEncoders,
                AuxEncoders::new(a.index, t, frame.aux.clone()).encode_to_vec(),
            ),
            (
                Topic::CommandCurrent,
                CurrentCommand::new(a.index, t, command, command.abs() > cfg.current_limit)
                    .encode_to_vec(),
            ),
            (
                Topic::ControllerEstimate,
                ControllerEstimate::new(
                    a.index,
                    t,
                    0.01 * command,
                    -0.02 * command,
                    state,
                    command,
                    "lqr",
                )
                .encode_to_vec(),
            ),
        ];
        for (topic, p) in &msgs {
            payload += p.len() as u64;
            w.write(*topic, "lab1", recv, t, a.index, p)?;
        }
        rig.step(command);
    }
    let s = w.finish()?;
    let dt = start.elapsed().as_secs_f64();
    println!(
        "lab session ({seconds} s at 1 kHz, 5 channels, rig simulated in the loop): {} messages, \
         {} bytes on disk = {:.1} bytes/sample ({:.1} bytes/message; payload {:.1} bytes/sample, \
         {:.2}× compression of the payload), {} chunks, {:.2} s",
        s.messages,
        s.bytes,
        s.bytes as f64 / samples as f64,
        s.bytes as f64 / s.messages as f64,
        payload as f64 / samples as f64,
        payload as f64 / s.bytes as f64,
        s.chunks,
        dt
    );
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::temp_dir().join(format!("flexlab-recorder-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let result = throughput(&dir).and_then(|_| lab_session(&dir));
    let _ = std::fs::remove_dir_all(&dir);
    result
}
