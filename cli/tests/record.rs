//! `flexlab rig` and `flexlab record` as separate processes over loopback zenoh (each test
//! on its own free port, so they run side by side):
//!
//! 1. every sample index arrives, with no gap, and the values equal an in-process `Rig`
//!    run with the same seed and input, bit for bit;
//! 2. `kill -9` of the recorder, then `flexlab recover`: everything up to at most one chunk
//!    (100 ms) before the kill is there, contiguous;
//! 3. the rig killed and restarted mid-recording: the gap report names the missing range.

mod common;
use common::*;

use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::Excitation;
use flexlab_recorder::{read_session, IndexRange, Session};
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, CurrentCommand, MotorCurrent, Topic};
use prost::Message;

const SAMPLE_TOPICS: [Topic; 4] = [
    Topic::ActuatorCurrent,
    Topic::ActuatorEncoder,
    Topic::AuxEncoders,
    Topic::CommandCurrent,
];

/// The tests here run real-time rigs: one at a time, so they do not share the two cores
/// with each other (a poisoned lock from a failed test still serialises the rest).
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_nanos() as u64
}

fn spawn_recorder(rig_id: &str, out: &Path, ep: &str) -> Child {
    flexlab()
        .args([
            "record",
            "--rig-id",
            rig_id,
            "--quiet",
            "--json",
            "--connect",
            ep,
        ])
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab record")
}

fn rig_command(rig_id: &str, ep: &str, extra: &[&str]) -> Command {
    let mut c = flexlab();
    c.args([
        "rig", "--preset", "lab", "--rig-id", rig_id, "--listen", ep, "--json",
    ])
    .args(extra)
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    c
}

fn signal(child: &Child, sig: &str) {
    let st = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(st.success(), "kill {sig} failed");
}

fn ok(out: &Output, what: &str) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{what} failed ({:?}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{what}: stdout is not JSON ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// A command stopped by SIGINT: exit status 130, and its JSON report.
fn stopped(out: &Output, what: &str) -> serde_json::Value {
    assert_eq!(
        out.status.code(),
        Some(130),
        "{what} ({:?}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{what}: stdout is not JSON ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

fn indices(s: &Session, topic: Topic) -> Vec<u64> {
    s.messages_on(topic).map(|m| m.index).collect()
}

fn assert_contiguous(ix: &[u64], from: u64, what: &str) {
    for (i, &k) in ix.iter().enumerate() {
        assert_eq!(k, from + i as u64, "{what}: index {i} is {k}");
    }
}

#[test]
fn rig_and_recorder_over_loopback_bit_for_bit() {
    let _serial = one_at_a_time();
    let t0 = Instant::now();
    let dir = temp_dir("bits");
    let out = dir.join("session.mcap");
    let ep = endpoint();
    let n = 3000u64;
    let rec = spawn_recorder("t1", &out, &ep);
    let rig = rig_command(
        "t1",
        &ep,
        &[
            "--fast",
            "--excite",
            "multisine",
            "--samples",
            &n.to_string(),
        ],
    )
    .args(["--wait-subscribers", "20s"])
    .spawn()
    .expect("spawning flexlab rig");
    let rig_report = ok(&wait_output(rig, Duration::from_secs(20), "rig"), "rig");
    assert_eq!(rig_report["samples"], n);
    std::thread::sleep(Duration::from_millis(300));
    signal(&rec, "-INT");
    let rec_report = stopped(
        &wait_output(rec, Duration::from_secs(10), "recorder"),
        "recorder",
    );

    // The recorder's own report: four sample channels, n each, clean.
    let channels = rec_report["summary"]["channels"]
        .as_array()
        .expect("channels");
    for topic in SAMPLE_TOPICS {
        let key = topic.key("t1");
        let c = channels
            .iter()
            .find(|c| c["key"] == key.as_str())
            .unwrap_or_else(|| panic!("no channel {key}"));
        assert_eq!(c["messages"], n, "{key}");
        assert_eq!(c["gaps"]["missing"], 0, "{key}");
        assert_eq!(c["gaps"]["duplicates"], 0, "{key}");
    }

    // The file, with the project's reader.
    let s = read_session(&out).expect("reading the session");
    assert!(s.finished, "the recorder closed the file");
    let cfg = RigConfig::lab();
    assert_eq!(s.rig_config(), Some(cfg.to_toml().as_str()));
    for topic in SAMPLE_TOPICS {
        let ix = indices(&s, topic);
        assert_eq!(ix.len() as u64, n, "{topic}");
        assert_contiguous(&ix, 0, topic.suffix());
        for m in s.messages_on(topic) {
            assert_eq!(m.time_ns, m.index * 1_000_000, "publish time = sample time");
            assert!(m.log_time_ns > 1_600_000_000_000_000_000, "receive time");
        }
    }
    // Values against an in-process rig: same seed, same input.
    let cur = s.decode_all::<MotorCurrent>().expect("current");
    let enc = s.decode_all::<ActuatorEncoder>().expect("encoder");
    let aux = s.decode_all::<AuxEncoders>().expect("aux");
    let cmd = s.decode_all::<CurrentCommand>().expect("command");
    let ex = Excitation::multisine();
    let mut rig = Rig::new(&cfg, RigOptions::default()).expect("rig");
    for k in 0..n as usize {
        let f = rig.frame().clone();
        assert_eq!(
            cur[k].current().to_bits(),
            f.actuator.current.to_bits(),
            "current {k}"
        );
        assert_eq!(
            enc[k].position().to_bits(),
            f.actuator.position.to_bits(),
            "x0 {k}"
        );
        assert_eq!(
            enc[k].velocity().to_bits(),
            f.actuator.velocity.to_bits(),
            "v0 {k}"
        );
        let a: Vec<u64> = aux[k].positions.iter().map(|x| x.to_bits()).collect();
        let b: Vec<u64> = f.aux.iter().map(|x| x.to_bits()).collect();
        assert_eq!(a, b, "aux {k}");
        let u = ex.command(k as u64, cfg.ts);
        assert_eq!(cmd[k].current().to_bits(), u.to_bits(), "command {k}");
        rig.step(u);
    }
    eprintln!("bit-for-bit test: {:.1} s", t0.elapsed().as_secs_f64());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn killed_recorder_is_recovered_up_to_the_last_chunk() {
    let _serial = one_at_a_time();
    let t0 = Instant::now();
    let dir = temp_dir("crash");
    let out = dir.join("killed.mcap");
    let fixed = dir.join("recovered.mcap");
    let ep = endpoint();
    let mut rec = spawn_recorder("t2", &out, &ep);
    let rig = rig_command(
        "t2",
        &ep,
        &["--realtime", "--excite", "multisine", "--duration", "20s"],
    )
    .args(["--wait-subscribers", "20s"])
    .spawn()
    .expect("spawning flexlab rig");
    // Let the recorder receive for ~2 s (the rig starts once it is subscribed).
    let started = Instant::now();
    while std::fs::metadata(&out).map_or(0, |m| m.len()) < 20_000 {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no data recorded"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_secs(2));
    let kill_ns = unix_ns();
    rec.kill().expect("kill -9 the recorder");
    let _ = rec.wait();
    signal(&rig, "-INT");
    let rig_report = stopped(&wait_output(rig, Duration::from_secs(10), "rig"), "rig");

    // The project's reader takes the file as it is (no summary).
    let raw = read_session(&out).expect("reading the killed recorder's file");
    assert!(!raw.finished);

    let rep = flexlab()
        .args(["recover", "--json"])
        .arg(&out)
        .arg(&fixed)
        .output()
        .expect("flexlab recover");
    let report = ok(&rep, "recover");
    assert_eq!(report["input_had_summary"], false);

    let s = read_session(&fixed).expect("reading the recovered file");
    assert!(s.finished);
    let mut lost_ms = 0.0_f64;
    for topic in SAMPLE_TOPICS {
        let ix = indices(&s, topic);
        assert!(ix.len() > 1500, "{topic}: only {} samples kept", ix.len());
        assert_contiguous(&ix, 0, topic.suffix());
        let last = s.messages_on(topic).last().expect("a message");
        let behind = kill_ns.saturating_sub(last.log_time_ns) as f64 * 1e-6;
        lost_ms = lost_ms.max(behind);
        // One chunk is at most 100 ms of receive time; the writer's tick runs every 10 ms.
        // A rig that stalled (a loaded machine) published nothing meanwhile: its longest
        // lateness is added, so only what the recorder lost counts.
        let stall_ms = rig_report["max_late_us"].as_f64().unwrap_or(0.0) * 1e-3;
        assert!(
            behind <= 120.0 + stall_ms,
            "{topic}: last kept sample received {behind:.1} ms before the kill (rig stalls up \
             to {stall_ms:.1} ms)"
        );
        let ch = report["channels"]
            .as_array()
            .expect("channels")
            .iter()
            .find(|c| c["key"] == topic.key("t2").as_str())
            .expect("channel in the report");
        assert_eq!(ch["messages"], ix.len() as u64);
        assert_eq!(ch["last_index"], *ix.last().expect("an index"));
    }
    // The text report says what was kept and lost.
    let text = flexlab()
        .args(["recover", "--force"])
        .arg(&out)
        .arg(&fixed)
        .output()
        .expect("flexlab recover");
    assert!(text.status.success());
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("lost:"), "{text}");
    eprintln!(
        "crash test: kept {} samples of {} published; newest kept sample received {lost_ms:.1} ms before the kill; {:.1} s\n{text}",
        indices(&s, Topic::ActuatorEncoder).len(),
        rig_report["samples"],
        t0.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A forger beside a genuine `flexlab rig`, on the same zenoh network: one well-formed
/// current sample 100 000 ahead, 20 samples 300 ahead (one beside each genuine one), a burst
/// of 16 in sequence at 2^63. The recorder writes every genuine sample and nothing forged,
/// believes the rig's own stop, counts every forged message, and exits 1 (quarantined);
/// replay of the file frames every sample.
#[test]
fn forged_samples_beside_a_genuine_rig_cost_no_genuine_sample() {
    use zenoh::Wait;
    let _serial = one_at_a_time();
    let dir = temp_dir("forger");
    let out = dir.join("forged.mcap");
    let ep = endpoint();
    let n = 3000u64;
    let rec = flexlab()
        .args([
            "record",
            "--rig-id",
            "t7",
            "--quiet",
            "--json",
            "--until-stop",
        ])
        .args(["--connect", &ep, "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab record");
    let rig = rig_command(
        "t7",
        &ep,
        &[
            "--realtime",
            "--excite",
            "multisine",
            "--samples",
            &n.to_string(),
        ],
    )
    .args(["--wait-recorders", "1", "--wait-subscribers", "20s"])
    .spawn()
    .expect("spawning flexlab rig");
    // The forger: a plain zenoh client on the lab network, watching the rig's samples.
    let forger = flexlab_nodes::ZenohOptions::connect_to(ep.clone())
        .open(flexlab_nodes::Role::Connect)
        .expect("forger session");
    let key = Topic::ActuatorCurrent.key("t7");
    let (f2, k2) = (forger.clone(), key.clone());
    let sent = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let s2 = sent.clone();
    let _watch = forger
        .declare_subscriber(key.clone())
        .callback(move |s| {
            let Ok(m) = MotorCurrent::decode(&*s.payload().to_bytes()) else {
                return;
            };
            let k = m.index;
            let forged: Vec<u64> = match k {
                500 => vec![k + 100_000],
                1000..=1019 => vec![k + 300],
                1500 => (0..16).map(|j| (1u64 << 63) + j).collect(),
                _ => Vec::new(),
            };
            for i in forged {
                let msg = MotorCurrent::new(i, i.saturating_mul(1_000_000), 9.0);
                if f2.put(&k2, msg.encode_to_vec()).wait().is_ok() {
                    s2.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                }
            }
        })
        .wait()
        .expect("forger subscriber");
    let rig_out = wait_output(rig, Duration::from_secs(30), "rig");
    let rec_out = wait_output(rec, Duration::from_secs(30), "recorder");
    let _ = forger.close().wait();
    let sent = sent.load(std::sync::atomic::Ordering::SeqCst);
    assert_eq!(sent, 1 + 20 + 16, "the forger ran");
    assert_eq!(
        rig_out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&rig_out.stderr)
    );
    let err = String::from_utf8_lossy(&rec_out.stderr);
    assert_eq!(rec_out.status.code(), Some(1), "quarantined: exit 1\n{err}");
    let report: serde_json::Value = serde_json::from_slice(&rec_out.stdout).expect("JSON");
    let s = read_session(&out).expect("reading the session");
    for topic in SAMPLE_TOPICS {
        assert_contiguous(&indices(&s, topic), 0, topic.suffix());
        assert_eq!(indices(&s, topic).len() as u64, n, "{topic}");
    }
    assert!(
        s.decode_all::<MotorCurrent>()
            .expect("current")
            .iter()
            .all(|m| m.current() != 9.0),
        "a forged value was written"
    );
    let text = report.to_string();
    assert!(text.contains("index-ahead"), "{report}");
    let q = s
        .metadata("flexlab.quarantine")
        .expect("flexlab.quarantine");
    assert_eq!(q[&format!("{key} index-ahead")], sent.to_string(), "{q:?}");
    // Replay frames every genuine sample, nothing else.
    let rep = flexlab()
        .args(["replay", "--quiet", "--json"])
        .arg(&out)
        .output()
        .expect("flexlab replay");
    let r: serde_json::Value = serde_json::from_slice(&rep.stdout).unwrap_or_else(|e| {
        panic!(
            "replay JSON ({e}): {}",
            String::from_utf8_lossy(&rep.stderr)
        )
    });
    let text = r.to_string();
    for want in [
        format!("\"frames\":{n}"),
        "\"late\":0".into(),
        "\"incomplete\":0".into(),
        "\"gaps\":[]".into(),
    ] {
        assert!(text.contains(&want), "{want}: {r}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recorder that joined and left mid-run (killed) makes the rig's normal end exit 1,
/// naming it: the rig does not claim a complete recording it cannot vouch for.
#[test]
fn a_recorder_that_left_mid_run_makes_the_rig_exit_1() {
    let _serial = one_at_a_time();
    let dir = temp_dir("left");
    let out = dir.join("left.mcap");
    let ep = endpoint();
    let mut rec = spawn_recorder("t6", &out, &ep);
    let rig = rig_command("t6", &ep, &["--realtime", "--duration", "3s"])
        .args(["--wait-recorders", "1", "--wait-subscribers", "20s"])
        .spawn()
        .expect("spawning flexlab rig");
    let started = Instant::now();
    while std::fs::metadata(&out).map_or(0, |m| m.len()) < 5_000 {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no data recorded"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    rec.kill().expect("kill -9 the recorder");
    let _ = rec.wait();
    let done = wait_output(rig, Duration::from_secs(30), "rig");
    let err = String::from_utf8_lossy(&done.stderr);
    assert_eq!(done.status.code(), Some(1), "{err}");
    assert!(
        err.contains("left during the run before confirming its end"),
        "{err}"
    );
    let report: serde_json::Value = serde_json::from_slice(&done.stdout).expect("JSON");
    assert_eq!(
        report["departed_recorders"].as_array().map(Vec::len),
        Some(1),
        "{report}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn restarted_rig_gap_is_reported_exactly() {
    let _serial = one_at_a_time();
    let t0 = Instant::now();
    let dir = temp_dir("restart");
    let out = dir.join("restart.mcap");
    let ep = endpoint();
    let rec = spawn_recorder("t3", &out, &ep);
    let mut first = rig_command(
        "t3",
        &ep,
        &["--realtime", "--excite", "multisine", "--duration", "20s"],
    )
    .args(["--wait-subscribers", "20s"])
    .spawn()
    .expect("spawning flexlab rig");
    let started = Instant::now();
    while std::fs::metadata(&out).map_or(0, |m| m.len()) < 20_000 {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no data recorded"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(1500));
    first.kill().expect("kill -9 the rig");
    let _ = first.wait();
    std::thread::sleep(Duration::from_millis(200));
    // The restarted rig does not wait for the recorder: what it sends before the recorder
    // has reconnected is lost, and must be reported as exactly that range.
    let second = rig_command(
        "t3",
        &ep,
        &["--realtime", "--excite", "multisine", "--samples", "2000"],
    )
    .spawn()
    .expect("spawning the second rig");
    let second = ok(&wait_output(second, Duration::from_secs(15), "rig"), "rig");
    std::thread::sleep(Duration::from_millis(300));
    signal(&rec, "-INT");
    // Samples were lost (the restarted rig's first ones): the report says it (stopped by
    // SIGINT: exit status 130, with the warning).
    let rec_out = wait_output(rec, Duration::from_secs(10), "recorder");
    assert!(String::from_utf8_lossy(&rec_out.stderr).contains("samples missing"));
    assert_eq!(
        rec_out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&rec_out.stderr)
    );
    let rec_report: serde_json::Value =
        serde_json::from_slice(&rec_out.stdout).expect("the recorder's JSON report");
    assert!(
        rec_report["lost"].as_u64().is_some_and(|n| n > 0),
        "{rec_report}"
    );

    let s = read_session(&out).expect("reading the session");
    assert!(s.finished);
    let gaps = s.gaps().expect("gap metadata").expect("a gap report");
    let channels = rec_report["summary"]["channels"]
        .as_array()
        .expect("channels");
    for topic in SAMPLE_TOPICS {
        let key = topic.key("t3");
        let ix = indices(&s, topic);
        // Split where the numbering went back.
        let cut = ix
            .windows(2)
            .position(|w| w[1] <= w[0])
            .map(|p| p + 1)
            .expect("the restart in the file");
        let (a, b) = ix.split_at(cut);
        assert_contiguous(a, 0, &format!("{key} before the restart"));
        let k = b[0];
        assert_contiguous(b, k, &format!("{key} after the restart"));
        assert_eq!(
            *b.last().expect("last"),
            1999,
            "{key}: the second rig's last sample"
        );
        assert!(
            k > 0,
            "{key}: the recorder saw the second rig from its first sample"
        );

        let g = &gaps[&key];
        assert_eq!(g.restarts, 1, "{key}");
        assert_eq!(g.segments.len(), 2, "{key}");
        assert!(g.segments[0].missing.is_empty(), "{key}");
        assert_eq!(g.segments[0].last_index, *a.last().expect("last"), "{key}");
        assert_eq!(
            g.segments[1].missing,
            vec![IndexRange {
                first: 0,
                last: k - 1
            }],
            "{key}: the missing range"
        );
        assert_eq!(g.missing, k, "{key}");
        // The recorder printed the same report.
        let c = channels
            .iter()
            .find(|c| c["key"] == key.as_str())
            .expect("channel");
        assert_eq!(
            c["gaps"]["segments"][1]["missing"][0]["last"],
            k - 1,
            "{key}"
        );
    }
    eprintln!(
        "restart test: second rig's first recorded sample {} (rig's own estimate of unmatched: {}); {:.1} s",
        indices(&s, Topic::ActuatorEncoder)
            .windows(2)
            .find(|w| w[1] <= w[0])
            .map_or(0, |w| w[1]),
        second["unmatched"],
        t0.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `flexlab record --until-stop` (with `recorder_args`) of rig `rig_id` while `flexlab rig`
/// (with `rig_args`) runs to its end: both must succeed, the recorder stopping by itself.
fn record_until_stop(rig_id: &str, out: &Path, recorder_args: &[&str], rig_args: &[&str]) {
    let ep = endpoint();
    let rec = flexlab()
        .args(["record", "--rig-id", rig_id, "--quiet", "--until-stop"])
        .args(recorder_args)
        .args(["--connect", &ep, "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("recorder");
    let rig = rig_command(rig_id, &ep, rig_args).output().expect("rig");
    ok(&rig, "flexlab rig");
    // The recorder ends by itself (no signal, no --duration).
    let rec = wait_output(rec, Duration::from_secs(30), "flexlab record --until-stop");
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
}

#[test]
fn until_stop_ends_the_recording_with_the_rig_and_keeps_every_sample() {
    let _serial = one_at_a_time();
    let dir = temp_dir("until-stop");
    let out = dir.join("s.mcap");
    record_until_stop(
        "us1",
        &out,
        &["--zstd-level", "-3", "--chunk-span", "250ms"],
        &[
            "--realtime",
            "--samples",
            "1500",
            "--excite",
            "multisine",
            "--wait-subscribers",
            "30s",
        ],
    );
    let s = read_session(&out).expect("recorded session");
    for t in SAMPLE_TOPICS {
        let ix = indices(&s, t);
        assert_eq!(ix.len(), 1500, "{t:?}");
        assert_contiguous(&ix, 0, &format!("{t:?}"));
    }
    // The writer settings asked for are the ones used, and the file says so.
    let recorder = s.recorder().expect("recorder metadata");
    assert_eq!(recorder["compression_level"], "-3", "{recorder:?}");
    assert_eq!(recorder["chunk_max_span_ns"], "250000000", "{recorder:?}");
    // Out of range: a usage error, nothing written.
    let bad = flexlab()
        .args(["record", "--zstd-level", "23", "--out"])
        .arg(dir.join("never.mcap"))
        .output()
        .expect("flexlab record");
    assert_eq!(bad.status.code(), Some(2));
    assert!(!dir.join("never.mcap").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recording of a rig run with the chain detached (an actuator experiment set up by
/// hand): the rig's `start` event says so, and replay does not judge the chain estimates
/// (the masses stand still while the observer models them attached, errors of 100s of %).
#[test]
fn a_detached_chain_recorded_by_hand_is_not_judged_by_replay() {
    let _serial = one_at_a_time();
    let dir = temp_dir("detached");
    let out = dir.join("d.mcap");
    record_until_stop(
        "dt1",
        &out,
        &[],
        &[
            "--fast",
            "--detached",
            "--samples",
            "2000",
            "--excite",
            "multisine",
            "--wait-subscribers",
            "30s",
        ],
    );
    // The truth the claim rests on: the auxiliary encoders never move.
    let s = read_session(&out).expect("recorded session");
    let aux: Vec<AuxEncoders> = s.decode_all().expect("aux encoders");
    assert_eq!(aux.len(), 2000);
    assert!(aux.iter().all(|a| a.positions.iter().all(|&x| x == 0.0)));
    let replay = flexlab()
        .args(["replay", "--quiet", "--json", "--out"])
        .arg(dir.join("replay"))
        .arg(&out)
        .output()
        .expect("flexlab replay");
    let v = ok(&replay, "flexlab replay");
    let report = &v[0]["report"];
    assert_eq!(report["chain_detached"], true, "{report}");
    assert_eq!(report["summary"]["frames"], 2000, "{report}");
    let masses = report["summary"]["masses"].as_array().expect("masses");
    assert_eq!(masses.len(), 3);
    assert!(masses.iter().all(|m| m["samples"] == 0), "{report}");
    let warned = report["warnings"]
        .as_array()
        .expect("warnings")
        .iter()
        .any(|w| w.as_str().is_some_and(|w| w.contains("chain was detached")));
    assert!(warned, "{report}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A rig killed with `kill -9` mid-run: the recorder notices (the rig's liveliness token
/// goes with its link), ends `--until-stop` by itself with exit status 3 and a report that
/// says so, and the file holds every sample received, contiguous from 0.
#[test]
fn a_rig_killed_mid_run_ends_the_recording_with_status_3() {
    let _serial = one_at_a_time();
    let dir = temp_dir("killed-rig");
    let out = dir.join("s.mcap");
    let ep = endpoint();
    let rec = flexlab()
        .args(["record", "--rig-id", "kr1", "--json", "--until-stop"])
        .args(["--connect", &ep, "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("recorder");
    let mut rig = rig_command(
        "kr1",
        &ep,
        &[
            "--realtime",
            "--duration",
            "60s",
            "--excite",
            "multisine",
            "--wait-subscribers",
            "30s",
        ],
    )
    .spawn()
    .expect("rig");
    // Let it run for a while (its first samples wait for the recorder), then kill it.
    std::thread::sleep(Duration::from_secs(4));
    signal(&rig, "-KILL");
    let _ = rig.wait();
    let t_kill = Instant::now();
    let rec = wait_output(rec, Duration::from_secs(30), "flexlab record --until-stop");
    let stderr = String::from_utf8_lossy(&rec.stderr);
    assert_eq!(rec.status.code(), Some(3), "{stderr}");
    assert!(stderr.contains("vanished"), "{stderr}");
    // The rig's start announced 60 s at 1 kHz: what never came is bounded by that plan.
    assert!(
        stderr.contains("its start planned samples to 59999: up to"),
        "{stderr}"
    );
    // Noticed from the link, not from a time-out of its own.
    assert!(t_kill.elapsed() < Duration::from_secs(20));
    let s = read_session(&out).expect("the recorded session is readable");
    let ix = indices(&s, Topic::ActuatorEncoder);
    assert!(ix.len() > 500, "{} samples recorded", ix.len());
    assert_contiguous(&ix, 0, "encoder");

    // No rig at all: the recorder gives up after --wait-rig naming the rig and the
    // endpoint, exit 2.
    let none = flexlab()
        .args([
            "record",
            "--rig-id",
            "nobody",
            "--wait-rig",
            "2s",
            "--until-stop",
        ])
        .args(["--connect", &endpoint(), "--out"])
        .arg(dir.join("none.mcap"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("recorder");
    let none = wait_output(
        none,
        Duration::from_secs(30),
        "flexlab record without a rig",
    );
    let stderr = String::from_utf8_lossy(&none.stderr);
    assert_eq!(none.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("nobody"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recorder that stops answering before the rig's last sample (here: `SIGSTOP`, as a
/// machine frozen by swapping would): the rig waits `--drain-timeout` for it, names it, and
/// exits 1, because it cannot know that the tail arrived. Resumed, the recorder accounts for
/// what it got: all of it, or a tail it names as lost (exit 3).
#[test]
fn a_recorder_that_does_not_confirm_the_tail_makes_the_rig_exit_1() {
    let _serial = one_at_a_time();
    let dir = temp_dir("undrained");
    let out = dir.join("s.mcap");
    let ep = endpoint();
    let rec = flexlab()
        .args(["record", "--rig-id", "ud1", "--json", "--until-stop"])
        .args(["--connect", &ep, "--out"])
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("recorder");
    let rig = rig_command(
        "ud1",
        &ep,
        &[
            "--realtime",
            "--duration",
            "3s",
            "--excite",
            "multisine",
            "--wait-recorders",
            "1",
            "--wait-subscribers",
            "30s",
            "--drain-timeout",
            "2s",
        ],
    )
    .spawn()
    .expect("rig");
    // Freeze the recorder 0.3 s before the rig's last sample, so that what it has not read
    // (≈ 1 200 messages, 70 kB) waits in the sockets and does not block the rig. The rig's
    // start is seen in the recorder's file: its first chunk (100 ms of samples).
    let started = Instant::now();
    let size = || std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    while size() == 0 && started.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let empty = size();
    while size() <= empty && started.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let running = Instant::now();
    std::thread::sleep(Duration::from_millis(2600));
    signal(&rec, "-STOP");
    let rig_out = wait_output(rig, Duration::from_secs(90), "flexlab rig");
    let rig_stderr = String::from_utf8_lossy(&rig_out.stderr).to_string();
    signal(&rec, "-CONT");
    assert_eq!(rig_out.status.code(), Some(1), "{rig_stderr}");
    assert!(
        rig_stderr.contains("did not confirm sample 2999"),
        "{rig_stderr}"
    );
    let rig_report: serde_json::Value =
        serde_json::from_slice(&rig_out.stdout).expect("rig --json report");
    assert_eq!(rig_report["undrained"].as_array().map(Vec::len), Some(1));
    // Bounded: the frozen reader can hold the rig's publisher back for at most zenoh's
    // `wait_before_close` (60 s), then the drain timeout; no wait of its own beyond them.
    assert!(
        running.elapsed() < Duration::from_secs(75),
        "the rig ended {:.1} s after it started:\n{rig_report}\n{rig_stderr}",
        running.elapsed().as_secs_f64()
    );
    let rec = wait_output(rec, Duration::from_secs(30), "flexlab record --until-stop");
    let stderr = String::from_utf8_lossy(&rec.stderr);
    let s = read_session(&out).expect("the recorded session is readable");
    let ix = indices(&s, Topic::ActuatorEncoder);
    assert_contiguous(&ix, 0, "encoder");
    // Resumed, the recorder either still gets the whole run (the tail waited in the
    // sockets) and ends normally, or the rig closed with the tail unsent: then it says so,
    // exit 3, and its file ends exactly at the sample it names. Never a short file with 0.
    match rec.status.code() {
        Some(0) => assert_eq!(ix.len(), 3000, "exit 0 with a short file:\n{stderr}"),
        Some(3) => {
            let last = ix.last().copied().unwrap_or(0);
            assert!(
                stderr.contains(&format!("vanished after sample {last} ")),
                "the recorder's last sample is {last}:\n{stderr}"
            );
        }
        other => panic!("recorder exit {other:?}:\n{stderr}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}
