//! Pipeline parameters given to a replay (`flexlab replay --params`, the Python package's
//! `replay(params=…)`): read, checked, and checked against the rig the sessions carry
//! before anything is replayed.

use std::path::{Path, PathBuf};

use anyhow::Context;
use flexlab_model::RigConfig;
use flexlab_pipeline::PipelineParams;
use flexlab_recorder::{metadata, SessionReader};

/// Read and check a `params.toml` from `flexlab identify` (unknown keys and values out of
/// range refused, `flexlab_pipeline::params`): done before anything waits for a rig.
pub fn load_params(path: &Path) -> anyhow::Result<PipelineParams> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading parameters {}", path.display()))?;
    let params = PipelineParams::from_toml(&text, &path.display().to_string())?;
    Ok(params)
}

/// How many messages [`session_rig`] reads at most looking for the rig configuration.
const RIG_SEARCH_MESSAGES: usize = 200_000;

/// The rig configuration a session file carries (its last `flexlab.rig` metadata record
/// among the first [`RIG_SEARCH_MESSAGES`] messages), if any and valid: what parameters are
/// checked against before any replay starts. A file that cannot be read or carries no
/// configuration is left to the replay itself to report.
pub fn session_rig(path: &Path) -> Option<RigConfig> {
    let mut reader = SessionReader::open(path).ok()?;
    let mut text: Option<String> = None;
    for _ in 0..RIG_SEARCH_MESSAGES {
        let more = matches!(reader.next_view(), Some(Ok(_)));
        text = reader
            .metadata()
            .iter()
            .rev()
            .find(|m| m.name == metadata::RIG)
            .and_then(|m| m.metadata.get("toml").cloned());
        if text.is_some() || !more {
            break;
        }
    }
    RigConfig::from_toml(&text?, &path.display().to_string()).ok()
}

/// Refuse parameters `p` (read from `path`) for another rig than any of the sessions
/// `files` carry, before anything is replayed.
pub fn check_params_rig(p: &PipelineParams, path: &Path, files: &[PathBuf]) -> anyhow::Result<()> {
    for f in files {
        if let Some(cfg) = session_rig(f) {
            p.check_rig(
                &path.display().to_string(),
                &cfg,
                &format!("the rig of session {}", f.display()),
            )?;
        }
    }
    Ok(())
}
