//! The files one replay writes into `--out DIR`: `<stem>.estimates.mcap` (the replayed
//! estimates and commands with the measured and ground-truth signals, same schemas, for
//! Foxglove), `<stem>.metrics.json`, and the exports of `flexlab-export` (Parquet, CSV,
//! Rerun `.rrd`, PNG plots).

use std::path::{Path, PathBuf};

use anyhow::Context;
use flexlab_export::{
    csv_writer, parquet_writer, plot_writer, rrd_writer, ColumnSet, Fanout, PlotOptions, Row,
    RowSink,
};
use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_recorder::{SessionInfo, SessionReader};
use flexlab_replay::engine::ReplayedSample;
use flexlab_replay::log::SessionLog;
use flexlab_replay::session::{replay_session, ReplayOptions, ReplayReport};

/// Open output files of one replay.
pub struct Outputs {
    dir: PathBuf,
    stem: String,
    log: Option<SessionLog>,
    frame: SensorFrame,
    exports: Option<Box<dyn RowSink>>,
}

/// The files of one replay that are open while it runs (`<stem>.<ext>`); the PNG plots and
/// the metrics are written only at the end.
const STREAMED: [&str; 4] = [ESTIMATES, "parquet", "csv", "rrd"];
const ESTIMATES: &str = "estimates.mcap";

fn output(dir: &Path, stem: &str, ext: &str) -> PathBuf {
    dir.join(format!("{stem}.{ext}"))
}

impl Outputs {
    /// Create the outputs of replaying `source` under `dir` with file names `stem.*`.
    pub fn create(dir: &Path, stem: &str, source: &Path) -> anyhow::Result<Self> {
        let path = output(dir, stem, ESTIMATES);
        let log = SessionLog::create(
            &path,
            "replay",
            "",
            "replay",
            &serde_json::json!({ "source": source.display().to_string() }).to_string(),
            None,
            SessionInfo::new("replay", 0),
        )
        .with_context(|| format!("creating {}", path.display()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            stem: stem.to_string(),
            log: Some(log),
            frame: SensorFrame::default(),
            exports: None,
        })
    }

    fn open_exports(&self, n: usize, has_aux: bool) -> anyhow::Result<Box<dyn RowSink>> {
        let cols = ColumnSet { n, has_aux };
        let with = |ext: &str| output(&self.dir, &self.stem, ext);
        let sinks: Vec<Box<dyn RowSink>> = vec![
            parquet_writer(with("parquet"), &cols)?,
            csv_writer(with("csv"), &cols)?,
            rrd_writer(with("rrd"), "flexlab-replay", &cols)?,
            plot_writer(
                &self.dir,
                &self.stem,
                &cols,
                PlotOptions {
                    title: self.stem.clone(),
                    ..PlotOptions::default()
                },
            )?,
        ];
        Ok(Box::new(Fanout::new(sinks)))
    }

    /// One replayed sample.
    pub fn push(&mut self, s: &ReplayedSample<'_>) -> anyhow::Result<()> {
        let f = s.frame;
        if self.exports.is_none() {
            let n = (s.estimate.len() / 2).saturating_sub(1);
            self.exports = Some(self.open_exports(n, f.aux.is_some())?);
        }
        if let Some(e) = self.exports.as_mut() {
            e.push(&Row {
                index: f.index,
                time_s: f.time_ns as f64 * 1e-9,
                current: f.current,
                position: f.position,
                velocity: f.velocity,
                disturbance: s.output.disturbance,
                reaction_force: s.output.reaction_force,
                command: s.output.command.current,
                saturated: s.output.command.saturated,
                estimate: s.estimate,
                aux: f.aux.as_deref(),
                segment: s.segment,
                mode: s.mode,
                target: s.target,
                reference: s.reference.map(|r| flexlab_export::Reference {
                    index: r.index,
                    time_s: r.time_ns as f64 * 1e-9,
                    velocity: &r.velocity,
                    velocity_estimate: &r.velocity_estimate,
                    reaction_force: r.reaction_force,
                    reaction_force_estimate: r.reaction_force_estimate,
                }),
            })?;
        }
        self.frame.actuator = ActuatorSample {
            index: f.index,
            time_ns: f.time_ns,
            current: f.current,
            position: f.position,
            velocity: f.velocity,
        };
        self.frame.aux.clear();
        if let Some(aux) = &f.aux {
            self.frame.aux.extend_from_slice(aux);
        }
        if let Some(log) = self.log.as_mut() {
            log.sample(
                &self.frame,
                f.time_ns,
                Some((&s.output, s.estimate, "replay")),
                Some((s.output.command.current, s.output.command.saturated)),
            )
            .context("writing the estimates MCAP")?;
        }
        Ok(())
    }

    /// Remove what was written (the replay failed: no outputs of a file that gave none).
    fn discard(mut self) {
        drop(self.log.take());
        drop(self.exports.take());
        for ext in STREAMED {
            let _ = std::fs::remove_file(output(&self.dir, &self.stem, ext));
        }
    }

    /// Close every file and write the metrics.
    pub fn finish(mut self, report: &ReplayReport) -> anyhow::Result<()> {
        if let Some(log) = self.log.take() {
            log.finish().context("closing the estimates MCAP")?;
        }
        if let Some(e) = self.exports.take() {
            e.finish()?;
        }
        let path = output(&self.dir, &self.stem, "metrics.json");
        std::fs::write(&path, serde_json::to_string_pretty(report)?)
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }
}

/// Replay `file`, writing the outputs named `stem` into `dir` when `outputs` is given;
/// `on_sample` hears every replayed sample (a progress bar). A file cut short still gives
/// its report (with `read_error` set).
pub fn replay_with_outputs(
    file: &Path,
    opts: &ReplayOptions,
    outputs: Option<(&Path, &str)>,
    mut on_sample: impl FnMut(),
) -> anyhow::Result<ReplayReport> {
    // A file that cannot be opened gets no outputs at all.
    let reader = SessionReader::open(file)?;
    let mut out = match outputs {
        Some((dir, stem)) => Some(Outputs::create(dir, stem, file)?),
        None => None,
    };
    let mut err: Option<anyhow::Error> = None;
    let replayed = replay_session(reader, opts, |s| {
        on_sample();
        if let (Some(o), None) = (out.as_mut(), err.as_ref()) {
            if let Err(e) = o.push(s) {
                err = Some(e);
            }
        }
    });
    let report = match replayed {
        Ok(r) => r,
        Err(e) => {
            if let Some(o) = out {
                o.discard();
            }
            return Err(e.into());
        }
    };
    if let Some(e) = err {
        return Err(e);
    }
    if let Some(o) = out {
        o.finish(&report)?;
    }
    Ok(report)
}
