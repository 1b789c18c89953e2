//! The lab configuration in `config/zenoh/` (user/password authentication and access
//! control at the rig, see `docs/lab-network.md`), with real zenoh sessions on free loopback
//! ports: who can connect, and what each role's messages reach.
//!
//! Every "nothing arrived" is checked against a positive control on the same subscriber
//! (a message that is allowed arrives after the refused ones were sent), and the refusals
//! are shown to come from the configuration: the same attacker gets through once the
//! dictionary or the access control is taken out of the rig's file.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_rig_node, Excitation, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_schemas::{presence, Topic};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

const RIG: &str = "acl";

/// Longest wait for something that must happen.
const PATIENCE: Duration = Duration::from_secs(15);

/// How long refused messages get to (not) arrive after the positive control did.
const GRACE: Duration = Duration::from_millis(500);

fn lab_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../config/zenoh")
        .join(name)
}

fn key(topic: Topic) -> String {
    topic.key(RIG)
}

/// How the rig's shipped file is changed for a test (beyond its port).
#[derive(Clone, Copy, PartialEq)]
enum RigFile {
    /// As shipped (dictionary: the example passwords).
    Shipped,
    /// Without the password dictionary: nobody has to log in.
    NoDictionary,
    /// Without the dictionary and without access control: fully open.
    Open,
    /// With the dictionary, without access control: anyone who logs in publishes anything.
    NoAccessControl,
}

fn open(config: Config) -> Session {
    zenoh::open(config).wait().expect("opening a zenoh session")
}

fn set(config: &mut Config, k: &str, v: &str) {
    config
        .insert_json5(k, v)
        .unwrap_or_else(|e| panic!("{k} = {v}: {e}"));
}

/// The rig's node from `config/zenoh/rig.json5`, listening on `ep`.
fn rig_node(ep: &str, variant: RigFile) -> Session {
    let opts = ZenohOptions {
        listen: vec![ep.to_string()],
        config_file: Some(lab_file("rig.json5")),
        ..ZenohOptions::default()
    };
    let mut config = opts.config(Role::Listen).expect("the rig's lab file");
    let dictionary = lab_file("users.example.txt");
    let dictionary = format!("{:?}", dictionary.display().to_string());
    match variant {
        RigFile::Shipped => set(
            &mut config,
            "transport/auth/usrpwd/dictionary_file",
            &dictionary,
        ),
        RigFile::NoDictionary => set(&mut config, "transport/auth/usrpwd/dictionary_file", "null"),
        RigFile::Open => {
            set(&mut config, "transport/auth/usrpwd/dictionary_file", "null");
            set(&mut config, "access_control/enabled", "false");
        }
        RigFile::NoAccessControl => {
            set(
                &mut config,
                "transport/auth/usrpwd/dictionary_file",
                &dictionary,
            );
            set(&mut config, "access_control/enabled", "false");
        }
    }
    open(config)
}

/// The configuration of a role's lab file (`recorder.json5`, `controller.json5`) connecting
/// to `ep`, optionally logging in as someone else.
fn role_config(ep: &str, file: &str, login: Option<(&str, &str)>) -> Config {
    let opts = ZenohOptions {
        connect: vec![ep.to_string()],
        config_file: Some(lab_file(file)),
        ..ZenohOptions::default()
    };
    let mut config = opts.config(Role::Connect).expect("a role's lab file");
    if let Some((user, password)) = login {
        set(
            &mut config,
            "transport/auth/usrpwd/user",
            &format!("{user:?}"),
        );
        set(
            &mut config,
            "transport/auth/usrpwd/password",
            &format!("{password:?}"),
        );
    }
    config
}

/// A node on a role's lab file: a zenoh client, connected to the rig when this returns.
fn role_node(ep: &str, file: &str, login: Option<(&str, &str)>) -> Session {
    open(role_config(ep, file, login))
}

/// Opening a role's node that the rig must refuse: the error (a client does not start
/// without its router), after a 2 s connect timeout instead of the file's 30 s.
fn refused_role_node(ep: &str, file: &str, login: Option<(&str, &str)>) -> String {
    let mut config = role_config(ep, file, login);
    set(&mut config, "connect/timeout_ms", "2000");
    match zenoh::open(config).wait() {
        Ok(s) => panic!("{} connected with {login:?}", s.zid()),
        Err(e) => e.to_string(),
    }
}

/// A client with flexlab's loopback defaults: no credentials at all.
fn anonymous(ep: &str) -> Session {
    ZenohOptions::connect_to(ep)
        .open(Role::Connect)
        .expect("an anonymous session")
}

/// Whether `node` has a link to the rig's router.
fn is_connected(rig: &Session, node: &Session) -> bool {
    let zid = rig.zid();
    node.info().routers_zid().wait().any(|z| z == zid)
}

fn wait_connected(rig: &Session, peer: &Session) {
    let deadline = Instant::now() + PATIENCE;
    while !is_connected(rig, peer) {
        assert!(
            Instant::now() < deadline,
            "{} never connected to the rig",
            peer.zid()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

type Sub = Subscriber<FifoChannelHandler<Sample>>;

fn subscribe(session: &Session, key_expr: &str) -> Sub {
    session
        .declare_subscriber(key_expr.to_string())
        .with(zenoh::handlers::FifoChannel::new(10_000))
        .wait()
        .expect("a subscriber")
}

/// `(key, payload)` of everything `sub` received until `until` returns true for one of
/// them (then `GRACE` more), or `PATIENCE`. The second value says whether `until` was met.
fn collect_until(sub: &Sub, until: impl Fn(&str, &str) -> bool) -> (Vec<(String, String)>, bool) {
    let mut got = Vec::new();
    let mut deadline = Instant::now() + PATIENCE;
    let mut met = false;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return (got, met);
        }
        match sub.recv_timeout(left) {
            Ok(Some(s)) => {
                let k = s.key_expr().as_str().to_string();
                let p = String::from_utf8_lossy(&s.payload().to_bytes()).into_owned();
                if !met && until(&k, &p) {
                    met = true;
                    deadline = Instant::now() + GRACE;
                }
                got.push((k, p));
            }
            Ok(None) => continue,
            Err(_) => return (got, met),
        }
    }
}

/// Publish `payload` on `key_expr` from `session`, after waiting (bounded) for a subscriber
/// to match, so an allowed message is not lost to discovery; a message nobody will accept
/// is sent anyway when nothing matches.
fn publish(session: &Session, key_expr: &str, payload: &str) {
    let p = session
        .declare_publisher(key_expr.to_string())
        .congestion_control(flexlab_nodes::net::CONGESTION_CONTROL)
        .wait()
        .expect("a publisher");
    let deadline = Instant::now() + Duration::from_secs(2);
    while !p.matching_status().wait().is_ok_and(|m| m.matching()) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    p.put(payload.to_string()).wait().expect("a put");
}

fn count(got: &[(String, String)], payload: &str) -> usize {
    got.iter().filter(|(_, p)| p == payload).count()
}

/// The controller's genuine command, the positive control of every refusal at the rig.
fn genuine_command(ep: &str) -> Session {
    let ctl = role_node(ep, "controller.json5", None);
    publish(&ctl, &key(Topic::CommandCurrent), "genuine");
    ctl
}

#[test]
fn a_client_without_credentials_cannot_connect_or_inject() {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::Shipped);
    let sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));

    // The controller's user with a wrong password, an unknown user: refused at login.
    for login in [
        ("controller", "not-the-password"),
        ("nobody", "change-me-rig"),
    ] {
        let e = refused_role_node(&ep, "controller.json5", Some(login));
        assert!(e.contains("Unable to connect"), "{login:?}: {e}");
    }
    // No credentials at all (flexlab's loopback defaults: a peer that retries in the
    // background): it never gets a link, and what it publishes goes nowhere.
    let anon = anonymous(&ep);
    for _ in 0..5 {
        anon.put(key(Topic::CommandCurrent), "forged")
            .wait()
            .unwrap();
        anon.put(key(Topic::Events), "forged").wait().unwrap();
        std::thread::sleep(Duration::from_millis(200));
    }
    let _ctl = genuine_command(&ep);
    let (got, met) = collect_until(&sub, |_, p| p == "genuine");
    assert!(met, "the controller's command never arrived: {got:?}");
    assert_eq!(count(&got, "forged"), 0, "{got:?}");
    assert!(!is_connected(&rig, &anon), "connected without credentials");
}

/// `anon` publishes "forged" on the command once its publisher matches the rig's
/// subscriber (so the route exists and the message is sent), or after `patience` anyway;
/// returns whether it matched.
fn forge_command(anon: &Session, patience: Duration) -> bool {
    let p = anon
        .declare_publisher(key(Topic::CommandCurrent))
        .wait()
        .unwrap();
    let deadline = Instant::now() + patience;
    let mut matched = false;
    while !matched && Instant::now() < deadline {
        matched = p.matching_status().wait().is_ok_and(|m| m.matching());
        std::thread::sleep(Duration::from_millis(10));
    }
    p.put("forged").wait().unwrap();
    matched
}

#[test]
fn the_refusals_come_from_the_dictionary_and_the_access_control() {
    // Without the dictionary the same anonymous client connects, but it is in no role: the
    // rig tells it nothing (not even that it subscribes) and takes nothing from it.
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::NoDictionary);
    let sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));
    let anon = anonymous(&ep);
    wait_connected(&rig, &anon);
    assert!(
        !forge_command(&anon, Duration::from_secs(2)),
        "the rig declared its subscriber to a client in no role"
    );
    let got: Vec<_> = std::iter::from_fn(|| sub.recv_timeout(4 * GRACE).ok().flatten()).collect();
    assert!(got.is_empty(), "{} messages arrived", got.len());
    drop((sub, anon, rig));

    // Without access control too, its command reaches the rig.
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::Open);
    let sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));
    let anon = anonymous(&ep);
    wait_connected(&rig, &anon);
    assert!(
        forge_command(&anon, PATIENCE),
        "no route to the rig's subscriber"
    );
    let (got, met) = collect_until(&sub, |_, p| p == "forged");
    assert!(met, "an open rig should take anyone's command: {got:?}");
}

#[test]
fn a_recorder_cannot_publish_commands_or_events_but_can_subscribe() {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::Shipped);
    let rig_sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));
    let rec = role_node(&ep, "recorder.json5", None);
    wait_connected(&rig, &rec);
    let rec_sub = subscribe(&rec, &format!("flexlab/{RIG}/**"));

    // Everything a recorder must not publish, on keys the rig subscribes to.
    for topic in [
        Topic::CommandCurrent,
        Topic::Events,
        Topic::ActuatorCurrent,
        Topic::Config,
    ] {
        publish(&rec, &key(topic), "forged");
    }
    let _ctl = genuine_command(&ep);
    let (got, met) = collect_until(&rig_sub, |_, p| p == "genuine");
    assert!(met, "{got:?}");
    assert_eq!(count(&got, "forged"), 0, "{got:?}");

    // It reads the rig's samples (the rig's own publications).
    std::thread::sleep(Duration::from_millis(100));
    rig.put(key(Topic::ActuatorCurrent), "sample")
        .wait()
        .unwrap();
    let (got, met) = collect_until(&rec_sub, |k, p| {
        k == key(Topic::ActuatorCurrent) && p == "sample"
    });
    assert!(met, "the recorder never received the rig's sample: {got:?}");
    drop((rig_sub, rec_sub, rec, rig));

    // With access control off, the same recorder's command does reach the rig.
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::NoAccessControl);
    let rig_sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));
    let rec = role_node(&ep, "recorder.json5", None);
    wait_connected(&rig, &rec);
    publish(&rec, &key(Topic::CommandCurrent), "forged");
    let (got, met) = collect_until(&rig_sub, |_, p| p == "forged");
    assert!(met, "{got:?}");
}

#[test]
fn the_controller_publishes_its_keys_to_the_rig_and_the_recorder_only() {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::Shipped);
    let rig_sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));
    let rec = role_node(&ep, "recorder.json5", None);
    wait_connected(&rig, &rec);
    let rec_sub = subscribe(&rec, &format!("flexlab/{RIG}/**"));
    let ctl = role_node(&ep, "controller.json5", None);
    wait_connected(&rig, &ctl);

    // Not the controller's: a sensor key and the configuration.
    publish(&ctl, &key(Topic::ActuatorCurrent), "forged");
    publish(&ctl, &key(Topic::Config), "forged");
    for topic in [
        Topic::ControllerEstimate,
        Topic::Events,
        Topic::CommandCurrent,
    ] {
        publish(&ctl, &key(topic), topic.suffix());
    }
    for (who, sub) in [("rig", &rig_sub), ("recorder", &rec_sub)] {
        let (got, met) = collect_until(sub, |_, p| p == Topic::CommandCurrent.suffix());
        assert!(met, "{who}: {got:?}");
        for topic in [
            Topic::ControllerEstimate,
            Topic::Events,
            Topic::CommandCurrent,
        ] {
            assert!(
                got.contains(&(key(topic), topic.suffix().to_string())),
                "{who} missed {topic}: {got:?}"
            );
        }
        assert_eq!(count(&got, "forged"), 0, "{who}: {got:?}");
    }
}

#[test]
fn rig_credentials_publish_the_sensor_keys_to_a_recorder() {
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::Shipped);
    let rig_sub = subscribe(&rig, &format!("flexlab/{RIG}/**"));
    let rec = role_node(&ep, "recorder.json5", None);
    wait_connected(&rig, &rec);
    let rec_sub = subscribe(&rec, &format!("flexlab/{RIG}/**"));
    // A rig-side process (e.g. a bridge to a real drive) logged in as `rig`.
    let bridge = role_node(&ep, "recorder.json5", Some(("rig", "change-me-rig")));
    wait_connected(&rig, &bridge);

    let sensor = [
        Topic::ActuatorCurrent,
        Topic::ActuatorEncoder,
        Topic::AuxEncoders,
        Topic::Events,
    ];
    // Not the rig's: the command (only a controller commands the motor).
    publish(&bridge, &key(Topic::CommandCurrent), "forged");
    for topic in sensor {
        publish(&bridge, &key(topic), topic.suffix());
    }
    let last = Topic::Events.suffix();
    let (got, met) = collect_until(&rec_sub, |_, p| p == last);
    assert!(met, "{got:?}");
    for topic in sensor {
        assert!(
            got.contains(&(key(topic), topic.suffix().to_string())),
            "the recorder missed {topic}: {got:?}"
        );
    }
    let (got, met) = collect_until(&rig_sub, |_, p| p == last);
    assert!(met, "{got:?}");
    assert_eq!(count(&got, "forged"), 0, "{got:?}");
}

#[test]
fn a_rig_node_on_the_lab_files_reaches_its_recorder_and_controller() {
    // The real rig node (router mode, access control on) with a recorder and a controller
    // on their lab files: every sample arrives, the configuration is answered, presence
    // tokens and the drain query pass, and a recorder cannot pose as the rig.
    let ep = loopback_endpoint(free_loopback_port().unwrap());
    let rig = rig_node(&ep, RigFile::Shipped);
    let rec = role_node(&ep, "recorder.json5", None);
    let ctl = role_node(&ep, "controller.json5", None);
    wait_connected(&rig, &rec);
    wait_connected(&rig, &ctl);
    let rec_sub = subscribe(&rec, &format!("flexlab/{RIG}/**"));
    let ctl_sub = subscribe(&ctl, &flexlab_schemas::actuator_wildcard(RIG));

    // Presence: the recorder's own token passes, its forged rig token does not.
    let alive = rig
        .liveliness()
        .declare_subscriber(presence::alive_wildcard(RIG))
        .with(zenoh::handlers::FifoChannel::new(100))
        .wait()
        .unwrap();
    let rec_token_key = presence::participant_token(RIG, presence::Role::Recorder, "r1").unwrap();
    let _rec_token = rec
        .liveliness()
        .declare_token(rec_token_key.clone())
        .wait()
        .unwrap();
    let _forged_token = rec
        .liveliness()
        .declare_token(presence::rig_token(RIG))
        .wait()
        .unwrap();
    let ctl_token_key = presence::participant_token(RIG, presence::Role::Controller, "c1").unwrap();
    let _ctl_token = ctl
        .liveliness()
        .declare_token(ctl_token_key.clone())
        .wait()
        .unwrap();
    let mut seen = Vec::new();
    let deadline = Instant::now() + PATIENCE;
    while !(seen.contains(&rec_token_key) && seen.contains(&ctl_token_key))
        && Instant::now() < deadline
    {
        if let Ok(Some(s)) = alive.recv_timeout(Duration::from_millis(100)) {
            seen.push(s.key_expr().as_str().to_string());
        }
    }
    std::thread::sleep(GRACE);
    while let Ok(Some(s)) = alive.try_recv() {
        seen.push(s.key_expr().as_str().to_string());
    }
    assert!(seen.contains(&rec_token_key), "{seen:?}");
    assert!(seen.contains(&ctl_token_key), "{seen:?}");
    assert!(!seen.contains(&presence::rig_token(RIG)), "{seen:?}");

    // Drain: the recorder's queryable answers the rig's query.
    let drain_key = presence::drain_key(RIG, "r1");
    let reply_key = drain_key.clone();
    let _drain = rec
        .declare_queryable(drain_key.clone())
        .callback(move |q| {
            let _ = q.reply(reply_key.clone(), "name=r1\n").wait();
        })
        .wait()
        .unwrap();
    let deadline = Instant::now() + PATIENCE;
    let answered = loop {
        let replies = rig
            .get(presence::drain_wildcard(RIG))
            .timeout(Duration::from_secs(2))
            .wait()
            .unwrap();
        let mut ok = false;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                ok |= s.key_expr().as_str() == drain_key;
            }
        }
        if ok || Instant::now() > deadline {
            break ok;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(answered, "the drain query was not answered");

    // The rig node itself: samples, configuration.
    let cfg = RigConfig::lab();
    let n = 500;
    let mut opts = RigNodeOptions::new(RIG);
    opts.pace = Pace::Free;
    opts.excite = Some(Excitation::multisine());
    opts.samples = Some(n);
    opts.wait_subscribers = Some(PATIENCE);
    let stop = AtomicBool::new(false);
    let report = std::thread::scope(|s| {
        let node = s.spawn(|| run_rig_node(&rig, &cfg, &opts, &stop));
        // The recorder asks for the configuration while the node runs.
        let deadline = Instant::now() + PATIENCE;
        let toml = loop {
            let replies = rec
                .get(key(Topic::Config))
                .timeout(Duration::from_secs(2))
                .wait()
                .unwrap();
            let got = replies
                .recv()
                .ok()
                .and_then(|r| r.result().ok().map(|s| s.payload().to_bytes().to_vec()));
            if let Some(t) = got {
                break Some(t);
            }
            if Instant::now() > deadline {
                break None;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let toml = toml.expect("the rig answered no configuration query");
        let toml = String::from_utf8(toml).unwrap();
        assert_eq!(RigConfig::from_toml(&toml, "reply").unwrap(), cfg);
        node.join().unwrap()
    })
    .expect("the rig node");
    assert_eq!(report.samples, n);

    for (who, sub, topics) in [
        (
            "recorder",
            &rec_sub,
            &[
                Topic::ActuatorCurrent,
                Topic::ActuatorEncoder,
                Topic::AuxEncoders,
            ][..],
        ),
        (
            "controller",
            &ctl_sub,
            &[Topic::ActuatorCurrent, Topic::ActuatorEncoder][..],
        ),
    ] {
        let mut per_topic = std::collections::BTreeMap::<String, u64>::new();
        let deadline = Instant::now() + PATIENCE;
        while topics
            .iter()
            .any(|t| per_topic.get(&key(*t)).copied().unwrap_or(0) < n)
            && Instant::now() < deadline
        {
            if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(100)) {
                *per_topic
                    .entry(s.key_expr().as_str().to_string())
                    .or_default() += 1;
            }
        }
        for t in topics {
            assert_eq!(
                per_topic.get(&key(*t)).copied().unwrap_or(0),
                n,
                "{who} on {t}: {per_topic:?}"
            );
        }
    }
}
