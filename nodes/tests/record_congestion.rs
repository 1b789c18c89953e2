//! The recorder under congestion: a free-running rig node (`Pace::Free`, 20 000 samples)
//! publishes over loopback zenoh to the recorder while busy loops hog both cores (bounded in
//! time). Either every sample is recorded, or every lost one is counted: the rig's `stop`
//! event names its last index, so received + missing = published on every sample channel,
//! and the recorder's ending says when the run's end was not seen.
//!
//! The test plays the rig's end of run as the rig does it with presence: its liveliness
//! token, and, after its `stop` event, the drain query (the recorder's reply must reach the
//! last index) before it closes its session: closing with messages still queued loses them.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::record::{record, unix_time_ns, Ending, RecordOptions};
use flexlab_nodes::{run_rig_node, Excitation, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_recorder::{SessionInfo, SessionWriter};
use flexlab_schemas::presence::{alive_wildcard, drain_key, parse_token, rig_token, DrainReply};
use flexlab_schemas::Topic;
use zenoh::Wait;

/// Busy loops on every core until `stop` or `limit`.
fn hog(stop: Arc<AtomicBool>, limit: Duration) -> Vec<std::thread::JoinHandle<u64>> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    (0..cores)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let t0 = Instant::now();
                let mut x = 1u64;
                while !stop.load(Ordering::Relaxed) && t0.elapsed() < limit {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                }
                x
            })
        })
        .collect()
}

#[test]
fn a_free_running_rig_under_a_cpu_hog_loses_nothing_or_counts_every_loss() {
    let rig_id = "congest1";
    let n = 20_000u64;
    let endpoint = loopback_endpoint(free_loopback_port().expect("port"));
    let rig_session = ZenohOptions::listen_on(endpoint.clone())
        .open(Role::Listen)
        .expect("rig session");
    let rec_session = ZenohOptions::connect_to(endpoint)
        .open(Role::Connect)
        .expect("recorder session");
    let path: PathBuf =
        std::env::temp_dir().join(format!("flexlab-congestion-{}.mcap", std::process::id()));
    let stop = Arc::new(AtomicBool::new(false));
    let rec_stop = stop.clone();
    let rec_path = path.clone();
    let recorder = std::thread::spawn(move || {
        let mut writer = SessionWriter::create(&rec_path, SessionInfo::new("test", unix_time_ns()))
            .expect("file");
        let mut opts = RecordOptions::new(rig_id);
        opts.until_stop = true;
        opts.duration = Some(Duration::from_secs(60));
        let stats = record(
            &rec_session,
            &opts,
            &mut writer,
            &rec_stop,
            unix_time_ns,
            |_| {},
        )
        .expect("record");
        let summary = writer.finish().expect("finish");
        let _ = rec_session.close().wait();
        (stats, summary)
    });

    let hog_stop = Arc::new(AtomicBool::new(false));
    let hog_s = std::env::var("FLEXLAB_HOG_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(25);
    let hogs = hog(hog_stop.clone(), Duration::from_secs(hog_s));
    let cfg = RigConfig::lab();
    let mut opts = RigNodeOptions::new(rig_id);
    opts.pace = Pace::Free;
    opts.excite = Some(Excitation::multisine());
    opts.samples = Some(n);
    opts.wait_subscribers = Some(Duration::from_secs(20));
    let token = rig_session
        .liveliness()
        .declare_token(rig_token(rig_id))
        .wait()
        .expect("rig token");
    let t0 = Instant::now();
    let report = run_rig_node(&rig_session, &cfg, &opts, &AtomicBool::new(false)).expect("rig");
    let rig_s = t0.elapsed().as_secs_f64();
    let drained = drain(&rig_session, rig_id, n - 1, Duration::from_secs(40));
    let drain_s = t0.elapsed().as_secs_f64() - rig_s;
    drop(token);
    let _ = rig_session.close().wait();
    assert_eq!(report.samples, n);

    let limit = Instant::now() + Duration::from_secs(30);
    while !recorder.is_finished() && Instant::now() < limit {
        std::thread::sleep(Duration::from_millis(20));
    }
    stop.store(true, Ordering::SeqCst);
    let (stats, summary) = recorder.join().expect("recorder");
    hog_stop.store(true, Ordering::SeqCst);
    for h in hogs {
        let _ = h.join();
    }
    let _ = std::fs::remove_file(&path);

    let mut lost = 0;
    for t in [
        Topic::ActuatorCurrent,
        Topic::ActuatorEncoder,
        Topic::AuxEncoders,
        Topic::CommandCurrent,
    ] {
        let c = summary.channel(&t.key(rig_id)).expect("channel");
        let g = &c.gaps;
        eprintln!(
            "congestion: {t}: {} written, {} received, {} missing, {} duplicates ({rig_s:.1} s for the rig)",
            c.messages, g.received, g.missing, g.duplicates
        );
        lost += g.missing;
        if stats.ending == Ending::RunStop {
            // The end of the run was seen: every published sample is received or missing.
            assert_eq!(g.received + g.missing, n, "{t}: {g:?}");
        }
    }
    assert_eq!(stats.quarantined_total(), 0, "{:?}", stats.quarantined);
    match stats.ending {
        Ending::RunStop => assert_eq!(stats.rig_last_index, Some(n - 1)),
        // The stop event itself was lost: the recording says the rig vanished without it.
        Ending::RigVanished { .. } => assert!(stats.rig_gone_without_stop),
        other => panic!("the recording ended with {other:?}"),
    }
    eprintln!(
        "congestion: {lost} samples lost in all, ending {:?}; drained: {drained} after {drain_s:.1} s",
        stats.ending
    );
    if drained {
        // The recorder said it held the last index: nothing may be missing.
        assert_eq!(lost, 0);
    }
}

/// The rig's drain: ask every recorder present until one holds `last` on every channel
/// the rig published, or `limit`.
fn drain(session: &zenoh::Session, rig_id: &str, last: u64, limit: Duration) -> bool {
    let channels = [
        "actuator/current",
        "actuator/encoder",
        "aux/encoders",
        "command/current",
    ];
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        let mut names = Vec::new();
        if let Ok(replies) = session.liveliness().get(alive_wildcard(rig_id)).wait() {
            while let Ok(Some(r)) = replies.recv_timeout(Duration::from_secs(2)) {
                if let Ok(s) = r.result() {
                    if let Some((_, flexlab_schemas::presence::Role::Recorder, name)) =
                        parse_token(s.key_expr().as_str())
                    {
                        names.push(name.to_string());
                    }
                }
            }
        }
        for name in names {
            if let Ok(replies) = session.get(drain_key(rig_id, &name)).wait() {
                while let Ok(Some(r)) = replies.recv_timeout(Duration::from_secs(2)) {
                    let reached = r
                        .result()
                        .ok()
                        .and_then(|s| DrainReply::decode(&s.payload().to_bytes()));
                    if reached.is_some_and(|d| d.has_reached(&channels, last)) {
                        return true;
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    false
}
