//! Errors of the nodes.

use std::path::PathBuf;

/// What went wrong in a node (zenoh, the log, or its input).
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// A zenoh call failed (`zenoh::Error` is a boxed error without `std::error::Error`,
    /// so its text is kept).
    #[error("zenoh: {context}: {message}")]
    Zenoh { context: String, message: String },
    /// A zenoh configuration file could not be read or parsed.
    #[error("zenoh configuration {}: {message}", path.display())]
    ConfigFile { path: PathBuf, message: String },
    /// An endpoint or configuration value was refused.
    #[error("zenoh configuration `{key}` = {value}: {message}")]
    Endpoint {
        key: String,
        value: String,
        message: String,
    },
    /// The rig could not be built from its configuration.
    #[error("rig: {0}")]
    Rig(#[from] flexlab_rig::RigError),
    /// No subscriber appeared before the timeout.
    #[error("no subscriber matched {key} within {seconds:.1} s")]
    NoSubscriber { key: String, seconds: f64 },
    /// A message could not be decoded.
    #[error("decoding a message on {key}: {message}")]
    Decode { key: String, message: String },
    /// The log layer failed (writing the session file).
    #[error("writing the session: {0}")]
    Log(String),
    /// An invalid option.
    #[error("{0}")]
    Invalid(String),
}

impl NodeError {
    /// Wrap a zenoh error with what was being done.
    pub fn zenoh(context: impl Into<String>, e: zenoh::Error) -> Self {
        Self::Zenoh {
            context: context.into(),
            message: e.to_string(),
        }
    }
}
