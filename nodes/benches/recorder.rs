//! Recorder benchmarks over loopback zenoh (prints figures; no timed assertion).
//!
//! ```sh
//! cargo bench -p flexlab-nodes --bench recorder                 # 30 s throughput run
//! cargo bench -p flexlab-nodes --bench recorder -- --seconds 5  # quick
//! ```
//!
//! 1. Throughput: a synthetic publisher in a child process (this binary re-executed) sends
//!    rig-like samples (current, encoder, aux encoders: three messages per sample) as fast
//!    as zenoh takes them (reliable, `CongestionControl::Block`) for `--seconds`; this
//!    process records them into an MCAP session file through the real writer. Reported:
//!    sustained messages/s and MB/s (payload and file), and what the transport lost
//!    (published − written, and the writer's gap count; both must be 0).
//! 2. CPU share of the recorder at the 1 kHz rig rate: the rig node (`--realtime`, built-in
//!    multisine) in a child process for `--cpu-seconds` (default 10), this process records;
//!    getrusage(RUSAGE_SELF) user+system over wall time, and MCAP bytes per sample on disk.
//!
//! With `--view` each of the two runs again with the live view on (`flexlab record
//! --view`: `flexlab_nodes::view` at `--view-rate`, default 250 Hz per channel): to a Rerun
//! gRPC server this benchmark starts from `FLEXLAB_RERUN_BIN` on a free loopback port
//! (saving what it receives to a temporary `.rrd`), or, without it, to an output that only
//! counts. Reported beside the figures: what the view sent, decimated and dropped.
//!
//! ```sh
//! FLEXLAB_RERUN_BIN=$PWD/target/interop-venv/bin/rerun \
//!   cargo bench -p flexlab-nodes --bench recorder --profile dev -- --seconds 10 --view
//! ```

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use flexlab_export::live::{LiveOptions, LiveStream, LiveTarget};
use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::record::{record, unix_time_ns, RecordOptions};
use flexlab_nodes::view::{LiveView, ViewOptions, ViewOutput, ViewReport, ViewTee};
use flexlab_nodes::{run_rig_node, Excitation, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_recorder::{SessionInfo, SessionWriter};
use flexlab_schemas::{ActuatorEncoder, AuxEncoders, MotorCurrent, Topic};
use prost::Message;
use zenoh::Wait;

const RIG_ID: &str = "bench";

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--child") {
        let role = args[i + 1].as_str();
        let endpoint = args[i + 2].clone();
        let seconds: f64 = args[i + 3].parse().expect("seconds");
        match role {
            "synthetic" => child_synthetic(&endpoint, seconds),
            "rig" => child_rig(&endpoint, seconds),
            other => panic!("unknown child role {other}"),
        }
        return;
    }
    let value = |name: &str, default: f64| -> f64 {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .map(|v| v.parse().expect("a number"))
            .unwrap_or(default)
    };
    let seconds = value("--seconds", 30.0);
    let cpu_seconds = value("--cpu-seconds", 10.0_f64.min(seconds.max(2.0)));
    let view_rate = value("--view-rate", flexlab_nodes::view::DEFAULT_VIEW_RATE_HZ);
    let with_view = args.iter().any(|a| a == "--view");
    println!(
        "recorder benchmarks over loopback zenoh ({} cores, {} profile)",
        cores(),
        if cfg!(debug_assertions) {
            "dev"
        } else {
            "release"
        }
    );
    let server = with_view.then(ViewServer::start);
    throughput(seconds, None);
    if let Some(s) = &server {
        throughput(seconds, Some((s, view_rate)));
    }
    cpu_at_rig_rate(cpu_seconds, None);
    if let Some(s) = &server {
        cpu_at_rig_rate(cpu_seconds, Some((s, view_rate)));
    }
    drop(server);
}

/// Where the view goes in this benchmark: a Rerun gRPC server (`FLEXLAB_RERUN_BIN`) or,
/// without one, an output that only counts.
struct ViewServer {
    url: Option<String>,
    child: Option<std::process::Child>,
    dir: std::path::PathBuf,
}

impl ViewServer {
    fn start() -> Self {
        let dir = tempdir().join("view");
        std::fs::create_dir_all(&dir).expect("view dir");
        let Some(bin) = std::env::var_os("FLEXLAB_RERUN_BIN") else {
            println!("(FLEXLAB_RERUN_BIN not set: the view goes to an output that only counts)");
            return Self {
                url: None,
                child: None,
                dir,
            };
        };
        let port = free_loopback_port().expect("port");
        use std::os::unix::process::CommandExt;
        let child = Command::new(bin)
            .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
            .arg(dir.join("received.rrd"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .expect("spawning the Rerun server");
        let t0 = Instant::now();
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(t0.elapsed() < Duration::from_secs(60), "no Rerun server");
            std::thread::sleep(Duration::from_millis(50));
        }
        println!("(the view goes to a Rerun gRPC server on 127.0.0.1:{port}, saving to disk)");
        Self {
            url: Some(format!("rerun+http://127.0.0.1:{port}/proxy")),
            child: Some(child),
            dir,
        }
    }

    fn view(&self, rate_hz: f64) -> LiveView {
        let mut opts = ViewOptions::new(vec![RIG_ID.to_string()]);
        opts.rate_hz = rate_hz;
        match &self.url {
            Some(url) => {
                let stream = LiveStream::open(&LiveOptions {
                    app_id: "flexlab_bench".to_string(),
                    recording_id: None,
                    target: LiveTarget::Connect { url: url.clone() },
                    save: None,
                })
                .expect("the live stream");
                LiveView::start(Rerun(Some(stream)), &opts).expect("view thread")
            }
            None => LiveView::start(Counting, &opts).expect("view thread"),
        }
    }
}

impl Drop for ViewServer {
    fn drop(&mut self) {
        if let Some(c) = &mut self.child {
            let _ = Command::new("kill")
                .args(["-TERM", "--", &format!("-{}", c.id())])
                .status();
            let _ = c.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The CLI's view output: columns into a Rerun stream.
struct Rerun(Option<LiveStream>);

impl ViewOutput for Rerun {
    fn declare(&mut self, entity: &str, label: &str) -> Result<(), String> {
        let s = self.0.as_ref().ok_or("closed")?;
        s.declare_series(entity, label).map_err(|e| e.to_string())
    }
    fn scalars(&mut self, e: &str, i: &[u64], t: &[u64], v: &[f64]) -> Result<(), String> {
        let s = self.0.as_ref().ok_or("closed")?;
        s.send_scalars(e, i, t, v).map_err(|e| e.to_string())
    }
    fn text(&mut self, e: &str, i: u64, t: u64, text: &str) -> Result<(), String> {
        let s = self.0.as_ref().ok_or("closed")?;
        s.send_text(e, i, t, text).map_err(|e| e.to_string())
    }
    fn finish(&mut self) -> Result<(), String> {
        match self.0.take() {
            Some(s) => s.finish(Duration::from_secs(10)).map_err(|e| e.to_string()),
            None => Ok(()),
        }
    }
}

/// An output that takes everything and keeps nothing.
struct Counting;

impl ViewOutput for Counting {
    fn declare(&mut self, _: &str, _: &str) -> Result<(), String> {
        Ok(())
    }
    fn scalars(&mut self, _: &str, _: &[u64], _: &[u64], _: &[f64]) -> Result<(), String> {
        Ok(())
    }
    fn text(&mut self, _: &str, _: u64, _: u64, _: &str) -> Result<(), String> {
        Ok(())
    }
    fn finish(&mut self) -> Result<(), String> {
        Ok(())
    }
}

/// The view's figures, one line.
fn view_line(report: &ViewReport) -> String {
    let sum = |f: fn(&flexlab_nodes::view::ViewChannel) -> u64| -> u64 {
        report.channels.iter().map(f).sum()
    };
    format!(
        "   view: offered {} sent {} decimated {} dropped {} (view queue full){}",
        sum(|c| c.offered),
        sum(|c| c.sent),
        sum(|c| c.decimated),
        sum(|c| c.dropped),
        report
            .error
            .as_ref()
            .map_or(String::new(), |e| format!("; error: {e}"))
    )
}

fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn cpu_seconds_self() -> f64 {
    // SAFETY: getrusage fills the struct it is given; RUSAGE_SELF is always valid.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// Spawn this binary as a child publisher; returns the child and a thread that collects
/// its stdout lines.
fn spawn_child(role: &str, endpoint: &str, seconds: f64) -> std::process::Child {
    Command::new(std::env::current_exe().expect("current exe"))
        .args(["--child", role, endpoint, &seconds.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawning the child publisher")
}

/// Record until the child exits (plus a drain delay); returns (stats, summary, wall s,
/// cpu s, child's stdout).
fn record_child(
    mut child: std::process::Child,
    endpoint: &str,
    path: &std::path::Path,
    view: Option<LiveView>,
) -> (
    flexlab_nodes::RecordStats,
    flexlab_recorder::SessionSummary,
    f64,
    f64,
    Vec<String>,
    Option<ViewReport>,
) {
    let session = ZenohOptions::listen_on(endpoint)
        .open(Role::Listen)
        .expect("zenoh session");
    let mut writer = SessionWriter::create(path, SessionInfo::new("bench", unix_time_ns()))
        .expect("session file");
    let stop = Arc::new(AtomicBool::new(false));
    let stdout = child.stdout.take().expect("child stdout");
    let stdin = child.stdin.take().expect("child stdin");
    let written = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let (s2, w2) = (stop.clone(), written.clone());
    // The child keeps its session open until its stdin closes: the recorder is stopped
    // only once it wrote what was published (or made no progress for 2 s), so what is still
    // in flight at the end of the publishing is not counted as lost.
    let waiter = std::thread::spawn(move || {
        let mut lines = Vec::new();
        let mut published = None;
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let done = l.starts_with("published");
            lines.push(l);
            if done {
                published = Some(parse_published(&lines).0);
                break;
            }
        }
        let target = published.unwrap_or(0);
        let (mut last, mut since) = (u64::MAX, Instant::now());
        loop {
            let w = w2.load(Ordering::SeqCst);
            if w >= target || since.elapsed() > Duration::from_secs(2) {
                break;
            }
            if w != last {
                (last, since) = (w, Instant::now());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        s2.store(true, Ordering::SeqCst);
        drop(stdin);
        let _ = child.wait();
        lines
    });
    let mut opts = RecordOptions::new(RIG_ID);
    opts.config_timeout = Duration::from_millis(200);
    opts.status_interval = Duration::from_millis(20);
    let on_status =
        |st: &flexlab_nodes::RecordStats| written.store(st.messages(), Ordering::SeqCst);
    let cpu0 = cpu_seconds_self();
    let t0 = Instant::now();
    let stats = match view.as_ref().and_then(|v| v.feed(0)) {
        Some(feed) => {
            let mut tee = ViewTee::new(&mut writer, feed);
            record(&session, &opts, &mut tee, &stop, unix_time_ns, on_status)
        }
        None => record(&session, &opts, &mut writer, &stop, unix_time_ns, on_status),
    }
    .expect("record");
    let wall = t0.elapsed().as_secs_f64();
    // The view's own end (its flush) is not the recorder's: measured before it.
    let cpu = cpu_seconds_self() - cpu0;
    let view = view.map(|v| v.finish(Duration::from_secs(30)));
    let summary = writer.finish().expect("finish");
    let lines = waiter.join().expect("waiter");
    let _ = session.close().wait();
    (stats, summary, wall, cpu, lines, view)
}

fn parse_published(lines: &[String]) -> (u64, u64, f64) {
    // "published <messages> <payload bytes> <seconds>"
    for l in lines {
        let mut it = l.split_whitespace();
        if it.next() == Some("published") {
            let m = it.next().and_then(|v| v.parse().ok()).unwrap_or(0);
            let b = it.next().and_then(|v| v.parse().ok()).unwrap_or(0);
            let s = it.next().and_then(|v| v.parse().ok()).unwrap_or(0.0);
            return (m, b, s);
        }
    }
    (0, 0, 0.0)
}

fn view_title(view: Option<(&ViewServer, f64)>) -> String {
    match view {
        None => String::new(),
        Some((_, rate)) => format!(", WITH the live view at {rate} Hz"),
    }
}

fn throughput(seconds: f64, view: Option<(&ViewServer, f64)>) {
    let dir = tempdir();
    let path = dir.join("throughput.mcap");
    let endpoint = loopback_endpoint(free_loopback_port().expect("port"));
    let title = view_title(view);
    let live = view.map(|(s, rate)| s.view(rate));
    let child = spawn_child("synthetic", &endpoint, seconds);
    let (stats, summary, _wall, cpu, lines, view) = record_child(child, &endpoint, &path, live);
    let (published, payload, pub_s) = parse_published(&lines);
    let written = summary.messages;
    let gaps: u64 = summary.channels.iter().map(|c| c.gaps.missing).sum();
    let dups: u64 = summary.channels.iter().map(|c| c.gaps.duplicates).sum();
    let rate = written as f64 / pub_s.max(1e-9);
    println!(
        "\n1. throughput: synthetic publisher at max rate, {pub_s:.1} s, 3 messages per sample{title}"
    );
    println!(
        "   published {published} messages ({:.1} MB payload)",
        payload as f64 / 1e6
    );
    println!(
        "   written   {written} messages; lost by the transport {} (gaps {gaps}, duplicates {dups})",
        published.saturating_sub(written)
    );
    println!(
        "   sustained {:.0} msg/s, {:.2} MB/s payload, {:.2} MB/s to disk ({:.1} MB file, {} chunks)",
        rate,
        stats.bytes() as f64 / 1e6 / pub_s.max(1e-9),
        summary.bytes as f64 / 1e6 / pub_s.max(1e-9),
        summary.bytes as f64 / 1e6,
        summary.chunks
    );
    println!(
        "   recorder CPU {:.1} s over {pub_s:.1} s ({:.0} % of one core)",
        cpu,
        100.0 * cpu / pub_s.max(1e-9)
    );
    if let Some(v) = &view {
        println!("{}", view_line(v));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn cpu_at_rig_rate(seconds: f64, view: Option<(&ViewServer, f64)>) {
    let dir = tempdir();
    let path = dir.join("rig.mcap");
    let endpoint = loopback_endpoint(free_loopback_port().expect("port"));
    let title = view_title(view);
    let live = view.map(|(s, rate)| s.view(rate));
    let child = spawn_child("rig", &endpoint, seconds);
    let (_stats, summary, wall, cpu, _lines, view) = record_child(child, &endpoint, &path, live);
    let samples = summary
        .channel(&Topic::ActuatorEncoder.key(RIG_ID))
        .map_or(0, |c| c.messages);
    let gaps: u64 = summary.channels.iter().map(|c| c.gaps.missing).sum();
    println!(
        "\n2. recorder at the 1 kHz rig rate (`lab` rig, realtime, multisine), {seconds:.0} s{title}"
    );
    println!(
        "   {} messages ({} samples, {} channels), missing {gaps}",
        summary.messages,
        samples,
        summary.channels.len()
    );
    println!(
        "   recorder CPU {:.3} s over {:.1} s wall: {:.2} % of one core",
        cpu,
        wall,
        100.0 * cpu / wall
    );
    println!(
        "   MCAP on disk: {} bytes, {:.1} bytes per sample (all channels, zstd, with summary)",
        summary.bytes,
        summary.bytes as f64 / samples.max(1) as f64
    );
    if let Some(v) = &view {
        println!("{}", view_line(v));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn tempdir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("flexlab-bench-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn child_session(endpoint: &str) -> zenoh::Session {
    ZenohOptions::connect_to(endpoint)
        .open(Role::Connect)
        .expect("child zenoh session")
}

fn child_synthetic(endpoint: &str, seconds: f64) {
    let session = child_session(endpoint);
    let decl = |t: Topic| {
        session
            .declare_publisher(t.key(RIG_ID))
            .congestion_control(flexlab_nodes::net::CONGESTION_CONTROL)
            .wait()
            .expect("publisher")
    };
    let (cur, enc, aux) = (
        decl(Topic::ActuatorCurrent),
        decl(Topic::ActuatorEncoder),
        decl(Topic::AuxEncoders),
    );
    let stop = AtomicBool::new(false);
    flexlab_nodes::node::wait_for_subscribers(&[&cur, &enc, &aux], Duration::from_secs(30), &stop)
        .expect("a subscriber");
    let t0 = Instant::now();
    let end = t0 + Duration::from_secs_f64(seconds);
    let (mut messages, mut bytes) = (0u64, 0u64);
    let mut k = 0u64;
    loop {
        if k.is_multiple_of(256) && Instant::now() >= end {
            break;
        }
        let t = k * 1_000_000;
        let x = k as f64 * 1e-6;
        for (p, b) in [
            (&cur, MotorCurrent::new(k, t, 0.1 + x).encode_to_vec()),
            (&enc, ActuatorEncoder::new(k, t, x, 1e-3).encode_to_vec()),
            (&aux, AuxEncoders::new(k, t, vec![x, x, x]).encode_to_vec()),
        ] {
            bytes += b.len() as u64;
            p.put(b).wait().expect("put");
            messages += 1;
        }
        k += 1;
    }
    let secs = t0.elapsed().as_secs_f64();
    println!("published {messages} {bytes} {secs}");
    wait_for_stdin_to_close();
    let _ = session.close().wait();
}

fn child_rig(endpoint: &str, seconds: f64) {
    let session = child_session(endpoint);
    let cfg = RigConfig::lab();
    let mut opts = RigNodeOptions::new(RIG_ID);
    opts.pace = Pace::Realtime;
    opts.excite = Some(Excitation::multisine());
    opts.samples = Some((seconds / cfg.ts).round() as u64);
    opts.wait_subscribers = Some(Duration::from_secs(30));
    let stop = AtomicBool::new(false);
    let r = run_rig_node(&session, &cfg, &opts, &stop).expect("rig node");
    println!("published {} 0 {}", r.samples * 4, r.elapsed_s);
    wait_for_stdin_to_close();
    let _ = session.close().wait();
}

/// A child holds its zenoh session open until the parent closes its stdin.
fn wait_for_stdin_to_close() {
    use std::io::{Read, Write};
    let _ = std::io::stdout().flush();
    let mut sink = Vec::new();
    let _ = std::io::stdin().read_to_end(&mut sink);
}
