//! The UDP bridge in process, against a scripted target on loopback: every hostile
//! datagram (wrong length, NaN, a negative index, a repeat, a reordered one, a lost one, a
//! far jump, one from another host) is refused and counted by reason while every genuine
//! sample is published in order; valid commands go back as datagrams, and when the
//! controller falls silent the bridge's watchdog sends 0 A datagrams and says so.
//!
//! Then against a forger beside a genuine target: forged datagrams far ahead (one, or a
//! flood), sent from the target's own address (a spoofed source) or from another port of
//! the same host, cost no genuine sample; and the command watchdog runs on the clock, so
//! the target is never left without a command datagram for longer than the watchdog
//! period, whatever arrives or does not.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::bridge::layout::{Layout, SampleDatagram};
use flexlab_nodes::bridge::udp::{run_udp_bridge, BridgeEnd, UdpBridgeOptions, UdpBridgeReport};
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

/// The bridge's zenoh session (listening on a free loopback port) and a peer on it.
fn sessions() -> (zenoh::Session, zenoh::Session) {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let bridge = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .unwrap();
    let peer = ZenohOptions::connect_to(ep).open(Role::Connect).unwrap();
    (bridge, peer)
}

#[test]
fn hostile_datagrams_are_counted_and_a_silent_controller_gets_zero() {
    let cfg = RigConfig::lab();
    let layout = Layout::simulink_doubles(cfg.chain.len());
    let (bridge_session, peer) = sessions();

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

const WATCHDOG: Duration = Duration::from_millis(50);
/// What a loaded 2-core machine's scheduling may add before the zero goes out (the
/// watchdog trips one check before its period); the failure this guards against is a
/// silence of hundreds of milliseconds.
const SCHEDULING: Duration = Duration::from_millis(30);

/// What the target does at one step of its 1 kHz clock.
#[derive(Clone, Copy)]
enum Step {
    /// Send its own next sample.
    Genuine(u64),
    /// Send nothing this period (the target paused).
    Pause,
}

/// A forged datagram: after the genuine step `at`, sent from the target's own socket
/// (`spoofed`) or from another port of the same host, for index `index`.
struct Forgery {
    at: usize,
    index: u64,
    spoofed: bool,
}

struct Received {
    at: Instant,
    index: u64,
    current: f64,
}

struct Outcome {
    report: UdpBridgeReport,
    published: Vec<u64>,
    events: Vec<SessionEvent>,
    commands: Vec<Received>,
    answered: u64,
}

/// A bridge for rig `bh`, a controller that answers every published sample whose index
/// `answer` accepts with 0.5 A, and a target that plays `steps` at 1 kHz with `forgeries`
/// beside it; the bridge ends when the target stops sending.
fn run(steps: &[Step], forgeries: &[Forgery], answer: fn(u64) -> bool) -> Outcome {
    let cfg = RigConfig::lab();
    let layout = Layout::simulink_doubles(cfg.chain.len());
    let (bridge_session, peer) = sessions();
    let target = UdpSocket::bind("127.0.0.1:0").unwrap();
    let target_addr = target.local_addr().unwrap();
    let forger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let listen = free_udp();

    let seen = peer
        .declare_subscriber("flexlab/bh/**")
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    let answered = Arc::new(Mutex::new(0u64));
    let a2 = answered.clone();
    let publisher = peer
        .declare_publisher(Topic::CommandCurrent.key("bh"))
        .wait()
        .unwrap();
    let _controller = peer
        .declare_subscriber(Topic::ActuatorCurrent.key("bh"))
        .callback(move |s| {
            let Ok(m) = MotorCurrent::decode(&*s.payload().to_bytes()) else {
                return;
            };
            if answer(m.index) {
                let c = CurrentCommand::new(m.index, m.time_ns, 0.5, false);
                publisher.put(c.encode_to_vec()).wait().unwrap();
                *a2.lock().unwrap() += 1;
            }
        })
        .wait()
        .unwrap();

    let mut opts = UdpBridgeOptions::new("bh", listen, target_addr);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    opts.drain_timeout = Duration::from_millis(200);
    opts.linger = Duration::ZERO;
    opts.target_timeout = Duration::from_millis(700);
    opts.command_watchdog = Some(WATCHDOG);
    let stop = AtomicBool::new(false);
    let (c2, l2) = (cfg.clone(), layout.clone());
    let bridge =
        std::thread::spawn(move || run_udp_bridge(&bridge_session, &c2, &l2, &opts, &stop));
    let t0 = Instant::now();
    loop {
        assert!(!bridge.is_finished(), "the bridge ended before its run");
        assert!(t0.elapsed() < Duration::from_secs(10), "no configuration");
        if let Ok(Some(s)) = seen.recv_timeout(Duration::from_millis(100)) {
            if s.key_expr().as_str() == Topic::Config.key("bh") {
                break;
            }
        }
    }

    let done = Arc::new(AtomicBool::new(false));
    let listener = listen_commands(target.try_clone().unwrap(), layout.clone(), done.clone());
    let start = Instant::now();
    for (k, step) in steps.iter().enumerate() {
        let due = start + Duration::from_millis(k as u64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        if let Step::Genuine(i) = step {
            target
                .send_to(&layout.encode_sample(&sample(*i)), listen)
                .unwrap();
        }
        for f in forgeries.iter().filter(|f| f.at == k) {
            let mut forged = sample(f.index);
            forged.current = 9.0;
            let from = if f.spoofed { &target } else { &forger };
            from.send_to(&layout.encode_sample(&forged), listen)
                .unwrap();
        }
    }
    let report = bridge.join().unwrap().expect("the bridge's run");
    std::thread::sleep(Duration::from_millis(50));
    done.store(true, Ordering::Relaxed);
    let commands = listener.join().unwrap();

    let mut published = Vec::new();
    let mut events = Vec::new();
    while let Ok(Some(s)) = seen.try_recv() {
        let bytes = s.payload().to_bytes();
        if s.key_expr().as_str() == Topic::ActuatorCurrent.key("bh") {
            let m = MotorCurrent::decode(&*bytes).unwrap();
            assert_eq!(m.current, Some(0.1), "a forged sample was published");
            published.push(m.index);
        } else if s.key_expr().as_str() == Topic::Events.key("bh") {
            events.push(SessionEvent::decode(&*bytes).unwrap());
        }
    }
    let answered = *answered.lock().unwrap();
    Outcome {
        report,
        published,
        events,
        commands,
        answered,
    }
}

/// The target's receiving side: every command datagram with its arrival time.
fn listen_commands(
    socket: UdpSocket,
    layout: Layout,
    done: Arc<AtomicBool>,
) -> JoinHandle<Vec<Received>> {
    std::thread::spawn(move || {
        socket
            .set_read_timeout(Some(Duration::from_millis(1)))
            .unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        while !done.load(Ordering::Relaxed) {
            if let Ok(n) = socket.recv(&mut buf) {
                let (index, current) = layout.decode_command(&buf[..n]).expect("a command");
                got.push(Received {
                    at: Instant::now(),
                    index,
                    current,
                });
            }
        }
        got
    })
}

/// The longest time the target went without a command datagram, from the first one on.
fn longest_silence(commands: &[Received]) -> Duration {
    commands
        .windows(2)
        .map(|w| w[1].at.saturating_duration_since(w[0].at))
        .max()
        .unwrap_or_default()
}

#[test]
fn far_ahead_forgeries_cost_no_genuine_sample() {
    let n = 1500u64;
    let steps: Vec<Step> = (0..n).map(Step::Genuine).collect();
    let mut forgeries = vec![
        // One datagram 999 ahead, from the target's own address.
        Forgery {
            at: 200,
            index: 200 + 999,
            spoofed: true,
        },
        // The same from another port of the target's host.
        Forgery {
            at: 250,
            index: 250 + 999,
            spoofed: false,
        },
    ];
    // A flood: 1000 ahead every 10 ms for 0.5 s, and 300 ahead beside it.
    for k in (400..900).step_by(10) {
        forgeries.push(Forgery {
            at: k,
            index: k as u64 + 1000,
            spoofed: true,
        });
        forgeries.push(Forgery {
            at: k,
            index: k as u64 + 300,
            spoofed: true,
        });
    }
    let o = run(&steps, &forgeries, |_| true);
    let d = &o.report.datagrams;
    assert_eq!(o.report.end, BridgeEnd::TargetEnded, "{:?}", o.report);
    // Every genuine sample published, in order, once; nothing forged among them.
    assert_eq!(o.published, (0..n).collect::<Vec<_>>());
    assert_eq!((d.published, d.skipped, d.lost(), d.late), (n, 0, 0, 0));
    // Every forged datagram refused and counted by reason.
    assert_eq!(d.ahead, 1 + 100, "{d:?}");
    assert_eq!(d.foreign, 1, "{d:?}");
    assert_eq!(d.refused(), forgeries.len() as u64, "{d:?}");
    // Every sample answered, every answer applied and sent on (an answer later than the
    // watchdog's length, on a loaded machine, is refused as past: counted).
    assert_eq!(o.answered, n);
    let c = &o.report.commands;
    assert_eq!(c.applied + c.rejected.past, n, "{c:?}");
    assert!(c.rejected.past < n / 100, "{c:?}");
    let valid = o.commands.iter().filter(|c| c.current == 0.5).count() as u64;
    assert_eq!(valid, c.applied);
    // The controller never fell silent: any trip is a stall of this machine, each one an
    // event the report counts.
    let trips = o
        .events
        .iter()
        .filter(|e| e.kind == "command-watchdog")
        .count();
    assert_eq!(o.report.watchdog_trips, trips as u64);
    // The motor ends at 0 A, and the stop event states the final counts.
    let last = o.commands.last().expect("commands");
    assert_eq!((last.index, last.current), (n, 0.0));
    assert_eq!(o.report.final_command, 0.0);
    let stop = o.events.iter().find(|e| e.kind == "stop").expect("stop");
    assert!(
        stop.detail
            .contains(&format!("commands_applied={} ", c.applied)),
        "{}",
        stop.detail
    );
    assert!(
        stop.detail.contains("ahead=101 foreign=1 "),
        "{}",
        stop.detail
    );
    assert!(stop.detail.contains("final_command=0 "), "{}", stop.detail);
}

#[test]
fn the_watchdog_runs_on_the_clock_whatever_arrives() {
    // The target runs 0..300, pauses 400 ms (sends nothing: the controller cannot
    // answer), runs 300..600, while the controller answers only samples below 500 and a
    // forger floods 1000 ahead every 5 ms from 100 on.
    let mut steps: Vec<Step> = (0..300).map(Step::Genuine).collect();
    steps.extend(std::iter::repeat_n(Step::Pause, 400));
    steps.extend((300..600).map(Step::Genuine));
    let forgeries: Vec<Forgery> = (100..steps.len())
        .step_by(5)
        .map(|k| Forgery {
            at: k,
            index: 100_000 + k as u64,
            spoofed: true,
        })
        .collect();
    let o = run(&steps, &forgeries, |i| i < 500);
    let d = &o.report.datagrams;
    assert_eq!(o.published, (0..600).collect::<Vec<_>>());
    assert_eq!(d.ahead, forgeries.len() as u64, "{d:?}");

    // The target was never without a command datagram for much longer than the watchdog
    // period: during the pause and after the controller's silence, the bridge's own zeros.
    let silence = longest_silence(&o.commands);
    assert!(
        silence <= WATCHDOG + SCHEDULING,
        "the target went {silence:?} without a command (watchdog {WATCHDOG:?})"
    );
    eprintln!(
        "longest silence at the target {:.1} ms (bridge's own figure {:.1} ms), watchdog {} ms, \
         {} trips, {} zero datagrams",
        silence.as_secs_f64() * 1e3,
        o.report.longest_command_gap_ms,
        WATCHDOG.as_millis(),
        o.report.watchdog_trips,
        o.report.watchdog_zero_datagrams
    );
    let reported = Duration::from_secs_f64(o.report.longest_command_gap_ms / 1e3);
    assert!(reported <= WATCHDOG + SCHEDULING, "{:?}", o.report);
    // Two silences, two trips; the first ended by the controller's next valid command.
    let kinds: Vec<&str> = o.events.iter().map(|e| e.kind.as_str()).collect();
    let trips = kinds.iter().filter(|k| **k == "command-watchdog").count();
    let resumed = kinds.iter().filter(|k| **k == "command-resumed").count();
    assert!(trips >= 2, "{kinds:?}");
    assert_eq!(o.report.watchdog_trips, trips as u64);
    assert_eq!(resumed + 1, trips, "{kinds:?}");
    // The pause's trip (a stall of this machine may add others, each counted).
    assert!(
        o.events.iter().any(|e| e.kind == "command-watchdog"
            && e.detail.starts_with("last_index=299 last_current=0.5 ")),
        "{:?}",
        o.events
    );
    // During the pause the target got zeros at least every half period or so.
    let pause_end = o
        .commands
        .iter()
        .position(|c| c.index >= 300 && c.current == 0.5)
        .expect("commands after the pause");
    let zeros_in_pause = o.commands[..pause_end]
        .iter()
        .filter(|c| c.current == 0.0)
        .count();
    assert!(
        zeros_in_pause >= 4,
        "{zeros_in_pause} zeros in a 400 ms pause"
    );
    // After the controller's silence at 500: zeros for every sample, then the final zero.
    let after: Vec<&Received> = o.commands.iter().filter(|c| c.index >= 500).collect();
    assert!(after.iter().all(|c| c.current == 0.0));
    assert!(after.len() >= 40, "{}", after.len());
    assert!(o.report.watchdog_zero_datagrams >= after.len() as u64 - 1);
    assert_eq!(
        o.commands.last().map(|c| (c.index, c.current)),
        Some((600, 0.0))
    );
}
