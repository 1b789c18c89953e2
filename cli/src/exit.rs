//! The exit statuses of every `flexlab` command, one table for the whole CLI (the "Conventions"
//! section of docs/cli.md prints it).
//!
//! | status | meaning |
//! |---|---|
//! | 0 | ok |
//! | 1 | a check failed: a verification difference, a figure off its target, samples lost, a recorder that did not confirm, a lockstep timeout, a fault the run stopped on |
//! | 2 | bad input or usage: nothing was done (or what was started was removed) |
//! | 3 | the input was damaged or cut short and was used only in part (a torn file replayed up to where it stops, a rig that vanished or went silent mid-run) |
//! | 4 | `control` / `experiment` only: the estimator diverged (safe stop) |
//! | 130 | interrupted by SIGINT / SIGTERM, after the command's safe stop; no partial output left |
//!
//! A command returns `anyhow::Result<ExitCode>`: an `Err` is bad input (2) unless it is an
//! [`Exit`], which carries its own status and message.

use std::process::ExitCode;

/// One of the statuses of the table above.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Ok,
    CheckFailed,
    BadInput,
    Partial,
    Interrupted,
}

impl Status {
    /// The number the process exits with.
    pub const fn code(self) -> u8 {
        match self {
            Status::Ok => 0,
            Status::CheckFailed => 1,
            Status::BadInput => 2,
            Status::Partial => 3,
            Status::Interrupted => 130,
        }
    }
}

impl From<Status> for ExitCode {
    fn from(s: Status) -> Self {
        ExitCode::from(s.code())
    }
}

/// An error that ends the command with `status` (an error of any other type exits 2).
#[derive(Debug)]
pub struct Exit {
    pub status: Status,
    pub message: String,
}

impl std::fmt::Display for Exit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Exit {}

/// The command was interrupted; `message` says what was done about its outputs.
pub fn interrupted(message: impl Into<String>) -> anyhow::Error {
    Exit {
        status: Status::Interrupted,
        message: message.into(),
    }
    .into()
}

/// The status an error ends the command with: its [`Exit`] status, else bad input.
pub fn status_of(e: &anyhow::Error) -> Status {
    e.chain()
        .find_map(|c| c.downcast_ref::<Exit>())
        .map_or(Status::BadInput, |x| x.status)
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn an_exit_keeps_its_status_through_context_and_others_are_bad_input() {
        let e = Err::<(), _>(interrupted("stopped")).context("replaying a.mcap");
        assert_eq!(status_of(&e.unwrap_err()), Status::Interrupted);
        assert_eq!(
            status_of(&anyhow::anyhow!("no such file")),
            Status::BadInput
        );
        assert_eq!(Status::Interrupted.code(), 130);
        assert_eq!(Status::Partial.code(), 3);
    }
}
