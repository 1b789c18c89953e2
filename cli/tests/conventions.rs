//! The one convention of the whole CLI, as a lab script meets it: outputs that exist are
//! refused without `--force` (exit 2, the file untouched) and replaced with it; a missing
//! output folder and bad input exit 2; SIGINT during a replay exits 130 and leaves every
//! output either complete or absent — also when the process inherited SIGINT ignored (a
//! background job of a script); the rig exits 130 after its stop; zenoh errors name the
//! endpoint, not zenoh's source files; completions and man pages come from clap.

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use flexlab_replay::simulated::SimulatedSession;

fn datasets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../datasets")
        .canonicalize()
        .expect("the datasets folder")
}

fn lab(name: &str) -> PathBuf {
    datasets().join("lab").join(name)
}

fn code(out: &Output) -> Option<i32> {
    out.status.code()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `flexlab ARGS` must exit 2 naming `want` in its error, and leave `kept` as it was.
fn refused(args: &[&std::ffi::OsStr], want: &str, kept: Option<&Path>) {
    let before = kept.map(|p| std::fs::read(p).expect("the file to keep"));
    let out = flexlab().args(args).output().expect("flexlab");
    let err = stderr(&out);
    assert_eq!(code(&out), Some(2), "{args:?}: {err}");
    assert!(err.contains(want), "{args:?}: wanted `{want}` in:\n{err}");
    if let (Some(p), Some(b)) = (kept, before) {
        assert_eq!(
            std::fs::read(p).expect("kept file"),
            b,
            "{args:?} touched it"
        );
    }
}

fn os(s: &str) -> &std::ffi::OsStr {
    std::ffi::OsStr::new(s)
}

/// A small online session (an LQR log with every channel).
fn session(path: &Path, samples: u64) {
    SimulatedSession::lab("lab1", "t")
        .write(path, samples)
        .expect("writing a session");
}

/// A session of the `lab` rig holding only auxiliary-encoder samples.
fn aux_only_session(path: &Path) {
    use flexlab_recorder::{SessionInfo, SessionWriter};
    use prost::Message;
    let cfg = flexlab_model::RigConfig::preset("lab").expect("the lab preset");
    let mut w = SessionWriter::create(path, SessionInfo::new("t", 0)).expect("writer");
    w.set_rig_config(&cfg.to_toml()).expect("rig config");
    for k in 0..200u64 {
        let m = flexlab_schemas::AuxEncoders {
            index: k,
            time_ns: k * 1_000_000,
            positions: vec![0.0; cfg.n()],
        };
        w.write(
            flexlab_schemas::Topic::AuxEncoders,
            "lab1",
            k * 1_000_000,
            k * 1_000_000,
            k,
            &m.encode_to_vec(),
        )
        .expect("write");
    }
    w.finish().expect("finish");
}

#[test]
fn every_writing_command_refuses_an_existing_output_without_force() {
    let d = temp_dir("force");
    let old = d.join("old.bin");
    std::fs::write(&old, b"precious").unwrap();
    let o = old.as_os_str();
    let ep = endpoint();
    let no_rig = ["--wait-rig", "1s", "--connect", ep.as_str()];

    // identify -o: refused, then written with --force.
    let ids = [
        lab("actuator.mcap"),
        lab("actuator-cal.mcap"),
        lab("excite.mcap"),
    ];
    let mut args: Vec<&std::ffi::OsStr> = vec![os("identify")];
    args.extend(ids.iter().map(|p| p.as_os_str()));
    args.extend([os("-o"), o]);
    refused(&args, "--force", Some(&old));
    args.push(os("--force"));
    let out = flexlab().args(&args).output().unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    let written = std::fs::read_to_string(&old).unwrap();
    assert!(written.contains("kf"), "not the parameters: {written}");
    std::fs::write(&old, b"precious").unwrap();

    // record / view --view-rrd: the live view's .rrd likewise, before any zenoh session.
    let dead_viewer = format!(
        "rerun+http://127.0.0.1:{}/proxy",
        flexlab_nodes::net::free_loopback_port().expect("a port")
    );
    let fresh = d.join("fresh.mcap");
    for cmd in [
        vec![os("record"), os("--out"), fresh.as_os_str()],
        vec![os("view"), os("--rig-id"), os("lab1")],
    ] {
        let mut a = cmd.clone();
        a.extend([os("--view-url"), os(&dead_viewer), os("--view-rrd"), o]);
        a.extend(no_rig.iter().map(|s| os(s)));
        let t0 = Instant::now();
        refused(&a, "--force", Some(&old));
        assert!(t0.elapsed() < Duration::from_secs(5), "{a:?} waited");
        assert!(!fresh.exists(), "{a:?} started recording");
    }

    // record / experiment / control --record: refused before any zenoh session; with
    // --force they get past it (and then find no rig: a different error).
    for cmd in [
        vec![os("record"), os("--out"), o],
        vec![os("experiment"), os("excite"), os("--out"), o],
        vec![os("control"), os("--record"), o],
    ] {
        let mut a = cmd.clone();
        a.extend(no_rig.iter().map(|s| os(s)));
        let t0 = Instant::now();
        refused(&a, "--force", Some(&old));
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "{a:?} waited for a rig"
        );
        a.push(os("--force"));
        let out = flexlab().args(&a).output().unwrap();
        let err = stderr(&out);
        assert_eq!(code(&out), Some(2), "{a:?}: {err}");
        assert!(!err.contains("--force"), "{a:?} still refused: {err}");
        std::fs::write(&old, b"precious").unwrap();
    }

    // recover OUT.
    let s = d.join("s.mcap");
    session(&s, 300);
    refused(&[os("recover"), s.as_os_str(), o], "--force", Some(&old));
    let out = flexlab()
        .args([os("recover"), s.as_os_str(), o, os("--force")])
        .output()
        .unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    assert_ne!(std::fs::read(&old).unwrap(), b"precious");

    // replay --out: a folder holding this session's outputs.
    let out_dir = d.join("replay");
    let run = |force: bool| {
        let mut c = flexlab();
        c.args(["replay", "--quiet", "--out"]).arg(&out_dir).arg(&s);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let first = run(false);
    assert_eq!(code(&first), Some(0), "{}", stderr(&first));
    let csv = out_dir.join("s.csv");
    std::fs::write(&csv, b"edited by hand").unwrap();
    let again = run(false);
    assert_eq!(code(&again), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains("s.csv"), "{}", stderr(&again));
    assert_eq!(std::fs::read(&csv).unwrap(), b"edited by hand");
    let forced = run(true);
    assert_eq!(code(&forced), Some(0), "{}", stderr(&forced));
    assert_eq!(
        std::fs::read_to_string(&csv).unwrap().lines().count(),
        301,
        "replaced by the replay's CSV"
    );
    assert_no_temporaries(&out_dir);

    // man --out.
    let man = d.join("man");
    std::fs::create_dir(&man).unwrap();
    let out = flexlab()
        .arg("man")
        .arg("--out")
        .arg(&man)
        .output()
        .unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    let page = man.join("flexlab.1");
    refused(
        &[os("man"), os("--out"), man.as_os_str()],
        "--force",
        Some(&page),
    );
    let out = flexlab()
        .args([os("man"), os("--out"), man.as_os_str(), os("--force")])
        .output()
        .unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));

    // datasets regenerate into a folder that has a manifest: refused at once.
    let ds = d.join("ds");
    std::fs::create_dir(&ds).unwrap();
    std::fs::write(ds.join("manifest.json"), b"{}").unwrap();
    refused(
        &[
            os("datasets"),
            os("regenerate"),
            os("--dir"),
            ds.as_os_str(),
        ],
        "--force",
        Some(&ds.join("manifest.json")),
    );
}

#[test]
fn a_missing_output_folder_and_bad_input_exit_2() {
    let d = temp_dir("missing");
    let gone = d.join("no-such-folder");
    let target = gone.join("x.mcap");
    let t = target.as_os_str();
    let ep = endpoint();
    let (excite, regulate) = (lab("excite.mcap"), lab("regulate.mcap"));
    for args in [
        vec![os("record"), os("--out"), t],
        vec![os("experiment"), os("excite"), os("--out"), t],
        vec![os("control"), os("--record"), t],
        vec![os("identify"), excite.as_os_str(), os("-o"), t],
        vec![os("replay"), regulate.as_os_str(), os("--out"), t],
        vec![os("man"), os("--out"), t],
    ] {
        let mut a = args;
        if a[0] != "identify" && a[0] != "replay" && a[0] != "man" {
            a.extend([os("--wait-rig"), os("1s"), os("--connect"), os(&ep)]);
        }
        refused(&a, "no-such-folder", None);
        assert!(!gone.exists(), "{a:?} created the missing folder");
    }

    // A session with no sample, or with samples of which none is a whole actuator frame
    // (auxiliary encoders only): nothing to replay.
    let empty = d.join("empty.mcap");
    session(&empty, 0);
    refused(&[os("replay"), empty.as_os_str()], "no samples", None);
    let aux_only = d.join("aux-only.mcap");
    aux_only_session(&aux_only);
    refused(
        &[os("replay"), aux_only.as_os_str()],
        "aux-only.mcap: no sample to replay",
        None,
    );

    // compare: an identification run is not a control run; the error names the file.
    let act = lab("actuator.mcap");
    refused(
        &[os("compare"), act.as_os_str(), lab("pid.mcap").as_os_str()],
        "actuator.mcap: not a control run",
        None,
    );
}

/// No temporary (`.NAME.partial-PID`) left in `dir`.
fn assert_no_temporaries(dir: &Path) {
    let left: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(".partial-"))
                .collect()
        })
        .unwrap_or_default();
    assert!(
        left.is_empty(),
        "temporaries left in {}: {left:?}",
        dir.display()
    );
}

/// Send `sig` to `pid`.
fn kill(sig: &str, pid: u32) {
    let st = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .expect("kill");
    assert!(st.success(), "kill {sig} {pid}");
}

/// Wait until the replay has started writing into `dir` (its temporary folder exists).
fn wait_started(child: &mut Child, dir: &Path) {
    let t0 = Instant::now();
    loop {
        let started = std::fs::read_dir(dir).is_ok_and(|r| {
            r.filter_map(|e| e.ok())
                .any(|e| e.file_name().to_string_lossy().contains(".partial-"))
        });
        if started {
            return;
        }
        assert!(
            child.try_wait().expect("try_wait").is_none(),
            "the replay ended before it was interrupted"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the replay did not start"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Every output of a replay in `dir` is whole: a `.rrd` only with its Parquet, CSV,
/// estimates and metrics beside it (moved into place together), each non-empty.
fn assert_complete_or_absent(dir: &Path, stems: &[&str]) {
    assert_no_temporaries(dir);
    for stem in stems {
        let files = ["estimates.mcap", "parquet", "csv", "rrd", "metrics.json"]
            .map(|ext| dir.join(format!("{stem}.{ext}")));
        let present = files.iter().filter(|f| f.exists()).count();
        assert!(
            present == 0 || present == files.len(),
            "{stem}: {present} of {} outputs: a partial set",
            files.len()
        );
        for f in files.iter().filter(|f| f.exists()) {
            assert!(std::fs::metadata(f).unwrap().len() > 0, "{}", f.display());
        }
    }
}

/// Replay every `lab` dataset into `out` through `launch`, interrupt it once it writes,
/// and check exit 130 and the outputs.
fn interrupted_replay(name: &str, launch: impl FnOnce(&mut Command)) {
    let d = temp_dir(name);
    let out = d.join("out");
    let stems = [
        "excite",
        "actuator",
        "rigid-move",
        "regulate",
        "pid",
        "track",
    ];
    let mut cmd = Command::new("sh");
    cmd.arg("-c");
    launch(&mut cmd);
    cmd.arg(env!("CARGO_BIN_EXE_flexlab"))
        .args(["replay", "--quiet", "--out"])
        .arg(&out)
        .args(stems.map(|s| lab(&format!("{s}.mcap"))))
        .env_remove("RUST_LOG")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    std::fs::create_dir(&out).unwrap();
    let mut child = cmd.spawn().expect("spawning the replay");
    wait_started(&mut child, &out);
    std::thread::sleep(Duration::from_millis(200));
    kill("-INT", child.id());
    let o = wait_output(child, Duration::from_secs(30), "interrupted replay");
    let err = stderr(&o);
    assert_eq!(code(&o), Some(130), "{err}");
    assert!(err.contains("interrupted"), "{err}");
    assert_complete_or_absent(&out, &stems);
    assert!(
        !out.join("summary.json").exists(),
        "a summary of an interrupted run"
    );
}

#[test]
fn sigint_during_a_replay_exits_130_with_no_partial_output() {
    // `exec` keeps the pid: the signal goes to flexlab itself.
    interrupted_replay("sigint", |c| {
        c.arg("exec \"$0\" \"$@\"");
    });
}

#[test]
fn sigint_is_honoured_when_the_process_inherited_it_ignored() {
    // A non-interactive shell starts `cmd &` with SIGINT ignored; so does this trap.
    interrupted_replay("sigign", |c| {
        c.arg("trap '' INT; exec \"$0\" \"$@\"");
    });
}

#[test]
fn the_rig_exits_130_after_its_stop_and_a_busy_endpoint_is_named_cleanly() {
    let ep = endpoint();
    let mut rig = flexlab()
        .args(["rig", "--rig-id", "conv", "--realtime", "--listen", &ep])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawning the rig");
    // Once it listens, a second rig on the same endpoint is refused in words.
    let addr = ep.trim_start_matches("tcp/").to_string();
    let t0 = Instant::now();
    while std::net::TcpStream::connect(&addr).is_err() {
        assert!(rig.try_wait().unwrap().is_none(), "the rig ended");
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the rig does not listen"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = flexlab()
        .args([
            "rig",
            "--rig-id",
            "conv2",
            "--samples",
            "10",
            "--listen",
            &ep,
        ])
        .output()
        .unwrap();
    let err = stderr(&second);
    assert_eq!(code(&second), Some(2), "{err}");
    assert!(err.contains(&ep), "the endpoint is named: {err}");
    assert!(!err.contains(".rs:"), "no source locations: {err}");
    assert!(
        rig.try_wait().unwrap().is_none(),
        "the first rig still runs"
    );
    kill("-INT", rig.id());
    let o = wait_output(rig, Duration::from_secs(20), "interrupted rig");
    let err = stderr(&o);
    assert_eq!(code(&o), Some(130), "{err}");
    assert!(err.contains("interrupted after"), "{err}");
}

#[test]
fn the_sweep_table_stays_aligned() {
    let out = flexlab()
        .arg("replay")
        .arg(lab("regulate.mcap"))
        .arg("--params")
        .arg(lab("params.toml"))
        .args(["--sweep", "noise.process_force_std=1e-4,2.5e-3"])
        .output()
        .unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    let widths: Vec<usize> = table.lines().map(|l| l.chars().count()).collect();
    assert!(widths.len() >= 3, "{table}");
    assert!(widths.iter().all(|&w| w == widths[0]), "{table}");
}

#[test]
fn completions_and_man_pages_come_from_the_command_definition() {
    let out = flexlab().args(["completions", "bash"]).output().unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    let script = String::from_utf8_lossy(&out.stdout);
    for sub in ["replay", "record", "rig", "identify", "completions", "man"] {
        assert!(script.contains(sub), "no `{sub}` in the bash completions");
    }
    assert!(
        script.contains("complete -F"),
        "not a bash completion script"
    );
    for shell in ["zsh", "fish", "elvish", "powershell"] {
        let out = flexlab().args(["completions", shell]).output().unwrap();
        assert_eq!(code(&out), Some(0), "{shell}: {}", stderr(&out));
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("replay"),
            "{shell}"
        );
    }
    let bad = flexlab().args(["completions", "tcsh"]).output().unwrap();
    assert_eq!(code(&bad), Some(2));

    let d = temp_dir("man");
    let out = flexlab().arg("man").arg("--out").arg(&d).output().unwrap();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    let page = std::fs::read_to_string(d.join("flexlab.1")).expect("flexlab.1");
    assert!(page.contains(".TH") && page.contains("replay"), "{page}");
    let replay = std::fs::read_to_string(d.join("flexlab-replay.1")).expect("flexlab-replay.1");
    assert!(
        replay.contains("\\-\\-force") || replay.contains("--force"),
        "{replay}"
    );
    assert!(d.join("flexlab-experiment-regulate.1").exists());
    assert_no_temporaries(&d);
}

/// Every subcommand (and `experiment` / `datasets` / `bridge` kind) as `flexlab` lists it.
const SUBCOMMANDS: &[&[&str]] = &[
    &["demo"],
    &["sim"],
    &["design"],
    &["rig"],
    &["record"],
    &["view"],
    &["recover"],
    &["replay"],
    &["inspect"],
    &["identify"],
    &["control"],
    &["experiment", "actuator"],
    &["experiment", "rigid-move"],
    &["experiment", "excite"],
    &["experiment", "regulate"],
    &["experiment", "pid"],
    &["experiment", "track"],
    &["compare"],
    &["datasets", "regenerate"],
    &["datasets", "check"],
    &["completions"],
    &["man"],
    &["import"],
    &["bridge", "udp"],
];

fn help(cmd: &[&str]) -> String {
    let out = flexlab().args(cmd).arg("-h").output().expect("flexlab");
    assert_eq!(code(&out), Some(0), "{cmd:?} --help: {}", stderr(&out));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The help line of `flag` in `text` (`      --quiet  No progress bar…`), if any.
fn flag_line<'a>(text: &'a str, flag: &str) -> Option<&'a str> {
    text.lines().find(|l| {
        let l = l.trim_start();
        l.starts_with(&format!("{flag} ")) || l.starts_with(&format!("{flag},")) || l == flag
    })
}

#[test]
fn every_command_speaks_one_grammar() {
    let mut quiet = Vec::new();
    for cmd in SUBCOMMANDS {
        let h = help(cmd);
        // An output is -o/--out everywhere (control's -o is its --record).
        if let Some(l) = h
            .lines()
            .filter(|l| !l.starts_with("Usage:"))
            .find(|l| l.contains("--out "))
        {
            assert!(l.contains("-o, --out"), "{cmd:?}: {l}");
        }
        // The rig file is --rig FILE; the old spelling is hidden.
        assert!(!h.contains("--rig-file"), "{cmd:?} shows --rig-file");
        if let Some(l) = flag_line(&h, "--rig-id") {
            assert!(l.contains("<ID>"), "{cmd:?}: {l}");
        }
        // --target is a set-point in metres wherever it appears.
        if let Some(l) = flag_line(&h, "--target") {
            assert!(l.contains("<M>"), "{cmd:?}: {l}");
        }
        for l in h.lines().filter(|l| l.contains("<DURATION>")) {
            assert!(
                !l.contains("[default: ") || l.contains("s]"),
                "{cmd:?}: {l}"
            );
        }
        if let Some(l) = flag_line(&h, "--quiet") {
            quiet.push(l.split_whitespace().collect::<Vec<_>>().join(" "));
        }
    }
    // --quiet has one meaning.
    quiet.sort();
    quiet.dedup();
    assert_eq!(quiet.len(), 1, "{quiet:?}");
    let control = help(&["control"]);
    assert!(flag_line(&control, "--rig").is_some(), "{control}");
    assert!(control.contains("-o, --record"), "{control}");
    let bridge = help(&["bridge", "udp"]);
    assert!(flag_line(&bridge, "--target-addr").is_some(), "{bridge}");
    assert!(flag_line(&bridge, "--target").is_none(), "{bridge}");
    for cmd in [&["replay"][..], &["experiment", "regulate"], &["record"]] {
        assert!(help(cmd).contains("-o, --out"), "{cmd:?}");
    }
}

#[test]
fn the_old_spellings_parse_and_bridge_target_names_the_new_one() {
    let out = flexlab()
        .args([
            "bridge",
            "udp",
            "--target",
            "127.0.0.1:25001",
            "--samples",
            "1",
        ])
        .output()
        .expect("flexlab");
    assert_eq!(code(&out), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--target-addr"), "{}", stderr(&out));
    // control --rig-file still parses (the file is read and refused as missing: exit 2).
    let out = flexlab()
        .args(["control", "--rig-file", "/nonexistent/rig.toml"])
        .output()
        .expect("flexlab");
    assert_eq!(code(&out), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("rig.toml"), "{}", stderr(&out));
}

#[test]
fn durations_take_units_and_quiet_silences_the_report() {
    let f = lab("regulate.mcap");
    for conv in ["1s", "500ms", "1"] {
        let out = flexlab()
            .args(["replay", "--convergence", conv])
            .arg(&f)
            .output()
            .expect("flexlab");
        assert_eq!(
            code(&out),
            Some(0),
            "--convergence {conv}: {}",
            stderr(&out)
        );
        assert!(!out.stdout.is_empty(), "the table");
    }
    let out = flexlab()
        .args(["replay", "--convergence", "soon"])
        .arg(&f)
        .output()
        .expect("flexlab");
    assert_eq!(code(&out), Some(2));
    for args in [
        &["control", "--wait-rig", "soon"][..],
        &["rig", "--drain-timeout", "x"],
    ] {
        let out = flexlab().args(args).output().expect("flexlab");
        assert_eq!(code(&out), Some(2), "{args:?}");
    }
    let out = flexlab()
        .args(["replay", "--quiet", "--convergence", "1s"])
        .arg(&f)
        .output()
        .expect("flexlab");
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    assert!(
        out.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn compare_prints_targets_and_fails_only_with_check() {
    let (lqr, pid) = (lab("regulate.mcap"), lab("pid.mcap"));
    let out = flexlab()
        .arg("compare")
        .arg(&lqr)
        .arg(&pid)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert_eq!(code(&out), Some(0), "{}", stderr(&out));
    assert!(
        !text.contains("Targets") && !text.contains("FAIL"),
        "{text}"
    );
    // The laws as logged.
    assert!(text.contains("lqr") && text.contains("pid"), "{text}");
    let out = flexlab()
        .args(["compare", "--check"])
        .arg(&lqr)
        .arg(&pid)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(text.contains("Targets"), "{text}");
    let failed = text.contains("[FAIL]");
    assert_eq!(code(&out), Some(if failed { 1 } else { 0 }), "{text}");
    // One session: one table, no ratio target.
    let out = flexlab()
        .args(["compare", "--check"])
        .arg(&lqr)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        text.contains("Targets") && !text.contains("residual vibration"),
        "{text}"
    );
}
