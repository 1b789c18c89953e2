//! The crate's one error type: what the demo or the report was doing, and why it failed.

/// A cause from another crate (zenoh, the recorder, the estimators, …), boxed.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Why the demo or its report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A step failed: what it was doing (naming its file or experiment), and the cause.
    #[error("{what}")]
    Step {
        what: String,
        #[source]
        source: BoxError,
    },
    /// A step failed; its cause names what it was doing.
    #[error(transparent)]
    Other(BoxError),
    /// The demo's own runs do not hold what the method needs (a rig that waited in vain
    /// for commands, samples logged without their auxiliary encoders, a validation log
    /// among the identification ones).
    #[error("{0}")]
    Run(String),
}

/// A crate `Result`.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Name what a failing step was doing, as `anyhow::Context` does.
pub trait Context<T> {
    /// The error, wrapped with `what`.
    fn context(self, what: impl FnOnce() -> String) -> Result<T>;
}

impl<T, E: Into<BoxError>> Context<T> for std::result::Result<T, E> {
    fn context(self, what: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| Error::Step {
            what: what(),
            source: e.into(),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context(self, what: impl FnOnce() -> String) -> Result<T> {
        self.ok_or_else(|| Error::Run(what()))
    }
}

/// A cause without words of its own: its message is the error's.
pub fn other(e: impl Into<BoxError>) -> Error {
    Error::Other(e.into())
}
