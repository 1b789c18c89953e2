//! `flexlab datasets`: rebuild the reference sessions bit for bit (`regenerate`), or check
//! the files on disk against the manifest (`check`: sha256, and the replay figures).
//!
//! Exit status: 0 identical; 1 a file or figure differs from the manifest; 2 bad input
//! (a folder that already holds a manifest, for `regenerate` without `--force`); 130
//! interrupted (nothing in the folder changed).
//!
//! `regenerate` builds everything in a temporary folder beside the datasets folder and
//! moves the files into place only when all are written; `regenerate --check` compares
//! that with the manifest there and changes nothing.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use flexlab_datasets::{check, regenerate_all, Manifest};

/// Rebuild or check the reference sessions of `datasets/`.
#[derive(Debug, Args)]
pub struct DatasetsCmd {
    #[command(subcommand)]
    action: Action,
}

#[derive(Debug, Subcommand)]
enum Action {
    /// Run every experiment in process on the `lab` and `sim` rigs, identify from the
    /// logs, run the closed-loop experiments, and write the sessions and the manifest.
    Regenerate {
        /// The datasets folder.
        #[arg(long, default_value = "datasets", value_name = "DIR")]
        dir: PathBuf,
        /// Compare the regenerated files with the manifest already there (exit 1 if they
        /// differ) instead of replacing them.
        #[arg(long)]
        check: bool,
        /// Replace the sessions and manifest already in the folder.
        #[arg(long, conflicts_with = "check")]
        force: bool,
    },
    /// Check the sessions against the manifest: sha256 of every file, and (unless
    /// --no-replay) that replaying each gives the manifest's figures exactly.
    Check {
        /// The datasets folder.
        #[arg(long, default_value = "datasets", value_name = "DIR")]
        dir: PathBuf,
        /// Only the checksums.
        #[arg(long)]
        no_replay: bool,
    },
}

/// Move every file under `from` to the same place under `to` (folders created).
fn move_into(from: &std::path::Path, to: &std::path::Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for e in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let path = e?.path();
        let Some(name) = path.file_name() else {
            continue;
        };
        let target = to.join(name);
        if path.is_dir() {
            move_into(&path, &target)?;
        } else {
            std::fs::rename(&path, &target)
                .with_context(|| format!("moving {} to {}", path.display(), target.display()))?;
        }
    }
    Ok(())
}

fn spinner() -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new_spinner();
    bar.set_style(
        indicatif::ProgressStyle::with_template("{spinner} {elapsed} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
    );
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    bar
}

pub fn run(cmd: DatasetsCmd) -> anyhow::Result<ExitCode> {
    match cmd.action {
        Action::Regenerate { dir, check, force } => {
            let before = if check {
                Some(Manifest::load(&dir)?)
            } else {
                crate::files::output_folder(&dir, "--dir")?;
                crate::files::check_outputs(&[dir.join(flexlab_datasets::MANIFEST)], force)?;
                None
            };
            let work = crate::files::temporary(&dir);
            let _ = std::fs::remove_dir_all(&work);
            crate::interrupt::register(&work);
            let bar = spinner();
            let t0 = std::time::Instant::now();
            let built = regenerate_all(&work, &mut |s| bar.set_message(s.to_string()))
                .with_context(|| format!("regenerating {}", dir.display()));
            bar.finish_and_clear();
            let placed = match (&built, check) {
                (Ok(_), false) => move_into(&work, &dir),
                _ => Ok(()),
            };
            let _ = std::fs::remove_dir_all(&work);
            crate::interrupt::unregister(&work);
            let m = built?;
            placed?;
            let n: usize = m.rigs.iter().map(|r| r.files.len()).sum();
            if check {
                println!(
                    "regenerated {n} sessions ({:.1} MB) in {:.1} s",
                    m.total_bytes() as f64 / 1e6,
                    t0.elapsed().as_secs_f64()
                );
            } else {
                println!(
                    "wrote {n} sessions ({:.1} MB) and {} in {:.1} s",
                    m.total_bytes() as f64 / 1e6,
                    dir.join(flexlab_datasets::MANIFEST).display(),
                    t0.elapsed().as_secs_f64()
                );
            }
            if let Some(before) = before {
                if before != m {
                    let old = flexlab_datasets::by_file(&before);
                    for f in m.rigs.iter().flat_map(|r| &r.files) {
                        match old.get(f.file.as_str()) {
                            Some(o) if *o == f => {}
                            Some(o) if o.sha256 != f.sha256 => {
                                eprintln!(
                                    "differs: {} (sha256 {} → {})",
                                    f.file, o.sha256, f.sha256
                                )
                            }
                            Some(_) => eprintln!("differs: {} (figures)", f.file),
                            None => eprintln!("new: {}", f.file),
                        }
                    }
                    eprintln!("the regenerated datasets differ from the manifest");
                    return Ok(ExitCode::from(1));
                }
                println!("identical to the previous manifest, bit for bit");
            }
            Ok(ExitCode::SUCCESS)
        }
        Action::Check { dir, no_replay } => {
            let m = Manifest::load(&dir)?;
            let bar = spinner();
            let bad = check(&dir, &m, !no_replay, &mut |s| {
                bar.set_message(s.to_string())
            })?;
            bar.finish_and_clear();
            for b in &bad {
                eprintln!("{}: {}", b.file, b.what);
            }
            let n: usize = m.rigs.iter().map(|r| r.files.len()).sum();
            if bad.is_empty() {
                println!(
                    "{n} sessions match {} ({})",
                    dir.join(flexlab_datasets::MANIFEST).display(),
                    if no_replay {
                        "sha256"
                    } else {
                        "sha256 and replay figures"
                    }
                );
                Ok(ExitCode::SUCCESS)
            } else {
                Ok(ExitCode::from(1))
            }
        }
    }
}
