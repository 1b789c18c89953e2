//! A live Rerun recording stream: scalar columns and text lines sent as they come, to a
//! Rerun viewer over gRPC (one spawned from `PATH`, or one already listening at a URL), and
//! optionally to an `.rrd` file beside it (both sinks of one stream, `set_sinks`).
//!
//! Scalars go column-wise (`send_columns` with `Scalars` columns), never one `log` per
//! sample, on the two timelines of the replay's recordings ([`crate::rrd_writer`]):
//! `sample` (sequence, the sample index) and `time` (duration, the sample time). What is
//! sent, how often and how much, is the caller's: this type only forwards.
//!
//! [`live_rows`] is a replay's live view: the rows of the replay's `.rrd`, sent to a viewer
//! from a thread of its own as the replay produces them.
//!
//! The SDK's gRPC client blocks a send while its own queue is full (a viewer that cannot
//! keep up slows the caller of [`LiveStream::send_scalars`]); callers that must never wait
//! feed it from their own thread behind a bounded queue.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rerun::external::re_uri;
use rerun::sink::{FileSink, GrpcSink};
use rerun::{RecordingStream, RecordingStreamBuilder, Scalars, SeriesLines, TextLog, TimeColumn};

use crate::rrd::{Group, RowColumns};
use crate::{check_row, ColumnSet, ExportError, Row, RowSink};

/// Rerun's default gRPC address of a viewer (`rerun` with no arguments listens there).
pub const DEFAULT_VIEWER_URL: &str = "rerun+http://127.0.0.1:9876/proxy";

/// Where the live stream goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LiveTarget {
    /// Start a viewer (`rerun` from `PATH`, or `executable`) listening on `port`, or reuse
    /// the one already listening there, and stream to it.
    Spawn {
        port: u16,
        executable: Option<PathBuf>,
    },
    /// Stream to a viewer or gRPC server already listening at `url`
    /// (`rerun+http://HOST:PORT/proxy`).
    Connect { url: String },
}

/// What [`LiveStream::open`] needs.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The Rerun application id (the viewer groups recordings by it).
    pub app_id: String,
    /// The recording id: streams of several processes with the same id are one recording
    /// in the viewer (`None`: a fresh one).
    pub recording_id: Option<String>,
    /// The viewer.
    pub target: LiveTarget,
    /// Also write everything sent to this `.rrd` file.
    pub save: Option<PathBuf>,
}

/// A live stream could not be opened or fed.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The viewer's URL is not a Rerun proxy URL.
    #[error("viewer URL {url:?}: {message} (expected rerun+http://HOST:PORT/proxy)")]
    Url { url: String, message: String },
    /// Starting the viewer.
    #[error("starting a Rerun viewer: {0}")]
    Spawn(String),
    /// The `.rrd` file beside the viewer.
    #[error("{}: {message}", path.display())]
    File { path: PathBuf, message: String },
    /// The recording stream refused something.
    #[error("rerun: {0}")]
    Stream(String),
}

/// A live recording stream to a viewer (and a file).
pub struct LiveStream {
    rec: RecordingStream,
    /// Where it goes, for messages.
    pub target: String,
    save: Option<PathBuf>,
}

impl std::fmt::Debug for LiveStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveStream")
            .field("target", &self.target)
            .field("save", &self.save)
            .finish()
    }
}

/// The proxy URI of `url`.
fn proxy_uri(url: &str) -> Result<re_uri::ProxyUri, LiveError> {
    let err = |message: String| LiveError::Url {
        url: url.to_string(),
        message,
    };
    match url.parse::<re_uri::RedapUri>() {
        Ok(re_uri::RedapUri::Proxy(uri)) => Ok(uri),
        Ok(_) => Err(err("not a proxy endpoint".to_string())),
        Err(e) => Err(err(e.to_string())),
    }
}

impl LiveStream {
    /// Open the stream: start or find the viewer, connect (the SDK connects in the
    /// background and keeps what is sent until it is connected or flushed), create the file.
    /// Rerun's `RERUN=off` switch is overridden: asked for, the stream is on.
    pub fn open(opts: &LiveOptions) -> Result<Self, LiveError> {
        let app = rerun::ApplicationId::try_new(opts.app_id.as_str())
            .map_err(|e| LiveError::Stream(format!("application id {:?}: {e}", opts.app_id)))?;
        let mut builder = RecordingStreamBuilder::new(app).enabled(true);
        if let Some(id) = &opts.recording_id {
            builder = builder.recording_id(id.as_str());
        }
        let url = viewer_url(&opts.target)?;
        let grpc = GrpcSink::new(proxy_uri(&url)?);
        let rec = match &opts.save {
            None => builder.set_sinks((grpc,)),
            Some(path) => {
                let file = FileSink::new(path).map_err(|e| LiveError::File {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
                builder.set_sinks((grpc, file))
            }
        }
        .map_err(|e| LiveError::Stream(e.to_string()))?;
        Ok(Self {
            rec,
            target: url,
            save: opts.save.clone(),
        })
    }

    /// Name the recording (shown in the viewer's list of recordings).
    pub fn name_recording(&self, name: &str) -> Result<(), LiveError> {
        self.rec
            .send_recording_name(name)
            .map_err(|e| LiveError::Stream(format!("recording name {name:?}: {e}")))
    }

    /// Name the series of `entity` (static, shown in the viewer's legend).
    pub fn declare_series(&self, entity: &str, label: &str) -> Result<(), LiveError> {
        self.rec
            .log_static(entity, &SeriesLines::new().with_names([label]))
            .map_err(|e| LiveError::Stream(format!("{entity}: {e}")))
    }

    /// One column of `entity`: the values at sample indexes `index` and sample times
    /// `time_ns` (the three of the same length).
    pub fn send_scalars(
        &self,
        entity: &str,
        index: &[u64],
        time_ns: &[u64],
        values: &[f64],
    ) -> Result<(), LiveError> {
        if index.len() != values.len() || time_ns.len() != values.len() {
            return Err(LiveError::Stream(format!(
                "{entity}: {} indexes, {} times, {} values",
                index.len(),
                time_ns.len(),
                values.len()
            )));
        }
        if values.is_empty() {
            return Ok(());
        }
        let (sample, time) = time_columns(index, time_ns);
        let cols = Scalars::new(values.iter().copied())
            .columns_of_unit_batches()
            .map_err(|e| LiveError::Stream(format!("{entity}: {e}")))?;
        self.rec
            .send_columns(entity, [sample, time], cols)
            .map_err(|e| LiveError::Stream(format!("{entity}: {e}")))
    }

    /// One text line of `entity` at sample `index`, time `time_ns`.
    pub fn send_text(
        &self,
        entity: &str,
        index: u64,
        time_ns: u64,
        text: &str,
    ) -> Result<(), LiveError> {
        let (sample, time) = time_columns(&[index], &[time_ns]);
        let cols = TextLog::new(text)
            .columns_of_unit_batches()
            .map_err(|e| LiveError::Stream(format!("{entity}: {e}")))?;
        self.rec
            .send_columns(entity, [sample, time], cols)
            .map_err(|e| LiveError::Stream(format!("{entity}: {e}")))
    }

    /// Wait at most `timeout` for everything sent to reach the viewer (and the file).
    pub fn flush(&self, timeout: Duration) -> Result<(), LiveError> {
        self.rec
            .flush_with_timeout(timeout)
            .map_err(|e| LiveError::Stream(format!("flushing to {}: {e}", self.target)))
    }

    /// Flush (at most `timeout`) and close the stream; the file gets its footer. The SDK's
    /// file sink reports write errors only in its log, so the file is checked here.
    pub fn finish(self, timeout: Duration) -> Result<(), LiveError> {
        let flushed = self.flush(timeout);
        let Self { rec, save, .. } = self;
        // The last handle: dropping it ends the sinks' threads (the file's footer).
        drop(rec);
        if let Some(path) = save {
            match std::fs::metadata(&path) {
                Ok(m) if m.len() > 0 => {}
                Ok(_) => {
                    return Err(LiveError::File {
                        path,
                        message: "the recording file is empty".to_string(),
                    })
                }
                Err(e) => {
                    return Err(LiveError::File {
                        path,
                        message: e.to_string(),
                    })
                }
            }
        }
        flushed
    }
}

/// Rows per column batch of a replay's live view ([`live_rows`]): the viewer's plots grow
/// every second of replayed data at 1 kHz.
pub const LIVE_BATCH_ROWS: usize = 1000;

/// Batches the live view of a replay may hold while the viewer is busy.
pub const LIVE_QUEUE_BATCHES: usize = 32;

/// How long a batch waits for room in that queue before it is left out of the view
/// (counted): a viewer that stops taking data slows a replay by at most this per batch,
/// and never holds it.
pub const LIVE_SEND_PATIENCE: Duration = Duration::from_secs(2);

/// What the live view of a replay did with its rows, read while and after it runs.
#[derive(Debug, Default)]
pub struct LiveRowCounts {
    /// Rows given to the view.
    pub rows: AtomicU64,
    /// Rows sent on to the viewer.
    pub sent: AtomicU64,
    /// Rows left out: the viewer did not take them in time, or the stream failed.
    pub dropped: AtomicU64,
    /// The stream's first error, if any (the rows after it are dropped).
    pub error: Mutex<Option<String>>,
}

impl LiveRowCounts {
    fn fail(&self, e: String) {
        if let Ok(mut g) = self.error.lock() {
            g.get_or_insert(e);
        }
    }
}

/// The live view of a replay: a [`RowSink`] sending its rows, as the `.rrd` of
/// [`crate::rrd_writer`] holds them (same entities and timelines), to `stream` from a
/// thread of its own. Rows go in batches of [`LIVE_BATCH_ROWS`] through a queue of
/// [`LIVE_QUEUE_BATCHES`]; a batch that finds no room within [`LIVE_SEND_PATIENCE`] is
/// left out and counted, as is everything after a stream error, so a viewer can slow the
/// replay but never stop it. `finish` waits at most `finish_timeout` for the viewer to take
/// what was sent, then leaves the thread behind (and says so).
pub fn live_rows(
    stream: LiveStream,
    columns: &ColumnSet,
    finish_timeout: Duration,
) -> Result<(Box<dyn RowSink>, Arc<LiveRowCounts>), LiveError> {
    RowColumns::declare(columns, &stream.rec).map_err(LiveError::Stream)?;
    let counts = Arc::new(LiveRowCounts::default());
    let (tx, rx) = sync_channel::<([Group; 3], u64)>(LIVE_QUEUE_BATCHES);
    let (done_tx, done_rx) = sync_channel::<()>(1);
    let worker_counts = Arc::clone(&counts);
    let label = stream.target.clone();
    let worker = std::thread::Builder::new()
        .name("flexlab-live-rows".into())
        .spawn(move || {
            let c = worker_counts;
            let mut failed = false;
            for (groups, rows) in rx {
                if !failed {
                    match groups.iter().try_for_each(|g| g.send(&stream.rec)) {
                        Ok(()) => {
                            c.sent.fetch_add(rows, Ordering::Relaxed);
                            continue;
                        }
                        Err(e) => {
                            failed = true;
                            c.fail(e);
                        }
                    }
                }
                c.dropped.fetch_add(rows, Ordering::Relaxed);
            }
            if let Err(e) = stream.finish(finish_timeout) {
                c.fail(e.to_string());
            }
            let _ = done_tx.send(());
        })
        .map_err(|e| LiveError::Stream(format!("starting the view thread: {e}")))?;
    drop(worker);
    Ok((
        Box::new(LiveRows {
            columns: *columns,
            label,
            rows: RowColumns::new(columns, LIVE_BATCH_ROWS),
            tx: Some(tx),
            done: done_rx,
            finish_timeout,
            counts: Arc::clone(&counts),
        }),
        counts,
    ))
}

struct LiveRows {
    columns: ColumnSet,
    label: String,
    rows: RowColumns,
    tx: Option<SyncSender<([Group; 3], u64)>>,
    done: Receiver<()>,
    finish_timeout: Duration,
    counts: Arc<LiveRowCounts>,
}

impl LiveRows {
    /// Hand the buffered rows to the view thread, or count them left out.
    fn send(&mut self) {
        let rows = self.rows.len() as u64;
        if rows == 0 {
            return;
        }
        let mut batch = (self.rows.take(), rows);
        let deadline = Instant::now() + LIVE_SEND_PATIENCE;
        while let Some(tx) = &self.tx {
            match tx.try_send(batch) {
                Ok(()) => return,
                Err(TrySendError::Full(b)) if Instant::now() < deadline => {
                    batch = b;
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(TrySendError::Full(_)) => break,
                Err(TrySendError::Disconnected(_)) => {
                    self.tx = None;
                    break;
                }
            }
        }
        self.counts.dropped.fetch_add(rows, Ordering::Relaxed);
    }
}

impl RowSink for LiveRows {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        check_row(Path::new(&self.label), &self.columns, row)?;
        self.counts.rows.fetch_add(1, Ordering::Relaxed);
        self.rows.push(row);
        if self.rows.len() >= LIVE_BATCH_ROWS {
            self.send();
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        self.send();
        drop(self.tx.take());
        // The view thread flushes for at most `finish_timeout`; a little more for its end.
        if self
            .done
            .recv_timeout(self.finish_timeout + Duration::from_secs(5))
            .is_err()
        {
            self.counts.fail(format!(
                "the viewer at {} did not take what was sent within {} s: left behind",
                self.label,
                self.finish_timeout.as_secs()
            ));
        }
        Ok(())
    }
}

/// The URL of the viewer `target` names: one started (or found already listening) for
/// [`LiveTarget::Spawn`], so several streams can connect to the same viewer.
pub fn viewer_url(target: &LiveTarget) -> Result<String, LiveError> {
    match target {
        LiveTarget::Connect { url } => {
            proxy_uri(url)?;
            Ok(url.clone())
        }
        LiveTarget::Spawn { port, executable } => {
            let spawn = rerun::SpawnOptions {
                port: *port,
                executable_path: executable.as_ref().map(|p| p.display().to_string()),
                ..Default::default()
            };
            let info = rerun::spawn(&spawn).map_err(|e| LiveError::Spawn(e.to_string()))?;
            Ok(format!("rerun+http://127.0.0.1:{}/proxy", info.port))
        }
    }
}

/// The `sample` (sequence) and `time` (duration) columns of `index` and `time_ns`.
fn time_columns(index: &[u64], time_ns: &[u64]) -> (TimeColumn, TimeColumn) {
    let sample = TimeColumn::new_sequence(
        "sample",
        index.iter().map(|k| i64::try_from(*k).unwrap_or(i64::MAX)),
    );
    let time = TimeColumn::new_duration_nanos(
        "time",
        time_ns
            .iter()
            .map(|t| i64::try_from(*t).unwrap_or(i64::MAX)),
    );
    (sample, time)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viewer_urls_are_checked_before_anything_connects() {
        assert!(proxy_uri(DEFAULT_VIEWER_URL).is_ok());
        assert!(proxy_uri("rerun+http://127.0.0.1:4321/proxy").is_ok());
        for bad in [
            "http://127.0.0.1:9876",
            "127.0.0.1:9876",
            "rerun+http://h:1/x",
        ] {
            let e = proxy_uri(bad).expect_err(bad);
            assert!(e.to_string().contains(bad), "{e}");
        }
    }
}
