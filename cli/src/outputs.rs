//! The replay outputs of `flexlab-replay` (`flexlab_replay::outputs`) wired to this
//! process's signal handling: a SIGINT/SIGTERM stops a replay, its partial outputs removed,
//! as an interrupted [`crate::exit::Exit`] (exit 130).

use std::path::Path;

use flexlab_replay::engine::ReplayedSample;
use flexlab_replay::outputs::{self, Interrupted, Interrupts};
use flexlab_replay::session::{ReplayOptions, ReplayReport};

pub use flexlab_replay::outputs::{existing_outputs, expected_samples, Formats, FINISH_STEPS};

/// This process's SIGINT/SIGTERM ([`crate::interrupt`]).
struct Signals;

impl Interrupts for Signals {
    fn requested(&self) -> bool {
        crate::interrupt::requested()
    }
    fn register(&self, path: &Path) {
        crate::interrupt::register(path);
    }
    fn unregister(&self, path: &Path) {
        crate::interrupt::unregister(path);
    }
}

/// An interrupted replay as the command's interrupted exit.
fn exit(e: anyhow::Error) -> anyhow::Error {
    match e.downcast::<Interrupted>() {
        Ok(i) => crate::exit::interrupted(i.0),
        Err(e) => e,
    }
}

/// [`outputs::replay_with_samples`] under this process's signals.
pub fn replay_with_samples(
    file: &Path,
    opts: &ReplayOptions,
    out: Option<(&Path, &str)>,
    formats: Formats,
    on_sample: &mut dyn FnMut(&ReplayedSample<'_>),
    on_stage: &mut dyn FnMut(&str),
) -> anyhow::Result<ReplayReport> {
    outputs::replay_with_samples(file, opts, out, formats, &Signals, on_sample, on_stage)
        .map_err(exit)
}
