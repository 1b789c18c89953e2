//! The controller against a hostile peer on the rig's keys, in process over loopback zenoh
//! (each test on its own free port):
//!
//! (a) a forger publishing on `actuator/current` and `actuator/encoder` — indexes u64::MAX
//!     and 2^63, far ahead, a complete sample 500 ahead (inside the index jump limit, ahead
//!     of the time since the rig's last one), stale, NaN/∞ values, garbage and empty
//!     payloads, bursts — changes no command: the lab node's closed loop against a lockstep
//!     rig, as a controller and as an experiment, gives the same command bits as the same
//!     run without the forger, every forged record is counted, and the motor ends at zero;
//! (b) a log that fails mid-run (an error) and one that panics: either way 0 A is
//!     commanded for the next sample and a `stop` event says why.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use flexlab_model::{ActuatorSample, RigConfig, SensorFrame};
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_lab, LabOptions, LabReport, LabRole};
use flexlab_nodes::{run_rig_node, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_pipeline::control::StopReason;
use flexlab_pipeline::sink::{ControlSink, EventSink, ExperimentSink};
use flexlab_pipeline::{Design, LawKind, PipelineOutput, PipelineParams};
use flexlab_schemas::{ActuatorEncoder, CurrentCommand, MotorCurrent, SessionEvent, Topic};
use prost::Message;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Samples the controller steps; the rig runs one more (the stop's zero command answers it).
const STEPS: u64 = 1200;

/// What the log is told to do at one sample.
#[derive(Clone, Copy, PartialEq)]
enum Fail {
    Never,
    ErrorAt(u64),
    PanicAt(u64),
}

/// A sink keeping the commands as bits; it can fail on purpose.
struct Capture {
    commands: Vec<(u64, u64)>,
    fail: Fail,
}

impl ControlSink for Capture {
    fn sample(
        &mut self,
        _: u64,
        s: &ActuatorSample,
        _: Option<(&PipelineOutput, &[f64])>,
        command: Option<(f64, bool)>,
    ) -> Result<(), String> {
        self.answered(s.index, command)
    }
}

impl Capture {
    fn answered(&mut self, index: u64, command: Option<(f64, bool)>) -> Result<(), String> {
        match self.fail {
            Fail::ErrorAt(k) if index == k => return Err("disk gone".into()),
            Fail::PanicAt(k) if index == k => panic!("the log panicked at sample {k}"),
            _ => {}
        }
        if let Some((c, _)) = command {
            self.commands.push((index, c.to_bits()));
        }
        Ok(())
    }
}

/// An experiment logs frames (the ground truth with each sample).
impl ExperimentSink for Capture {
    fn frame(
        &mut self,
        _: u64,
        f: &SensorFrame,
        _: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String> {
        self.answered(f.actuator.index, Some(command))
    }
}

impl EventSink for Capture {
    fn event(&mut self, _: u64, _: u64, _: u64, _: &str, _: &str) -> Result<(), String> {
        Ok(())
    }
}

/// Everything published on `command/current` and `events`, as the rig side sees it.
#[derive(Default)]
struct Observed {
    commands: Vec<CurrentCommand>,
    events: Vec<SessionEvent>,
}

struct Run {
    result: std::thread::Result<Result<LabReport, flexlab_nodes::NodeError>>,
    commands: Vec<(u64, u64)>,
    observed: Observed,
    forged: u64,
    /// The current the rig applied over its last interval (its own report).
    final_command: f64,
}

/// A forger: reads the rig's progress from `actuator/encoder` and, while the run is in
/// samples 100..900, publishes hostile records on the actuator keys. Returns how many.
fn forge(session: zenoh::Session, rig_id: String, done: Arc<AtomicBool>) -> u64 {
    let seen = Arc::new(AtomicU64::new(0));
    let seen2 = seen.clone();
    let _sub = session
        .declare_subscriber(Topic::ActuatorEncoder.key(&rig_id))
        .callback(move |s| {
            // The rig's index moves one sample at a time with finite positions; the
            // forger's own records (which this session also receives) jump or are not
            // finite. (Following its own records, its "stale" ones would become plausible
            // samples ahead of the rig: a forgery only access control can stop.)
            if let Ok(m) = ActuatorEncoder::decode(&*s.payload().to_bytes()) {
                let k = seen2.load(Ordering::Relaxed);
                let finite = m.position.is_some_and(f64::is_finite);
                if finite && m.index > k && m.index <= k + 50 {
                    seen2.store(m.index, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .expect("forger subscriber");
    // Blocking publishers: every forged record is delivered, so the count must match.
    let publisher = |t: Topic| {
        session
            .declare_publisher(t.key(&rig_id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .expect("forger publisher")
    };
    let current = publisher(Topic::ActuatorCurrent);
    let encoder = publisher(Topic::ActuatorEncoder);
    let mut sent = 0u64;
    let mut round = 0u64;
    // At most two rounds per genuine sample, and none in the last 200 samples: what it
    // sent has reached the controller before the run ends, however loaded the machine
    // (records still in flight when the controller stops could not be counted).
    let (mut last_k, mut rounds_at_k) = (0u64, 0u32);
    let deadline = Instant::now() + Duration::from_secs(120);
    while !done.load(Ordering::Relaxed) && Instant::now() < deadline {
        let k = seen.load(Ordering::Relaxed);
        if !(100..800).contains(&k) {
            std::thread::sleep(Duration::from_millis(1));
            if k >= 800 {
                break;
            }
            continue;
        }
        if k != last_k {
            (last_k, rounds_at_k) = (k, 0);
        }
        if rounds_at_k >= 2 {
            std::thread::sleep(Duration::from_micros(100));
            continue;
        }
        rounds_at_k += 1;
        round += 1;
        let mut put = |p: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>| {
            p.put(bytes).wait().expect("forged put");
            sent += 1;
        };
        // Far ahead: an index the run can never reach, with plausible values.
        for i in [u64::MAX, 1 << 63, k + 5000] {
            put(&current, MotorCurrent::new(i, i, 0.5).encode_to_vec());
            put(
                &encoder,
                ActuatorEncoder::new(i, i, 0.0, 0.0).encode_to_vec(),
            );
        }
        // A complete sample inside the index jump limit, but ahead of the time since the
        // rig's last one: it must not be taken for the next sample.
        put(&current, MotorCurrent::new(k + 500, 0, 1.5).encode_to_vec());
        put(
            &encoder,
            ActuatorEncoder::new(k + 500, 0, 0.0, 0.0).encode_to_vec(),
        );
        // Stale: already answered.
        put(
            &current,
            MotorCurrent::new(k.saturating_sub(3), 0, 1.9).encode_to_vec(),
        );
        // Non-finite values at the next index.
        put(
            &current,
            MotorCurrent::new(k + 1, 0, f64::NAN).encode_to_vec(),
        );
        put(
            &encoder,
            ActuatorEncoder::new(k + 1, 0, f64::INFINITY, 0.0).encode_to_vec(),
        );
        // Garbage and empty payloads.
        put(&current, vec![0xff; 7]);
        put(&encoder, vec![0x08]);
        put(&current, Vec::new());
        // Every tenth round, a burst of stale records.
        if round.is_multiple_of(10) {
            for _ in 0..100 {
                put(
                    &encoder,
                    ActuatorEncoder::new(0, 0, 0.1, 0.0).encode_to_vec(),
                );
            }
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    sent
}

fn run(rig_id: &str, role: LabRole, hostile: bool, fail: Fail) -> Run {
    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    let rig_session = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .expect("rig session");
    let peer = |what: &str| {
        ZenohOptions::connect_to(ep.clone())
            .open(Role::Connect)
            .unwrap_or_else(|e| panic!("{what} session: {e}"))
    };
    let control_session = peer("controller");
    let cfg = RigConfig::lab();

    let observed = Arc::new(Mutex::new(Observed::default()));
    let (o1, o2) = (observed.clone(), observed.clone());
    let _commands = rig_session
        .declare_subscriber(Topic::CommandCurrent.key(rig_id))
        .callback(move |s| {
            if let Ok(c) = CurrentCommand::decode(&*s.payload().to_bytes()) {
                o1.lock().unwrap().commands.push(c);
            }
        })
        .wait()
        .expect("command observer");
    let _events = rig_session
        .declare_subscriber(Topic::Events.key(rig_id))
        .callback(move |s| {
            if let Ok(e) = SessionEvent::decode(&*s.payload().to_bytes()) {
                o2.lock().unwrap().events.push(e);
            }
        })
        .wait()
        .expect("event observer");

    let mut node = RigNodeOptions::new(rig_id);
    node.pace = Pace::Lockstep {
        timeout: Duration::from_secs(2),
    };
    node.samples = Some(STEPS + 1);
    node.wait_subscribers = Some(Duration::from_secs(20));
    let cfg2 = cfg.clone();
    let rig_stop = Arc::new(AtomicBool::new(false));
    let rig_stop2 = rig_stop.clone();
    let rig = std::thread::spawn(move || {
        let r = run_rig_node(&rig_session, &cfg2, &node, &rig_stop2);
        (r, rig_session)
    });

    let done = Arc::new(AtomicBool::new(false));
    let forger = hostile.then(|| {
        let (s, id, d) = (peer("forger"), rig_id.to_string(), done.clone());
        std::thread::spawn(move || forge(s, id, d))
    });

    let design = Design::new(PipelineParams::from_truth(&cfg)).expect("design");
    let pipeline = design.pipeline(LawKind::Lqr, cfg.target).expect("pipeline");
    let mut opts = LabOptions::controller(rig_id, "lqr");
    opts.role = role;
    opts.current_limit = cfg.current_limit;
    opts.samples = Some(STEPS);
    // Lockstep over loopback in a debug build with a forger beside it: the watchdog
    // guards against a dead rig, not against this machine's scheduling.
    opts.limits.watchdog_ns = 3_000_000_000;
    let stop = AtomicBool::new(false);
    let mut sink = Capture {
        commands: Vec::new(),
        fail,
    };
    let t0 = Instant::now();
    let result = catch_unwind(AssertUnwindSafe(|| {
        run_lab(
            &control_session,
            &opts,
            pipeline,
            &mut sink,
            &stop,
            move || t0.elapsed().as_nanos() as u64,
        )
    }));
    done.store(true, Ordering::Relaxed);
    let forged = forger.map_or(0, |f| f.join().expect("forger thread"));
    // A run the controller left early would hold the lockstep rig in its timeouts.
    std::thread::sleep(Duration::from_millis(300));
    rig_stop.store(true, Ordering::Relaxed);
    let (rig_report, _rig_session) = rig.join().expect("rig thread");
    let rig_report = rig_report.expect("rig node");
    // Let the last command and event reach the observers.
    std::thread::sleep(Duration::from_millis(200));
    let observed = std::mem::take(&mut *observed.lock().unwrap());
    Run {
        result,
        commands: sink.commands,
        observed,
        forged,
        final_command: rig_report.final_command,
    }
}

/// The last command the rig side saw, and the controller's stop event (the rig's own
/// follows it).
fn last_command_and_stop(o: &Observed) -> (CurrentCommand, SessionEvent) {
    let last = o.commands.iter().max_by_key(|c| c.index).expect("commands");
    let stop = o
        .events
        .iter()
        .rev()
        .find(|e| {
            e.kind == "stop"
                && (e.detail.starts_with("reason=") || e.detail.starts_with("experiment="))
        })
        .expect("the controller's stop event");
    (last.clone(), stop.clone())
}

#[test]
fn a_forger_on_the_actuator_keys_changes_no_command_and_everything_it_sends_is_counted() {
    let clean = run("hostile-clean", LabRole::Controller, false, Fail::Never);
    let clean_report = clean
        .result
        .as_ref()
        .expect("no panic")
        .as_ref()
        .expect("clean run");
    assert_eq!(clean_report.stop, StopReason::Completed { samples: STEPS });
    for (id, role) in [
        ("hostile-forged", LabRole::Controller),
        ("hostile-forged-experiment", LabRole::Experiment),
    ] {
        let hostile = run(id, role, true, Fail::Never);
        let report = hostile
            .result
            .as_ref()
            .expect("no panic")
            .as_ref()
            .expect("hostile run");
        forged_records_were_refused(&clean, &hostile, report, role);
    }
}

fn forged_records_were_refused(clean: &Run, hostile: &Run, report: &LabReport, role: LabRole) {
    assert_eq!(report.stop, StopReason::Completed { samples: STEPS });
    assert_eq!(report.samples, STEPS);
    eprintln!(
        "forged {} records; refused {:?}, {} undecodable, {} dropped, received {:?}",
        hostile.forged, report.rejected, report.undecodable, report.dropped, report.received
    );
    // The forger ran and sent every kind of record.
    assert!(hostile.forged > 500, "forged {}", hostile.forged);
    // Every forged record was refused and counted, none reached the pipeline.
    let refused = report.rejected.total() + report.undecodable;
    assert_eq!(
        refused, hostile.forged,
        "refused {refused} of {} forged: {:?}, {} undecodable",
        hostile.forged, report.rejected, report.undecodable
    );
    assert!(report.rejected.implausible_index > 0);
    // Stale records: other bytes for samples already taken (the channel remembers them).
    assert!(report.rejected.conflicting > 0);
    assert!(report.rejected.non_finite > 0);
    assert!(report.undecodable > 0);
    // The same command bits as without the forger.
    assert_eq!(hostile.commands.len(), STEPS as usize);
    assert_eq!(hostile.commands, clean.commands);
    // The motor ends at zero: the last command for the sample after the last one stepped.
    let (last, stop) = last_command_and_stop(&hostile.observed);
    assert_eq!((last.index, last.current()), (STEPS, 0.0));
    let completed = match role {
        LabRole::Controller => "reason=completed",
        LabRole::Experiment => "completed samples=1200",
    };
    assert!(stop.detail.contains(completed), "{}", stop.detail);
    assert_eq!(
        hostile.final_command, 0.0,
        "the rig's applied current at the end"
    );
}

#[test]
fn a_failing_or_panicking_log_still_commands_zero_and_announces_the_stop() {
    let failed = run(
        "hostile-error",
        LabRole::Controller,
        false,
        Fail::ErrorAt(300),
    );
    let e = failed
        .result
        .expect("an error, not a panic")
        .expect_err("the log error ends the run");
    assert!(e.to_string().contains("disk gone"), "{e}");
    let (last, stop) = last_command_and_stop(&failed.observed);
    assert_eq!((last.index, last.current()), (301, 0.0));
    assert!(stop.detail.contains("reason=fault"), "{}", stop.detail);
    assert!(stop.detail.contains("disk gone"), "{}", stop.detail);
    assert_eq!(
        failed.final_command, 0.0,
        "the rig's applied current at the end"
    );

    let panicked = run(
        "hostile-panic",
        LabRole::Experiment,
        false,
        Fail::PanicAt(300),
    );
    assert!(panicked.result.is_err(), "the sink's panic unwinds");
    let (last, stop) = last_command_and_stop(&panicked.observed);
    assert_eq!((last.index, last.current()), (301, 0.0));
    assert_eq!(
        panicked.final_command, 0.0,
        "the rig's applied current at the end"
    );
    assert!(stop.detail.contains("reason=panic"), "{}", stop.detail);
}
