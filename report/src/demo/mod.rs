//! `flexlab demo`: the whole method in one call, on a simulated rig over loopback zenoh,
//! files in one output folder.
//!
//! 1. Starts simulated rig nodes (lockstep) and runs the identification experiments
//!    against them over zenoh, recording each into a session (`sessions/*.mcap`) —
//!    [`lab`].
//! 2. Identifies actuator and chain from those logs alone (`params.toml`) — [`identify`].
//! 3. Validates the observers by replaying the validation log (`validate`: recorded with
//!    the identification runs but not used by identification, its own multi-sine and
//!    noise — out of sample, docs/method.md §9) against its auxiliary encoders (every
//!    variant; the chosen one drives the controller) — [`observers`].
//! 4. Runs sensorless LQR, the PID baseline and a set-point sequence online over zenoh.
//! 5. Replays the closed-loop logs and verifies them bit for bit — [`control`].
//! 6. Judges LQR and PID on the auxiliary encoders.
//! 7. Draws the figures from those steps' results ([`crate::figures`], put together in
//!    `assemble`) and writes the
//!    report (`report.html`, `report.md`, `report.json`) linking the MCAP, Parquet, CSV
//!    and `.rrd` files ([`crate::page`]).
//!
//! The caller supplies how a session is replayed with its outputs ([`Replayer`]: the
//! command writes them whole) and how progress is shown ([`Progress`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use flexlab_datasets::{identification_experiments, validation_experiments};
use flexlab_model::RigConfig;
use flexlab_pipeline::experiment::plan::ExperimentPlan;
use flexlab_pipeline::experiment::Experiment;
use flexlab_pipeline::targets::{CONVERGENCE_TIME, TARGETS};
use flexlab_replay::engine::ReplayedSample;
use flexlab_replay::session::{ReplayOptions, ReplayReport};

use crate::content::{relative, replay_outputs, DemoReport, Verified};
use crate::error::{other, BoxError, Context, Error, Result};

mod assemble;
pub mod control;
pub mod identify;
pub mod lab;
pub mod observers;

use assemble::{draw, experiments, identification_notes, Runs};
use lab::Lab;

/// What the demo runs on.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// The simulated rig.
    pub cfg: RigConfig,
    /// Output folder (sessions, parameters, replays, plots, report).
    pub out: PathBuf,
    /// zenoh endpoint the simulated rigs listen on (default: a free loopback port).
    pub listen: Option<String>,
    /// Tune the observer noise of every variant on the `excite` log and use the variant
    /// chosen there (docs/method.md §7.1); otherwise keep the default noise and use the
    /// variant best on validation.
    pub tune_noise: bool,
}

/// How the demo shows its progress: `step` names the step begun, `done` ends it.
pub trait Progress {
    fn step(&self, what: &str);
    fn done(&self);
}

/// No progress shown.
impl Progress for () {
    fn step(&self, _: &str) {}
    fn done(&self) {}
}

/// How the demo replays a session: `file` with `opts`, writing its outputs (Parquet, CSV,
/// `.rrd`, PNG, metrics) named `stem` into `dir` when `outputs` is `Some((dir, stem))`;
/// `on_sample` hears every replayed sample.
pub trait Replayer {
    fn replay(
        &mut self,
        file: &Path,
        opts: &ReplayOptions,
        outputs: Option<(&Path, &str)>,
        on_sample: &mut dyn FnMut(&ReplayedSample<'_>),
    ) -> std::result::Result<ReplayReport, BoxError>;
}

/// What the demo returns: everything it measured, and the report page it wrote.
#[derive(Debug, Clone)]
pub struct Demo {
    pub report: DemoReport,
    /// `report.html`.
    pub page: PathBuf,
}

impl Demo {
    /// The checks that missed their target.
    pub fn failed(&self) -> usize {
        self.report.checks.iter().filter(|c| !c.pass).count()
    }
}

/// Replay `file`; a file the demo itself wrote must read to its end.
fn replay(
    replayer: &mut dyn Replayer,
    file: &Path,
    opts: &ReplayOptions,
    outputs: Option<(&Path, &str)>,
    on_sample: &mut dyn FnMut(&ReplayedSample<'_>),
) -> Result<ReplayReport> {
    let report = replayer
        .replay(file, opts, outputs, on_sample)
        .context(|| format!("replaying {}", file.display()))?;
    if let Some(e) = &report.read_error {
        return Err(Error::Run(format!("{}: {e}", file.display())));
    }
    Ok(report)
}

/// The output folder's parts.
struct Folders {
    out: PathBuf,
    sessions: PathBuf,
    replays: PathBuf,
    plots: PathBuf,
}

impl Folders {
    fn create(out: &Path) -> Result<Self> {
        let f = Self {
            out: out.to_path_buf(),
            sessions: out.join("sessions"),
            replays: out.join("replay"),
            plots: out.join("plots"),
        };
        for d in [&f.sessions, &f.replays, &f.plots] {
            std::fs::create_dir_all(d).context(|| format!("creating {}", d.display()))?;
        }
        Ok(f)
    }
}

/// The identification and validation experiments, planned; and the stem of the
/// calibration-mass actuator run among them.
fn identification_plans(cfg: &RigConfig) -> (Vec<(String, ExperimentPlan)>, usize, String) {
    let id = identification_experiments();
    let n_id = id.len();
    let calibration = id
        .iter()
        .find(|(_, e)| matches!(e, Experiment::Actuator { calibration_mass } if *calibration_mass > 0.0))
        .map_or_else(String::new, |(stem, _)| stem.to_string());
    let plans = id
        .into_iter()
        .chain(validation_experiments())
        .map(|(stem, exp)| (stem.to_string(), ExperimentPlan::driven(&exp, cfg, None)))
        .collect();
    (plans, n_id, calibration)
}

/// Run the demo: record, identify, validate, control, verify, judge, draw and write the
/// report into `opts.out`.
pub fn run_demo(
    opts: &DemoOptions,
    replayer: &mut dyn Replayer,
    progress: &dyn Progress,
) -> Result<Demo> {
    let t0 = Instant::now();
    let cfg = &opts.cfg;
    cfg.simulator("`flexlab demo`").map_err(other)?;
    if cfg.chain.is_empty() {
        // Refused before anything is written: the demo's sequence is a chain's.
        return Err(Error::Run(format!(
            "rig `{}` is a rigid axis (no chain masses): the demo runs a chain's method (the \
             chain's identification, the observers judged on its encoders, the LQR of its \
             last mass); a rigid axis's runs in `flexlab sim --rig FILE` (also `--seeds`, \
             `--physics-study`) and over zenoh with `flexlab experiment actuator`, `flexlab \
             identify` and `flexlab experiment regulate` (docs/cli.md)",
            cfg.name
        )));
    }
    let dirs = Folders::create(&opts.out)?;
    progress.step("opening zenoh on loopback");
    let lab = Lab::open(opts.listen.as_deref())?;

    progress.step(
        "identification experiments over zenoh (actuator ×2, rigid move, excite) and the \
         validation run",
    );
    let (plans, n_id, calibration) = identification_plans(cfg);
    let mut id_runs = lab.run(cfg, plans, &dirs.sessions)?;
    let validation_runs = id_runs.split_off(n_id);
    progress.done();

    progress.step("identifying actuator and chain from the logs");
    let identified = identify::identify(cfg, &id_runs, &dirs.out, opts.tune_noise)?;
    progress.done();

    progress.step("validating the observers by replay against the auxiliary encoders");
    let validation = validation_runs
        .first()
        .context(|| "no validation run".into())?;
    if id_runs.iter().any(|r| r.path == validation.path) {
        return Err(Error::Run(format!(
            "{}: the validation session is an identification session",
            validation.path.display()
        )));
    }
    let validated = observers::validate(
        cfg,
        &identified.id.params,
        identified.tuning.as_ref(),
        (&validation.stem, &validation.path),
        &dirs.replays,
        replayer,
    )?;
    progress.done();

    progress.step("sensorless LQR, PID and a set-point sequence online over zenoh");
    let mut params = identified.id.params.clone();
    params.observer = validated.best;
    let control_runs = lab.run(cfg, control::plans(cfg, &params)?, &dirs.sessions)?;
    let endpoint = lab.endpoint.clone();
    drop(lab);
    progress.done();

    progress.step("replaying the closed-loop logs, verifying bit for bit");
    let (verified, verify_checks) = control::verify(&control_runs, &dirs.replays, replayer)?;
    progress.done();

    progress.step("judging LQR and PID on the auxiliary encoders");
    let (control, control_checks) = control::judge(&control_runs)?;
    progress.done();

    progress.step("plots and report");
    let runs = Runs {
        identification: &id_runs,
        validation,
        control: &control_runs,
        calibration: &calibration,
    };
    let (figures, estimation) = draw(cfg, &identified, &validated, &runs, &dirs)?;
    progress.done();
    let mut checks = identified.checks.clone();
    checks.extend(validated.checks.iter().cloned());
    // The state observer's reaction force on the validation log (docs/method.md §9); the
    // RFOB's is context, in the table only.
    if let Some(f) = estimation.reaction_force_state_observer {
        checks.push(TARGETS.observer_reaction_force_error_pct.judge(
            format!(
                "observer ({}) reaction force k̂₀(x̂₀ − x̂₁) + b̂₀(v̂₀ − v̂₁), RMS error % of the \
                 reference's RMS, on {}",
                estimation.observer, validation.stem
            ),
            f.3,
        ));
    }
    checks.extend(verify_checks);
    checks.extend(control_checks);
    let report = DemoReport {
        rig: cfg.name.clone(),
        endpoint,
        convergence_s: CONVERGENCE_TIME,
        elapsed_s: t0.elapsed().as_secs_f64(),
        experiments: experiments(&runs, &dirs.out),
        identification_notes: identification_notes(&identified, &runs),
        identification: identified.values,
        paper_estimate: identified.id.paper_estimate,
        observers: validated.observers,
        chosen_observer: validated.best.to_string(),
        estimation: Some(estimation),
        control,
        verified: verified.iter().map(|(s, r)| Verified::new(s, r)).collect(),
        checks,
        figures,
        replay_outputs: replay_outputs(&dirs.replays, &dirs.out),
        params_file: relative(&identified.params_path, &dirs.out),
    };
    let page = crate::page::write(&report, &dirs.out)?;
    progress.done();
    Ok(Demo { report, page })
}
