//! The rig node over loopback zenoh, in process: every sample arrives, bit for bit, the
//! configuration is answered to `get`, and lockstep waits for the commands.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_rig_node, Excitation, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_rig::{Rig, RigOptions};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, CurrentCommand, MotorCurrent, Topic};
use prost::Message;
use zenoh::Wait;

fn pair() -> (zenoh::Session, zenoh::Session) {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .unwrap();
    let peer = ZenohOptions::connect_to(ep).open(Role::Connect).unwrap();
    (rig, peer)
}

#[test]
fn free_running_rig_delivers_every_sample_bit_for_bit() {
    let (rig_session, peer) = pair();
    let cfg = RigConfig::lab();
    let sub = peer
        .declare_subscriber("flexlab/t1/**")
        .with(zenoh::handlers::FifoChannel::new(100_000))
        .wait()
        .unwrap();
    let n = 2000;
    let mut opts = RigNodeOptions::new("t1");
    opts.pace = Pace::Free;
    opts.excite = Some(Excitation::multisine());
    opts.samples = Some(n);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    let stop = AtomicBool::new(false);
    let cfg2 = cfg.clone();
    let h = std::thread::spawn(move || run_rig_node(&rig_session, &cfg2, &opts, &stop).unwrap());

    // Config via get while the node runs.
    std::thread::sleep(Duration::from_millis(100));
    let replies = peer.get(Topic::Config.key("t1")).wait().unwrap();
    let reply = replies
        .recv_timeout(Duration::from_secs(5))
        .unwrap()
        .expect("a config reply");
    let toml = String::from_utf8(reply.result().unwrap().payload().to_bytes().to_vec()).unwrap();
    assert_eq!(RigConfig::from_toml(&toml, "reply").unwrap(), cfg);

    let report = h.join().unwrap();
    assert_eq!(report.samples, n);

    let mut reference = Rig::new(&cfg, RigOptions::default()).unwrap();
    let ex = Excitation::multisine();
    let (mut cur, mut enc, mut aux, mut cmd) = (0u64, 0u64, 0u64, 0u64);
    let mut frames = vec![reference.frame().clone()];
    for k in 0..n {
        frames.push(reference.step(ex.command(k, cfg.ts)).clone());
    }
    while let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(500)) {
        let key = s.key_expr().as_str().to_string();
        let bytes = s.payload().to_bytes();
        match Topic::from_key(&key).unwrap().1 {
            Topic::ActuatorCurrent => {
                let m = MotorCurrent::decode(&*bytes).unwrap();
                assert_eq!(m.index, cur);
                assert_eq!(
                    m.current().to_bits(),
                    frames[cur as usize].actuator.current.to_bits()
                );
                cur += 1;
            }
            Topic::ActuatorEncoder => {
                let m = ActuatorEncoder::decode(&*bytes).unwrap();
                assert_eq!(m.index, enc);
                let f = &frames[enc as usize].actuator;
                assert_eq!(m.position().to_bits(), f.position.to_bits());
                assert_eq!(m.velocity().to_bits(), f.velocity.to_bits());
                assert_eq!(m.time_ns, enc * 1_000_000);
                enc += 1;
            }
            Topic::AuxEncoders => {
                let m = AuxEncoders::decode(&*bytes).unwrap();
                assert_eq!(m.index, aux);
                assert_eq!(m.positions, frames[aux as usize].aux);
                aux += 1;
            }
            Topic::CommandCurrent => {
                let m = CurrentCommand::decode(&*bytes).unwrap();
                assert_eq!(m.index, cmd);
                assert_eq!(m.current().to_bits(), ex.command(cmd, cfg.ts).to_bits());
                cmd += 1;
            }
            _ => {}
        }
    }
    assert_eq!((cur, enc, aux, cmd), (n, n, n, n));
}

#[test]
fn lockstep_waits_for_each_command_and_reports_a_timeout() {
    let (rig_session, peer) = pair();
    let cfg = RigConfig::lab();
    let enc = peer.declare_subscriber("flexlab/t2/**").wait().unwrap();
    let cmd = peer
        .declare_publisher(Topic::CommandCurrent.key("t2"))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
    let n = 200u64;
    let mut opts = RigNodeOptions::new("t2");
    opts.pace = Pace::Lockstep {
        timeout: Duration::from_millis(300),
    };
    opts.samples = Some(n);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    let stop = Arc::new(AtomicBool::new(false));
    let stop2 = stop.clone();
    let cfg2 = cfg.clone();
    // Wait until the rig subscribes to the command key.
    let h = std::thread::spawn(move || run_rig_node(&rig_session, &cfg2, &opts, &stop2).unwrap());
    while !cmd.matching_status().wait().unwrap().matching() {
        std::thread::sleep(Duration::from_millis(5));
    }
    // A closed loop on the received encoder sample; no command for sample 50.
    let mut reference = Rig::new(&cfg, RigOptions::default()).unwrap();
    for k in 0..n {
        let s = loop {
            let s = enc
                .recv_timeout(Duration::from_secs(5))
                .unwrap()
                .expect("encoder sample");
            if s.key_expr().as_str() == Topic::ActuatorEncoder.key("t2") {
                break s;
            }
        };
        let m = ActuatorEncoder::decode(&*s.payload().to_bytes()).unwrap();
        assert_eq!(m.index, k);
        assert_eq!(
            m.position().to_bits(),
            reference.frame().actuator.position.to_bits()
        );
        let u = 0.5 + 10.0 * m.position();
        let held = if k != 50 {
            cmd.put(CurrentCommand::new(k, m.time_ns, u, false).encode_to_vec())
                .wait()
                .unwrap();
            u
        } else {
            // The timeout outlasts the command watchdog: the rig holds zero.
            0.0
        };
        reference.step(held);
    }
    let report = h.join().unwrap();
    assert_eq!(report.samples, n);
    assert_eq!(report.lockstep_timeouts, 1);
    assert_eq!(report.watchdog_trips, 1);
    assert_eq!(report.commands_received, n - 1);
}

#[test]
fn a_late_recorder_gets_the_configuration_by_query() {
    use flexlab_nodes::record::{record, unix_time_ns, CountingSink, RecordOptions};
    let (rig_session, peer) = pair();
    let cfg = RigConfig::lab();
    let mut opts = RigNodeOptions::new("t3");
    opts.pace = Pace::Realtime;
    opts.excite = Some(Excitation::Zero);
    opts.samples = Some(1500);
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let h = std::thread::spawn(move || run_rig_node(&rig_session, &cfg, &opts, &s2).unwrap());
    // Join late: the rig's `put` on …/config is long gone.
    std::thread::sleep(Duration::from_millis(300));
    let mut sink = CountingSink::default();
    let mut ropts = RecordOptions::new("t3");
    ropts.duration = Some(Duration::from_millis(600));
    let rstop = AtomicBool::new(false);
    let stats = record(&peer, &ropts, &mut sink, &rstop, unix_time_ns, |_| {}).unwrap();
    assert_eq!(sink.configs, 1);
    assert_eq!(stats.configs, 1);
    assert!(stats.messages() > 1000, "{}", stats.messages());
    assert_eq!(stats.missing(), 0);
    h.join().unwrap();
}
