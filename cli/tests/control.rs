//! `flexlab control` against `flexlab rig` as separate processes over loopback zenoh (each
//! test on its own free port):
//!
//! (a) lockstep closed loop: the controller's own record replays bit for bit
//!     (`flexlab replay --verify`);
//! (b) the controller never subscribes to the auxiliary encoders: the rig's aux publisher
//!     has no matching subscriber at any sample (zenoh's matching status, while the encoder
//!     publisher matches at every sample), and the controller received actuator keys only;
//! (c) watchdog: the rig killed mid-run → a zero command for the next sample within the
//!     timeout, the stop in the record, exit status 3;
//! (d) divergence (a tight innovation bound) → exit status 4; SIGINT → 130.

mod common;
use common::*;

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use flexlab_nodes::{Role, ZenohOptions};
use flexlab_recorder::read_session;
use flexlab_schemas::{ActuatorEncoder, CurrentCommand, SessionEvent, Topic};
use prost::Message;
use zenoh::Wait;

/// The tests run one at a time: each runs two or three debug-build processes in lockstep,
/// and on a small machine running them side by side starves the timing they check.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn spawn_rig(rig_id: &str, ep: &str, extra: &[&str]) -> Child {
    flexlab()
        .args([
            "rig",
            "--preset",
            "lab",
            "--rig-id",
            rig_id,
            "--listen",
            ep,
            "--json",
            "--lockstep",
            "--wait-subscribers",
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab rig")
}

fn spawn_control(rig_id: &str, ep: &str, extra: &[&str]) -> Child {
    flexlab()
        .args(["control", "--rig-id", rig_id, "--connect", ep, "--json"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab control")
}

fn json(out: &Output, what: &str) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{what}: stdout is not JSON ({e}):\n{}\nstderr:\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn status(out: &Output) -> i32 {
    out.status.code().unwrap_or(-1)
}

fn stop_events(path: &Path) -> Vec<SessionEvent> {
    let s = read_session(path).expect("reading the record");
    s.decode_all::<SessionEvent>()
        .expect("events")
        .into_iter()
        .filter(|e| e.kind == "stop")
        .collect()
}

fn replay_verify(path: &Path) -> Output {
    flexlab()
        .args(["replay", "--verify"])
        .arg(path)
        .output()
        .expect("flexlab replay")
}

#[test]
fn lockstep_closed_loop_replays_bit_for_bit() {
    let _serial = serial();
    let t0 = Instant::now();
    let dir = temp_dir("lockstep");
    let rec = dir.join("session.mcap");
    let ep = endpoint();
    let rig = spawn_rig("c1", &ep, &["--samples", "2500"]);
    let ctl = spawn_control(
        "c1",
        &ep,
        &[
            "--duration",
            "2.5s",
            "--watchdog",
            "2s",
            // The polling wait (the watchdog test below covers the sleeping one).
            "--busy-poll",
            "--record",
            rec.to_str().expect("utf-8 path"),
        ],
    );
    let c = wait_output(ctl, Duration::from_secs(60), "flexlab control");
    let r = wait_output(rig, Duration::from_secs(20), "flexlab rig");
    assert_eq!(
        status(&c),
        0,
        "control: {}",
        String::from_utf8_lossy(&c.stderr)
    );
    let cj = json(&c, "control");
    let rj = json(&r, "rig");
    assert_eq!(cj["steps"], 2500);
    assert_eq!(cj["first_index"], 0);
    assert_eq!(cj["last_index"], 2499);
    assert_eq!(cj["saturated"], 0);
    assert_eq!(rj["lockstep_timeouts"], 0, "rig: {rj}");
    assert_eq!(rj["samples"], 2500);

    let v = replay_verify(&rec);
    assert!(
        v.status.success(),
        "replay --verify failed ({:?}):\n{}\n{}",
        v.status,
        String::from_utf8_lossy(&v.stdout),
        String::from_utf8_lossy(&v.stderr)
    );
    let msg = String::from_utf8_lossy(&v.stderr);
    assert!(
        msg.contains("2500 samples identical to the log, bit for bit"),
        "{msg}"
    );
    // The record: coefficients, no auxiliary encoders, the completed stop.
    let s = read_session(&rec).expect("record");
    assert!(s.metadata("flexlab.pipeline").is_some());
    assert_eq!(s.messages_on(Topic::AuxEncoders).count(), 0);
    assert_eq!(s.messages_on(Topic::ControllerEstimate).count(), 2500);
    let stops = stop_events(&rec);
    assert_eq!(stops.len(), 1);
    assert!(
        stops[0].detail.contains("reason=completed exit=0"),
        "{stops:?}"
    );
    eprintln!("lockstep closed loop: {:.1} s", t0.elapsed().as_secs_f64());
}

#[test]
fn controller_never_subscribes_to_the_aux_encoders() {
    let _serial = serial();
    let t0 = Instant::now();
    let ep = endpoint();
    let n = 1500u64;
    let rig = spawn_rig("c2", &ep, &["--samples", &n.to_string()]);
    let ctl = spawn_control(
        "c2",
        &ep,
        &[
            "--duration",
            "1.5s",
            "--watchdog",
            "2s",
            "--controller",
            "pid",
        ],
    );
    let c = wait_output(ctl, Duration::from_secs(60), "flexlab control");
    let r = wait_output(rig, Duration::from_secs(20), "flexlab rig");
    assert_eq!(status(&c), 0, "{}", String::from_utf8_lossy(&c.stderr));
    let cj = json(&c, "control");
    let rj = json(&r, "rig");
    assert_eq!(rj["samples"], n);
    // Zenoh's routing view at the rig, at every sample: the encoder publisher had a
    // matching subscriber (the controller's), the aux publisher never had one.
    assert_eq!(
        rj["unmatched"].as_array().map(Vec::len),
        Some(0),
        "the encoder publisher matched at every sample: {rj}"
    );
    assert_eq!(rj["aux_matched_samples"], 0, "{rj}");
    // And what the control loop received, per key: the two actuator keys, every sample.
    let received = cj["received"].as_object().expect("received per key");
    let keys: Vec<&String> = received.keys().collect();
    assert_eq!(
        keys,
        vec!["flexlab/c2/actuator/current", "flexlab/c2/actuator/encoder"],
        "{cj}"
    );
    for (k, v) in received {
        assert_eq!(v.as_u64(), Some(n), "{k}");
    }
    eprintln!("aux never subscribed: {:.1} s", t0.elapsed().as_secs_f64());
}

/// What a test-side subscriber saw: `(arrival, index)` of the encoder samples and
/// `(arrival, index, current)` of the commands.
type Seen = (Vec<(Instant, u64)>, Vec<(Instant, u64, f64)>);

#[test]
fn watchdog_commands_zero_and_exits_3_when_the_rig_dies() {
    let _serial = serial();
    let t0 = Instant::now();
    let dir = temp_dir("watchdog");
    let rec = dir.join("session.mcap");
    let ep = endpoint();
    let id = "c3";
    // A watcher in this process: encoder samples and commands, stamped on arrival.
    let watcher = ZenohOptions::connect_to(ep.clone())
        .open(Role::Connect)
        .expect("zenoh session");
    let seen: Arc<Mutex<Seen>> = Arc::default();
    let s1 = seen.clone();
    let _enc = watcher
        .declare_subscriber(Topic::ActuatorEncoder.key(id))
        .callback(move |s| {
            if let Ok(m) = ActuatorEncoder::decode(&*s.payload().to_bytes()) {
                s1.lock().expect("lock").0.push((Instant::now(), m.index));
            }
        })
        .wait()
        .expect("subscriber");
    let s2 = seen.clone();
    let _cmd = watcher
        .declare_subscriber(Topic::CommandCurrent.key(id))
        .callback(move |s| {
            if let Ok(m) = CurrentCommand::decode(&*s.payload().to_bytes()) {
                s2.lock()
                    .expect("lock")
                    .1
                    .push((Instant::now(), m.index, m.current()));
            }
        })
        .wait()
        .expect("subscriber");

    let mut rig = spawn_rig(id, &ep, &[]);
    // (The default is 5 ms; a debug build on a loaded machine — this test's lockstep rig is
    // a separate process — can pause for a hundred milliseconds.)
    let watchdog_ms = 500u64;
    let mut ctl = spawn_control(
        id,
        &ep,
        &[
            "--watchdog",
            "500ms",
            "--record",
            rec.to_str().expect("utf-8 path"),
        ],
    );
    // Let it run, then kill the rig.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let n = seen.lock().expect("lock").0.len();
        if n >= 800 {
            break;
        }
        if let Some(st) = ctl.try_wait().expect("try_wait") {
            panic!("the controller stopped before the rig was killed ({st}, {n} samples)");
        }
        assert!(
            Instant::now() < deadline,
            "the loop did not run ({n} samples)"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    rig.kill().expect("kill -9 the rig");
    let _ = rig.wait();
    let c = wait_output(ctl, Duration::from_secs(10), "flexlab control");
    assert_eq!(
        status(&c),
        3,
        "watchdog exit status; stderr:\n{}",
        String::from_utf8_lossy(&c.stderr)
    );
    let cj = json(&c, "control");
    assert!(
        cj["stop"]
            .as_str()
            .is_some_and(|s| s.starts_with("watchdog")),
        "{cj}"
    );
    std::thread::sleep(Duration::from_millis(100));
    let (enc, cmds) = seen.lock().expect("lock").clone();
    // The last sample the controller answered (the kill may cut the rig's links to this
    // watcher and to the controller at slightly different points of its stream).
    let answered = cj["last_index"]
        .as_u64()
        .expect("the controller answered samples");
    let (zero_at, zero_k, zero) = *cmds.last().expect("commands");
    assert_eq!(zero, 0.0, "the last command is zero");
    assert_eq!(
        zero_k,
        answered + 1,
        "zero for the sample after the last one answered"
    );
    let last_k = answered;
    // The kill may also cut the rig's link to this watcher before the last sample reached
    // it: time from the newest sample it saw at or before the last one answered.
    let (last_at, seen_k) = *enc
        .iter()
        .rev()
        .find(|(_, k)| *k <= answered)
        .expect("the watcher saw samples the controller answered");
    let missed_ms = answered - seen_k;
    assert!(
        enc.last().is_some_and(|(_, k)| *k <= answered + 1),
        "the rig published at most one more sample than the controller answered"
    );
    // Within the timeout (plus the loop's poll tick and scheduling on a loaded machine).
    // The watcher stamps the sample when it reaches *this* process, which can be a little
    // after it reached the controller (whose clock the watchdog runs on): a CI run saw
    // 499.86 ms. The early bound keeps a 20 ms allowance for that delivery skew.
    let after = zero_at.duration_since(last_at);
    let skew = Duration::from_millis(20);
    assert!(
        after + skew >= Duration::from_millis(watchdog_ms)
            && after < Duration::from_millis(watchdog_ms + 250 + missed_ms),
        "zero command {after:?} after the last sample (watchdog {watchdog_ms} ms)"
    );
    // The controller's record: the stop with its reason, and what ran replays bit for bit.
    let stops = stop_events(&rec);
    assert_eq!(stops.len(), 1, "{stops:?}");
    assert!(
        stops[0].detail.contains("reason=watchdog exit=3"),
        "{stops:?}"
    );
    assert_eq!(stops[0].index, last_k + 1);
    let v = replay_verify(&rec);
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
    eprintln!(
        "watchdog: zero {:.1} ms after the last sample; {:.1} s",
        after.as_secs_f64() * 1e3,
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn divergence_exits_4_and_interrupt_exits_130() {
    let _serial = serial();
    let t0 = Instant::now();
    let dir = temp_dir("divergence");
    let rec = dir.join("session.mcap");
    // An innovation bound no estimate meets once the mover moves: divergence stop.
    let ep = endpoint();
    let rig = spawn_rig(
        "c4",
        &ep,
        &["--samples", "2000", "--lockstep-timeout", "200ms"],
    );
    let ctl = spawn_control(
        "c4",
        &ep,
        &[
            "--duration",
            "2s",
            "--watchdog",
            "2s",
            "--max-innovation",
            "1e-12",
            "--record",
            rec.to_str().expect("utf-8 path"),
        ],
    );
    let c = wait_output(ctl, Duration::from_secs(30), "flexlab control");
    let mut rig = rig;
    let _ = rig.kill();
    let _ = rig.wait();
    assert_eq!(status(&c), 4, "{}", String::from_utf8_lossy(&c.stderr));
    let stops = stop_events(&rec);
    assert!(
        stops[0].detail.contains("reason=divergence exit=4"),
        "{stops:?}"
    );
    let v = replay_verify(&rec);
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));

    // SIGINT mid-run: 130.
    let ep = endpoint();
    let mut rig = spawn_rig("c5", &ep, &[]);
    let ctl = spawn_control("c5", &ep, &["--watchdog", "2s"]);
    std::thread::sleep(Duration::from_millis(1500));
    let st = Command::new("kill")
        .args(["-INT", &ctl.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success());
    let c = wait_output(ctl, Duration::from_secs(10), "flexlab control");
    let _ = rig.kill();
    let _ = rig.wait();
    assert_eq!(status(&c), 130, "{}", String::from_utf8_lossy(&c.stderr));
    eprintln!(
        "divergence and interrupt: {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}
