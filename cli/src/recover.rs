//! `flexlab recover`: rebuild a session file cut short (a killed recorder, a torn tail, a
//! damaged chunk) into a complete MCAP, and report what was kept and lost.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

use crate::args::{Force, Json};
use flexlab_recorder::RecoveryReport;

/// Rebuild an MCAP session file without summary (e.g. after `kill -9` of the recorder):
/// every complete chunk is kept, the summary, indexes and gap report are rebuilt, and what
/// was lost (torn tail, damaged chunks, missing sample indices) is reported.
#[derive(Debug, Args)]
pub struct RecoverCmd {
    /// The damaged or unfinished session file.
    #[arg(value_name = "IN")]
    input: PathBuf,
    /// Where to write the rebuilt file (or give it with -o/--out, as every command's
    /// output).
    #[arg(
        value_name = "OUT",
        required_unless_present = "out",
        conflicts_with = "out"
    )]
    output: Option<PathBuf>,
    /// Where to write the rebuilt file.
    #[arg(short = 'o', long = "out", value_name = "FILE")]
    out: Option<PathBuf>,
    #[command(flatten)]
    force: Force,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: RecoverCmd) -> anyhow::Result<ExitCode> {
    let Some(output) = args.output.clone().or_else(|| args.out.clone()) else {
        anyhow::bail!("recover needs the output file: OUT or -o FILE");
    };
    crate::files::check_output(&output, args.force.force, "OUT")?;
    // Written under a temporary name and renamed when complete: an interrupted or failed
    // recovery leaves no half-written OUT.
    let tmp = crate::files::temporary(&output);
    crate::interrupt::register(&tmp);
    let recovered = flexlab_recorder::recover(&args.input, &tmp);
    let placed = match &recovered {
        Ok(_) => std::fs::rename(&tmp, &output),
        Err(_) => Ok(()),
    };
    if recovered.is_err() || placed.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    crate::interrupt::unregister(&tmp);
    let mut report = match recovered {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: recovering {}: {e}", args.input.display());
            return Ok(ExitCode::from(1));
        }
    };
    placed.map_err(|e| anyhow::anyhow!("writing {}: {e}", output.display()))?;
    report.output = output.display().to_string();
    if args.json.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", text(&report));
    }
    Ok(ExitCode::SUCCESS)
}

fn text(r: &RecoveryReport) -> String {
    let mut t = format!(
        "{} -> {}: kept {} messages from {} chunks{}\n",
        r.input,
        r.output,
        r.messages(),
        r.chunks_read,
        if r.input_had_summary {
            " (the input was complete)"
        } else {
            " (the input had no summary)"
        }
    );
    let complete = r.input_had_summary && r.stopped_by.is_none();
    if complete {
        t += &format!("read to the end ({} bytes)\n", r.input_bytes);
    } else {
        t += &format!(
            "readable up to byte {} of {}; {} bytes after it dropped{}\n",
            r.readable_until,
            r.input_bytes,
            r.unreadable_bytes,
            r.stopped_by
                .as_ref()
                .map(|s| format!(" ({s})"))
                .unwrap_or_default()
        );
    }
    for s in &r.skipped_chunks {
        t += &format!("skipped a damaged chunk: {s}\n");
    }
    if r.skipped_messages > 0 {
        t += &format!(
            "skipped {} undecodable messages (the rest of their chunks kept):\n",
            r.skipped_messages
        );
        for s in &r.skipped_message_errors {
            t += &format!("  {s}\n");
        }
    }
    for f in &r.foreign {
        t += &format!(
            "kept foreign channel {} ({} messages; not flexlab's: {}), copied as it was\n",
            f.topic, f.messages, f.why
        );
    }
    t += &format!(
        "{:<34} {:>9} {:>10} {:>8} {:>8}\n",
        "channel", "kept", "last index", "missing", "restarts"
    );
    for c in &r.channels {
        let gaps = r.output_summary.channel(&c.key).map(|s| &s.gaps);
        t += &format!(
            "{:<34} {:>9} {:>10} {:>8} {:>8}\n",
            c.key,
            c.messages,
            c.last_index.map_or_else(|| "-".into(), |i| i.to_string()),
            gaps.map_or(0, |g| g.missing),
            gaps.map_or(0, |g| g.restarts),
        );
        if let Some(g) = gaps {
            if c.key.ends_with("/events") {
                continue;
            }
            for (seg, range) in g.missing_ranges() {
                t += &format!(
                    "  missing {range} (segment {seg}, {} samples)\n",
                    range.len()
                );
            }
        }
    }
    let lost: u64 = r
        .output_summary
        .channels
        .iter()
        .filter(|c| !c.key.ends_with("/events"))
        .map(|c| c.gaps.missing)
        .sum();
    t += &format!(
        "lost: {lost} sample messages missing inside the kept range, {} damaged chunks skipped, \
         {} bytes of torn tail{}\n",
        r.skipped_chunks.len(),
        if complete { 0 } else { r.unreadable_bytes },
        if r.input_had_summary {
            String::new()
        } else {
            "; plus whatever the recorder held in its open chunk when it stopped (at most \
             one chunk: 100 ms / 1 MiB), i.e. the samples after each channel's last index"
                .to_string()
        }
    );
    t
}
