//! The files one replay writes into `--out DIR`: `<stem>.estimates.mcap` (the replayed
//! estimates and commands with the measured and ground-truth signals, same schemas, for
//! Foxglove; where the replayed law is off, the logged command), `<stem>.metrics.json`,
//! and the exports of `flexlab-export` (Parquet, CSV, Rerun `.rrd`, PNG plots, and with
//! `--mat` a MAT-file), every row given the references of its own sample.
//!
//! Every file is written into a temporary folder beside them (`DIR/.<stem>.partial-<pid>`)
//! and renamed into `DIR` only when all are complete: an interrupted or failed replay
//! leaves no file of a final name half-written (no `.rrd` without its footer), and the
//! temporary folder is removed.

use std::path::{Path, PathBuf};

use crate::engine::{ReplayedSample, REFERENCE_HALF_SPAN};
use crate::log::SessionLog;
use crate::session::{replay_session, ReplayOptions, ReplayReport};
use anyhow::Context;
use flexlab_export::{
    align_references, arrow_writer, csv_writer, mat_writer, parquet_writer, plot_writer,
    rrd_writer, ArrowHandle, ArrowTable, ColumnSet, PlotOptions, Row, RowSink,
};
use flexlab_model::{ActuatorSample, SensorFrame};
use flexlab_recorder::{metadata, SessionInfo, SessionReader};

/// How a replay hears of SIGINT/SIGTERM and tells the command which temporary outputs to
/// remove if the process is ended by one.
pub trait Interrupts: Sync {
    /// Whether a stop was requested.
    fn requested(&self) -> bool;
    /// `path` is a temporary output (removed if the process is ended by a signal).
    fn register(&self, path: &Path);
    /// `path` was moved into place or removed: no longer a temporary.
    fn unregister(&self, path: &Path);
}

/// The replay stopped on an interrupt; its partial outputs were removed.
#[derive(Debug)]
pub struct Interrupted(pub String);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Interrupted {}

/// A temporary name for `path` in its own folder (a rename into place is atomic).
fn temporary(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map_or("output".into(), |n| n.to_string_lossy().into_owned());
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    dir.join(format!(".{name}.partial-{}", std::process::id()))
}

/// Open output files of one replay.
pub struct Outputs {
    dir: PathBuf,
    work: PathBuf,
    stem: String,
    log: Option<SessionLog>,
    frame: SensorFrame,
    formats: Formats,
    exports: Option<Vec<(&'static str, Box<dyn RowSink>)>>,
    signals: &'static dyn Interrupts,
}

/// The optional outputs of a replay (the others are always written).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Formats {
    /// `<stem>.mat` (MAT-file Level 5, `flexlab_export::mat_writer`).
    pub mat: bool,
}

/// The files of one replay that are open while it runs (`<stem>.<ext>`); the PNG plots and
/// the metrics are written only at the end.
const STREAMED: [&str; 5] = [ESTIMATES, "parquet", "csv", "rrd", "mat"];
const ESTIMATES: &str = "estimates.mcap";
const METRICS: &str = "metrics.json";

/// The steps of writing one replay's outputs at its end (one per output, the plots as
/// one; the `.mat` when asked for is one more): what a progress bar counts.
pub const FINISH_STEPS: u64 = 6;

fn output(dir: &Path, stem: &str, ext: &str) -> PathBuf {
    dir.join(format!("{stem}.{ext}"))
}

/// The files of `dir` a replay named `stem` would replace: the fixed names and every PNG
/// plot `<stem>_*.png` already there.
pub fn existing_outputs(dir: &Path, stem: &str) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = STREAMED
        .iter()
        .chain(&[METRICS])
        .map(|ext| output(dir, stem, ext))
        .filter(|p| p.exists())
        .collect();
    if let Ok(entries) = std::fs::read_dir(dir) {
        let prefix = format!("{stem}_");
        let mut plots: Vec<PathBuf> = entries
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| {
                p.file_name().is_some_and(|n| {
                    let n = n.to_string_lossy();
                    n.starts_with(&prefix) && n.ends_with(".png")
                })
            })
            .collect();
        plots.sort();
        found.extend(plots);
    }
    found
}

/// How many samples `file` holds, from the per-channel counts its recorder wrote at close
/// (the actuator current channel); `None` for a file without them (cut short).
pub fn expected_samples(file: &Path) -> Option<u64> {
    let mut reader = SessionReader::open(file).ok()?;
    let md = reader.all_metadata().ok()?;
    let summary = md.iter().rev().find(|m| m.name == metadata::SUMMARY)?;
    let counts: std::collections::BTreeMap<String, u64> =
        serde_json::from_str(summary.metadata.get("messages_per_channel")?).ok()?;
    counts
        .iter()
        .filter(|(k, _)| k.ends_with("/actuator/current"))
        .map(|(_, n)| *n)
        .max()
}

/// The export row of one replayed sample: what every table output (Parquet, CSV, `.mat`,
/// `.rrd`, plots, the in-memory Arrow table of [`replay_to_arrow`]) is given.
pub fn export_row<'a>(s: &'a ReplayedSample<'a>) -> Row<'a> {
    let f = s.frame;
    Row {
        index: f.index,
        time_s: f.time_ns as f64 * 1e-9,
        current: f.current,
        position: f.position,
        velocity: f.velocity,
        disturbance: s.output.disturbance,
        reaction_force: s.output.reaction_force,
        command: s.output.command.current,
        saturated: s.output.command.saturated,
        command_logged: f.command,
        estimate: s.estimate,
        aux: f.aux.as_deref(),
        segment: s.segment,
        predicted: false,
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
    }
}

/// The export rows of the samples `s` was predicted through (a short gap before it,
/// docs/method.md §7.2; none without one), oldest first, then `s`'s own row ([`export_row`]):
/// a predicted row has the observer's estimate, `predicted` set, and NaN where a measurement
/// or the law's output would be.
pub fn export_rows<E>(
    s: &ReplayedSample<'_>,
    mut push: impl FnMut(&Row<'_>) -> Result<(), E>,
) -> Result<(), E> {
    for (index, time_ns, estimate) in s.predicted.samples() {
        push(&Row {
            index,
            time_s: time_ns as f64 * 1e-9,
            current: f64::NAN,
            position: f64::NAN,
            velocity: f64::NAN,
            disturbance: f64::NAN,
            reaction_force: f64::NAN,
            command: f64::NAN,
            saturated: false,
            command_logged: None,
            estimate,
            aux: None,
            segment: s.segment,
            predicted: true,
            mode: s.mode,
            target: s.target,
            reference: None,
        })?;
    }
    push(&export_row(s))
}

impl Outputs {
    /// Create the outputs of replaying `source` under `dir` with file names `stem.*`.
    pub fn create(
        dir: &Path,
        stem: &str,
        source: &Path,
        signals: &'static dyn Interrupts,
        formats: Formats,
    ) -> anyhow::Result<Self> {
        let work = temporary(&dir.join(stem));
        let _ = std::fs::remove_dir_all(&work);
        signals.register(&work);
        std::fs::create_dir(&work)
            .with_context(|| format!("creating the temporary folder {}", work.display()))?;
        let path = output(&work, stem, ESTIMATES);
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
            work,
            stem: stem.to_string(),
            log: Some(log),
            frame: SensorFrame::default(),
            formats,
            exports: None,
            signals,
        })
    }

    fn open_exports(
        &self,
        n: usize,
        has_aux: bool,
    ) -> anyhow::Result<Vec<(&'static str, Box<dyn RowSink>)>> {
        let cols = ColumnSet { n, has_aux };
        let with = |ext: &str| output(&self.work, &self.stem, ext);
        let mut sinks = vec![
            ("Parquet", parquet_writer(with("parquet"), &cols)?),
            ("CSV", csv_writer(with("csv"), &cols)?),
            (
                "Rerun .rrd",
                rrd_writer(with("rrd"), "flexlab-replay", &cols)?,
            ),
            (
                "PNG plots",
                plot_writer(
                    &self.work,
                    &self.stem,
                    &cols,
                    PlotOptions {
                        title: self.stem.clone(),
                        ..PlotOptions::default()
                    },
                )?,
            ),
        ];
        if self.formats.mat {
            sinks.insert(2, ("MAT-file", mat_writer(with("mat"), &cols)?));
        }
        // The engine forms a sample's reference `REFERENCE_HALF_SPAN` samples later.
        Ok(sinks
            .into_iter()
            .map(|(name, sink)| (name, align_references(sink, REFERENCE_HALF_SPAN)))
            .collect())
    }

    /// One replayed sample.
    pub fn push(&mut self, s: &ReplayedSample<'_>) -> anyhow::Result<()> {
        let f = s.frame;
        if self.exports.is_none() {
            let n = (s.estimate.len() / 2).saturating_sub(1);
            self.exports = Some(self.open_exports(n, f.aux.is_some())?);
        }
        if let Some(sinks) = self.exports.as_mut() {
            export_rows(s, |row| {
                for (_, sink) in sinks.iter_mut() {
                    sink.push(row)?;
                }
                Ok::<_, flexlab_export::ExportError>(())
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
        // With the law off (no set-point) the replay commands nothing: the command the
        // session logged (an identification run's excitation) is what drove the rig.
        let replayed = (s.output.command.current, s.output.command.saturated);
        let command = match (s.target, f.command) {
            (None, Some(logged)) => logged,
            _ => replayed,
        };
        if let Some(log) = self.log.as_mut() {
            log.sample(
                &self.frame,
                f.time_ns,
                Some((&s.output, s.estimate, "replay")),
                Some(command),
            )
            .context("writing the estimates MCAP")?;
        }
        Ok(())
    }

    /// Remove what was written (the replay failed or was interrupted); the folder removed.
    fn discard(mut self) -> PathBuf {
        drop(self.log.take());
        drop(self.exports.take());
        let _ = std::fs::remove_dir_all(&self.work);
        self.signals.unregister(&self.work);
        self.work
    }

    /// Close every file and write the metrics, `stage` told before each step; then move
    /// them all into place. An interrupt between steps removes everything instead.
    pub fn finish(
        mut self,
        report: &ReplayReport,
        stage: &mut dyn FnMut(&str),
    ) -> anyhow::Result<()> {
        let steps = (|| -> anyhow::Result<()> {
            if let Some(log) = self.log.take() {
                stage("estimates MCAP");
                log.finish().context("closing the estimates MCAP")?;
            }
            for (name, sink) in self.exports.take().unwrap_or_default() {
                if self.signals.requested() {
                    return Ok(());
                }
                stage(name);
                sink.finish()?;
            }
            stage("metrics");
            let path = output(&self.work, &self.stem, METRICS);
            std::fs::write(&path, serde_json::to_string_pretty(report)?)
                .with_context(|| format!("writing {}", path.display()))?;
            Ok(())
        })();
        if let Err(e) = steps {
            self.discard();
            return Err(e);
        }
        if self.signals.requested() {
            let stem = self.stem.clone();
            let work = self.discard();
            return Err(anyhow::Error::new(Interrupted(format!(
                "the outputs {stem}.* were not written (removed the partial ones, {})",
                work.display()
            ))));
        }
        let entries = std::fs::read_dir(&self.work)
            .with_context(|| format!("reading {}", self.work.display()))?;
        for e in entries {
            let from = e?.path();
            if let Some(name) = from.file_name() {
                let to = self.dir.join(name);
                std::fs::rename(&from, &to)
                    .with_context(|| format!("moving {} to {}", from.display(), to.display()))?;
            }
        }
        self.discard();
        Ok(())
    }
}

/// Replay `file`, writing the outputs named `stem` into `dir` when `outputs` is given;
/// `on_sample` hears every replayed sample (a progress bar), `on_stage` each step of
/// writing the outputs at the end. A file cut short still gives its report (with
/// `read_error` set). On an interrupt (`signals`) the replay stops writing, removes its
/// temporary outputs and returns an [`Interrupted`] error. `formats` adds the optional
/// outputs.
pub fn replay_with_progress(
    file: &Path,
    opts: &ReplayOptions,
    outputs: Option<(&Path, &str)>,
    formats: Formats,
    signals: &'static dyn Interrupts,
    mut on_sample: impl FnMut(),
    on_stage: &mut dyn FnMut(&str),
) -> anyhow::Result<ReplayReport> {
    replay_to(
        file,
        opts,
        outputs,
        formats,
        signals,
        &mut |_| on_sample(),
        on_stage,
    )
}

/// [`replay_with_progress`] with `on_sample` given every replayed sample.
pub fn replay_with_samples(
    file: &Path,
    opts: &ReplayOptions,
    outputs: Option<(&Path, &str)>,
    formats: Formats,
    signals: &'static dyn Interrupts,
    on_sample: &mut dyn FnMut(&ReplayedSample<'_>),
    on_stage: &mut dyn FnMut(&str),
) -> anyhow::Result<ReplayReport> {
    replay_to(file, opts, outputs, formats, signals, on_sample, on_stage)
}

/// How long the end of a replay's live view waits for the viewer to take what was sent.
pub const VIEW_FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// What the live view of one replay showed ([`ReplayView`]).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct ViewSummary {
    /// The viewer's URL.
    pub url: String,
    /// Rows the replay produced for the view.
    pub rows: u64,
    /// Rows handed to the viewer's stream (reached the viewer unless `error` says the
    /// viewer did not confirm them).
    pub sent: u64,
    /// Rows left out (the viewer did not take them in time, or the stream failed).
    pub dropped: u64,
    /// What went wrong, if anything (a viewer that never took the data, for one).
    pub error: Option<String>,
}

/// The live view of one replay in a Rerun viewer (`flexlab replay --view`): every replayed
/// sample's row, the same entities as the `.rrd` (`flexlab_export::live::live_rows`), the
/// stream opened at the first sample (when the chain's size is known). A viewer that fails
/// costs the view its rows, counted, never the replay.
pub struct ReplayView {
    url: String,
    name: String,
    sink: Option<Box<dyn RowSink>>,
    counts: Option<std::sync::Arc<flexlab_export::live::LiveRowCounts>>,
    error: Option<String>,
    unsent: u64,
}

impl ReplayView {
    /// The view of the replay named `name` in the viewer at `url`.
    pub fn new(url: &str, name: &str) -> Self {
        Self {
            url: url.to_string(),
            name: name.to_string(),
            sink: None,
            counts: None,
            error: None,
            unsent: 0,
        }
    }

    fn open(
        &self,
        n: usize,
        has_aux: bool,
    ) -> Result<
        (
            Box<dyn RowSink>,
            std::sync::Arc<flexlab_export::live::LiveRowCounts>,
        ),
        String,
    > {
        use flexlab_export::live::{live_rows, LiveOptions, LiveStream, LiveTarget};
        let stream = LiveStream::open(&LiveOptions {
            app_id: "flexlab_replay".to_string(),
            recording_id: None,
            target: LiveTarget::Connect {
                url: self.url.clone(),
            },
            save: None,
        })
        .map_err(|e| e.to_string())?;
        stream
            .name_recording(&self.name)
            .map_err(|e| e.to_string())?;
        let (sink, counts) = live_rows(stream, &ColumnSet { n, has_aux }, VIEW_FLUSH_TIMEOUT)
            .map_err(|e| e.to_string())?;
        Ok((align_references(sink, REFERENCE_HALF_SPAN), counts))
    }

    /// One replayed sample.
    pub fn push(&mut self, s: &ReplayedSample<'_>) {
        if self.error.is_some() {
            self.unsent += 1;
            return;
        }
        if self.sink.is_none() {
            let n = (s.estimate.len() / 2).saturating_sub(1);
            match self.open(n, s.frame.aux.is_some()) {
                Ok((sink, counts)) => {
                    self.sink = Some(sink);
                    self.counts = Some(counts);
                }
                Err(e) => {
                    self.error = Some(e);
                    self.unsent += 1;
                    return;
                }
            }
        }
        if let Some(sink) = self.sink.as_mut() {
            if let Err(e) = export_rows(s, |row| sink.push(row)) {
                self.error = Some(e.to_string());
                self.sink = None;
            }
        }
    }

    /// End the view (waiting at most [`VIEW_FLUSH_TIMEOUT`] for the viewer) and say what it
    /// showed.
    pub fn finish(mut self) -> ViewSummary {
        use std::sync::atomic::Ordering;
        if let Some(sink) = self.sink.take() {
            if let Err(e) = sink.finish() {
                self.error.get_or_insert(e.to_string());
            }
        }
        let (mut rows, mut sent, mut dropped) = (self.unsent, 0, self.unsent);
        if let Some(c) = &self.counts {
            rows += c.rows.load(Ordering::Relaxed);
            sent = c.sent.load(Ordering::Relaxed);
            dropped += c.dropped.load(Ordering::Relaxed);
            if let Ok(mut e) = c.error.lock() {
                if let Some(e) = e.take() {
                    self.error.get_or_insert(e);
                }
            }
        }
        ViewSummary {
            url: self.url,
            rows,
            sent,
            dropped,
            error: self.error,
        }
    }
}

fn replay_to(
    file: &Path,
    opts: &ReplayOptions,
    outputs: Option<(&Path, &str)>,
    formats: Formats,
    signals: &'static dyn Interrupts,
    on_sample: &mut dyn FnMut(&ReplayedSample<'_>),
    on_stage: &mut dyn FnMut(&str),
) -> anyhow::Result<ReplayReport> {
    // A file that cannot be opened gets no outputs at all.
    let reader = SessionReader::open(file)?;
    let mut out = match outputs {
        Some((dir, stem)) => Some(Outputs::create(dir, stem, file, signals, formats)?),
        None => None,
    };
    let mut err: Option<anyhow::Error> = None;
    let mut stopped = false;
    let replayed = replay_session(reader, opts, |s| {
        on_sample(s);
        if !stopped && signals.requested() {
            stopped = true;
        }
        if stopped {
            return;
        }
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
    if stopped {
        let removed = out
            .map(|o| format!("; removed its partial outputs ({})", o.discard().display()))
            .unwrap_or_default();
        return Err(anyhow::Error::new(Interrupted(format!(
            "{}: replay stopped{removed}",
            file.display()
        ))));
    }
    if let Some(e) = err {
        if let Some(o) = out {
            o.discard();
        }
        return Err(e);
    }
    if let Some(o) = out {
        o.finish(&report, on_stage)?;
    }
    Ok(report)
}

/// No interrupts: a replay whose caller stops it otherwise (the Python package).
struct NoInterrupts;

impl Interrupts for NoInterrupts {
    fn requested(&self) -> bool {
        false
    }
    fn register(&self, _: &Path) {}
    fn unregister(&self, _: &Path) {}
}

/// Replay `file` and keep the rows in memory as an Arrow table: the columns, types and
/// units of the Parquet file `flexlab replay --out` writes, every row given the references
/// of its own sample ([`align_references`], as the files are). The report is the one
/// [`replay_with_progress`] returns; the table is `None` when no sample was replayed.
pub fn replay_to_arrow(
    file: &Path,
    opts: &ReplayOptions,
) -> anyhow::Result<(ReplayReport, Option<ArrowTable>)> {
    let mut sink: Option<(Box<dyn RowSink>, ArrowHandle)> = None;
    let mut err: Option<anyhow::Error> = None;
    let report = replay_to(
        file,
        opts,
        None,
        Formats::default(),
        &NoInterrupts,
        &mut |s| {
            if err.is_some() {
                return;
            }
            let (sink, _) = sink.get_or_insert_with(|| {
                let n = (s.estimate.len() / 2).saturating_sub(1);
                let (inner, handle) = arrow_writer(&ColumnSet {
                    n,
                    has_aux: s.frame.aux.is_some(),
                });
                (align_references(inner, REFERENCE_HALF_SPAN), handle)
            });
            if let Err(e) = export_rows(s, |row| sink.push(row)) {
                err = Some(e.into());
            }
        },
        &mut |_| {},
    )?;
    if let Some(e) = err {
        return Err(e);
    }
    let table = match sink {
        Some((sink, handle)) => {
            sink.finish()?;
            handle.take()
        }
        None => None,
    };
    Ok((report, table))
}
