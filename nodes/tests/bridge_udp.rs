//! The UDP bridge in process, against a scripted target on loopback: every hostile
//! datagram (wrong length, NaN, a negative index, a repeat, a reordered one, a lost one, a
//! far jump, one from another host) is refused and counted by reason while every genuine
//! sample is published in order; valid commands go back as datagrams, and when the
//! controller falls silent the bridge's watchdog sends 0 A datagrams and says so.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::bridge::layout::{Layout, SampleDatagram};
use flexlab_nodes::bridge::udp::{run_udp_bridge, BridgeEnd, UdpBridgeOptions};
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{Role, ZenohOptions};
use flexlab_schemas::{CurrentCommand, MotorCurrent, SessionEvent, Topic};
use prost::Message;
use zenoh::Wait;

fn sample(index: u64) -> SampleDatagram {
    SampleDatagram {
        index,
        current: 0.1,
        position: 1e-4 * index as f64,
        velocity: 0.0,
        aux: vec![0.0, 0.0, 0.0],
    }
}

fn free_udp() -> SocketAddr {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

#[test]
fn hostile_datagrams_are_counted_and_a_silent_controller_gets_zero() {
    let cfg = RigConfig::lab();
    let layout = Layout::simulink_doubles(cfg.chain.len());
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let bridge_session = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .unwrap();
    let peer = ZenohOptions::connect_to(ep).open(Role::Connect).unwrap();

    let target = UdpSocket::bind("127.0.0.1:0").unwrap();
    let target_addr = target.local_addr().unwrap();
    let listen = free_udp();

    // What the bridge publishes.
    let seen = peer
        .declare_subscriber("flexlab/bu/**")
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    // A controller that answers samples 0..100 with 0.5 A, then falls silent.
    let (tx, rx) = std::sync::mpsc::channel::<(u64, u64)>();
    let _ctl = peer
        .declare_subscriber(Topic::ActuatorCurrent.key("bu"))
        .callback(move |s| {
            if let Ok(m) = MotorCurrent::decode(&*s.payload().to_bytes()) {
                let _ = tx.send((m.index, m.time_ns));
            }
        })
        .wait()
        .unwrap();
    let answered = Arc::new(Mutex::new(0u64));
    let a2 = answered.clone();
    let ctl_session = peer.clone();
    let ctl = std::thread::spawn(move || {
        let publisher = ctl_session
            .declare_publisher(Topic::CommandCurrent.key("bu"))
            .wait()
            .unwrap();
        while let Ok((index, time_ns)) = rx.recv_timeout(Duration::from_secs(3)) {
            if index < 100 {
                publisher
                    .put(CurrentCommand::new(index, time_ns, 0.5, false).encode_to_vec())
                    .wait()
                    .unwrap();
                *a2.lock().unwrap() += 1;
            }
        }
    });

    let mut opts = UdpBridgeOptions::new("bu", listen, target_addr);
    opts.samples = Some(298);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    opts.drain_timeout = Duration::from_millis(200);
    opts.command_watchdog = Some(Duration::from_millis(20));
    let stop = AtomicBool::new(false);
    let (c2, l2) = (cfg.clone(), layout.clone());
    let bridge =
        std::thread::spawn(move || run_udp_bridge(&bridge_session, &c2, &l2, &opts, &stop));

    // The target starts once the bridge has published its configuration (its run began).
    let t0 = Instant::now();
    loop {
        if bridge.is_finished() {
            panic!("the bridge ended before its run: {:?}", bridge.join());
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "no configuration");
        if let Ok(Some(s)) = seen.recv_timeout(Duration::from_millis(100)) {
            if s.key_expr().as_str() == Topic::Config.key("bu") {
                break;
            }
        }
    }
    let foreign = UdpSocket::bind("127.0.0.2:0").unwrap();
    let good = |i: u64| layout.encode_sample(&sample(i));
    let mut nan = sample(20);
    nan.current = f64::NAN;
    let mut negative = good(30);
    negative[..8].copy_from_slice(&(-1.0f64).to_le_bytes());
    let mut plan: Vec<(bool, Vec<u8>)> = Vec::new();
    let mut i = 0u64;
    while i < 300 {
        match i {
            10 => plan.push((false, vec![0u8; 7])),
            20 => plan.push((false, layout.encode_sample(&nan))),
            30 => plan.push((false, negative.clone())),
            40 => plan.push((false, good(40))),
            50 => {
                plan.push((false, good(51)));
                plan.push((false, good(50)));
                i += 2;
                continue;
            }
            60 => {
                i += 1;
                continue;
            }
            70 => plan.push((false, good(5070))),
            80 => plan.push((true, good(80))),
            _ => {}
        }
        plan.push((false, good(i)));
        i += 1;
    }
    target
        .set_read_timeout(Some(Duration::from_millis(1)))
        .unwrap();
    let mut commands: Vec<(u64, f64)> = Vec::new();
    let mut buf = [0u8; 64];
    let mut drain = |commands: &mut Vec<(u64, f64)>| {
        while let Ok(n) = target.recv(&mut buf) {
            commands.push(
                layout
                    .decode_command(&buf[..n])
                    .expect("a command datagram"),
            );
        }
    };
    let start = Instant::now();
    for (k, (from_foreign, bytes)) in plan.iter().enumerate() {
        let due = start + Duration::from_millis(k as u64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let s = if *from_foreign { &foreign } else { &target };
        s.send_to(bytes, listen).unwrap();
        drain(&mut commands);
    }
    let report = bridge.join().unwrap().unwrap();
    let end = Instant::now();
    while end.elapsed() < Duration::from_millis(300) {
        drain(&mut commands);
    }
    drop(_ctl);
    ctl.join().unwrap();

    let d = &report.datagrams;
    assert_eq!(report.end, BridgeEnd::Completed);
    assert_eq!(d.published, 298, "{report:?}");
    assert_eq!(
        (d.wrong_length, d.non_finite, d.bad_index, d.duplicates),
        (1, 1, 1, 1),
        "{report:?}"
    );
    assert_eq!((d.late, d.skipped, d.lost()), (1, 2, 1), "{report:?}");
    assert_eq!((d.ahead, d.foreign), (1, 1), "{report:?}");
    assert_eq!(report.gaps, vec![(50, 50), (60, 60)]);
    assert_eq!(
        (report.first_index, report.last_index),
        (Some(0), Some(299))
    );

    // Every genuine sample, in order, once.
    let mut indexes = Vec::new();
    let mut events = Vec::new();
    while let Ok(Some(s)) = seen.try_recv() {
        let key = s.key_expr().as_str().to_string();
        let bytes = s.payload().to_bytes();
        if key == Topic::ActuatorCurrent.key("bu") {
            indexes.push(MotorCurrent::decode(&*bytes).unwrap().index);
        } else if key == Topic::Events.key("bu") {
            events.push(SessionEvent::decode(&*bytes).unwrap());
        }
    }
    let expected: Vec<u64> = (0..300).filter(|i| *i != 50 && *i != 60).collect();
    assert_eq!(indexes, expected);
    let kinds: Vec<&str> = events.iter().map(|e| e.kind.as_str()).collect();
    assert!(kinds.contains(&"command-watchdog"), "{kinds:?}");
    let stop_event = events
        .iter()
        .find(|e| e.kind == "stop")
        .expect("a stop event");
    assert!(
        stop_event.detail.contains("last_index=299"),
        "{}",
        stop_event.detail
    );
    assert!(
        stop_event.detail.contains("late=1 lost=1"),
        "{}",
        stop_event.detail
    );

    // The commands came back; then the watchdog's zeros; then the final zero.
    let answered = *answered.lock().unwrap();
    assert_eq!(answered, 98, "samples 0..100 less the two skipped");
    assert_eq!(report.commands.applied, answered);
    // The silence after sample 99 trips it (a stall of this loaded machine may trip it
    // earlier too; each trip is an event, and valid commands resumed after it).
    let trips: Vec<&SessionEvent> = events
        .iter()
        .filter(|e| e.kind == "command-watchdog")
        .collect();
    assert_eq!(report.watchdog_trips, trips.len() as u64);
    assert!(
        trips
            .last()
            .is_some_and(|e| e.detail.starts_with("last_index=99 ")),
        "{trips:?}"
    );
    let resumed = events
        .iter()
        .filter(|e| e.kind == "command-resumed")
        .count();
    assert_eq!(resumed + 1, trips.len(), "{events:?}");
    let valid = commands.iter().filter(|c| c.1 == 0.5).count();
    assert_eq!(valid as u64, answered);
    let zeros: Vec<&(u64, f64)> = commands.iter().filter(|c| c.1 == 0.0).collect();
    assert!(zeros.iter().filter(|z| z.0 > 99).count() > 100);
    assert_eq!(commands.last(), Some(&(300, 0.0)), "the final zero");
    assert_eq!(report.final_command, 0.0);
    assert_eq!(report.round_trip.count, answered);
}
