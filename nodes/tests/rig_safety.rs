//! The rig node against faulty and hostile peers, over loopback zenoh in process: the
//! command watchdog ends a silent controller's current at zero, forged and absurd commands
//! are refused and counted, the drain waits for the recorders' confirmation, and
//! overflowing index/time options are refused before anything runs.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{
    run_rig_node, sample_channels, Excitation, NodeError, Pace, RigNodeOptions, RigNodeReport,
    Role, ZenohOptions,
};
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::presence::{drain_key, participant_token, DrainReply, Role as Part};
use flexlab_schemas::{actuator_wildcard, ActuatorEncoder, CurrentCommand, SessionEvent, Topic};
use prost::Message;
use zenoh::handlers::FifoChannel;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

/// One test at a time: they time silences and timeouts, which a machine shared with the
/// other tests' zenoh sessions stretches.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A rig session listening on a free loopback port and `n` peers connected to it.
fn sessions(n: usize) -> (Session, Vec<Session>) {
    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    let rig = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .expect("rig session");
    let peers = (0..n)
        .map(|_| {
            ZenohOptions::connect_to(ep.clone())
                .open(Role::Connect)
                .expect("peer session")
        })
        .collect();
    (rig, peers)
}

fn command_publisher<'a>(s: &'a Session, id: &str) -> zenoh::pubsub::Publisher<'a> {
    s.declare_publisher(Topic::CommandCurrent.key(id))
        .congestion_control(CongestionControl::Block)
        .wait()
        .expect("command publisher")
}

/// Events published on `…/events` until the channel is quiet.
fn events(sub: &Sub) -> Vec<SessionEvent> {
    let mut v = Vec::new();
    while let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(300)) {
        v.push(SessionEvent::decode(&*s.payload().to_bytes()).expect("an event"));
    }
    v
}

fn spawn_rig(
    rig: Session,
    opts: RigNodeOptions,
) -> std::thread::JoinHandle<Result<RigNodeReport, NodeError>> {
    std::thread::spawn(move || {
        let stop = AtomicBool::new(false);
        run_rig_node(&rig, &RigConfig::lab(), &opts, &stop)
    })
}

/// The next actuator-encoder sample of the rig (from a subscriber on `…/actuator/*`), or
/// `None` when it stopped publishing.
fn next_encoder(sub: &Sub, wait: Duration) -> Option<ActuatorEncoder> {
    loop {
        let s = sub.recv_timeout(wait).ok().flatten()?;
        if s.key_expr()
            .as_str()
            .ends_with(Topic::ActuatorEncoder.suffix())
        {
            return Some(ActuatorEncoder::decode(&*s.payload().to_bytes()).expect("an encoder"));
        }
    }
}

/// A controller that answers 1.9 A to every sample before `silent_from`, then goes silent
/// (its session stays open: a hung process, not a closed one).
fn silent_controller(
    pace: Pace,
    samples: u64,
    silent_from: u64,
    watchdog: Option<Duration>,
    id: &str,
) -> (RigNodeReport, Vec<SessionEvent>) {
    let (rig, peers) = sessions(1);
    let peer = &peers[0];
    let enc = peer
        .declare_subscriber(actuator_wildcard(id))
        .with(FifoChannel::new(100_000))
        .wait()
        .expect("encoder subscriber");
    let ev = peer
        .declare_subscriber(Topic::Events.key(id))
        .with(FifoChannel::new(10_000))
        .wait()
        .expect("event subscriber");
    let cmd = command_publisher(peer, id);
    let mut opts = RigNodeOptions::new(id);
    opts.pace = pace;
    opts.samples = Some(samples);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    opts.command_watchdog = watchdog;
    opts.linger = Duration::from_millis(50);
    let h = spawn_rig(rig, opts);
    while !cmd.matching_status().wait().expect("matching").matching() {
        std::thread::sleep(Duration::from_millis(5));
    }
    while let Some(m) = next_encoder(&enc, Duration::from_secs(5)) {
        if m.index < silent_from {
            cmd.put(CurrentCommand::new(m.index, m.time_ns, 1.9, false).encode_to_vec())
                .wait()
                .expect("command");
        }
        if m.index + 1 == samples {
            break;
        }
    }
    let report = h.join().expect("no panic").expect("a report");
    (report, events(&ev))
}

fn assert_watchdog_zeroed(report: &RigNodeReport, events: &[SessionEvent], last_valid: u64) {
    assert_eq!(report.final_command, 0.0, "{report:?}");
    assert!(report.watchdog_trips >= 1, "{report:?}");
    let trips: Vec<&SessionEvent> = events
        .iter()
        .filter(|e| e.kind == "command-watchdog")
        .collect();
    assert_eq!(trips.len() as u64, report.watchdog_trips, "{events:?}");
    let last = trips.last().expect("a command-watchdog event");
    assert!(
        last.detail
            .contains(&format!("last_index={last_valid} last_current=1.9")),
        "{}",
        last.detail
    );
    assert!(last.detail.contains("silence_ms="), "{}", last.detail);
    let stop = events.iter().find(|e| e.kind == "stop").expect("stop");
    assert!(
        stop.detail.contains(&format!(
            "watchdog_trips={} final_command=0",
            report.watchdog_trips
        )),
        "{}",
        stop.detail
    );
}

#[test]
fn lockstep_rig_zeroes_the_current_of_a_silent_controller() {
    let _serial = serial();
    // The timeout is far beyond the controller's latency, even on a loaded machine.
    let pace = Pace::Lockstep {
        timeout: Duration::from_millis(250),
    };
    let (report, ev) = silent_controller(pace, 106, 100, Some(Duration::from_millis(20)), "w1");
    assert_eq!(report.samples, 106);
    assert_eq!(report.commands_applied, 100);
    assert_eq!(report.lockstep_timeouts, 6);
    // One silence, one trip: the timeouts after it hold zero.
    assert_eq!(report.watchdog_trips, 1);
    assert_watchdog_zeroed(&report, &ev, 99);
    let timeouts: Vec<_> = ev.iter().filter(|e| e.kind == "lockstep-timeout").collect();
    assert_eq!(timeouts.len(), 6);
    assert!(
        timeouts.iter().all(|e| e.detail.ends_with("held 0 A")),
        "{timeouts:?}"
    );

    // Positive control: without the watchdog the rig holds the dead controller's 1.9 A.
    let (report, ev) = silent_controller(pace, 106, 100, None, "w2");
    assert_eq!(report.final_command, 1.9);
    assert_eq!(report.watchdog_trips, 0);
    assert!(ev.iter().all(|e| e.kind != "command-watchdog"));
}

#[test]
fn realtime_rig_zeroes_the_current_of_a_silent_controller() {
    let _serial = serial();
    let (report, ev) = silent_controller(
        Pace::Realtime,
        400,
        150,
        Some(Duration::from_millis(20)),
        "w3",
    );
    assert_eq!(report.samples, 400);
    assert_watchdog_zeroed(&report, &ev, 149);

    let (report, _) = silent_controller(Pace::Realtime, 400, 150, None, "w4");
    assert_eq!(report.final_command, 1.9);
}

#[test]
fn a_controller_that_comes_back_resumes_after_the_watchdog() {
    let _serial = serial();
    let id = "w5";
    let (rig, peers) = sessions(1);
    let peer = &peers[0];
    let enc = peer
        .declare_subscriber(actuator_wildcard(id))
        .with(FifoChannel::new(100_000))
        .wait()
        .expect("encoder subscriber");
    let ev = peer
        .declare_subscriber(Topic::Events.key(id))
        .with(FifoChannel::new(10_000))
        .wait()
        .expect("event subscriber");
    let cmd = command_publisher(peer, id);
    let mut opts = RigNodeOptions::new(id);
    opts.pace = Pace::Lockstep {
        timeout: Duration::from_millis(250),
    };
    opts.samples = Some(100);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    opts.command_watchdog = Some(Duration::from_millis(20));
    let h = spawn_rig(rig, opts);
    while !cmd.matching_status().wait().expect("matching").matching() {
        std::thread::sleep(Duration::from_millis(5));
    }
    // Silent for samples 40..=44, then 0.7 A to the end.
    while let Some(m) = next_encoder(&enc, Duration::from_secs(5)) {
        if !(40..45).contains(&m.index) {
            let u = if m.index < 40 { 1.9 } else { 0.7 };
            cmd.put(CurrentCommand::new(m.index, m.time_ns, u, false).encode_to_vec())
                .wait()
                .expect("command");
        }
        if m.index == 99 {
            break;
        }
    }
    let report = h.join().expect("no panic").expect("a report");
    let ev = events(&ev);
    assert_eq!(report.lockstep_timeouts, 5, "{report:#?} {ev:#?}");
    assert_eq!(report.watchdog_trips, 1);
    assert_eq!(report.final_command, 0.7);
    let resumed: Vec<_> = ev.iter().filter(|e| e.kind == "command-resumed").collect();
    assert_eq!(resumed.len(), 1, "{ev:?}");
    assert!(
        resumed[0].detail.starts_with("index=45 current=0.7"),
        "{}",
        resumed[0].detail
    );
}

/// Garbage, empty, NaN, ±∞, 1e300, far-future, u64::MAX, 2^63, far-past and conflicting
/// commands from a second session, alongside a genuine lockstep controller: the rig applies
/// exactly the genuine commands (its samples match a reference rig driven by them alone,
/// bit for bit), counts each refused kind, and keeps running.
#[test]
fn forged_and_absurd_commands_are_refused_and_counted() {
    let _serial = serial();
    let id = "f1";
    let n = 200u64;
    let (rig, peers) = sessions(2);
    let (genuine, forger) = (&peers[0], &peers[1]);
    let enc = genuine
        .declare_subscriber(actuator_wildcard(id))
        .with(FifoChannel::new(100_000))
        .wait()
        .expect("encoder subscriber");
    let ev = genuine
        .declare_subscriber(Topic::Events.key(id))
        .with(FifoChannel::new(10_000))
        .wait()
        .expect("event subscriber");
    let cmd = command_publisher(genuine, id);
    let forged = command_publisher(forger, id);
    let mut opts = RigNodeOptions::new(id);
    opts.pace = Pace::Lockstep {
        timeout: Duration::from_secs(2),
    };
    opts.samples = Some(n);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    opts.linger = Duration::from_millis(700);
    let h = spawn_rig(rig, opts);
    for p in [&cmd, &forged] {
        while !p.matching_status().wait().expect("matching").matching() {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let cfg = RigConfig::lab();
    let mut reference = Rig::new(&cfg, RigOptions::default()).expect("reference rig");
    let put = |p: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>| p.put(bytes).wait().expect("put");
    let c = |i: u64, u: f64| {
        CurrentCommand::new(i, i.wrapping_mul(1_000_000), u, false).encode_to_vec()
    };
    let (mut last_genuine, mut duplicates, mut saturated, mut past) = (0.0, 0u64, 0u64, 0u64);
    let mut mismatch = None;
    for k in 0..n {
        let m = next_encoder(&enc, Duration::from_secs(5)).expect("encoder sample");
        assert_eq!(m.index, k);
        if k + 1 == n {
            // Let the forger's last messages (on their own link) arrive before the run ends,
            // so the counts below are exact.
            std::thread::sleep(Duration::from_millis(300));
        }
        if m.position().to_bits() != reference.frame().actuator.position.to_bits() {
            mismatch.get_or_insert(k);
        }
        // The forger first, each message on its own (not at the last sample).
        if k + 1 < n {
            for u in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, -1e300] {
                put(&forged, c(k, u));
            }
            // Far in the future (whenever they arrive: the forger's link is not the
            // controller's, so its messages may be judged a sample or two later; `k + 2` is
            // refused by the gate's unit tests).
            for i in [k + 100, k + 1000, u64::MAX, 1 << 63] {
                put(&forged, c(i, 2.0));
            }
            put(&forged, vec![0xff, 0xff, 0xff, 0x01]);
            put(&forged, Vec::new());
            if k >= 50 {
                put(&forged, c(k - 50, 2.0));
                past += 1;
            }
            if k >= 1 {
                // A different command for the sample the genuine controller answered.
                put(&forged, c(k - 1, -last_genuine - 0.25));
            }
        }
        // The genuine controller: a closed loop, sometimes beyond the limit, sometimes
        // sent twice.
        let u = if k % 37 == 5 {
            saturated += 1;
            3.0
        } else {
            0.5 + 10.0 * m.position()
        };
        put(&cmd, c(k, u));
        if k % 10 == 0 {
            put(&cmd, c(k, u));
            duplicates += 1;
        }
        last_genuine = u;
        reference.step(u);
    }
    let report = h.join().expect("no panic").expect("a report");
    let ev = events(&ev);
    assert_eq!(
        mismatch, None,
        "the rig applied something else than the genuine commands: {report:#?}"
    );
    assert_eq!(report.samples, n);
    assert_eq!(report.lockstep_timeouts, 0);
    assert_eq!(report.watchdog_trips, 0);
    assert_eq!(report.commands_applied, n);
    assert_eq!(report.saturated_commands, saturated);
    assert_eq!(report.duplicate_commands, duplicates);
    // Forged at samples 0..n-1: m of each kind per sample.
    let m = n - 1;
    assert_eq!(report.conflicting_commands, m - 1);
    assert_eq!(report.final_command, reference.applied_current());
    let r = report.rejected_commands;
    assert_eq!(r.non_finite, 3 * m, "{r:?}");
    assert_eq!(r.out_of_range, 2 * m, "{r:?}");
    assert_eq!(r.future, 4 * m, "{r:?}");
    assert_eq!(r.undecodable, 2 * m, "{r:?}");
    assert_eq!(r.past, past, "{r:?}");
    assert_eq!(
        report.commands_received,
        n + duplicates + r.total() + report.conflicting_commands
    );
    // One conflict event for the whole run, with the count.
    let conflicts: Vec<_> = ev
        .iter()
        .filter(|e| e.kind == "conflicting-command")
        .collect();
    assert_eq!(conflicts.len(), 1, "{ev:?}");
    assert!(
        conflicts[0].detail.starts_with(&format!("count={}", m - 1)),
        "{}",
        conflicts[0].detail
    );
    let stop = ev.iter().find(|e| e.kind == "stop").expect("stop");
    assert!(
        stop.detail
            .contains(&format!("rejected_commands={}", r.total())),
        "{}",
        stop.detail
    );
}

/// A fake recorder: its liveliness token and a drain queryable answering `reply(elapsed
/// since its first query)`.
struct FakeRecorder {
    _token: zenoh::liveliness::LivelinessToken,
    _queryable: zenoh::query::Queryable<()>,
    queries: Arc<AtomicU32>,
}

fn fake_recorder(
    s: &Session,
    id: &str,
    name: &str,
    reply: impl Fn(Duration) -> Option<DrainReply> + Send + Sync + 'static,
) -> FakeRecorder {
    let token = s
        .liveliness()
        .declare_token(participant_token(id, Part::Recorder, name).expect("token key"))
        .wait()
        .expect("token");
    let first: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let queries = Arc::new(AtomicU32::new(0));
    let q = queries.clone();
    let key = drain_key(id, name);
    let queryable = s
        .declare_queryable(key.clone())
        .callback(move |query| {
            q.fetch_add(1, Ordering::SeqCst);
            let since = *first.lock().expect("lock").get_or_insert_with(Instant::now);
            if let Some(r) = reply(since.elapsed()) {
                query
                    .reply(key.clone(), r.encode())
                    .wait()
                    .expect("drain reply");
            }
        })
        .wait()
        .expect("drain queryable");
    FakeRecorder {
        _token: token,
        _queryable: queryable,
        queries,
    }
}

fn at(name: &str, index: u64) -> DrainReply {
    DrainReply {
        name: name.into(),
        received: sample_channels(true)
            .into_iter()
            .map(|c| (c.to_string(), Some(index)))
            .collect(),
    }
}

fn drain_rig(id: &str, samples: u64, drain_timeout: Duration, recorders: usize) -> RigNodeOptions {
    let mut opts = RigNodeOptions::new(id);
    opts.pace = Pace::Free;
    opts.excite = Some(Excitation::Zero);
    opts.samples = Some(samples);
    opts.wait_recorders = Some((recorders, Duration::from_secs(10)));
    opts.drain_timeout = drain_timeout;
    opts.linger = Duration::ZERO;
    opts
}

#[test]
fn the_rig_ends_only_after_its_recorders_confirmed_the_last_sample() {
    let _serial = serial();
    let id = "d1";
    let n = 300u64;
    let (rig, peers) = sessions(1);
    // Lagging for 300 ms after the first query, then at the last sample.
    let slow = fake_recorder(&peers[0], id, "slow", move |since| {
        Some(at(
            "slow",
            if since < Duration::from_millis(300) {
                n - 40
            } else {
                n - 1
            },
        ))
    });
    let report = spawn_rig(rig, drain_rig(id, n, Duration::from_secs(10), 1))
        .join()
        .expect("no panic")
        .expect("a report");
    assert_eq!(report.last_index, Some(n - 1));
    assert!(report.undrained.is_empty(), "{:?}", report.undrained);
    assert_eq!(report.drained, ["slow"]);
    assert!(report.drain_s >= 0.3, "drained in {} s", report.drain_s);
    assert!(slow.queries.load(Ordering::SeqCst) >= 2);

    // No recorder: the drain ends at once.
    let (rig, _peers) = sessions(1);
    let report = spawn_rig(rig, drain_rig("d2", n, Duration::from_secs(10), 0))
        .join()
        .expect("no panic")
        .expect("a report");
    assert!(report.drained.is_empty() && report.undrained.is_empty());
    assert!(report.drain_s < 5.0, "{}", report.drain_s);
}

#[test]
fn recorders_that_never_confirm_are_named_after_the_drain_timeout() {
    let _serial = serial();
    let id = "d3";
    let n = 200u64;
    let (rig, peers) = sessions(1);
    // Stuck one sample short on the encoder; another one never answers at all; a third
    // one confirms.
    let _stuck = fake_recorder(&peers[0], id, "stuck", move |_| {
        let mut r = at("stuck", n - 1);
        r.received[1].1 = Some(n - 2);
        Some(r)
    });
    let _mute = fake_recorder(&peers[0], id, "mute", |_| None);
    let _good = fake_recorder(&peers[0], id, "good", move |_| Some(at("good", n - 1)));
    let report = spawn_rig(rig, drain_rig(id, n, Duration::from_millis(800), 3))
        .join()
        .expect("no panic")
        .expect("a report");
    assert_eq!(report.drained, ["good"]);
    let names: Vec<&str> = report.undrained.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["mute", "stuck"], "{:?}", report.undrained);
    assert_eq!(report.undrained[0].1, "no drain reply");
    assert!(
        report.undrained[1]
            .1
            .contains(&format!("actuator/encoder={}", n - 2)),
        "{}",
        report.undrained[1].1
    );
    assert!(report.drain_s >= 0.8, "{}", report.drain_s);
}

#[test]
fn overflowing_indexes_and_times_are_refused_before_anything_runs() {
    let _serial = serial();
    let (rig, _peers) = sessions(0);
    let stop = AtomicBool::new(false);
    let cfg = RigConfig::lab();
    let ts_ns = 1_000_000u64;
    let run = |cfg: &RigConfig, start: u64, samples: Option<u64>| {
        let mut opts = RigNodeOptions::new("o1");
        opts.pace = Pace::Free;
        opts.excite = Some(Excitation::Zero);
        opts.start_index = start;
        opts.samples = samples;
        opts.linger = Duration::ZERO;
        run_rig_node(&rig, cfg, &opts, &stop)
    };
    let refused = |r: Result<RigNodeReport, NodeError>| match r {
        Err(NodeError::Invalid(m)) => m,
        other => panic!("not refused: {other:?}"),
    };
    for (start, samples) in [
        (u64::MAX, Some(1)),
        (u64::MAX - 5, Some(10)),
        (u64::MAX, None),
        (19_000_000_000_000, Some(10)),
        (1 << 63, None),
        (u64::MAX / ts_ns - 9, Some(10)),
    ] {
        let m = refused(run(&cfg, start, samples));
        assert!(
            m.contains("overflow u64") && m.contains(&start.to_string()),
            "{m}"
        );
    }
    // The last representable run: its stop event's index is u64::MAX / Ts.
    let start = u64::MAX / ts_ns - 10;
    let report = run(&cfg, start, Some(10)).expect("a run at the edge");
    assert_eq!(report.last_index, Some(start + 9));
    // Periods whose times are no u64 of ns.
    for ts in [1e12, 1e-12, f64::NAN, f64::INFINITY, 0.0, -1e-3] {
        let mut c = cfg.clone();
        c.ts = ts;
        let m = refused(run(&c, 0, Some(10)));
        assert!(m.contains("sample period"), "{m}");
    }
}
