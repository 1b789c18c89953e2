//! `flexlab bridge udp` between a simulated real-time target and `flexlab control` +
//! `flexlab record`, as separate processes over loopback zenoh and UDP.
//!
//! The target is a thread running the simulated `lab` rig (`flexlab-rig`) at 1 kHz on the
//! wall clock: each period it sends one sample datagram (the default layout, little-endian
//! doubles) and applies the newest command datagram it got back. It drops some datagrams
//! and swaps others (every 250 indexes: index 100 never sent, 200 sent after 201); the
//! bridge starts once the recorder and the controller are present (`--wait-for`), counts
//! the skipped, late and lost datagrams exactly, the recorder counts the same indexes
//! missing, the controller completes, and the recorded session replays.

mod common;
use common::*;

use std::net::UdpSocket;
use std::process::{Child, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::bridge::layout::{Layout, SampleDatagram};
use flexlab_recorder::read_session;
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::Topic;

fn spawn(args: &[&str]) -> Child {
    flexlab()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning flexlab")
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

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// What the simulated target saw.
struct TargetLog {
    commands: Vec<(u64, f64)>,
    sent: u64,
}

/// The simulated target: sample datagrams to `bridge` at 1 kHz from index 0, commands
/// applied as they come back, until `stop` (or 60 s).
fn run_target(socket: UdpSocket, bridge: std::net::SocketAddr, stop: Arc<AtomicBool>) -> TargetLog {
    let cfg = RigConfig::lab();
    let layout = Layout::simulink_doubles(cfg.chain.len());
    let mut rig = Rig::new(&cfg, RigOptions::default()).expect("the lab rig");
    socket.set_nonblocking(true).unwrap();
    let mut log = TargetLog {
        commands: Vec::new(),
        sent: 0,
    };
    let mut held = 0.0;
    let mut held_swapped: Option<Vec<u8>> = None;
    let mut buf = [0u8; 64];
    let t0 = Instant::now();
    let period = Duration::from_millis(1);
    let mut k: u64 = 0;
    while !stop.load(Ordering::Relaxed) && t0.elapsed() < Duration::from_secs(60) {
        let f = rig.frame();
        let bytes = layout.encode_sample(&SampleDatagram {
            index: k,
            current: f.actuator.current,
            position: f.actuator.position,
            velocity: f.actuator.velocity,
            aux: f.aux.clone(),
        });
        match k % 250 {
            100 => {}                          // lost
            200 => held_swapped = Some(bytes), // sent after the next one
            _ => {
                socket.send_to(&bytes, bridge).ok();
                log.sent += 1;
                if let Some(b) = held_swapped.take() {
                    socket.send_to(&b, bridge).ok();
                    log.sent += 1;
                }
            }
        }
        // Until the next period: take the commands, the newest one applies.
        let due = t0 + period * (k as u32 + 1);
        loop {
            while let Ok(n) = socket.recv(&mut buf) {
                if let Some((index, current)) = layout.decode_command(&buf[..n]) {
                    log.commands.push((index, current));
                    if index <= k + 1 {
                        held = current;
                    }
                }
            }
            let now = Instant::now();
            if now >= due {
                break;
            }
            std::thread::sleep((due - now).min(Duration::from_micros(100)));
        }
        rig.step(held);
        k += 1;
    }
    log
}

#[test]
fn a_udp_target_through_the_bridge_is_controlled_and_recorded() {
    let dir = temp_dir("udp");
    let ep = endpoint();
    let target_socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let target_addr = target_socket.local_addr().unwrap();
    let bridge_addr = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let rec_path = dir.join("rec.mcap");
    let ctl_path = dir.join("ctl.mcap");
    let (rec_s, ctl_s) = (
        rec_path.display().to_string(),
        ctl_path.display().to_string(),
    );
    let (bridge_s, target_s) = (bridge_addr.to_string(), target_addr.to_string());

    let bridge = spawn(&[
        "bridge",
        "udp",
        "--preset",
        "lab",
        "--rig-id",
        "ub",
        "--listen",
        &ep,
        "--listen-udp",
        &bridge_s,
        "--target-addr",
        &target_s,
        "--samples",
        "2000",
        "--wait-for",
        "recorder,controller",
        "--wait-subscribers",
        "60s",
        "--json",
    ]);
    let recorder = spawn(&[
        "record",
        "--rig-id",
        "ub",
        "--connect",
        &ep,
        "--out",
        &rec_s,
        "--force",
        "--until-stop",
        "--json",
    ]);
    let control = spawn(&[
        "control",
        "--rig-id",
        "ub",
        "--connect",
        &ep,
        "--duration",
        "1.5s",
        "--watchdog",
        "500ms",
        "--record",
        &ctl_s,
        "--json",
    ]);
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let target = std::thread::spawn(move || run_target(target_socket, bridge_addr, s2));

    let bridge = wait_output(bridge, Duration::from_secs(60), "flexlab bridge udp");
    stop.store(true, Ordering::Relaxed);
    let control = wait_output(control, Duration::from_secs(30), "flexlab control");
    let recorder = wait_output(recorder, Duration::from_secs(30), "flexlab record");
    let log = target.join().unwrap();

    let b = json(&bridge, "bridge");
    let d = &b["datagrams"];
    let (first, last) = (
        b["first_index"].as_u64().expect("a first index"),
        b["last_index"].as_u64().expect("a last index"),
    );
    let between = |r: u64, upto: u64| ((first + 1)..upto).filter(|i| i % 250 == r).count() as u64;
    let skipped = between(100, last) + between(200, last);
    // A swapped datagram is late only when the bridge read on past its successor.
    let injected_late = ((first + 1)..last)
        .filter(|i| i % 250 == 200 && i + 1 < last)
        .count() as u64;
    assert_eq!(b["end"], "completed", "{}", stderr(&bridge));
    assert_eq!(d["published"], 2000, "{b}");
    // The injected losses, exactly; a machine too loaded to read its socket in time loses
    // datagrams of its own (the kernel drops them): those are counted too, each one in a
    // gap of the report, and the accounts still balance.
    let gaps: Vec<(u64, u64)> = serde_json::from_value(b["gaps"].clone()).expect("gaps");
    let in_gaps: u64 = gaps.iter().map(|(a, z)| z - a + 1).sum();
    let extra = d["skipped"].as_u64().expect("skipped") - skipped;
    assert_eq!(in_gaps, skipped + extra, "{b}");
    // (Without losses of its own, exactly the injected swaps whose successor was read.)
    let late = d["late"].as_u64().expect("late");
    if extra == 0 {
        assert_eq!(late, injected_late, "{b}");
    }
    assert_eq!(d["lost"].as_u64(), Some(skipped + extra - late), "{b}");
    let skipped = skipped + extra;
    assert!(skipped >= 14, "the run covers the injections: {b}");
    // A run that starts at a swapped pair's second datagram (index 201 mod 250) receives the
    // first one after it: older than the first accepted index, never published, refused
    // as behind.
    assert_eq!(d["duplicates"], 0, "{b}");
    assert_eq!(
        d["behind"].as_u64(),
        Some(u64::from(first % 250 == 201)),
        "{b}"
    );
    assert_eq!(d["wrong_length"], 0);
    assert_eq!(d["non_finite"], 0);
    assert!(
        d["before_start"].as_u64().unwrap() > 0,
        "the handshake came first"
    );
    assert_eq!(bridge.status.code(), Some(1), "datagrams were lost: exit 1");

    // The controller completed its 1.5 s against the target. Every command it sent (its
    // steps and its final zero) reached the bridge and is accounted for once: applied and
    // sent on, or refused by reason (on a loaded machine a controller that falls more than
    // the watchdog's 20 samples behind has its commands refused as past, and the watchdog
    // zeroes the target meanwhile); every command datagram reached the target.
    let c = json(&control, "control");
    assert_eq!(control.status.code(), Some(0), "{c}\n{}", stderr(&control));
    let bc = &b["commands"];
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    // Every command, the final zero included — but for those still in flight when the
    // bridge ended its run (a controller a loaded machine holds back).
    assert!(n(&bc["received"]) <= n(&c["steps"]) + 1, "{b}\n{c}");
    if n(&bc["stale"]) + n(&bc["rejected"]) == 0 {
        assert_eq!(n(&bc["received"]), n(&c["steps"]) + 1, "{b}\n{c}");
    }
    assert_eq!(
        n(&bc["applied"])
            + n(&bc["stale"])
            + n(&bc["duplicate"])
            + n(&bc["conflicting"])
            + n(&bc["rejected"])
            + n(&bc["before_start"]),
        n(&bc["received"]),
        "{b}"
    );
    let applied = n(&bc["applied"]);
    assert!(applied > 0, "{b}");
    assert_eq!(log.commands.len() as u64, n(&b["command_datagrams"]), "{b}");
    let nonzero = log.commands.iter().filter(|c| c.1 != 0.0).count() as u64;
    assert!(
        nonzero > 0 && nonzero <= applied,
        "{nonzero} non-zero commands, {b}"
    );
    assert_eq!(
        log.commands.last().map(|c| c.1),
        Some(0.0),
        "the final zero"
    );
    assert!(log.sent > 2000);

    // The recorder counted the skipped indexes as missing; the session replays.
    assert_eq!(recorder.status.code(), Some(1), "{}", stderr(&recorder));
    let file = read_session(&rec_path).unwrap();
    let idx: Vec<u64> = file
        .messages_on(Topic::ActuatorCurrent)
        .map(|m| m.index)
        .collect();
    assert_eq!(
        idx.len(),
        2000,
        "bridge {first}..={last}, recorded {:?}..={:?}: {} {}; bridge drained {} undrained {}",
        idx.first(),
        idx.last(),
        stderr(&recorder),
        String::from_utf8_lossy(&recorder.stdout),
        b["drained"],
        b["undrained"]
    );
    assert_eq!((idx[0], idx[1999]), (first, last));
    assert_eq!(last - first + 1 - 2000, skipped);
    let recorded = file.messages_on(Topic::CommandCurrent).count() as u64;
    assert!(
        recorded >= applied,
        "{recorded} commands recorded, {applied} applied: {}",
        stderr(&recorder)
    );
    let replay = flexlab()
        .args(["replay", &rec_s, "--quiet"])
        .output()
        .unwrap();
    assert_eq!(replay.status.code(), Some(0), "{}", stderr(&replay));
    let replay = flexlab()
        .args(["replay", &ctl_s, "--quiet"])
        .output()
        .unwrap();
    assert_eq!(replay.status.code(), Some(0), "{}", stderr(&replay));
}

#[test]
fn bad_layout_files_fail_before_anything_waits() {
    let dir = temp_dir("layout");
    let layout = dir.join("bad.toml");
    std::fs::write(
        &layout,
        "endian = \"little\"\nsample = []\ncommand = []\nwhatever = 1\n",
    )
    .unwrap();
    let out = flexlab()
        .args(["bridge", "udp", "--layout", &layout.display().to_string()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("bad.toml"), "{}", stderr(&out));
    // The default layout prints and reads back.
    let out = flexlab()
        .args(["bridge", "udp", "--print-layout"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    let cfg = RigConfig::lab();
    Layout::from_toml(&text, "printed", cfg.chain.len(), cfg.current_limit).unwrap();
}
