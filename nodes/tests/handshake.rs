//! The start handshake by name: a rig told to wait for `controller/<name>` starts only once
//! that controller's liveliness token is present, so a controller that joins after a
//! recorder still gets sample 0; waiting for "any subscriber" does not give that (the
//! control case), and a participant that never comes is named in the error.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{
    run_rig_node, Excitation, Pace, Participant, RigNodeOptions, Role, ZenohOptions,
};
use flexlab_schemas::presence::{participant_token, Role as TokenRole};
use flexlab_schemas::{MotorCurrent, Topic};
use prost::Message;
use zenoh::Wait;

/// A free-running rig with a recorder-like wildcard subscriber present from the start and
/// a controller-like subscriber (then its token `controller/ctl`) joining 300 ms later;
/// the first index the late one receives.
fn late_controller_first_index(wait_for: Option<Vec<Participant>>) -> Option<u64> {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig_session = ZenohOptions::listen_on(ep.clone())
        .open(Role::Listen)
        .unwrap();
    let early = ZenohOptions::connect_to(ep.clone())
        .open(Role::Connect)
        .unwrap();
    let _early_sub = early
        .declare_subscriber("flexlab/hs/**")
        .callback(|_| {})
        .wait()
        .unwrap();
    let mut opts = RigNodeOptions::new("hs");
    opts.pace = Pace::Free;
    opts.excite = Some(Excitation::multisine());
    opts.samples = Some(3000);
    opts.wait_subscribers = Some(Duration::from_secs(10));
    opts.wait_for = wait_for.map(|w| (w, Duration::from_secs(10)));
    opts.drain_timeout = Duration::from_millis(200);
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let h = std::thread::spawn(move || {
        run_rig_node(&rig_session, &RigConfig::lab(), &opts, &s2).map(|r| r.samples)
    });

    std::thread::sleep(Duration::from_millis(300));
    let late = ZenohOptions::connect_to(ep).open(Role::Connect).unwrap();
    let sub = late
        .declare_subscriber(Topic::ActuatorCurrent.key("hs"))
        .with(zenoh::handlers::FifoChannel::new(10_000))
        .wait()
        .unwrap();
    let token = participant_token("hs", TokenRole::Controller, "ctl").unwrap();
    let _token = late.liveliness().declare_token(token).wait().unwrap();
    assert_eq!(h.join().unwrap().unwrap(), 3000);
    let first = sub
        .recv_timeout(Duration::from_secs(2))
        .ok()
        .flatten()
        .and_then(|s| MotorCurrent::decode(&*s.payload().to_bytes()).ok())
        .map(|m| m.index);
    first
}

#[test]
fn a_rig_waiting_for_the_named_controller_gives_it_sample_zero() {
    let wanted = Participant::parse_list("controller/ctl").unwrap();
    assert_eq!(late_controller_first_index(Some(wanted)), Some(0));
}

#[test]
fn waiting_for_any_subscriber_lets_a_late_controller_miss_the_start() {
    // The control case: the recorder-like subscriber satisfies --wait-subscribers at once.
    assert_ne!(late_controller_first_index(None), Some(0));
}

#[test]
fn a_participant_that_never_comes_is_named() {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig_session = ZenohOptions::listen_on(ep).open(Role::Listen).unwrap();
    let mut opts = RigNodeOptions::new("hs2");
    opts.pace = Pace::Free;
    opts.samples = Some(10);
    opts.wait_for = Some((
        Participant::parse_list("recorder/lab1,controller").unwrap(),
        Duration::from_millis(300),
    ));
    let stop = AtomicBool::new(false);
    let err = run_rig_node(&rig_session, &RigConfig::lab(), &opts, &stop).unwrap_err();
    let text = err.to_string();
    assert!(text.contains("recorder/lab1"), "{text}");
    assert!(text.contains("controller (any)"), "{text}");
}
