//! `flexlab inspect SESSION`: what a session file holds — channels, message counts, time
//! span, sample rate, gaps, rig configuration, experiment — like `mcap info`, plus the
//! gap report computed from the sample indices. Streams the file (constant memory).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use flexlab_recorder::{metadata, GapTracker, ReadError, SessionReader};
use serde::Serialize;

#[derive(Debug, Args)]
pub struct InspectCmd {
    /// The session file (MCAP).
    file: PathBuf,
    /// Print as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Default, Serialize)]
struct ChannelStats {
    schema: String,
    messages: u64,
    first_index: Option<u64>,
    last_index: Option<u64>,
    first_time_ns: Option<u64>,
    last_time_ns: Option<u64>,
    rate_hz: f64,
    missing: u64,
    duplicates: u64,
    gaps: Vec<(u64, u64)>,
}

#[derive(Debug, Serialize)]
struct Inspection {
    file: String,
    bytes: u64,
    finished: bool,
    chunks: u64,
    read_error: Option<String>,
    channels: BTreeMap<String, ChannelStats>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
}

pub fn run(cmd: InspectCmd) -> anyhow::Result<ExitCode> {
    let bytes = std::fs::metadata(&cmd.file).map(|m| m.len()).unwrap_or(0);
    let mut reader = SessionReader::open(&cmd.file)?;
    let mut stats: BTreeMap<String, ChannelStats> = BTreeMap::new();
    let mut trackers: BTreeMap<String, GapTracker> = BTreeMap::new();
    let mut read_error = None;
    for m in reader.by_ref() {
        let m = match m {
            Ok(m) => m,
            // Not a session at all (or unreadable): an error, not a damaged session.
            Err(e @ (ReadError::NotMcap { .. } | ReadError::Io { .. })) => return Err(e.into()),
            Err(e) => {
                read_error = Some(e.to_string());
                break;
            }
        };
        let key = m.channel.key.clone();
        let s = stats.entry(key.clone()).or_default();
        if s.schema.is_empty() {
            s.schema = m.channel.schema.clone();
        }
        s.messages += 1;
        s.first_index.get_or_insert(m.index);
        s.last_index = Some(m.index);
        s.first_time_ns.get_or_insert(m.time_ns);
        s.last_time_ns = Some(m.time_ns);
        let tracker = trackers.entry(key).or_insert_with(|| {
            if m.channel.topic.is_per_sample() {
                GapTracker::expecting_from(m.index)
            } else {
                GapTracker::sparse()
            }
        });
        tracker.observe(m.index);
    }
    for (key, t) in &trackers {
        let r = t.report();
        if let Some(s) = stats.get_mut(key) {
            s.missing = r.missing;
            s.duplicates = r.duplicates;
            s.gaps = r
                .segments
                .iter()
                .flat_map(|seg| seg.missing.iter().map(|g| (g.first, g.last)))
                .collect();
            if let (Some(a), Some(b)) = (s.first_time_ns, s.last_time_ns) {
                if b > a && s.messages > 1 {
                    s.rate_hz = (s.messages - 1) as f64 / ((b - a) as f64 * 1e-9);
                }
            }
        }
    }
    let metadata: BTreeMap<String, BTreeMap<String, String>> = reader
        .metadata()
        .iter()
        .map(|m| (m.name.clone(), m.metadata.clone()))
        .collect();
    let info = Inspection {
        file: cmd.file.display().to_string(),
        bytes,
        finished: reader.finished(),
        chunks: reader.chunks(),
        read_error,
        channels: stats,
        metadata,
    };
    if cmd.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{}", text(&info));
    }
    Ok(if info.read_error.is_some() || !info.finished {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}

fn text(i: &Inspection) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let _ = writeln!(
        o,
        "file:     {} ({} bytes, {} chunks)",
        i.file, i.bytes, i.chunks
    );
    let _ = writeln!(
        o,
        "complete: {}",
        if i.finished {
            "yes (summary and indexes present)"
        } else {
            "NO — no summary (recorder killed?): run `flexlab recover`"
        }
    );
    if let Some(e) = &i.read_error {
        let _ = writeln!(o, "stops:    {e}");
    }
    let start = i.channels.values().filter_map(|c| c.first_time_ns).min();
    let end = i.channels.values().filter_map(|c| c.last_time_ns).max();
    if let (Some(a), Some(b)) = (start, end) {
        let _ = writeln!(
            o,
            "span:     {:.3} s of sample time ({} ns … {} ns)",
            (b - a) as f64 * 1e-9,
            a,
            b
        );
    }
    let _ = writeln!(
        o,
        "\n{:<40} {:<26} {:>9} {:>10} {:>9} {:>6}",
        "channel", "schema", "messages", "rate Hz", "missing", "dups"
    );
    for (k, c) in &i.channels {
        let _ = writeln!(
            o,
            "{:<40} {:<26} {:>9} {:>10.1} {:>9} {:>6}",
            k, c.schema, c.messages, c.rate_hz, c.missing, c.duplicates
        );
        for (a, b) in c.gaps.iter().take(20) {
            let _ = writeln!(o, "    gap: samples {a}..={b} ({} missing)", b - a + 1);
        }
        if c.gaps.len() > 20 {
            let _ = writeln!(o, "    … {} more gaps", c.gaps.len() - 20);
        }
    }
    for (name, md) in &i.metadata {
        let _ = writeln!(o, "\nmetadata {name}:");
        for (k, v) in md {
            if name == metadata::RIG && k == "toml" || v.len() > 200 {
                let _ = writeln!(o, "  {k}: ({} bytes; --json prints it)", v.len());
            } else {
                let _ = writeln!(o, "  {k}: {v}");
            }
        }
        if name == metadata::RIG {
            if let Some(t) = md.get("toml") {
                for line in t.lines().take(40) {
                    let _ = writeln!(o, "    {line}");
                }
            }
        }
    }
    o
}
