//! Recording a rig through a zenoh router: a router session (the zenoh crate in router
//! mode, as `zenohd` runs it) listens on a free loopback port; the rig and the recorder each
//! connect only to it. As zenoh clients every message goes through the router (neither has
//! a link to the other); with flexlab's own defaults (peer mode, `--connect` to the
//! router) they meet through it. Either way every sample is recorded, the recorder is
//! found by the rig's start handshake (its liveliness token through the router) and
//! confirms the last sample in the drain.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::record::{record, unix_time_ns, Ending, RecordOptions};
use flexlab_nodes::{
    run_rig_node, Excitation, Pace, Participant, RigNodeOptions, Role, ZenohOptions,
};
use flexlab_recorder::{read_session, SessionInfo, SessionWriter};
use flexlab_schemas::Topic;
use zenoh::Wait;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-router-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d.join(name)
}

/// A zenoh router on `endpoint`, multicast scouting off.
fn router(endpoint: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"router\"").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"{endpoint}\"]"))
        .unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    zenoh::open(c).wait().expect("the router")
}

/// A zenoh client of the router only, through a configuration file as `--zenoh-config`
/// takes it.
fn client_options(router: &str, name: &str) -> ZenohOptions {
    let path = temp(&format!("{name}.json5"));
    std::fs::write(
        &path,
        format!(
            "{{ mode: \"client\", connect: {{ endpoints: [\"{router}\"] }}, \
             scouting: {{ multicast: {{ enabled: false }} }} }}"
        ),
    )
    .unwrap();
    ZenohOptions {
        config_file: Some(path),
        ..ZenohOptions::default()
    }
}

fn record_through_router(clients: bool) {
    let rig_id = if clients { "rt-client" } else { "rt-peer" };
    let router_ep = loopback_endpoint(free_loopback_port().unwrap());
    let router = router(&router_ep);
    let (rig_opts, rec_opts) = if clients {
        (
            client_options(&router_ep, "rig"),
            client_options(&router_ep, "rec"),
        )
    } else {
        (
            ZenohOptions::connect_to(router_ep.clone()),
            ZenohOptions::connect_to(router_ep.clone()),
        )
    };
    let rig_session = rig_opts.open(Role::Connect).unwrap();
    let rec_session = rec_opts.open(Role::Connect).unwrap();

    let path = temp(&format!("{rig_id}.mcap"));
    let stop = Arc::new(AtomicBool::new(false));
    let (p, s) = (path.clone(), stop.clone());
    let recorder = std::thread::spawn(move || {
        let mut opts = RecordOptions::new(rig_id);
        opts.until_stop = true;
        opts.wait_rig = Some(Duration::from_secs(20));
        let mut writer =
            SessionWriter::create(&p, SessionInfo::new("router", unix_time_ns())).unwrap();
        let stats = record(&rec_session, &opts, &mut writer, &s, unix_time_ns, |_| {}).unwrap();
        writer.finish().unwrap();
        (stats, rec_session)
    });

    let n = 2000;
    let mut opts = RigNodeOptions::new(rig_id);
    opts.pace = Pace::Free;
    opts.excite = Some(Excitation::multisine());
    opts.samples = Some(n);
    opts.wait_for = Some((
        Participant::parse_list("recorder").unwrap(),
        Duration::from_secs(20),
    ));
    opts.drain_timeout = Duration::from_secs(10);
    let report = run_rig_node(
        &rig_session,
        &RigConfig::lab(),
        &opts,
        &AtomicBool::new(false),
    )
    .unwrap();
    let (stats, rec_session) = recorder.join().unwrap();

    assert_eq!(report.samples, n);
    assert_eq!(report.drained.len(), 1, "{report:?}");
    assert!(report.undrained.is_empty(), "{report:?}");
    assert_eq!(stats.ending, Ending::RunStop);
    if clients {
        // Only the router: no link between the rig and the recorder.
        let peers: Vec<_> = rig_session.info().peers_zid().wait().collect();
        let routers: Vec<_> = rig_session.info().routers_zid().wait().collect();
        assert!(peers.is_empty(), "the rig has peer links: {peers:?}");
        assert_eq!(routers, vec![router.zid()]);
        let peers: Vec<_> = rec_session.info().peers_zid().wait().collect();
        assert!(peers.is_empty(), "the recorder has peer links: {peers:?}");
    }
    let file = read_session(&path).unwrap();
    for topic in [
        Topic::ActuatorCurrent,
        Topic::ActuatorEncoder,
        Topic::AuxEncoders,
        Topic::CommandCurrent,
    ] {
        let idx: Vec<u64> = file.messages_on(topic).map(|m| m.index).collect();
        assert_eq!(idx, (0..n).collect::<Vec<_>>(), "{topic:?}");
        let c = &stats.channels[&topic];
        assert_eq!((c.messages, c.missing), (n, 0), "{topic:?}");
    }
    let _ = rig_session.close().wait();
    let _ = rec_session.close().wait();
    let _ = router.close().wait();
}

#[test]
fn clients_of_a_router_record_every_sample_through_it() {
    record_through_router(true);
}

#[test]
fn flexlab_peers_connected_to_a_router_record_every_sample() {
    record_through_router(false);
}
