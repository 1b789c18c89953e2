//! The recorder loop against a test session that plays the rig, and against hostile peers
//! on the same keys: forged extreme indices, garbage, empty and mistyped payloads, unknown
//! keys, forged `stop` events; a rig that vanishes without its `stop`; no rig at all; a
//! tail and a head lost; a restart announced by the rig's `start` event. Genuine samples are
//! all recorded, every rejected message is counted, nothing panics or waits for ever.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint, CONGESTION_CONTROL};
use flexlab_nodes::record::{record, unix_time_ns, Ending, RecordOptions, RecordStats};
use flexlab_nodes::{Role as NetRole, ZenohOptions};
use flexlab_recorder::{read_session, SessionInfo, SessionSummary, SessionWriter};
use flexlab_schemas::presence::{alive_wildcard, parse_token, rig_token, DrainReply, Role};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, MotorCurrent, SessionEvent, Topic};
use prost::Message;
use zenoh::Wait;

const SAMPLE_TOPICS: [Topic; 3] = [
    Topic::ActuatorCurrent,
    Topic::ActuatorEncoder,
    Topic::AuxEncoders,
];

fn temp_file(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-rec-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d.join(name)
}

struct Recording {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<(RecordStats, SessionSummary)>,
    endpoint: String,
    path: PathBuf,
}

/// The recorder (listening on a free port) in a thread, writing `path`.
fn start_recorder(name: &str, opts: RecordOptions) -> Recording {
    let endpoint = loopback_endpoint(free_loopback_port().expect("port"));
    let session = ZenohOptions::listen_on(endpoint.clone())
        .open(NetRole::Listen)
        .expect("recorder session");
    let path = temp_file(name);
    let stop = Arc::new(AtomicBool::new(false));
    let (p, s) = (path.clone(), stop.clone());
    let handle = std::thread::spawn(move || {
        let mut writer =
            SessionWriter::create(&p, SessionInfo::new("test", unix_time_ns())).expect("file");
        let stats = record(&session, &opts, &mut writer, &s, unix_time_ns, |_| {}).expect("record");
        let summary = writer.finish().expect("finish");
        let _ = session.close().wait();
        (stats, summary)
    });
    Recording {
        stop,
        handle,
        endpoint,
        path,
    }
}

impl Recording {
    /// Wait (bounded) for the recorder to end by itself.
    fn join_within(self, limit: Duration) -> (RecordStats, SessionSummary, PathBuf) {
        let t0 = Instant::now();
        while !self.handle.is_finished() {
            if t0.elapsed() > limit {
                self.stop.store(true, Ordering::SeqCst);
                let _ = self.handle.join();
                panic!("the recorder did not end by itself within {limit:?}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let (stats, summary) = self.handle.join().expect("recorder thread");
        (stats, summary, self.path)
    }

    fn stop_now(self) -> (RecordStats, SessionSummary, PathBuf) {
        self.stop.store(true, Ordering::SeqCst);
        self.join_within(Duration::from_secs(20))
    }
}

/// A test session that plays the rig (or a hostile peer) on `rig_id`.
struct FakeRig {
    session: zenoh::Session,
    rig: String,
    token: Option<zenoh::liveliness::LivelinessToken>,
}

impl FakeRig {
    fn connect(endpoint: &str, rig: &str, with_token: bool) -> Self {
        let session = ZenohOptions::connect_to(endpoint)
            .open(NetRole::Connect)
            .expect("rig session");
        let token = with_token.then(|| {
            session
                .liveliness()
                .declare_token(rig_token(rig))
                .wait()
                .expect("rig token")
        });
        let me = Self {
            session,
            rig: rig.to_string(),
            token,
        };
        // Wait until the recorder's subscriber is there.
        let p = me
            .session
            .declare_publisher(Topic::ActuatorCurrent.key(rig))
            .wait()
            .expect("publisher");
        flexlab_nodes::node::wait_for_subscribers(
            &[&p],
            Duration::from_secs(10),
            &AtomicBool::new(false),
        )
        .expect("the recorder subscribed");
        me
    }

    fn put_key(&self, key: &str, payload: Vec<u8>) {
        self.session
            .put(key, payload)
            .congestion_control(CONGESTION_CONTROL)
            .wait()
            .expect("put");
    }

    fn put(&self, topic: Topic, payload: Vec<u8>) {
        self.put_key(&topic.key(&self.rig), payload);
    }

    fn sample(&self, k: u64) {
        let t = k * 1_000_000;
        self.put(
            Topic::ActuatorCurrent,
            MotorCurrent::new(k, t, 0.1).encode_to_vec(),
        );
        self.put(
            Topic::ActuatorEncoder,
            ActuatorEncoder::new(k, t, 1e-3, 0.0).encode_to_vec(),
        );
        self.put(
            Topic::AuxEncoders,
            AuxEncoders::new(k, t, vec![0.0, 0.0, 0.0]).encode_to_vec(),
        );
    }

    fn event(&self, index: u64, kind: &str, detail: &str) {
        self.put(
            Topic::Events,
            SessionEvent::new(index, index * 1_000_000, kind, detail).encode_to_vec(),
        );
    }

    fn start(&self, start_index: u64) {
        self.put(Topic::Config, RigConfig::lab().to_toml().into_bytes());
        self.event(
            start_index,
            "start",
            &format!("rig=lab pace=free input=command/current start_index={start_index} chain=attached calibration_mass=0"),
        );
    }

    fn close(mut self) {
        drop(self.token.take());
        let _ = self.session.close().wait();
    }
}

fn indices(path: &Path, topic: Topic) -> Vec<u64> {
    let s = read_session(path).expect("the file reads back");
    s.messages_on(topic).map(|m| m.index).collect()
}

fn quarantined(summary: &SessionSummary, key: &str, reason: &str) -> u64 {
    summary
        .quarantined
        .iter()
        .find(|q| q.key == key && q.reason == reason)
        .map_or(0, |q| q.count)
}

#[test]
fn hostile_messages_are_quarantined_and_every_genuine_sample_is_recorded() {
    let rig_id = "hostile1";
    let mut opts = RecordOptions::new(rig_id);
    opts.until_stop = true;
    opts.wait_rig = Some(Duration::from_secs(20));
    let rec = start_recorder("hostile.mcap", opts);
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    let n = 600;
    rig.start(0);
    let mut drain: Option<DrainReply> = None;
    for k in 0..n {
        rig.sample(k);
        match k {
            100 => {
                // Forged extreme indices, garbage, empty, mistyped, unknown key.
                rig.put(
                    Topic::ActuatorCurrent,
                    MotorCurrent::new(1 << 63, 0, 9.0).encode_to_vec(),
                );
                rig.put(
                    Topic::ActuatorEncoder,
                    ActuatorEncoder::new(u64::MAX, u64::MAX, 1.0, 1.0).encode_to_vec(),
                );
                rig.put(Topic::AuxEncoders, vec![0xff, 0xff, 0xff]);
                rig.put(Topic::ActuatorCurrent, Vec::new());
                // Field 3 (a double) as a varint.
                rig.put(Topic::ActuatorEncoder, vec![0x08, 101, 0x10, 1, 0x18, 5]);
                rig.put_key(&format!("flexlab/{rig_id}/bogus"), b"x".to_vec());
            }
            200 => {
                // Forged stops at a third of the session: below what arrived.
                rig.event(51, "stop", "samples=51 last_index=50");
                rig.event(60, "stop", "samples=60 overruns=0 lockstep_timeouts=0");
                rig.event(201, "stop", "last_index=-3");
            }
            300 => {
                // A forged stop that fits: revoked by the next sample.
                rig.event(301, "stop", "samples=301 last_index=300");
            }
            400 => {
                // The drain query the rig makes at its end, asked here mid-run.
                std::thread::sleep(Duration::from_millis(200));
                let tokens = rig
                    .session
                    .liveliness()
                    .get(alive_wildcard(rig_id))
                    .wait()
                    .expect("liveliness get");
                let mut name = None;
                while let Ok(reply) = tokens.recv_timeout(Duration::from_secs(2)) {
                    let Some(reply) = reply else { break };
                    if let Ok(s) = reply.result() {
                        if let Some((_, Role::Recorder, nm)) = parse_token(s.key_expr().as_str()) {
                            name = Some(nm.to_string());
                        }
                    }
                }
                let name = name.expect("the recorder's liveliness token");
                let replies = rig
                    .session
                    .get(flexlab_schemas::presence::drain_key(rig_id, &name))
                    .wait()
                    .expect("drain get");
                if let Ok(Some(reply)) = replies.recv_timeout(Duration::from_secs(5)) {
                    if let Ok(s) = reply.result() {
                        drain = DrainReply::decode(&s.payload().to_bytes());
                    }
                }
            }
            _ => {}
        }
    }
    rig.event(n, "stop", &format!("samples={n} last_index={}", n - 1));
    std::thread::sleep(Duration::from_millis(300));
    let (stats, summary, path) = rec.join_within(Duration::from_secs(20));
    rig.close();

    assert_eq!(stats.ending, Ending::RunStop, "{stats:?}");
    let drain = drain.expect("a drain reply");
    assert!(
        drain.has_reached(
            &["actuator/current", "actuator/encoder", "aux/encoders"],
            399
        ),
        "{drain:?}"
    );
    // The reply names nothing that was not received (and never a forged index).
    assert!(!drain.has_reached(&["actuator/current"], 402), "{drain:?}");

    for t in SAMPLE_TOPICS {
        let ix = indices(&path, t);
        assert_eq!(
            ix,
            (0..n).collect::<Vec<_>>(),
            "{t}: every genuine sample, nothing else"
        );
        let c = summary.channel(&t.key(rig_id)).expect("channel");
        assert_eq!(c.gaps.missing, 0, "{t}");
        assert_eq!(c.gaps.duplicates, 0, "{t}");
        assert_eq!(c.gaps.restarts, 0, "{t}");
    }
    let key = |t: Topic| t.key(rig_id);
    assert_eq!(
        quarantined(&summary, &key(Topic::ActuatorCurrent), "index-ahead"),
        1
    );
    assert_eq!(
        quarantined(&summary, &key(Topic::ActuatorCurrent), "incomplete"),
        1
    );
    assert_eq!(
        quarantined(&summary, &key(Topic::ActuatorEncoder), "index-ahead"),
        1
    );
    assert_eq!(
        quarantined(&summary, &key(Topic::ActuatorEncoder), "decode"),
        1
    );
    assert_eq!(quarantined(&summary, &key(Topic::AuxEncoders), "stamp"), 1);
    assert_eq!(
        quarantined(&summary, &format!("flexlab/{rig_id}/bogus"), "unknown-key"),
        1
    );
    assert_eq!(
        quarantined(&summary, &key(Topic::Events), "stop-implausible"),
        2
    );
    assert_eq!(
        quarantined(&summary, &key(Topic::Events), "stop-malformed"),
        1
    );
    assert_eq!(
        quarantined(&summary, &key(Topic::Events), "stop-contradicted"),
        1
    );
    assert_eq!((stats.stops_ignored, stats.stops_revoked), (3, 1));
    assert_eq!(stats.quarantined_total(), 10, "{:?}", stats.quarantined);
    assert_eq!(stats.rig_last_index, Some(n - 1));
    // The file holds the start and the genuine stop only, and names what was quarantined.
    let s = read_session(&path).expect("read");
    let events: Vec<SessionEvent> = s.decode_all().expect("events");
    assert_eq!(
        events
            .iter()
            .map(|e| (e.index, e.kind.as_str()))
            .collect::<Vec<_>>(),
        vec![(0, "start"), (n, "stop")]
    );
    let q = s
        .metadata("flexlab.quarantine")
        .expect("flexlab.quarantine");
    assert_eq!(
        q[&format!("{} index-ahead", key(Topic::ActuatorCurrent))],
        "1"
    );
    assert!(q.keys().any(|k| k.starts_with("example.")), "{q:?}");
    let _ = std::fs::remove_file(&path);
}

#[test]
fn forged_runs_conflicts_and_backwards_indexes_cost_no_genuine_sample() {
    let rig_id = "forged1";
    let mut opts = RecordOptions::new(rig_id);
    opts.until_stop = true;
    opts.wait_rig = Some(Duration::from_secs(20));
    let rec = start_recorder("forged.mcap", opts);
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    let n = 3000u64;
    let current =
        |k: u64, a: f64| MotorCurrent::new(k, k.saturating_mul(1_000_000), a).encode_to_vec();
    rig.start(0);
    let mut forged = 0u64;
    for k in 0..n {
        rig.sample(k);
        match k {
            // One well-formed sample 100 000 ahead.
            300 => {
                rig.put(Topic::ActuatorCurrent, current(k + 100_000, 0.1));
                forged += 1;
            }
            // 20 samples 300 ahead, one beside each genuine one (in sequence).
            600..=619 => {
                rig.put(Topic::ActuatorCurrent, current(k + 300, 9.0));
                forged += 1;
            }
            // 16 in sequence at 2^63, in one burst; then at u64::MAX − 15 ….
            900 | 1200 => {
                let base = if k == 900 { 1 << 63 } else { u64::MAX - 15 };
                for j in 0..16 {
                    rig.put(Topic::ActuatorCurrent, current(base + j, 0.1));
                    forged += 1;
                }
            }
            // Backwards indexes (a copy, another payload), a conflicting copy, a repeat, an
            // empty aux payload.
            1500 => {
                rig.put(Topic::ActuatorCurrent, current(10, 0.1));
                rig.put(Topic::ActuatorCurrent, current(1400, 0.3));
                rig.put(Topic::ActuatorCurrent, current(k, 5.0));
                rig.put(Topic::ActuatorCurrent, current(k, 0.1));
                rig.put(
                    Topic::AuxEncoders,
                    AuxEncoders::new(k, k * 1_000_000, Vec::new()).encode_to_vec(),
                );
                forged += 4;
            }
            _ => {}
        }
    }
    rig.event(n, "stop", &format!("samples={n} last_index={}", n - 1));
    std::thread::sleep(Duration::from_millis(300));
    let (stats, summary, path) = rec.join_within(Duration::from_secs(30));
    rig.close();

    // The rig's own stop is believed: the recording ends at its run's end, nothing lost.
    assert_eq!(stats.ending, Ending::RunStop, "{stats:?}");
    assert_eq!(stats.rig_last_index, Some(n - 1));
    assert_eq!(stats.stops_ignored, 0, "{stats:?}");
    for t in SAMPLE_TOPICS {
        assert_eq!(
            indices(&path, t),
            (0..n).collect::<Vec<_>>(),
            "{t}: every genuine sample, nothing else"
        );
        let c = summary.channel(&t.key(rig_id)).expect("channel");
        assert_eq!(
            (c.gaps.missing, c.gaps.duplicates, c.gaps.restarts),
            (0, 0, 0),
            "{t}"
        );
    }
    let s = read_session(&path).expect("read");
    let values: Vec<MotorCurrent> = s.decode_all().expect("currents");
    assert!(
        values.iter().all(|m| m.current == Some(0.1)),
        "a forged value was written"
    );
    // Every forged message counted, by reason.
    let cur = Topic::ActuatorCurrent.key(rig_id);
    assert_eq!(quarantined(&summary, &cur, "index-ahead"), 1 + 20 + 32);
    assert_eq!(quarantined(&summary, &cur, "conflict"), 2);
    assert_eq!(quarantined(&summary, &cur, "duplicate"), 2);
    let aux = Topic::AuxEncoders.key(rig_id);
    assert_eq!(quarantined(&summary, &aux, "incomplete"), 1);
    assert_eq!(
        stats.quarantined_total(),
        forged + 1,
        "{:?}",
        stats.quarantined
    );
    assert_eq!(stats.runs_followed, 0);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn a_rig_that_vanishes_without_its_stop_ends_the_recording_and_says_so() {
    let rig_id = "vanish1";
    let mut opts = RecordOptions::new(rig_id);
    opts.until_stop = true;
    let rec = start_recorder("vanish.mcap", opts);
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    rig.start(0);
    for k in 0..200 {
        rig.sample(k);
    }
    std::thread::sleep(Duration::from_millis(100));
    // Like `kill -9`: the session goes, its token with it, no stop event.
    rig.close();
    let (stats, _summary, path) = rec.join_within(Duration::from_secs(15));
    assert_eq!(
        stats.ending,
        Ending::RigVanished { after: Some(199) },
        "{stats:?}"
    );
    assert!(stats.rig_gone_without_stop);
    assert_eq!(indices(&path, Topic::ActuatorEncoder).len(), 200);
    let _ = std::fs::remove_file(&path);
}

#[test]
fn no_rig_within_wait_rig_gives_up() {
    let mut opts = RecordOptions::new("nobody1");
    opts.wait_rig = Some(Duration::from_millis(800));
    let t0 = Instant::now();
    let rec = start_recorder("nobody.mcap", opts);
    let (stats, summary, path) = rec.join_within(Duration::from_secs(15));
    assert!(matches!(stats.ending, Ending::NoRig { .. }), "{stats:?}");
    assert!(!stats.rig_seen);
    assert_eq!(summary.messages, 0);
    assert!(t0.elapsed() < Duration::from_secs(10));
    let _ = std::fs::remove_file(&path);
}

#[test]
fn the_lost_head_and_tail_of_a_run_count_as_missing() {
    let rig_id = "tail1";
    let mut opts = RecordOptions::new(rig_id);
    opts.until_stop = true;
    let rec = start_recorder("tail.mcap", opts);
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    // The run starts at 0, the recorder receives 1480..2000 only, the rig's last is 2499.
    rig.start(0);
    for k in 1480..2000 {
        rig.sample(k);
    }
    rig.event(2500, "stop", "samples=2500 last_index=2499");
    std::thread::sleep(Duration::from_millis(200));
    let (stats, summary, path) = rec.join_within(Duration::from_secs(15));
    rig.close();
    assert_eq!(stats.ending, Ending::RunStop);
    for t in SAMPLE_TOPICS {
        let g = &summary.channel(&t.key(rig_id)).expect("channel").gaps;
        assert_eq!(g.missing, 1480 + 500, "{t}: {g:?}");
        let missing: Vec<(u64, u64)> = g.segments[0]
            .missing
            .iter()
            .map(|r| (r.first, r.last))
            .collect();
        assert_eq!(missing, vec![(0, 1479), (2000, 2499)], "{t}");
    }
    // The file's gap report says the same.
    let s = read_session(&path).expect("read");
    let gaps = s.gaps().expect("gaps").expect("a gap report");
    assert_eq!(gaps[&Topic::AuxEncoders.key(rig_id)].missing, 1980);

    // The older stop form (event index one past the last sample) is read too.
    let rig_id = "tail2";
    let mut opts = RecordOptions::new(rig_id);
    opts.until_stop = true;
    let rec = start_recorder("tail2.mcap", opts);
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    rig.start(0);
    for k in 0..100 {
        rig.sample(k);
    }
    rig.event(150, "stop", "samples=150 overruns=0 lockstep_timeouts=0");
    let (stats, summary, path2) = rec.join_within(Duration::from_secs(15));
    rig.close();
    assert_eq!(stats.rig_last_index, Some(149));
    let g = &summary
        .channel(&Topic::ActuatorCurrent.key(rig_id))
        .expect("channel")
        .gaps;
    assert_eq!(g.missing, 50, "{g:?}");
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&path2);
}

#[test]
fn a_restart_announced_by_the_rig_is_a_new_segment_not_duplicates() {
    let rig_id = "restart1";
    let rec = start_recorder("restart.mcap", RecordOptions::new(rig_id));
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    rig.start(0);
    for k in 0..300 {
        rig.sample(k);
    }
    rig.event(300, "stop", "samples=300 last_index=299");
    // The second run resumes the numbering a little lower (the rig was restarted with a
    // --start-index), and from 0 again in a third run.
    rig.start(250);
    for k in 250..400 {
        rig.sample(k);
    }
    rig.event(400, "stop", "samples=150 last_index=399");
    rig.start(0);
    for k in 0..50 {
        rig.sample(k);
    }
    rig.event(50, "stop", "samples=50 last_index=49");
    std::thread::sleep(Duration::from_millis(300));
    let (stats, summary, path) = rec.stop_now();
    rig.close();
    assert_eq!(stats.runs, 3);
    assert_eq!(stats.quarantined_total(), 0, "{:?}", stats.quarantined);
    for t in SAMPLE_TOPICS {
        let g = &summary.channel(&t.key(rig_id)).expect("channel").gaps;
        assert_eq!(
            (g.restarts, g.duplicates, g.missing),
            (2, 0, 0),
            "{t}: {g:?}"
        );
        assert_eq!(g.received, 500, "{t}");
    }
    let ev = &summary
        .channel(&Topic::Events.key(rig_id))
        .expect("events")
        .gaps;
    assert_eq!((ev.restarts, ev.duplicates), (2, 0), "{ev:?}");
    let _ = std::fs::remove_file(&path);
}

/// A controller that stops while the rig runs on (a free-running rig, a bridge to a
/// real-time target) does not end `--until-stop`: the rig's samples after it are recorded
/// up to the rig's own stop, here 1.5 s later (the recorder's linger is 0.5 s).
#[test]
fn a_controllers_stop_does_not_cut_off_a_rig_that_runs_on() {
    let rig_id = "runs-on";
    let mut opts = RecordOptions::new(rig_id);
    opts.until_stop = true;
    let rec = start_recorder("runs-on.mcap", opts);
    let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
    rig.start(0);
    for k in 0..300 {
        rig.sample(k);
        if k < 200 {
            rig.put(
                Topic::CommandCurrent,
                flexlab_schemas::CurrentCommand::new(k, k * 1_000_000, 0.1, false).encode_to_vec(),
            );
        }
    }
    // The controller's own stop: its zero command for sample 200.
    rig.put(
        Topic::CommandCurrent,
        flexlab_schemas::CurrentCommand::new(200, 200_000_000, 0.0, false).encode_to_vec(),
    );
    rig.event(200, "stop", "reason=completed steps=200");
    // The rig runs on at 1 kHz for 1.5 s, then stops.
    for k in 300..1800 {
        rig.sample(k);
        std::thread::sleep(Duration::from_millis(1));
    }
    rig.event(1800, "stop", "samples=1800 last_index=1799");
    let (stats, summary, path) = rec.join_within(Duration::from_secs(20));
    rig.close();
    assert_eq!(stats.ending, Ending::RunStop);
    assert_eq!(stats.rig_last_index, Some(1799));
    for t in SAMPLE_TOPICS {
        let g = &summary.channel(&t.key(rig_id)).expect("channel").gaps;
        assert_eq!(g.missing, 0, "{t}: {g:?}");
        assert_eq!(indices(&path, t), (0..1800).collect::<Vec<_>>(), "{t}");
    }
    let _ = std::fs::remove_file(&path);
}

/// A sample lost just before the end: the few that follow it are the rig's when its stop
/// names their last index (they are kept, the lost one counted missing), and a controller's
/// commands after a lost one likewise when its stop names their end. A tail that does not
/// end where the stop says stays quarantined, counted.
#[test]
fn a_short_tail_after_a_loss_is_kept_where_the_stop_names_its_end() {
    let command = |rig: &FakeRig, k: u64| {
        rig.put(
            Topic::CommandCurrent,
            flexlab_schemas::CurrentCommand::new(k, k * 1_000_000, 0.1, false).encode_to_vec(),
        );
    };
    for (rig_id, last_named, kept) in [("short-tail", 499, true), ("short-tail-far", 505, false)] {
        let mut opts = RecordOptions::new(rig_id);
        opts.until_stop = true;
        let rec = start_recorder(&format!("{rig_id}.mcap"), opts);
        let rig = FakeRig::connect(&rec.endpoint, rig_id, true);
        rig.start(0);
        for k in (0..500).filter(|&k| k != 495) {
            rig.sample(k);
            if k != 395 && k < 400 {
                command(&rig, k);
            }
        }
        // The controller's stop names its last command, 399; the rig's stop its last sample.
        rig.event(399, "stop", "reason=completed steps=399");
        rig.event(
            last_named + 1,
            "stop",
            &format!("samples={} last_index={last_named}", last_named + 1),
        );
        let (stats, summary, path) = rec.join_within(Duration::from_secs(20));
        rig.close();
        assert_eq!(stats.ending, Ending::RunStop);
        let tail: Vec<u64> = (496..500).collect();
        for t in SAMPLE_TOPICS {
            let got = indices(&path, t);
            assert_eq!(
                got.ends_with(&tail),
                kept,
                "{rig_id} {t}: {:?}",
                &got[got.len() - 6..]
            );
            assert!(!got.contains(&495));
            let q = quarantined(&summary, &t.key(rig_id), "index-ahead");
            assert_eq!(q, if kept { 0 } else { 4 }, "{rig_id} {t}");
        }
        // The commands' tail after the lost 395: 396..=399, kept by the controller's stop.
        let commands = indices(&path, Topic::CommandCurrent);
        assert!(
            commands.ends_with(&[396, 397, 398, 399]),
            "{rig_id}: {commands:?}"
        );
        assert_eq!(stats.stops_ignored, 0, "{rig_id}");
        let _ = std::fs::remove_file(&path);
    }
}
