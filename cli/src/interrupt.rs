//! SIGINT / SIGTERM for every command, installed once at start (`ctrlc`, which also
//! replaces a SIG_IGN the process inherited: a background job of a non-interactive shell,
//! `flexlab replay … &`, is interrupted like one in a terminal).
//!
//! A command that runs long calls [`cooperate`] and polls the flag it returns: it finishes
//! its safe stop (zero current, drain, closing or removing its outputs) and exits 130. Any
//! other command is ended by the first signal at once, with status 130, after the
//! temporary outputs [`register`]ed so far are removed. A second signal always ends the
//! process at once, the same way.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use crate::exit::Status;

struct State {
    flag: Arc<AtomicBool>,
    cooperating: AtomicBool,
    temporaries: Mutex<Vec<PathBuf>>,
}

static STATE: OnceLock<State> = OnceLock::new();

fn state() -> &'static State {
    STATE.get_or_init(|| State {
        flag: Arc::new(AtomicBool::new(false)),
        cooperating: AtomicBool::new(false),
        temporaries: Mutex::new(Vec::new()),
    })
}

/// Install the handler (once, at start). An error (another handler already there) is
/// returned for the caller to report.
pub fn install() -> anyhow::Result<()> {
    let s = state();
    ctrlc::set_handler(move || {
        let again = s.flag.swap(true, Ordering::SeqCst);
        if again || !s.cooperating.load(Ordering::SeqCst) {
            let removed = remove_temporaries();
            eprintln!(
                "interrupted{}",
                if removed.is_empty() {
                    String::new()
                } else {
                    format!(": removed the partial outputs {}", removed.join(", "))
                }
            );
            std::process::exit(i32::from(Status::Interrupted.code()));
        }
    })
    .map_err(|e| anyhow::anyhow!("installing the SIGINT/SIGTERM handler: {e}"))
}

/// The command polls the returned flag and stops on its own (it is not ended at once).
pub fn cooperate() -> Arc<AtomicBool> {
    let s = state();
    s.cooperating.store(true, Ordering::SeqCst);
    s.flag.clone()
}

/// Whether a signal came.
pub fn requested() -> bool {
    state().flag.load(Ordering::SeqCst)
}

/// A temporary output (file or folder) to remove if the process is ended by a signal.
pub fn register(path: &Path) {
    if let Ok(mut t) = state().temporaries.lock() {
        t.push(path.to_path_buf());
    }
}

/// `path` was renamed into place or removed: no longer a temporary.
pub fn unregister(path: &Path) {
    if let Ok(mut t) = state().temporaries.lock() {
        t.retain(|p| p != path);
    }
}

/// Remove every registered temporary; their names.
fn remove_temporaries() -> Vec<String> {
    let Ok(mut t) = state().temporaries.lock() else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for p in t.drain(..) {
        let gone = if p.is_dir() {
            std::fs::remove_dir_all(&p)
        } else {
            std::fs::remove_file(&p)
        };
        if gone.is_ok() {
            removed.push(p.display().to_string());
        }
    }
    removed
}
