//! `flexlab demo`: the whole method in one command, on the embedded default — the
//! simulated `lab` rig, zenoh on loopback, files in a local folder.
//!
//! 1. Starts simulated rig nodes (lockstep) and runs the identification experiments
//!    against them over zenoh, recording each into a session (`sessions/*.mcap`).
//! 2. Identifies actuator and chain from those logs alone (`params.toml`).
//! 3. Validates the observers by replaying the validation log (`validate`: recorded with
//!    the identification runs but not used by identification, its own multi-sine and
//!    noise — out of sample, docs/method.md §9) against its auxiliary encoders (every
//!    variant; the best drives the controller).
//! 4. Runs sensorless LQR, the PID baseline and a set-point sequence online over zenoh.
//! 5. Replays the closed-loop logs and verifies them bit for bit.
//! 6. Writes the report (`report.html`, `report.md`, `report.json`, PNG plots) linking
//!    the MCAP, Parquet, CSV and `.rrd` files, and prints a summary.
//!
//! Exit status: 0 every figure met its target; 1 a figure missed it (the report says
//! which); 2 the demo could not run.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use flexlab_datasets::{identification_experiments, validation_experiments, CLOSED_LOOP};
use flexlab_estimators::state_observer::ObserverVariant;
use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_lab, LabOptions, LabReport};
use flexlab_nodes::{run_rig_node, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_pipeline::design::untuned_pid;
use flexlab_pipeline::experiment::plan::{ClosedLoop, ExperimentPlan};
use flexlab_pipeline::targets::{CONVERGENCE_TIME, TARGETS};
use flexlab_pipeline::PipelineParams;
use flexlab_recorder::SessionInfo;
use flexlab_replay::compare::{control_checks, session_metrics, Check};
use flexlab_replay::identify::{identify_sessions, params_toml};
use flexlab_replay::session::{ReplayOptions, ReplayReport};
use flexlab_replay::sink::PlanLog;

use crate::outputs::replay_with_outputs;
use crate::report::{self, DemoReport, ExperimentRun, IdentifiedValue, ObserverRun, PID_UNTUNED};
use crate::RigArgs;

/// Run the whole method on a simulated rig over loopback zenoh and write a report.
#[derive(Debug, Args)]
pub struct DemoCmd {
    #[command(flatten)]
    rig: RigArgs,
    /// Output folder (sessions, parameters, replays, plots, report).
    #[arg(long, default_value = "flexlab-demo", value_name = "DIR")]
    out: PathBuf,
    /// zenoh endpoint the simulated rigs listen on (default: a free loopback port).
    #[arg(long, value_name = "ENDPOINT")]
    listen: Option<String>,
    /// Print the report's figures as JSON on stdout instead of the summary.
    #[arg(long)]
    json: bool,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Keep the default observer noise, and drive the controller with the variant best on
    /// validation, instead of tuning the noise of every variant on the `excite` log and
    /// using the variant chosen there (docs/method.md §7.1), as `flexlab identify` does.
    #[arg(long)]
    no_tune_noise: bool,
}

struct Progress {
    bar: indicatif::ProgressBar,
}

impl Progress {
    fn new(steps: u64, hidden: bool) -> Self {
        let bar = if hidden {
            indicatif::ProgressBar::hidden()
        } else {
            indicatif::ProgressBar::new(steps)
        };
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} {msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.enable_steady_tick(Duration::from_millis(120));
        Self { bar }
    }
    fn step(&self, what: &str) {
        self.bar.set_message(what.to_string());
    }
    fn done(&self) {
        self.bar.inc(1);
    }
}

/// Run `plans` side by side, each against its own simulated rig node (lockstep, the set-up
/// the experiment needs) on the shared loopback sessions, recording each into `dir`.
fn run_over_zenoh(
    cfg: &RigConfig,
    rig_session: &zenoh::Session,
    client: &zenoh::Session,
    plans: Vec<(String, ExperimentPlan)>,
    dir: &Path,
) -> anyhow::Result<Vec<(String, PathBuf, LabReport)>> {
    std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for (stem, plan) in plans {
            // Each experiment's rig draws its own noise (docs/method.md §1); the session
            // stores the configuration that rig ran, its seed included.
            let rig_cfg = flexlab_pipeline::experiment::experiment_config(cfg, &plan.name);
            let toml = rig_cfg.to_toml();
            let rig_id = format!("demo-{stem}");
            let path = dir.join(format!("{stem}.mcap"));
            let mut node = RigNodeOptions::new(rig_id.clone());
            node.pace = Pace::Lockstep {
                timeout: Duration::from_secs(10),
            };
            node.samples = Some(plan.samples);
            node.wait_subscribers = Some(Duration::from_secs(30));
            node.linger = Duration::from_millis(200);
            node.setup = plan.setup;
            let rig = scope.spawn(move || {
                let stop = AtomicBool::new(false);
                run_rig_node(rig_session, &rig_cfg, &node, &stop)
            });
            let exp = scope.spawn(move || -> anyhow::Result<_> {
                let mut sink = plan
                    .create_log(
                        &path,
                        &rig_id,
                        &toml,
                        SessionInfo::new(crate::control::host_name(), {
                            flexlab_nodes::record::unix_time_ns()
                        }),
                    )
                    .with_context(|| format!("creating {}", path.display()))?;
                let opts = plan.options(&rig_id, cfg, Duration::from_secs(30));
                let stop = AtomicBool::new(false);
                let t0 = std::time::Instant::now();
                let clock = move || t0.elapsed().as_nanos() as u64;
                let opts = LabOptions::experiment(&opts);
                let report = run_lab(client, &opts, plan.law, &mut sink, &stop, clock);
                let closed = sink.log.finish();
                let report = report.with_context(|| format!("experiment {stem}"))?;
                closed.with_context(|| format!("closing {}", path.display()))?;
                if report.stop.exit_code() != 0 {
                    bail!("experiment {stem}: {}", report.stop);
                }
                Ok((stem, path, report))
            });
            handles.push((rig, exp));
        }
        let mut out = Vec::new();
        for (rig, exp) in handles {
            let r = exp
                .join()
                .map_err(|_| anyhow::anyhow!("an experiment thread panicked"))??;
            let node = rig
                .join()
                .map_err(|_| anyhow::anyhow!("a rig thread panicked"))?
                .with_context(|| format!("rig node of {}", r.0))?;
            if node.lockstep_timeouts > 0 {
                bail!(
                    "{}: the rig waited in vain for {} commands",
                    r.0,
                    node.lockstep_timeouts
                );
            }
            if r.2.frames_with_aux < r.2.samples {
                bail!(
                    "{}: {} of {} samples were logged with their auxiliary encoders",
                    r.0,
                    r.2.frames_with_aux,
                    r.2.samples
                );
            }
            out.push(r);
        }
        Ok(out)
    })
}

/// Replay `file`, optionally writing Parquet/CSV/.rrd/PNG outputs named `stem` in `dir`;
/// a file the demo itself wrote must read to its end.
fn replay(
    file: &Path,
    opts: &ReplayOptions,
    outputs: Option<(&Path, &str)>,
) -> anyhow::Result<ReplayReport> {
    let report = replay_with_outputs(file, opts, outputs, || {})
        .with_context(|| format!("replaying {}", file.display()))?;
    if let Some(e) = &report.read_error {
        bail!("{}: {e}", file.display());
    }
    Ok(report)
}

fn pct_error(value: f64, truth: f64) -> f64 {
    100.0 * (value - truth) / truth
}

pub fn run(cmd: DemoCmd) -> anyhow::Result<ExitCode> {
    let t0 = Instant::now();
    let cfg = cmd.rig.load()?;
    cfg.simulator("`flexlab demo`")?;
    let out = cmd.out.clone();
    let sessions = out.join("sessions");
    let replays = out.join("replay");
    let plots = out.join("plots");
    for d in [&sessions, &replays, &plots] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    let progress = Progress::new(8, cmd.quiet || cmd.json);

    // zenoh on loopback: one listening session for the rig nodes, one for the lab side.
    progress.step("opening zenoh on loopback");
    let endpoint = match &cmd.listen {
        Some(e) => e.clone(),
        None => loopback_endpoint(free_loopback_port().context("finding a free loopback port")?),
    };
    let rig_session = ZenohOptions::listen_on(endpoint.clone())
        .open(Role::Listen)
        .with_context(|| format!("listening on {endpoint}"))?;
    let client = ZenohOptions::connect_to(endpoint.clone())
        .open(Role::Connect)
        .with_context(|| format!("connecting to {endpoint}"))?;

    // 1. Identification experiments, side by side, recorded.
    // The validation run is recorded alongside, and never given to identification.
    progress.step(
        "identification experiments over zenoh (actuator ×2, rigid move, excite) and the \
         validation run",
    );
    let id_stems: Vec<(&str, _)> = identification_experiments();
    let n_id = id_stems.len();
    let plans: Vec<(String, ExperimentPlan)> = id_stems
        .into_iter()
        .chain(validation_experiments())
        .map(|(stem, exp)| (stem.to_string(), ExperimentPlan::driven(&exp, &cfg, None)))
        .collect();
    let mut experiments: Vec<ExperimentRun> = Vec::new();
    let mut id_runs = run_over_zenoh(&cfg, &rig_session, &client, plans, &sessions)?;
    for (stem, path, r) in &id_runs {
        experiments.push(ExperimentRun::new(stem, path, &out, r));
    }
    let validation_runs = id_runs.split_off(n_id);
    progress.done();

    // 2. Identification from the logs alone.
    progress.step("identifying actuator and chain from the logs");
    let files: Vec<PathBuf> = id_runs.iter().map(|r| r.1.clone()).collect();
    let found = identify_sessions(&files)?;
    let mut id = found.identification;
    let tuning = if cmd.no_tune_noise {
        None
    } else {
        crate::identify::tune(found.excite.as_ref(), &id.params)?
    };
    if let Some(t) = &tuning {
        id.params = t.apply(&id.params);
        id.observer_tuning = Some(t.clone());
    }
    let params_path = out.join("params.toml");
    let names: Vec<String> = files.iter().map(|f| report::relative(f, &out)).collect();
    std::fs::write(&params_path, params_toml(&id, &names)?)
        .with_context(|| format!("writing {}", params_path.display()))?;
    let truth_m = cfg.true_mass();
    let truth_kf = cfg.true_kf();
    let mut identified = vec![
        IdentifiedValue::new("mover mass m (kg)", id.mass.value, id.mass.sigma, truth_m),
        IdentifiedValue::new(
            "force constant kf (N/A)",
            id.kf.value,
            id.kf.sigma,
            truth_kf,
        ),
    ];
    for (j, (k, b)) in id.stiffness.iter().zip(&id.damping).enumerate() {
        identified.push(IdentifiedValue::new(
            format!("stiffness k{} (N/m)", report::subscript(j)),
            k.value,
            k.sigma,
            cfg.chain.stiffness[j],
        ));
        identified.push(IdentifiedValue::new(
            format!("damping b{} (N·s/m)", report::subscript(j)),
            b.value,
            b.sigma,
            cfg.chain.damping[j],
        ));
    }
    let targets = &TARGETS;
    let mut checks = vec![
        targets.actuator_error_pct.judge(
            "actuator mass error %",
            pct_error(id.mass.value, truth_m).abs(),
        ),
        targets.actuator_error_pct.judge(
            "actuator kf error %",
            pct_error(id.kf.value, truth_kf).abs(),
        ),
    ];
    // Relative errors of the parameters whose truth is not 0 (a zero truth has only an
    // absolute error: in the identification notes).
    let worst = |v: &[flexlab_pipeline::identify::Estimate], t: &[f64]| {
        v.iter()
            .zip(t)
            .filter(|(_, &t)| t != 0.0)
            .map(|(e, &t)| pct_error(e.value, t).abs())
            .fold(0.0, f64::max)
    };
    let wk = worst(&id.stiffness, &cfg.chain.stiffness);
    let wb = worst(&id.damping, &cfg.chain.damping);
    checks.push(
        targets
            .chain_stiffness_error_pct
            .judge("chain fit worst kⱼ error %", wk),
    );
    checks.push(
        targets
            .chain_damping_error_pct
            .judge("chain fit worst bⱼ error %", wb),
    );
    progress.done();

    // 3. Observer validation, out of sample: replay the validation log (not one
    // identification read) against its auxiliary encoders.
    progress.step("validating the observers by replay against the auxiliary encoders");
    let (val_stem, validation, _) = validation_runs.first().context("no validation run")?;
    if files.contains(validation) {
        bail!(
            "{}: the validation session is an identification session",
            validation.display()
        );
    }
    let identified_on: Vec<&str> = id_runs.iter().map(|r| r.0.as_str()).collect();
    let mut observers = Vec::new();
    for variant in ObserverVariant::ALL {
        let mut p = id.params.clone();
        p.observer = variant;
        if let Some(t) = tuning.as_ref().and_then(|t| t.get(variant)) {
            p.noise = t.noise;
        }
        let opts = ReplayOptions {
            params: Some(p),
            observer: None,
            convergence_time: CONVERGENCE_TIME,
            window: 64,
        };
        let stem = format!("{val_stem}-{variant}");
        let r = replay(validation, &opts, Some((&replays, &stem)))?;
        observers.push(ObserverRun::new(variant, &stem, &r));
    }
    // Tuned: the variant chosen on the identification run (docs/method.md §7.1); with
    // --no-tune-noise: the best on validation, as before the tuning existed.
    let best = match &tuning {
        Some(t) => t.used,
        None => observers
            .iter()
            .min_by(|a, b| a.worst_max_pct().total_cmp(&b.worst_max_pct()))
            .map(|o| o.variant)
            .unwrap_or(ObserverVariant::Encoder),
    };
    if let Some(o) = observers.iter().find(|o| o.variant == best) {
        checks.push(targets.observer_max_error_pct.judge(
            format!("observer ({best}) worst max |xⱼ − x̂ⱼ| % of step, on {val_stem}"),
            o.worst_max_pct(),
        ));
        checks.push(targets.observer_rms_error_pct.judge(
            format!("observer ({best}) worst RMS |xⱼ − x̂ⱼ| % of step, on {val_stem}"),
            o.worst_rms_pct(),
        ));
    }
    progress.done();

    // 4. Online control over zenoh with the identified parameters.
    progress.step("sensorless LQR, PID and a set-point sequence online over zenoh");
    let mut params: PipelineParams = id.params.clone();
    params.observer = best;
    let mut plans = CLOSED_LOOP
        .iter()
        .map(|&kind| -> anyhow::Result<_> {
            Ok((
                kind.name().to_string(),
                ExperimentPlan::closed_loop(
                    kind,
                    params.clone(),
                    "params",
                    kind.default_schedule(cfg.target),
                    cfg.ts,
                    None,
                )?,
            ))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    // The second baseline: the PID's hand-set gains from before it was tuned on the model,
    // without feedforward (docs/method.md §8), in the table beside the tuned one.
    let mut untuned = params.clone();
    untuned.pid = untuned_pid(&cfg);
    untuned.pid_feedforward = false;
    let mut untuned_plan = ExperimentPlan::closed_loop(
        ClosedLoop::Pid,
        untuned,
        "params, PID gains hand-set (untuned)",
        ClosedLoop::Pid.default_schedule(cfg.target),
        cfg.ts,
        None,
    )?;
    untuned_plan.name = PID_UNTUNED.to_string();
    plans.push((PID_UNTUNED.to_string(), untuned_plan));
    // Every closed-loop session, in the order they ran (regulate and pid first: the
    // LQR-vs-PID checks judge those two).
    let judged: Vec<String> = plans.iter().map(|(name, _)| name.clone()).collect();
    let control_runs = run_over_zenoh(&cfg, &rig_session, &client, plans, &sessions)?;
    for (stem, path, r) in &control_runs {
        experiments.push(ExperimentRun::new(stem, path, &out, r));
    }
    drop(client);
    drop(rig_session);
    progress.done();

    // 5. Replay the closed-loop logs: bit-exact verification, exports.
    progress.step("replaying the closed-loop logs, verifying bit for bit");
    let mut verified = Vec::new();
    for (stem, path, _) in &control_runs {
        let opts = ReplayOptions {
            params: None,
            observer: None,
            convergence_time: CONVERGENCE_TIME,
            window: 64,
        };
        let r = replay(path, &opts, Some((&replays, stem)))?;
        let exact = r.summary.first_difference.is_none()
            && r.summary.verified_samples == r.summary.frames
            && r.summary.frames > 0;
        checks.push(Check::new(
            format!("{stem}: replay bit-exact, samples verified"),
            r.summary.verified_samples as f64,
            format!("= {} (all), no difference", r.summary.frames),
            exact,
        ));
        verified.push((stem.clone(), r));
    }
    progress.done();

    // 6. Compare LQR and PID on the ground truth.
    progress.step("judging LQR and PID on the auxiliary encoders");
    let control: Vec<_> = judged
        .iter()
        .map(|s| session_metrics(&sessions.join(format!("{s}.mcap"))))
        .collect::<Result<_, _>>()?;
    checks.extend(control_checks(&control[..2]));
    progress.done();

    // 7. Plots and the report.
    progress.step("plots and report");
    let mut figures = report::draw_figures(&cfg, &id, &sessions, &plots, &out)?;
    // The replay's own plots: estimate against ground truth per mass (chosen observer),
    // then the velocity and reaction-force estimates against the encoders.
    let mut estimation: Vec<report::Figure> = (1..=cfg.n())
        .map(|j| report::Figure {
            section: report::Section::Observers.key().into(),
            title: format!("Estimate vs encoder, mass {j} ({best} observer)"),
            file: format!("replay/{val_stem}-{best}_mass{j}.png"),
            caption: format!(
                "Position of mass {j} estimated from the motor's current and encoder only (thin \
                 line) against its auxiliary encoder (wide light band), on the validation log \
                 `{val_stem}` (identified on {}); below, the error truth − estimate in µm.",
                identified_on.join(", ")
            ),
        })
        .collect();
    let mut chosen = id.params.clone();
    chosen.observer = best;
    let (more, truth) =
        report::estimation_figures(&cfg, &chosen, CONVERGENCE_TIME, &sessions, &plots, &out)?;
    estimation.extend(more);
    let at = figures
        .iter()
        .position(|f| f.section != report::Section::Identification.key())
        .unwrap_or(figures.len());
    figures.splice(at..at, estimation);
    progress.done();
    let identification_notes: Vec<String> = id
        .notes
        .iter()
        .cloned()
        .chain(identified.iter().filter_map(IdentifiedValue::absolute_note))
        .chain([format!(
            "identified on {}; observers judged on {val_stem} (out of sample); control judged \
             on {}",
            identified_on.join(", "),
            judged.join(", ")
        )])
        .collect();
    let demo = DemoReport {
        rig: cfg.name.clone(),
        endpoint,
        convergence_s: CONVERGENCE_TIME,
        elapsed_s: t0.elapsed().as_secs_f64(),
        experiments,
        identification: identified,
        identification_notes,
        paper_estimate: id.paper_estimate,
        observers,
        chosen_observer: best.to_string(),
        estimation: Some(truth),
        control,
        verified: verified
            .iter()
            .map(|(s, r)| report::Verified::new(s, r))
            .collect(),
        checks,
        figures,
        replay_outputs: report::replay_outputs(&replays, &out),
        params_file: report::relative(&params_path, &out),
    };
    let page = report::write(&demo, &out)?;
    progress.done();
    progress.bar.finish_and_clear();

    let failed = demo.checks.iter().filter(|c| !c.pass).count();
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&demo)?);
    } else {
        print!("{}", report::summary(&demo));
        println!("report: {}", page.display());
    }
    if failed > 0 {
        eprintln!("{failed} figure(s) missed their target (see the report)");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
