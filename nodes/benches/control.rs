//! Online control in real time over loopback zenoh (prints figures; no timed assertion).
//!
//! ```sh
//! cargo bench -p flexlab-nodes --bench control                  # 10 minutes
//! cargo bench -p flexlab-nodes --bench control -- --seconds 60  # quick
//! ```
//!
//! Two child processes (this binary re-executed): the rig node paced in real time at the
//! `lab` rig's 1 kHz (`Pace::Realtime`, absolute deadlines), and the controller
//! (`run_lab` as a controller: actuator keys only, the sensorless LQR designed from the rig's
//! configuration, the default 5 ms watchdog, no log). The rig stamps every command on
//! arrival (in zenoh's callback) against the instant it published that command's sample.
//!
//! `--rt-priority P` runs both children under `SCHED_FIFO` at priority `P` (needs the
//! privilege; what a lab PC running the loop would do); `--watchdog-ms` sets the
//! controller's watchdog (default 5 ms); `--busy-poll` makes the controller poll its queue
//! instead of sleeping on it (`flexlab control --busy-poll`).
//!
//! First, a machine baseline: 10 s of a bare 1 kHz sleep loop in this process, nothing
//! else running — the deadlines the machine itself misses. Then, reported: missed
//! deadlines — commands that arrived after the next sample's start, or never (target 0) —
//! and the rig's own overruns (a sample started more than a period late); latency p50 /
//! p99 / p99.9 / max from the rig publishing a sample to the command for that sample
//! arriving at the rig (target p99 ≤ 200 µs); the controller's stop reason.

mod common;
use common::timer_baseline;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::lab::NoSink;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_lab, LabOptions};
use flexlab_nodes::{run_rig_node, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use zenoh::Wait;

const RIG_ID: &str = "bench";

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--child") {
        let role = args[i + 1].as_str();
        let endpoint = args[i + 2].clone();
        let samples: u64 = args[i + 3].parse().expect("samples");
        let watchdog_ns: u64 = args[i + 4].parse().expect("watchdog");
        let priority: i32 = args[i + 5].parse().expect("priority");
        let busy_poll = args.get(i + 6).is_some_and(|a| a == "busy-poll");
        if priority > 0 {
            // Before zenoh starts its threads, so they inherit the policy.
            realtime_priority(priority);
        }
        match role {
            "rig" => child_rig(&endpoint, samples),
            "control" => child_control(&endpoint, samples, watchdog_ns, busy_poll),
            other => panic!("unknown child role {other}"),
        }
        return;
    }
    let seconds = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse::<f64>().expect("--seconds takes a number"))
        .unwrap_or(600.0);
    let watchdog_ms = args
        .iter()
        .position(|a| a == "--watchdog-ms")
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse::<f64>().expect("--watchdog-ms takes a number"))
        .unwrap_or(5.0);
    let watchdog_ns = (watchdog_ms * 1e6).round() as u64;
    let priority = args
        .iter()
        .position(|a| a == "--rt-priority")
        .and_then(|i| args.get(i + 1))
        .map(|v| {
            v.parse::<i32>()
                .expect("--rt-priority takes an integer 1..99")
        })
        .unwrap_or(0);
    let busy_poll = args.iter().any(|a| a == "--busy-poll");
    let cfg = RigConfig::lab();
    let samples = (seconds / cfg.ts).round() as u64;
    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    println!(
        "online control over loopback zenoh: rig --realtime at {:.0} Hz and the controller as \
         separate processes, {seconds} s ({samples} samples), watchdog {watchdog_ms} ms, {}, \
         controller {}, {} cores",
        1.0 / cfg.ts,
        if priority > 0 {
            format!("SCHED_FIFO priority {priority}")
        } else {
            "normal scheduling".to_string()
        },
        if busy_poll {
            "busy-polling its queue"
        } else {
            "sleeping on its queue"
        },
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let spawn = |role: &str| {
        Command::new(std::env::current_exe().expect("current exe"))
            .args([
                "--child",
                role,
                &ep,
                &samples.to_string(),
                &watchdog_ns.to_string(),
                &priority.to_string(),
                if busy_poll { "busy-poll" } else { "sleep" },
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawning a child")
    };
    timer_baseline(cfg.ts, 10.0);
    let t0 = Instant::now();
    let mut control = spawn("control");
    let mut rig = spawn("rig");
    let line = |child: &mut std::process::Child, tag: &str| -> String {
        let out = child.stdout.take().expect("stdout");
        let mut found = String::new();
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            if let Some(rest) = l.strip_prefix(tag) {
                found = rest.trim().to_string();
            }
        }
        found
    };
    let rig_line = line(&mut rig, "RIG");
    let control_line = line(&mut control, "CONTROL");
    let _ = rig.wait();
    let _ = control.wait();
    let r: serde_json::Value = serde_json::from_str(&rig_line).unwrap_or_default();
    let c: serde_json::Value = serde_json::from_str(&control_line).unwrap_or_default();
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    println!(
        "  wall time                      {:>10.1} s",
        t0.elapsed().as_secs_f64()
    );
    println!("  samples published              {:>10}", r["samples"]);
    println!(
        "  commands received by the rig   {:>10}",
        r["commands_received"]
    );
    println!(
        "  missed deadlines               {:>10}   (target 0: a command after the next sample's start, or none)",
        r["missed_deadlines"]
    );
    println!(
        "  rig overruns                   {:>10}   (a sample started > 1 period late; max late {:.0} µs)",
        r["overruns"],
        f(&r["max_late_us"])
    );
    println!(
        "  latency sample → command at the rig: p50 {:.1} µs, p99 {:.1} µs (target ≤ 200), \
         p99.9 {:.1} µs, max {:.1} µs",
        f(&r["p50_us"]),
        f(&r["p99_us"]),
        f(&r["p999_us"]),
        f(&r["max_us"])
    );
    println!(
        "  controller: {} ({} samples stepped, {} dropped)",
        c["stop"].as_str().unwrap_or("?"),
        c["steps"],
        c["dropped"]
    );
}

/// SCHED_FIFO at `priority` for this process (and the threads it starts from now on).
fn realtime_priority(priority: i32) {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads the struct it is given; pid 0 is this process.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        eprintln!(
            "warning: SCHED_FIFO {priority} refused ({}); running with normal scheduling",
            std::io::Error::last_os_error()
        );
    }
}

fn child_rig(endpoint: &str, samples: u64) {
    let session = ZenohOptions::listen_on(endpoint)
        .open(Role::Listen)
        .expect("rig session");
    let mut opts = RigNodeOptions::new(RIG_ID);
    opts.pace = Pace::Realtime;
    opts.samples = Some(samples);
    opts.wait_subscribers = Some(Duration::from_secs(60));
    opts.linger = Duration::from_millis(200);
    let stop = AtomicBool::new(false);
    let r = run_rig_node(&session, &RigConfig::lab(), &opts, &stop).expect("rig node");
    let l = &r.latency;
    let v = serde_json::json!({
        "samples": r.samples,
        "commands_received": r.commands_received,
        "missed_deadlines": l.missed_deadlines,
        "overruns": r.overruns,
        "max_late_us": r.max_late_us,
        "p50_us": l.p50_us,
        "p99_us": l.p99_us,
        "p999_us": l.p999_us,
        "max_us": l.max_us,
    });
    println!("RIG {v}");
    let _ = session.close().wait();
}

fn child_control(endpoint: &str, samples: u64, watchdog_ns: u64, busy_poll: bool) {
    let session = ZenohOptions::connect_to(endpoint)
        .open(Role::Connect)
        .expect("controller session");
    let cfg = RigConfig::lab();
    let design = Design::new(PipelineParams::from_truth(&cfg)).expect("design");
    let pipeline = design.pipeline(LawKind::Lqr, cfg.target).expect("pipeline");
    let mut opts = LabOptions::controller(RIG_ID, "lqr");
    opts.samples = Some(samples);
    opts.limits.watchdog_ns = watchdog_ns;
    opts.busy_poll = busy_poll;
    opts.wait_rig = Duration::from_secs(60);
    let stop = AtomicBool::new(false);
    let t0 = Instant::now();
    let r = run_lab(&session, &opts, pipeline, &mut NoSink, &stop, move || {
        t0.elapsed().as_nanos() as u64
    })
    .expect("control loop");
    let v = serde_json::json!({
        "stop": r.stop.to_string(),
        "steps": r.samples,
        "dropped": r.dropped,
    });
    println!("CONTROL {v}");
    std::thread::sleep(Duration::from_millis(100));
    let _ = session.close().wait();
}
