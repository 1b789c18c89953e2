//! The UDP bridge against a forger beside a genuine target, over real loopback UDP and
//! zenoh: forged datagrams far ahead (one, or a flood), sent from the target's own address
//! (a spoofed source) or from another port of the same host, cost no genuine sample; and
//! the command watchdog runs on the clock, so the target is never left without a command
//! datagram for much longer than the watchdog period, whatever arrives or does not.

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

const WATCHDOG: Duration = Duration::from_millis(50);
/// What a loaded 2-core machine's scheduling may add before the zero goes out (the
/// watchdog trips one check before its period); the failure this guards against is a
/// silence of hundreds of milliseconds.
const SCHEDULING: Duration = Duration::from_millis(30);

fn sample(index: u64) -> SampleDatagram {
    SampleDatagram {
        index,
        current: 0.1,
        position: 1e-6 * index as f64,
        velocity: 0.0,
        aux: vec![0.0, 0.0, 0.0],
    }
}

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
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let bridge_session = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .unwrap();
    let peer = ZenohOptions::connect_to(ep).open(Role::Connect).unwrap();
    let target = UdpSocket::bind("127.0.0.1:0").unwrap();
    let target_addr = target.local_addr().unwrap();
    let forger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let listen: SocketAddr = {
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap()
    };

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
