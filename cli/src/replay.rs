//! `flexlab replay`: rerun the pipeline on logged sessions, verify bit-exactness, judge
//! estimates against the auxiliary encoders. Several files (or a parameter sweep over one)
//! run in parallel.
//!
//! Exit status: 0 success; 1 `--verify` found a difference; 2 bad input (nothing could be
//! replayed: a file that cannot be read, or one with no sample to replay; bad parameters;
//! outputs that exist without `--force`); 3 a file was truncated or corrupt and only partly
//! replayed (also when that left no sample), a file ends without its summary (cut short: a
//! killed recorder's; `flexlab recover` completes it), or a file holds conflicting records
//! (two payloads for one channel and sample index: the one the rig's other channels support
//! was used, or the sample left out; docs/replay.md, "Forged and conflicting records"); 130
//! interrupted (the outputs not yet complete are removed, none of a final name is left
//! half-written). Records that did not continue their channel's stream (forged indexes) are
//! quarantined, counted and named, and cost no genuine sample: by themselves they leave the
//! status 0.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Args;
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_pipeline::PipelineParams;

use flexlab_replay::params::{check_params_rig, load_params};
use flexlab_replay::session::{ParamsSource, ReplayOptions};
use flexlab_report::runs::ReplayJob as JobResult;
use rayon::prelude::*;

use crate::args::{Force, ObserverArg, Report};
use crate::exit::{status_of, Status};
use crate::netargs::parse_duration;
use crate::outputs::{
    existing_outputs, expected_samples, replay_with_samples, Formats, FINISH_STEPS,
};
use flexlab_replay::outputs::ReplayView;

#[derive(Debug, Args)]
#[command(
    after_help = "Exit status: 0 ok (records that did not continue their channel's stream, \
forged indexes, are quarantined and named: no genuine sample is lost); 1 --verify found a \
difference; 2 bad input (nothing replayed); 3 a file was truncated or corrupt and replayed \
only in part, a file ends without its summary (cut short: run `flexlab recover`), or a file \
holds conflicting records for a sample (the copy the rig's other channels support was used, \
or the sample left out as a gap; each named); 130 interrupted."
)]
pub struct ReplayCmd {
    /// Session files (MCAP), or quoted glob patterns ('sessions/*.mcap'). Several files
    /// replay in parallel.
    #[arg(required = true, value_name = "SESSION")]
    files: Vec<PathBuf>,
    /// Pipeline parameters (TOML, as written by `flexlab identify`) to design from, instead of
    /// the coefficients or rig configuration stored in the file.
    #[arg(long, value_name = "FILE")]
    params: Option<PathBuf>,
    #[command(flatten)]
    observer: ObserverArg,
    /// Output folder (created if missing, in an existing folder): metrics JSON, estimates
    /// MCAP, Parquet, CSV, .rrd and PNG plots, each moved into place once complete.
    #[arg(long, short = 'o', value_name = "DIR")]
    out: Option<PathBuf>,
    #[command(flatten)]
    force: Force,
    /// Also write `<stem>.mat` into --out: a MAT-file (Level 5) with every column as a
    /// double column vector and a struct `units`.
    #[arg(long, requires = "out")]
    mat: bool,
    /// Compare every recomputed estimate and command with the logged ones as f64 bits;
    /// exit 1 on the first difference.
    #[arg(long)]
    verify: bool,
    /// Sweep one parameter over values on each file, e.g.
    /// `--sweep noise.process_force_std=1e-4,5e-4,2e-3` (a path into params.toml).
    #[arg(long, value_name = "PATH=V1,V2,…")]
    sweep: Option<String>,
    /// Time after the start (and after each gap) before errors are judged (e.g. 1s, 500ms).
    #[arg(long, default_value = "1s", value_parser = parse_duration, value_name = "DURATION")]
    convergence: Duration,
    /// Show every replayed sample live in a Rerun viewer as the replay runs (the `.rrd`'s
    /// series: signals, estimates, ground truth, errors, references; one recording per
    /// session): one already listening on Rerun's default port (9876), or else one started
    /// from `rerun` on PATH. A viewer that cannot keep up costs the view rows (counted),
    /// never the replay.
    #[arg(long)]
    view: bool,
    /// Show it in the Rerun viewer or gRPC server at this URL instead (implies --view).
    #[arg(long, value_name = "URL", num_args = 0..=1,
          default_missing_value = flexlab_export::live::DEFAULT_VIEWER_URL)]
    view_url: Option<String>,
    #[command(flatten)]
    report: Report,
}

/// One replay to run: file, swept value, parameters.
type Job = (PathBuf, Option<(String, f64)>, Option<PipelineParams>);

/// Set `path` (dot-separated) in the parameters to `value`.
fn with_value(p: &PipelineParams, path: &str, value: f64) -> anyhow::Result<PipelineParams> {
    let mut v = serde_json::to_value(p)?;
    let mut cur = &mut v;
    for key in path.split('.') {
        cur = cur
            .get_mut(key)
            .with_context(|| format!("--sweep: no parameter `{path}` (at `{key}`)"))?;
    }
    if !cur.is_number() {
        bail!("--sweep: `{path}` is not a number");
    }
    *cur = serde_json::json!(value);
    let p: PipelineParams = serde_json::from_value(v)
        .with_context(|| format!("--sweep: `{path}` cannot be {value}"))?;
    p.validate(&format!("--sweep {path}={value}"))?;
    Ok(p)
}

fn parse_sweep(s: &str) -> anyhow::Result<(String, Vec<f64>)> {
    let (path, values) = s
        .split_once('=')
        .context("--sweep must look like PATH=V1,V2,…")?;
    let values = values
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("--sweep: `{x}` is not a number"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if values.is_empty() {
        bail!("--sweep needs at least one value");
    }
    Ok((path.to_string(), values))
}

pub fn run(cmd: ReplayCmd) -> anyhow::Result<ExitCode> {
    crate::interrupt::cooperate();
    let observer: Option<ObserverVariant> = match &cmd.observer.observer {
        Some(s) => Some(s.parse().map_err(|e| anyhow::anyhow!("{e}"))?),
        None => None,
    };
    let params = cmd.params.as_deref().map(load_params).transpose()?;
    let sweep = cmd.sweep.as_deref().map(parse_sweep).transpose()?;
    if sweep.is_some() && params.is_none() {
        bail!("--sweep needs --params (the parameters to vary)");
    }
    let files = crate::files::expand(&cmd.files)?;
    if let (Some(p), Some(path)) = (&params, &cmd.params) {
        check_params_rig(p, path, &files)?;
    }
    let jobs = jobs(&files, sweep.as_ref(), params.as_ref())?;
    if let Some(dir) = &cmd.out {
        check_out(dir, &jobs, cmd.force.force)?;
    }
    let view = view_url(&cmd)?;
    let results = run_jobs(&cmd, &jobs, observer, view.as_deref());
    let Outcomes {
        ok,
        failed,
        interrupted,
    } = Outcomes::sort(results);
    if crate::interrupt::requested() {
        report_interrupted(&interrupted, &ok, cmd.out.is_some());
        return Ok(Status::Interrupted.into());
    }
    report_results(&cmd, &ok)?;
    if cmd.verify && !verify(&ok, cmd.report.quiet) {
        return Ok(ExitCode::from(1));
    }
    Ok(exit_status(&ok, failed))
}

/// The replays to run: each file once with `params`, or once per swept value.
fn jobs(
    files: &[PathBuf],
    sweep: Option<&(String, Vec<f64>)>,
    params: Option<&PipelineParams>,
) -> anyhow::Result<Vec<Job>> {
    let mut jobs: Vec<Job> = Vec::new();
    for f in files {
        match (sweep, params) {
            (Some((path, values)), Some(p)) => {
                for &v in values {
                    jobs.push((
                        f.clone(),
                        Some((path.clone(), v)),
                        Some(with_value(p, path, v)?),
                    ));
                }
            }
            _ => jobs.push((f.clone(), None, params.cloned())),
        }
    }
    Ok(jobs)
}

/// The outputs of `jobs` in `dir`: the folder must be creatable, and nothing in it
/// replaced without `force`.
fn check_out(dir: &Path, jobs: &[Job], force: bool) -> anyhow::Result<()> {
    crate::files::output_folder(dir, "--out")?;
    let mut existing: Vec<PathBuf> = jobs
        .iter()
        .flat_map(|(f, sw, _)| existing_outputs(dir, &output_stem(f, sw.as_ref())))
        .collect();
    existing.push(dir.join("summary.json"));
    crate::files::check_outputs(&existing, force)
}

/// The viewer `--view`/`--view-url` name, resolved once for every job (a viewer started
/// if none listens on the default port); `None` without a view.
fn view_url(cmd: &ReplayCmd) -> anyhow::Result<Option<String>> {
    if !cmd.view && cmd.view_url.is_none() {
        return Ok(None);
    }
    let target = crate::view::viewer_target(cmd.view_url.as_deref());
    let url = flexlab_export::live::viewer_url(&target).context("--view")?;
    tracing::info!("live view: streaming to {url}");
    Ok(Some(url))
}

/// Run the `jobs` in parallel, each with its progress bar (hidden with `--quiet` or
/// `--json`), its outputs written to `--out`, its samples shown in the viewer at `view`.
fn run_jobs(
    cmd: &ReplayCmd,
    jobs: &[Job],
    observer: Option<ObserverVariant>,
    view: Option<&str>,
) -> Vec<anyhow::Result<JobResult>> {
    let bars = indicatif::MultiProgress::new();
    if cmd.report.quiet || cmd.report.json {
        bars.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    jobs.par_iter()
        .map(|(file, sw, p)| {
            let opts = ReplayOptions {
                params: p.clone(),
                observer,
                convergence_time: cmd.convergence.as_secs_f64(),
                window: 64,
            };
            let bar = bars.add(samples_bar(file));
            let stem = output_stem(file, sw.as_ref());
            let mut live = view.map(|url| ReplayView::new(url, &stem));
            let report = replay_with_samples(
                file,
                &opts,
                cmd.out.as_deref().map(|d| (d, stem.as_str())),
                Formats { mat: cmd.mat },
                &mut |s| {
                    bar.inc(1);
                    if let Some(v) = live.as_mut() {
                        v.push(s);
                    }
                },
                &mut stage_progress(&bar, file, FINISH_STEPS + u64::from(cmd.mat)),
            );
            let view = live.map(ReplayView::finish);
            bar.finish_and_clear();
            Ok(JobResult {
                file: file.display().to_string(),
                sweep: sw.clone(),
                report: report?,
                view,
            })
        })
        .collect()
}

/// The progress of writing `file`'s outputs (`steps` of them) on its `bar`: the first
/// stage turns the bar from samples into output steps, each stage after it is one step.
fn stage_progress<'a>(
    bar: &'a indicatif::ProgressBar,
    file: &'a Path,
    steps: u64,
) -> impl FnMut(&str) + 'a {
    let mut staged = false;
    move |name: &str| {
        if !staged {
            staged = true;
            bar.set_style(stage_style());
            bar.set_length(steps);
            bar.set_position(0);
            bar.reset_eta();
        } else {
            bar.inc(1);
        }
        bar.set_message(format!("{}: writing {name}", file.display()));
    }
}

/// The jobs' results sorted: replayed, failed (each error printed as it is sorted),
/// interrupted.
struct Outcomes {
    ok: Vec<JobResult>,
    failed: usize,
    interrupted: Vec<String>,
}

impl Outcomes {
    fn sort(results: Vec<anyhow::Result<JobResult>>) -> Self {
        let mut o = Outcomes {
            ok: Vec::new(),
            failed: 0,
            interrupted: Vec::new(),
        };
        for r in results {
            match r {
                Ok(j) => o.ok.push(j),
                Err(e) if status_of(&e) == Status::Interrupted => {
                    o.interrupted.push(flexlab_replay::error_chain(&e));
                }
                Err(e) => {
                    o.failed += 1;
                    eprintln!("error: {}", flexlab_replay::error_chain(&e));
                }
            }
        }
        o
    }
}

/// An interrupted run: what was interrupted, and which outputs are complete (those moved
/// into place stay; the others were removed). No summary is written.
fn report_interrupted(interrupted: &[String], ok: &[JobResult], out: bool) {
    for i in interrupted {
        eprintln!("interrupted: {i}");
    }
    if out && !ok.is_empty() {
        let done: Vec<&str> = ok.iter().map(|j| j.file.as_str()).collect();
        eprintln!(
            "interrupted: the outputs of {} are complete; no summary.json written",
            done.join(", ")
        );
    }
}

/// The replays' warnings, issues and read errors on stderr; the results as JSON or a
/// table on stdout; `summary.json` in `--out`.
fn report_results(cmd: &ReplayCmd, ok: &[JobResult]) -> anyhow::Result<()> {
    for j in ok {
        for w in &j.report.warnings {
            eprintln!("warning: {w}");
        }
        for i in &j.report.issues {
            eprintln!("warning: {i}");
        }
        if let Some(e) = &j.report.read_error {
            eprintln!("warning: {e}");
        }
        if let Some(v) = &j.view {
            report_view(&j.file, v, cmd.report.quiet);
        }
    }
    if cmd.report.json {
        println!("{}", serde_json::to_string_pretty(&ok)?);
    } else if !cmd.report.quiet && !ok.is_empty() {
        print!("{}", flexlab_report::runs::replay_table(ok));
        print!("{}", flexlab_report::runs::rigid_axis_table(ok));
    }
    if let Some(dir) = &cmd.out {
        let path = dir.join("summary.json");
        crate::files::write_whole(&path, serde_json::to_string_pretty(&ok)?.as_bytes())?;
    }
    Ok(())
}

/// What a replay's live view showed, on stderr: a warning when it left rows out.
fn report_view(file: &str, v: &flexlab_replay::outputs::ViewSummary, quiet: bool) {
    if v.dropped > 0 || v.error.is_some() {
        eprintln!(
            "warning: {file}: the live view at {} was handed {} of {} rows ({} left out){}",
            v.url,
            v.sent,
            v.rows,
            v.dropped,
            v.error.as_ref().map_or(String::new(), |e| format!(": {e}"))
        );
    } else if !quiet {
        eprintln!("{file}: live view: {} rows sent to {}", v.sent, v.url);
    }
}

/// `--verify`: whether every replay ran on logged coefficients and matched the log bit
/// for bit (each file's verdict on stderr; the matches only unless `quiet`).
fn verify(ok: &[JobResult], quiet: bool) -> bool {
    let mut good = true;
    for j in ok {
        if j.report.params_source != ParamsSource::Logged {
            eprintln!(
                "verify: {}: no logged pipeline coefficients (not a log written by online \
                 control, or parameters overridden): nothing to verify against",
                j.file
            );
            good = false;
        } else if let Some(d) = &j.report.summary.first_difference {
            eprintln!("verify: {}: FAILED at {d}", j.file);
            good = false;
        } else if !quiet {
            eprintln!(
                "verify: {}: {} samples identical to the log, bit for bit",
                j.file, j.report.summary.verified_samples
            );
        }
    }
    good
}

/// The exit status of the replays `ok` and `failed` (module docs); a file that gave no
/// sample is named as an error.
fn exit_status(ok: &[JobResult], failed: usize) -> ExitCode {
    // Damaged: a read error, a file cut short (no summary: the test `inspect` makes for
    // "complete"), or conflicting records (replay had to decide between two payloads).
    let damaged = ok.iter().any(|j| {
        j.report.read_error.is_some() || j.report.incomplete || j.report.records.conflicts > 0
    });
    // A file that gave no sample: nothing was replayed (damaged: 3; else bad input: 2).
    let empty: Vec<&JobResult> = ok.iter().filter(|j| j.report.summary.frames == 0).collect();
    for j in &empty {
        eprintln!(
            "error: {}: no sample to replay{}",
            j.file,
            if j.report.read_error.is_some() {
                " (the file is damaged before its first sample)"
            } else {
                " (no actuator current and encoder messages of one sample index)"
            }
        );
    }
    if damaged {
        return Status::Partial.into();
    }
    if (failed > 0 && ok.is_empty()) || !empty.is_empty() {
        return Status::BadInput.into();
    }
    if failed > 0 {
        return Status::Partial.into();
    }
    ExitCode::SUCCESS
}

/// The bar of one replay: the samples replayed out of the file's count (a spinner when the
/// file does not say), then the steps of writing its outputs. Drawn only on a terminal.
fn samples_bar(file: &Path) -> indicatif::ProgressBar {
    let (bar, template) = match expected_samples(file) {
        Some(n) => (
            indicatif::ProgressBar::new(n),
            "{msg} [{bar:30}] {percent:>3}% {pos}/{len} samples ({per_sec}, eta {eta})",
        ),
        None => (
            indicatif::ProgressBar::new_spinner(),
            "{spinner} {msg} {pos} samples ({per_sec})",
        ),
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_message(file.display().to_string());
    bar
}

fn stage_style() -> indicatif::ProgressStyle {
    indicatif::ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} outputs ({elapsed})")
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> ")
}

fn output_stem(file: &Path, sweep: Option<&(String, f64)>) -> String {
    let stem = file
        .file_stem()
        .map_or("session".to_string(), |s| s.to_string_lossy().into_owned());
    match sweep {
        Some((p, v)) => format!("{stem}.{p}={v}"),
        None => stem,
    }
}
