//! The demo's lab over loopback zenoh: one listening session for the simulated rig nodes,
//! one for the lab side, and experiments run side by side against their own rig node and
//! recorded into sessions. This is the only module that drives the nodes' experiment loop;
//! the rest of the crate sees a run as a [`LabRun`].

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use flexlab_model::RigConfig;
use flexlab_nodes::net::{free_loopback_port, loopback_endpoint};
use flexlab_nodes::{run_lab, LabOptions};
use flexlab_nodes::{run_rig_node, Pace, RigNodeOptions, Role, ZenohOptions};
use flexlab_pipeline::experiment::plan::ExperimentPlan;
use flexlab_recorder::SessionInfo;
use flexlab_replay::sink::PlanLog;

use crate::content::RunTally;
use crate::error::{Context, Error, Result};

/// One experiment the demo ran and recorded.
#[derive(Debug, Clone)]
pub struct LabRun {
    /// The session's stem (the experiment's name in the demo).
    pub stem: String,
    /// The session file.
    pub path: PathBuf,
    /// What the run drove and logged.
    pub tally: RunTally,
}

/// The zenoh sessions of the lab, on loopback.
pub struct Lab {
    /// The endpoint the rig side listens on.
    pub endpoint: String,
    rig: zenoh::Session,
    client: zenoh::Session,
}

impl Lab {
    /// Listen on `listen` (default: a free loopback port) for the rig nodes and connect
    /// the lab side to it.
    pub fn open(listen: Option<&str>) -> Result<Self> {
        let endpoint = match listen {
            Some(e) => e.to_string(),
            None => loopback_endpoint(
                free_loopback_port().context(|| "finding a free loopback port".into())?,
            ),
        };
        let rig = ZenohOptions::listen_on(endpoint.clone())
            .open(Role::Listen)
            .context(|| format!("listening on {endpoint}"))?;
        let client = ZenohOptions::connect_to(endpoint.clone())
            .open(Role::Connect)
            .context(|| format!("connecting to {endpoint}"))?;
        tracing::debug!(%endpoint, "demo lab open");
        Ok(Self {
            endpoint,
            rig,
            client,
        })
    }

    /// Run `plans` side by side, each against its own simulated rig node (lockstep, the
    /// set-up the experiment needs), recording each into `dir/<stem>.mcap`; returns the
    /// runs in the order of `plans`.
    pub fn run(
        &self,
        cfg: &RigConfig,
        plans: Vec<(String, ExperimentPlan)>,
        dir: &Path,
    ) -> Result<Vec<LabRun>> {
        // One stop flag per run: its experiment raises it when it ends, however it ends, so a
        // lockstep rig whose controller has gone stops waiting for commands.
        let stops: Vec<AtomicBool> = plans.iter().map(|_| AtomicBool::new(false)).collect();
        std::thread::scope(|scope| {
            let mut handles = Vec::new();
            for ((stem, plan), stop) in plans.into_iter().zip(&stops) {
                let rig_cfg = flexlab_pipeline::experiment::experiment_config(cfg, &plan.name);
                let path = dir.join(format!("{stem}.mcap"));
                let rig_id = format!("demo-{stem}");
                let node = rig_node(&rig_id, &plan);
                let rig = scope.spawn(move || run_rig_node(&self.rig, &rig_cfg, &node, stop));
                let exp = scope.spawn(move || {
                    let run = self.experiment(cfg, stem, plan, path, rig_id);
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                    run
                });
                handles.push((rig, exp));
            }
            let mut out = Vec::new();
            for (rig, exp) in handles {
                let run = exp
                    .join()
                    .map_err(|_| Error::Run("an experiment thread panicked".into()))??;
                let node = rig
                    .join()
                    .map_err(|_| Error::Run("a rig thread panicked".into()))?
                    .context(|| format!("rig node of {}", run.stem))?;
                if node.lockstep_timeouts > 0 {
                    return Err(Error::Run(format!(
                        "{}: the rig waited in vain for {} commands",
                        run.stem, node.lockstep_timeouts
                    )));
                }
                let s = &run.tally.summary;
                if s.frames_with_aux < s.samples {
                    return Err(Error::Run(format!(
                        "{}: {} of {} samples were logged with their auxiliary encoders",
                        run.stem, s.frames_with_aux, s.samples
                    )));
                }
                out.push(run);
            }
            Ok(out)
        })
    }

    /// Drive one experiment over zenoh and record it into `path`.
    fn experiment(
        &self,
        cfg: &RigConfig,
        stem: String,
        plan: ExperimentPlan,
        path: PathBuf,
        rig_id: String,
    ) -> Result<LabRun> {
        // Each experiment's rig draws its own noise (docs/method.md §1); the session stores
        // the configuration that rig ran, its seed included.
        let toml = flexlab_pipeline::experiment::experiment_config(cfg, &plan.name).to_toml();
        let info = SessionInfo::new(host_name(), flexlab_nodes::record::unix_time_ns());
        let mut sink = plan
            .create_log(&path, &rig_id, &toml, info)
            .context(|| format!("creating {}", path.display()))?;
        let opts = plan.options(&rig_id, cfg, Duration::from_secs(30));
        let stop = AtomicBool::new(false);
        let t0 = std::time::Instant::now();
        let clock = move || t0.elapsed().as_nanos() as u64;
        let opts = LabOptions::experiment(&opts);
        let report = run_lab(&self.client, &opts, plan.law, &mut sink, &stop, clock);
        let closed = sink.log.finish();
        let report = report.context(|| format!("experiment {stem}"))?;
        closed.context(|| format!("closing {}", path.display()))?;
        if report.stop.exit_code() != 0 {
            return Err(Error::Run(format!("experiment {stem}: {}", report.stop)));
        }
        tracing::info!(%stem, samples = report.samples, "experiment recorded");
        let tally = RunTally {
            summary: report.run,
            elapsed_s: report.elapsed_s,
        };
        Ok(LabRun { stem, path, tally })
    }
}

/// The rig node of an experiment: lockstep, the plan's samples and set-up.
fn rig_node(rig_id: &str, plan: &ExperimentPlan) -> RigNodeOptions {
    let mut node = RigNodeOptions::new(rig_id.to_string());
    node.pace = Pace::Lockstep {
        timeout: Duration::from_secs(10),
    };
    node.samples = Some(plan.samples);
    node.wait_subscribers = Some(Duration::from_secs(30));
    node.linger = Duration::from_millis(200);
    node.setup = plan.setup;
    node
}

/// This machine's name, as the sessions record it.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}
