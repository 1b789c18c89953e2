//! `flexlab completions SHELL` and `flexlab man`: shell completions and man pages generated
//! from the command's own clap definition, so they never disagree with `--help`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, CommandFactory};

/// Print a completion script for SHELL on stdout.
///
/// e.g. `flexlab completions bash > ~/.local/share/bash-completion/completions/flexlab`,
/// `flexlab completions zsh > ~/.zfunc/_flexlab`,
/// `flexlab completions fish > ~/.config/fish/completions/flexlab.fish`.
#[derive(Debug, Args)]
pub struct CompletionsCmd {
    /// The shell.
    #[arg(value_enum)]
    shell: clap_complete::Shell,
}

/// Write the man pages: `flexlab.1` and one per subcommand (`flexlab-replay.1`, …).
///
/// e.g. `flexlab man --out ~/.local/share/man/man1`, then `man flexlab-replay`.
#[derive(Debug, Args)]
pub struct ManCmd {
    /// The folder to write them into (it must exist); without it, `flexlab.1` is printed on
    /// stdout.
    #[arg(long, short = 'o', value_name = "DIR")]
    out: Option<PathBuf>,
    #[command(flatten)]
    force: crate::args::Force,
}

pub fn completions(cmd: CompletionsCmd) -> anyhow::Result<ExitCode> {
    let mut c = crate::Cli::command();
    let mut out = std::io::stdout().lock();
    clap_complete::generate(cmd.shell, &mut c, "flexlab", &mut out);
    Ok(ExitCode::SUCCESS)
}

/// `cmd` and its subcommands, each with its man page name (`flexlab-experiment-regulate`).
fn pages(cmd: &clap::Command, name: String, out: &mut Vec<(String, clap::Command)>) {
    let page = cmd.clone().display_name(name.clone());
    out.push((name.clone(), page));
    for sub in cmd.get_subcommands().filter(|s| s.get_name() != "help") {
        pages(sub, format!("{name}-{}", sub.get_name()), out);
    }
}

fn render(cmd: clap::Command) -> anyhow::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    clap_mangen::Man::new(cmd)
        .render(&mut bytes)
        .context("rendering the man page")?;
    Ok(bytes)
}

pub fn man(cmd: ManCmd) -> anyhow::Result<ExitCode> {
    let mut root = crate::Cli::command();
    root.build();
    let Some(dir) = cmd.out else {
        use std::io::Write;
        std::io::stdout()
            .lock()
            .write_all(&render(root)?)
            .context("writing the man page")?;
        return Ok(ExitCode::SUCCESS);
    };
    if !dir.is_dir() {
        anyhow::bail!("--out {}: the folder does not exist", dir.display());
    }
    let mut all = Vec::new();
    pages(&root, "flexlab".into(), &mut all);
    let files: Vec<PathBuf> = all.iter().map(|(n, _)| page_path(&dir, n)).collect();
    crate::files::check_outputs(&files, cmd.force.force)?;
    for ((_, page), path) in all.into_iter().zip(&files) {
        crate::files::write_whole(path, &render(page)?)?;
    }
    println!("wrote {} man pages into {}", files.len(), dir.display());
    Ok(ExitCode::SUCCESS)
}

fn page_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.1"))
}
