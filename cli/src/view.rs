//! The live view in a Rerun viewer: `flexlab record --view` and `flexlab view`.
//!
//! The rig's signals go from the recorder loop through `flexlab_nodes::view` (its own
//! bounded queue and thread: a slow viewer costs view samples, counted, never recorded
//! ones) to a `flexlab_export::live` Rerun stream — a viewer spawned from `PATH` (or found
//! on Rerun's default port), or one at `--view-url` — with an `.rrd` beside it if asked.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use flexlab_export::live::{LiveOptions, LiveStream, LiveTarget, DEFAULT_VIEWER_URL};
use flexlab_nodes::record::{record, unix_time_ns, CountingSink, Ending, RecordOptions};
use flexlab_nodes::view::{
    LiveView, ViewOptions, ViewOutput, ViewReport, ViewTee, DEFAULT_VIEW_QUEUE,
    DEFAULT_VIEW_RATE_HZ,
};
use flexlab_nodes::Role;

use crate::args::Report;
use crate::netargs::{parse_duration, stop_flag, ZenohArgs};

/// How long the end of a view may wait for the viewer to take what was sent.
pub const VIEW_FLUSH_TIMEOUT: Duration = Duration::from_secs(10);

/// How long the end of a view waits for the view thread (its flush included) before it
/// leaves it behind and reports so.
pub const VIEW_FINISH_TIMEOUT: Duration = Duration::from_secs(15);

/// Rerun's default port for a spawned viewer.
const DEFAULT_VIEWER_PORT: u16 = 9876;

/// The viewer a `--view-url` names, else one listening on Rerun's default port (or started
/// from `rerun` on PATH): `record`, `view` and `replay` alike.
pub fn viewer_target(url: Option<&str>) -> LiveTarget {
    match url {
        Some(url) => LiveTarget::Connect {
            url: url.to_string(),
        },
        None => LiveTarget::Spawn {
            port: DEFAULT_VIEWER_PORT,
            executable: None,
        },
    }
}

/// The live view's options (shared by `record` and `view`).
#[derive(Debug, Clone, Args)]
pub struct ViewArgs {
    /// Stream the rig's signals live to a Rerun viewer: one already listening on Rerun's
    /// default port (9876), or else one started from `rerun` on PATH (`pip install
    /// rerun-sdk==0.36.3`). The recording never waits for the viewer: what it cannot take
    /// in time is left out of the view and counted.
    #[arg(long)]
    pub view: bool,
    /// Stream to the Rerun viewer or gRPC server at this URL instead (implies --view).
    #[arg(long, value_name = "URL", num_args = 0..=1, default_missing_value = DEFAULT_VIEWER_URL)]
    pub view_url: Option<String>,
    /// Also save what is streamed to this .rrd file (implies --view).
    #[arg(long, value_name = "FILE")]
    pub view_rrd: Option<PathBuf>,
    /// Samples shown per second and channel, by sample time (0: every sample); a 1 kHz
    /// rig at the default shows every 4th sample, the same ones on every channel.
    #[arg(long, value_name = "HZ", default_value_t = DEFAULT_VIEW_RATE_HZ, value_parser = parse_rate)]
    pub view_rate: f64,
    /// Messages the view may hold while the viewer is busy; beyond it they are left out
    /// of the view (counted), never out of the recording.
    #[arg(long, value_name = "MESSAGES", default_value_t = DEFAULT_VIEW_QUEUE,
          value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=1 << 24))]
    pub view_queue: usize,
    /// The Rerun recording id: several processes with the same id are one recording in
    /// the viewer (default: a fresh one).
    #[arg(long, value_name = "ID")]
    pub view_recording_id: Option<String>,
}

fn parse_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not a finite rate ≥ 0")),
        Err(e) => Err(format!("`{s}`: {e}")),
    }
}

impl ViewArgs {
    /// Whether a view was asked for.
    pub fn enabled(&self) -> bool {
        self.view || self.view_url.is_some() || self.view_rrd.is_some()
    }

    /// Refuse a --view-rrd that exists without `force`, or whose folder is missing (before
    /// any zenoh session opens).
    pub fn check(&self, force: bool) -> anyhow::Result<()> {
        match &self.view_rrd {
            Some(p) => crate::files::check_output(p, force, "--view-rrd"),
            None => Ok(()),
        }
    }

    /// Start the view of `rigs` (`None` when none was asked for).
    pub fn start(&self, rigs: &[String]) -> anyhow::Result<Option<LiveView>> {
        if !self.enabled() {
            return Ok(None);
        }
        let target = viewer_target(self.view_url.as_deref());
        let stream = LiveStream::open(&LiveOptions {
            app_id: "flexlab_live".to_string(),
            recording_id: self.view_recording_id.clone(),
            target,
            save: self.view_rrd.clone(),
        })?;
        tracing::info!("live view: streaming to {}", stream.target);
        let mut opts = ViewOptions::new(rigs.to_vec());
        opts.rate_hz = self.view_rate;
        opts.queue = self.view_queue;
        let view = LiveView::start(
            RerunOutput {
                stream: Some(stream),
            },
            &opts,
        )
        .context("starting the view thread")?;
        Ok(Some(view))
    }
}

/// The view's columns into a Rerun stream.
struct RerunOutput {
    stream: Option<LiveStream>,
}

impl RerunOutput {
    fn stream(&self) -> Result<&LiveStream, String> {
        self.stream
            .as_ref()
            .ok_or_else(|| "the stream is closed".to_string())
    }
}

impl ViewOutput for RerunOutput {
    fn declare(&mut self, entity: &str, label: &str) -> Result<(), String> {
        self.stream()?
            .declare_series(entity, label)
            .map_err(|e| e.to_string())
    }
    fn scalars(
        &mut self,
        entity: &str,
        index: &[u64],
        time_ns: &[u64],
        values: &[f64],
    ) -> Result<(), String> {
        self.stream()?
            .send_scalars(entity, index, time_ns, values)
            .map_err(|e| e.to_string())
    }
    fn text(&mut self, entity: &str, index: u64, time_ns: u64, text: &str) -> Result<(), String> {
        self.stream()?
            .send_text(entity, index, time_ns, text)
            .map_err(|e| e.to_string())
    }
    fn finish(&mut self) -> Result<(), String> {
        match self.stream.take() {
            Some(s) => s.finish(VIEW_FLUSH_TIMEOUT).map_err(|e| e.to_string()),
            None => Ok(()),
        }
    }
}

/// The view's end-of-run lines.
pub fn view_text(report: &ViewReport) -> String {
    let mut s = String::from("view:\n");
    for c in &report.channels {
        s.push_str(&format!(
            "  {:<36} {:>9} offered {:>9} sent {:>9} decimated {:>7} dropped{}{}\n",
            c.key,
            c.offered,
            c.sent,
            c.decimated,
            c.dropped,
            if c.missed > 0 {
                let bound = if c.missed_to_planned_end {
                    " (at most: counted to the run's planned end, the rig vanished before its stop)"
                } else {
                    ""
                };
                format!(" {} never received{bound}", c.missed)
            } else {
                String::new()
            },
            if c.undecodable > 0 {
                format!(" {} undecodable", c.undecodable)
            } else {
                String::new()
            }
        ));
    }
    if let Some(e) = &report.error {
        s.push_str(&format!("  error: {e}\n"));
    }
    s
}

/// Warn on stderr about what the viewer did not get (the recording is not concerned).
pub fn warn_view(report: &ViewReport) {
    if report.dropped() > 0 {
        eprintln!(
            "warning: the viewer could not keep up: {} view samples left out of the view (none of the recording)",
            report.dropped()
        );
    }
    let missed: u64 = report.channels.iter().map(|c| c.missed).sum();
    if missed > 0 {
        let planned = report.channels.iter().any(|c| c.missed_to_planned_end);
        eprintln!(
            "warning: {}{missed} samples published by the rigs never reached the view (the \
             network or this machine could not keep up; gaps per channel in the report{})",
            if planned { "up to " } else { "" },
            if planned {
                "; where a rig vanished before its stop, counted to the run's planned end"
            } else {
                ""
            }
        );
    }
    if let Some(e) = &report.error {
        eprintln!("warning: live view: {e}");
    }
}

/// Show rigs' signals live in a Rerun viewer, recording nothing.
///
/// Subscribes to flexlab/<rig-id>/** of every --rig-id (one viewer recording, each rig
/// under /<rig-id>/): current, command, encoder, auxiliary encoders, the controller's
/// estimates when a controller publishes them, events; on the `sample` and `time`
/// timelines, decimated to --view-rate per channel and sent in columns. Ends after
/// --duration, at every rig's `stop` event (--until-stop), or on SIGINT/SIGTERM.
///
/// Exit status: 0; 1 the viewer's stream failed; 2 bad input (no rig within --wait-rig);
/// 130 stopped by SIGINT/SIGTERM.
#[derive(Debug, Args)]
pub struct ViewCmd {
    /// The rigs to show (repeatable).
    #[arg(long = "rig-id", value_name = "ID", required = true)]
    rig_ids: Vec<String>,
    /// Stop after this long (e.g. 30s, 5m); default: until SIGINT/SIGTERM.
    #[arg(long, value_parser = parse_duration, value_name = "DURATION")]
    duration: Option<Duration>,
    /// Stop when every rig announced the end of its run (or vanished).
    #[arg(long)]
    until_stop: bool,
    /// Give up when a rig did not appear within this long (0: wait for ever).
    #[arg(long, value_parser = parse_duration, value_name = "DURATION", default_value = "0s")]
    wait_rig: Duration,
    /// Replace a --view-rrd file that exists.
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    view: ViewArgs,
    #[command(flatten)]
    report: Report,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn run(mut args: ViewCmd) -> anyhow::Result<ExitCode> {
    for id in &args.rig_ids {
        flexlab_schemas::validate_rig_id(id)?;
    }
    let mut seen = std::collections::BTreeSet::new();
    if let Some(d) = args.rig_ids.iter().find(|id| !seen.insert(id.as_str())) {
        anyhow::bail!("--rig-id {d} given twice");
    }
    args.view.view = true;
    args.view.check(args.force)?;
    let stop = stop_flag()?;
    let session = args.zenoh.open(Role::Connect, "starting the view")?;
    let view = args.view.start(&args.rig_ids)?.context("the view")?;
    let feeds: Vec<_> = (0..args.rig_ids.len())
        .map(|i| view.feed(i).context("a rig's feed"))
        .collect::<anyhow::Result<_>>()?;
    let results: Vec<_> = std::thread::scope(|scope| {
        let handles: Vec<_> = args
            .rig_ids
            .iter()
            .zip(feeds)
            .map(|(rig, feed)| {
                let session = &session;
                let stop: &AtomicBool = &stop;
                let mut opts = RecordOptions::new(rig.clone());
                opts.duration = args.duration;
                opts.until_stop = args.until_stop;
                opts.wait_rig = (!args.wait_rig.is_zero()).then_some(args.wait_rig);
                // A viewer is not a recorder: the rig's drain does not wait for it.
                opts.presence = false;
                scope.spawn(move || {
                    let mut discard = CountingSink::default();
                    let mut tee = ViewTee::new(&mut discard, feed);
                    record(session, &opts, &mut tee, stop, unix_time_ns, |_| {})
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(flexlab_nodes::NodeError::Invalid("panicked".into())))
            })
            .collect()
    });
    if let Err(e) = zenoh::Wait::wait(session.close()) {
        tracing::warn!("closing the zenoh session: {e}");
    }
    let mut report = view.finish(VIEW_FINISH_TIMEOUT);
    // What never reached this process, from each rig's gaps in the indexes received.
    for (rig, r) in args.rig_ids.iter().zip(&results) {
        let Ok(stats) = r else { continue };
        for (topic, counters) in &stats.channels {
            let key = topic.key(rig);
            if let Some(c) = report.channels.iter_mut().find(|c| c.key == key) {
                let (missed, planned) = stats
                    .never_received_to_end(*topic)
                    .unwrap_or((counters.missing, false));
                c.missed = missed;
                c.missed_to_planned_end = planned;
            }
        }
    }
    if args.report.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else if !args.report.quiet {
        print!("{}", view_text(&report));
    }
    warn_view(&report);
    let mut status = ExitCode::SUCCESS;
    for (rig, r) in args.rig_ids.iter().zip(results) {
        match r {
            Ok(stats) => match stats.ending {
                Ending::NoRig { waited_s } => {
                    eprintln!("error: no rig `{rig}` within {waited_s:.1} s");
                    return Ok(ExitCode::from(2));
                }
                Ending::Stopped => status = crate::exit::Status::Interrupted.into(),
                _ => {}
            },
            Err(e) => return Err(e).with_context(|| format!("viewing rig {rig}")),
        }
    }
    if report.error.is_some() {
        return Ok(ExitCode::from(1));
    }
    Ok(status)
}
