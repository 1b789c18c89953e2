//! The options more than one command takes, each declared once and flattened into the
//! commands (`#[command(flatten)]`): one name and one meaning everywhere (docs/cli.md,
//! "Conventions"). Every duration is parsed by [`parse_duration`] (`30s`, `500ms`, a bare
//! number of seconds).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use flexlab_model::RigConfig;
use flexlab_nodes::{Participant, RigSetup};

use crate::netargs::parse_duration;

/// Which rig: a preset or a TOML file.
#[derive(Debug, Args)]
pub(crate) struct RigArgs {
    /// Rig preset.
    #[arg(long, default_value = "lab", value_parser = ["lab", "sim"], conflicts_with = "rig")]
    pub preset: String,
    /// Rig configuration file (TOML, the fields of `flexlab design --print-rig`).
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
}

impl RigArgs {
    pub(crate) fn load(&self) -> anyhow::Result<RigConfig> {
        match &self.rig {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading rig configuration {}", path.display()))?;
                Ok(RigConfig::from_toml(&text, &path.display().to_string())?)
            }
            None => Ok(RigConfig::preset(&self.preset)?),
        }
    }
}

/// The rig on the key space.
#[derive(Debug, Clone, Args)]
pub(crate) struct RigId {
    /// Rig id: the key prefix is flexlab/<rig-id>/.
    #[arg(long = "rig-id", default_value = "lab1", value_name = "ID")]
    pub rig_id: String,
}

/// Replace outputs that exist (otherwise refused, exit 2).
#[derive(Debug, Clone, Copy, Args)]
pub(crate) struct Force {
    /// Replace the outputs that exist (otherwise refused, exit 2).
    #[arg(long)]
    pub force: bool,
}

/// The one file a command writes.
#[derive(Debug, Args)]
pub(crate) struct OutFile {
    /// The file to write (its folder must exist).
    #[arg(short = 'o', long, value_name = "FILE")]
    pub out: PathBuf,
    #[command(flatten)]
    pub force: Force,
}

impl OutFile {
    /// Refuse the output before anything is done (exit 2): a missing folder, or a file
    /// that exists without `--force`.
    pub fn check(&self) -> anyhow::Result<()> {
        crate::files::check_output(&self.out, self.force.force, "--out")
    }
}

/// What a command reports at its end.
#[derive(Debug, Clone, Copy, Args)]
pub(crate) struct Report {
    /// Print the report as JSON on stdout.
    #[arg(long)]
    pub json: bool,
    /// No progress bar, live status or end-of-run report (errors and warnings still print).
    #[arg(long)]
    pub quiet: bool,
}

/// A command whose output is a document on stdout: as text or JSON.
#[derive(Debug, Clone, Copy, Args)]
pub(crate) struct Json {
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
}

/// How long a command waits for the rig.
#[derive(Debug, Clone, Copy, Args)]
pub(crate) struct WaitRig {
    /// How long to wait for the rig (its configuration and first sample) before giving up
    /// (exit 2).
    #[arg(long, default_value = "30s", value_parser = parse_duration, value_name = "DURATION")]
    pub wait_rig: Duration,
}

/// `--command-watchdog`: a duration > 0, or `off`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog(pub Option<Duration>);

fn parse_watchdog(s: &str) -> Result<Watchdog, String> {
    if s.trim() == "off" {
        return Ok(Watchdog(None));
    }
    let d = parse_duration(s)?;
    if d.is_zero() {
        return Err("the command watchdog must be longer than 0 (or `off`)".into());
    }
    Ok(Watchdog(Some(d)))
}

/// The options of a command that is the rig on the key space (`rig`, `bridge udp`): whom
/// to wait for, the command watchdog, the drain and the announced mechanical set-up.
#[derive(Debug, Args)]
pub(crate) struct RigSide {
    /// Before the first sample, wait until a subscriber matches every sample key (at most
    /// TIMEOUT, default 30s), so no early sample is lost.
    #[arg(long, value_name = "TIMEOUT", num_args = 0..=1, default_missing_value = "30s",
          value_parser = parse_duration)]
    pub wait_subscribers: Option<Duration>,
    /// Before the first sample, wait until these participants are present by their
    /// liveliness tokens: recorder/<NAME>, controller/<NAME> (the name in the token: a
    /// flexlab recorder's or controller's zenoh session id, a bridge's own), or a role alone
    /// for any one of it; comma-separated or repeated; at most the --wait-subscribers
    /// timeout (30s without it).
    #[arg(long, value_name = "ROLE[/NAME]", value_delimiter = ',',
          value_parser = Participant::parse)]
    pub wait_for: Vec<Participant>,
    /// Apply (send) zero current when no valid command arrived for this long (armed by the
    /// first valid command; `off`: never, the last command holds).
    #[arg(long, default_value = "20ms", value_parser = parse_watchdog, value_name = "DURATION")]
    pub command_watchdog: Watchdog,
    /// How long the end-of-run drain waits for the recorders to confirm the last sample.
    #[arg(long, default_value = "10s", value_parser = parse_duration, value_name = "DURATION")]
    pub drain_timeout: Duration,
    /// The chain detached from the mover (the unloaded actuator of `flexlab experiment
    /// actuator`).
    #[arg(long)]
    pub detached: bool,
    /// A calibration mass (kg) clamped on the mover (`flexlab experiment actuator
    /// --cal-mass`).
    #[arg(long, value_name = "KG", default_value_t = 0.0)]
    pub cal_mass: f64,
}

impl RigSide {
    /// The participants to wait for and how long, `extra` added.
    pub fn wait_for(&self, extra: Option<Participant>) -> Option<(Vec<Participant>, Duration)> {
        let mut wanted = self.wait_for.clone();
        wanted.extend(extra);
        let wait = self.wait_subscribers.unwrap_or(Duration::from_secs(30));
        (!wanted.is_empty()).then_some((wanted, wait))
    }

    /// The announced set-up, `--cal-mass` checked.
    pub fn setup(&self) -> anyhow::Result<RigSetup> {
        check_cal_mass(self.cal_mass)?;
        Ok(RigSetup {
            chain_attached: !self.detached,
            calibration_mass: self.cal_mass,
        })
    }
}

/// `--cal-mass`: a finite mass in `[0, 1e4]` kg.
pub(crate) fn check_cal_mass(kg: f64) -> anyhow::Result<()> {
    if !(kg.is_finite() && (0.0..=1e4).contains(&kg)) {
        anyhow::bail!("--cal-mass {kg} must be a finite mass in [0, 1e4] kg");
    }
    Ok(())
}

/// The law a closed-loop command designs: parameters, set-point, observer.
#[derive(Debug, Args)]
pub(crate) struct LawArgs {
    /// Pipeline parameters (TOML from `flexlab identify`); default: the rig's published
    /// configuration (a simulated rig's true values, warned).
    #[arg(long, value_name = "FILE")]
    pub params: Option<PathBuf>,
    /// Set-point of the last mass (m); default: the rig configuration's target. With
    /// --trajectory: the set-point before the file's first row.
    #[arg(long, value_name = "M", allow_hyphen_values = true)]
    pub target: Option<f64>,
    #[command(flatten)]
    pub observer: ObserverArg,
}

/// The state observer variant.
#[derive(Debug, Args)]
pub(crate) struct ObserverArg {
    /// State observer variant (overrides the parameters'; in replay a redesign, not
    /// bit-comparable with the log).
    #[arg(long, value_parser = ["arso", "encoder", "arso-exact"])]
    pub observer: Option<String>,
}

/// How long a rig-side run lasts: a sample count or sample time; default: until stopped.
#[derive(Debug, Clone, Copy, Args)]
pub(crate) struct RunLength {
    /// Stop after this many samples.
    #[arg(long, conflicts_with = "duration", value_name = "N")]
    pub samples: Option<u64>,
    /// Stop after this much sample time (e.g. 30s; the same as wall time in real time).
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    pub duration: Option<Duration>,
}

impl RunLength {
    /// The sample count at sampling period `ts` (s), if the run has one.
    pub fn samples(&self, ts: f64) -> Option<u64> {
        match (self.samples, self.duration) {
            (Some(n), _) => Some(n),
            (None, Some(d)) => Some((d.as_secs_f64() / ts).round() as u64),
            (None, None) => None,
        }
    }
}

/// A run's report: its JSON on stdout (`--json`), its text (lines, warnings) on stderr.
pub(crate) fn print_report(json: Option<serde_json::Value>, text: &str) -> anyhow::Result<()> {
    if let Some(v) = json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    }
    eprint!("{text}");
    Ok(())
}
