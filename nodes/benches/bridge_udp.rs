//! The UDP bridge's round trip at 1 kHz on loopback (prints figures; no timed assertion).
//!
//! ```sh
//! cargo bench -p flexlab-nodes --bench bridge_udp                  # 10 s
//! cargo bench -p flexlab-nodes --bench bridge_udp -- --seconds 60
//! ```
//!
//! In one process, three threads: a simulated target (the `lab` rig of `flexlab-rig`)
//! sending one sample datagram per period to absolute 1 kHz deadlines and applying the
//! command datagrams it gets back; the bridge (`run_udp_bridge`, default layout) on its own
//! zenoh session; the controller (`run_lab` as a controller, the sensorless LQR designed
//! from the rig's truth, 5 ms watchdog) on another session, connected over loopback TCP. Reported: the
//! round trip the target sees, from sending sample k's datagram to receiving the command
//! datagram for k (datagram in → keys out → controller → command key → datagram back);
//! the part of it inside the bridge (sample datagram received → command datagram sent);
//! commands that came after the next period or never. First, the machine baseline of the
//! control benchmark: a bare 1 kHz sleep loop's lateness.

mod common;
use common::timer_baseline;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::bridge::layout::{Layout, SampleDatagram};
use flexlab_nodes::bridge::udp::{run_udp_bridge, UdpBridgeOptions};
use flexlab_nodes::lab::NoSink;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_lab, LabOptions};
use flexlab_nodes::{Participant, Role, ZenohOptions};
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_rig::{Rig, RigOptions};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seconds = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .map(|v| v.parse::<f64>().expect("--seconds takes a number"))
        .unwrap_or(10.0);
    let cfg = RigConfig::lab();
    let samples = (seconds / cfg.ts).round() as u64;
    println!(
        "UDP bridge round trip at {:.0} Hz on loopback: target, bridge and controller threads, \
         {seconds} s ({samples} samples), {} cores",
        1.0 / cfg.ts,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    timer_baseline(cfg.ts, 5.0);

    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    let bridge_session = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .expect("bridge session");
    let ctl_session = ZenohOptions::connect_to(ep)
        .open(Role::Connect)
        .expect("controller session");
    let target = UdpSocket::bind("127.0.0.1:0").expect("target socket");
    let listen = UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free UDP port");
    let mut opts = UdpBridgeOptions::new("bench", listen, target.local_addr().expect("addr"));
    opts.samples = Some(samples);
    opts.wait_for = Some((
        Participant::parse_list("controller").expect("spec"),
        Duration::from_secs(60),
    ));
    let layout = Layout::simulink_doubles(cfg.chain.len());
    let stop = Arc::new(AtomicBool::new(false));
    let (c2, l2, s2) = (cfg.clone(), layout.clone(), stop.clone());
    let bridge = std::thread::spawn(move || {
        run_udp_bridge(&bridge_session, &c2, &l2, &opts, &s2).expect("bridge")
    });
    let c3 = cfg.clone();
    let controller = std::thread::spawn(move || {
        let design = Design::new(PipelineParams::from_truth(&c3)).expect("design");
        let pipeline = design.pipeline(LawKind::Lqr, c3.target).expect("pipeline");
        let mut opts = LabOptions::controller("bench", "lqr");
        opts.samples = Some(samples);
        opts.wait_rig = Duration::from_secs(60);
        let t0 = Instant::now();
        run_lab(
            &ctl_session,
            &opts,
            pipeline,
            &mut NoSink,
            &AtomicBool::new(false),
            move || t0.elapsed().as_nanos() as u64,
        )
        .expect("control loop")
    });

    // The target: until the bridge ends.
    let mut rig = Rig::new(&cfg, RigOptions::default()).expect("rig");
    target.set_nonblocking(true).expect("nonblocking");
    let period = Duration::from_secs_f64(cfg.ts);
    let mut sent_at: Vec<Option<Instant>> = Vec::new();
    let mut round_trip_us: Vec<f64> = Vec::new();
    let mut late = 0u64;
    let mut held = 0.0;
    let mut buf = [0u8; 64];
    let t0 = Instant::now();
    let mut k: u64 = 0;
    while !bridge.is_finished() && t0.elapsed() < Duration::from_secs_f64(seconds * 3.0 + 120.0) {
        let deadline = t0 + period * k as u32;
        if let Some(d) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        // Commands that came in during the sleep: applied from this period on.
        while let Ok(n) = target.recv(&mut buf) {
            let now = Instant::now();
            if let Some((i, current)) = layout.decode_command(&buf[..n]) {
                if let Some(Some(at)) = sent_at.get(i as usize) {
                    let us = now.saturating_duration_since(*at).as_secs_f64() * 1e6;
                    if us > cfg.ts * 1e6 {
                        late += 1;
                    }
                    round_trip_us.push(us);
                }
                held = current;
            }
        }
        rig.step(held);
        let f = rig.frame();
        let bytes = layout.encode_sample(&SampleDatagram {
            index: k,
            current: f.actuator.current,
            position: f.actuator.position,
            velocity: f.actuator.velocity,
            aux: f.aux.clone(),
        });
        sent_at.push(Some(Instant::now()));
        let _ = target.send_to(&bytes, listen);
        k += 1;
    }
    stop.store(true, Ordering::Relaxed);
    let report = bridge.join().expect("bridge thread");
    let control = controller.join().expect("controller thread");
    round_trip_us.sort_by(f64::total_cmp);
    let q = |p: f64| {
        round_trip_us
            .get(((round_trip_us.len().max(1) - 1) as f64 * p) as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let published = report.datagrams.published;
    println!(
        "  samples published by the bridge {published}, commands back at the target {}, \
         after the next period {late}, never {}",
        round_trip_us.len(),
        published.saturating_sub(round_trip_us.len() as u64)
    );
    println!(
        "  round trip at the target (datagram out → command datagram back): p50 {:.1} µs \
         (goal ≤ 200), p99 {:.1} µs, max {:.1} µs",
        q(0.5),
        q(0.99),
        q(1.0)
    );
    let rt = &report.round_trip;
    println!(
        "  inside the bridge (datagram in → command datagram out): p50 {:.1} µs, p99 {:.1} µs, \
         max {:.1} µs ({} commands)",
        rt.p50_us, rt.p99_us, rt.max_us, rt.count
    );
    println!(
        "  bridge: {} refused datagrams, {} watchdog trips; controller: {} ({} steps)",
        report.datagrams.refused(),
        report.watchdog_trips,
        control.stop,
        control.samples
    );
}
