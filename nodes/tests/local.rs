//! The in-process lockstep loop ([`run_local`]) logs exactly what the zenoh experiment
//! logs from a lockstep rig node: same frames, commands, estimates and events, bit for bit
//! (only the log times differ: wall clock over zenoh, sample time in process).

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use flexlab_model::{ActuatorSample, RigConfig, SensorFrame};
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_lab, LabOptions};
use flexlab_nodes::{run_rig_node, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_pipeline::experiment::lockstep::{run_local, LocalRun};
use flexlab_pipeline::experiment::plan::{ClosedLoop, ExperimentPlan};
use flexlab_pipeline::experiment::Experiment;
use flexlab_pipeline::sink::{ControlSink, EventSink, ExperimentSink};
use flexlab_pipeline::{PipelineOutput, PipelineParams};
use flexlab_rig::Rig;
use flexlab_schemas::{ActuatorEncoder, MotorCurrent, Topic};
use prost::Message;
use zenoh::Wait;

/// One logged frame as bits: index, time, signals, pipeline output and estimate, command.
type FrameBits = (u64, u64, Vec<u64>, Vec<u64>, (u64, bool));

/// Everything a sink receives except the log times, as bits.
#[derive(Default, Debug, PartialEq)]
struct Capture {
    frames: Vec<FrameBits>,
    events: Vec<(u64, u64, String, String)>,
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

impl ExperimentSink for Capture {
    fn frame(
        &mut self,
        _log_ns: u64,
        f: &SensorFrame,
        pipeline: Option<(&PipelineOutput, &[f64])>,
        command: (f64, bool),
    ) -> Result<(), String> {
        let a = f.actuator;
        let mut signals = bits(&[a.current, a.position, a.velocity]);
        signals.extend(bits(&f.aux));
        let pipe = pipeline.map_or(Vec::new(), |(o, e)| {
            let mut v = bits(&[o.disturbance, o.reaction_force, o.command.current]);
            v.extend(bits(e));
            v
        });
        self.frames.push((
            a.index,
            a.time_ns,
            signals,
            pipe,
            (command.0.to_bits(), command.1),
        ));
        Ok(())
    }
}

/// An experiment logs frames, never a controller's samples.
impl ControlSink for Capture {
    fn sample(
        &mut self,
        _: u64,
        s: &ActuatorSample,
        _: Option<(&PipelineOutput, &[f64])>,
        _: Option<(f64, bool)>,
    ) -> Result<(), String> {
        Err(format!("sample {} logged as a controller's", s.index))
    }
}

impl EventSink for Capture {
    fn event(
        &mut self,
        _log_ns: u64,
        index: u64,
        time_ns: u64,
        kind: &str,
        detail: &str,
    ) -> Result<(), String> {
        self.events
            .push((index, time_ns, kind.to_string(), detail.to_string()));
        Ok(())
    }
}

fn over_zenoh(cfg: &RigConfig, plan: ExperimentPlan, id: &str) -> Capture {
    over_zenoh_beside(cfg, plan, id, false).0
}

/// The experiment over zenoh; with `forger`, a peer that answers genuine samples 100 and
/// 200 with a forged complete sample (current and encoder) 500 and 50 ahead. Returns the
/// capture and the records the experiment refused.
fn over_zenoh_beside(
    cfg: &RigConfig,
    plan: ExperimentPlan,
    id: &str,
    forger: bool,
) -> (Capture, u64) {
    let ep = loopback_endpoint(free_loopback_port().expect("a free port"));
    let rig_session = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .expect("rig session");
    let peer = ZenohOptions::connect_to(ep)
        .open(Role::Connect)
        .expect("peer session");
    let mut node = RigNodeOptions::new(id);
    node.pace = Pace::Lockstep {
        timeout: Duration::from_secs(5),
    };
    node.samples = Some(plan.samples);
    node.wait_subscribers = Some(Duration::from_secs(10));
    node.setup = plan.setup;
    let stop = AtomicBool::new(false);
    let cfg2 = cfg.clone();
    let h = std::thread::spawn(move || {
        let stop = AtomicBool::new(false);
        run_rig_node(&rig_session, &cfg2, &node, &stop)
    });
    let opts = plan.options(id, cfg, Duration::from_secs(20));
    let _forger = forger.then(|| {
        let (s, rig) = (peer.clone(), id.to_string());
        peer.declare_subscriber(Topic::ActuatorCurrent.key(id))
            .callback(move |m| {
                let Ok(c) = MotorCurrent::decode(&*m.payload().to_bytes()) else {
                    return;
                };
                let ahead = match c.index {
                    100 => 500,
                    200 => 50,
                    _ => return,
                };
                let i = c.index + ahead;
                let t = i * 1_000_000;
                let cur = MotorCurrent::new(i, t, 1.5).encode_to_vec();
                let enc = ActuatorEncoder::new(i, t, 0.01, 0.1).encode_to_vec();
                let _ = s.put(Topic::ActuatorCurrent.key(&rig), cur).wait();
                let _ = s.put(Topic::ActuatorEncoder.key(&rig), enc).wait();
            })
            .wait()
            .expect("forger")
    });
    let mut cap = Capture::default();
    let t0 = std::time::Instant::now();
    let report = run_lab(
        &peer,
        &LabOptions::experiment(&opts),
        plan.law,
        &mut cap,
        &stop,
        move || t0.elapsed().as_nanos() as u64,
    )
    .expect("experiment");
    let node = h.join().expect("rig thread").expect("rig node");
    assert_eq!(report.frames_with_aux, opts.samples);
    assert_eq!(node.lockstep_timeouts, 0);
    (cap, report.rejected.total())
}

#[test]
fn forged_complete_samples_ahead_leave_the_experiment_bit_identical() {
    let cfg = RigConfig::lab();
    let exp = Experiment::Actuator {
        calibration_mass: 0.1,
    };
    let (a, rejected) = over_zenoh_beside(
        &cfg,
        ExperimentPlan::driven(&exp, &cfg, Some(0.4)),
        "loc3",
        true,
    );
    let b = local(&cfg, ExperimentPlan::driven(&exp, &cfg, Some(0.4)));
    assert_eq!(a.frames.len(), 400);
    assert_eq!(
        a, b,
        "every genuine sample driven and logged as without the forger"
    );
    assert_eq!(rejected, 4, "the forged current and encoder records, twice");
}

fn local(cfg: &RigConfig, plan: ExperimentPlan) -> Capture {
    let mut rig = Rig::new(cfg, plan.setup).expect("rig");
    let opts = plan.options("local", cfg, Duration::from_secs(1));
    let mut cap = Capture::default();
    run_local(&mut rig, &opts, plan.law, &mut cap, &LocalRun::at(7)).expect("local run");
    cap
}

#[test]
fn local_and_zenoh_experiments_log_the_same_bits() {
    let cfg = RigConfig::lab();
    let exp = Experiment::Actuator {
        calibration_mass: 0.1,
    };
    let a = over_zenoh(&cfg, ExperimentPlan::driven(&exp, &cfg, Some(0.4)), "loc1");
    let b = local(&cfg, ExperimentPlan::driven(&exp, &cfg, Some(0.4)));
    assert_eq!(a.frames.len(), 400);
    assert_eq!(a, b);

    let track = || {
        ExperimentPlan::closed_loop(
            ClosedLoop::Track,
            PipelineParams::from_truth(&cfg),
            "rig-configuration",
            ClosedLoop::Track.default_schedule(cfg.target),
            cfg.ts,
            Some(1.6),
        )
        .expect("plan")
    };
    let a = over_zenoh(&cfg, track(), "loc2");
    let b = local(&cfg, track());
    assert_eq!(a.frames.len(), 1600);
    // start, the set-point change at 1.5 s, stop.
    let kinds: Vec<&str> = a.events.iter().map(|e| e.2.as_str()).collect();
    assert_eq!(kinds, ["start", "target", "stop"], "{:?}", a.events);
    assert!(a.frames.iter().all(|f| !f.3.is_empty()));
    assert_eq!(a, b);
}
