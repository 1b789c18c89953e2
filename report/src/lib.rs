//! `flexlab-report`: the demo and its report, as a library the `flexlab` command calls.
//!
//! - [`demo`]: what `flexlab demo` runs — the identification experiments over loopback
//!   zenoh, identification from their logs, observer validation by replay, sensorless LQR
//!   and PID online, bit-exact verification — and the [`DemoReport`] it returns;
//! - [`figures`]: the report's plots, drawn from what those steps returned;
//! - [`page`]: the report's pages (`report.json`, `report.md`, `report.html`) and the
//!   summary the command prints; [`content`] is what they hold, [`tables`] their tables;
//! - [`sim_table`]: the terminal tables of `flexlab sim` and `flexlab design`;
//! - [`identify`]: the observer-noise tuning that follows identification;
//! - [`inspect`]: what a session file holds (`flexlab inspect`);
//! - [`runs`]: the tables and end-of-run reports of the other commands (`compare`,
//!   `replay`, `rig`, `bridge udp`, `record`, `control`, `experiment`).
//!
//! Errors are [`Error`]; logs go through `tracing`.

pub mod content;
pub mod demo;
pub mod error;
pub mod figures;
pub mod identify;
pub mod inspect;
pub mod page;
pub mod rigid_table;
pub mod runs;
pub mod sim_table;
pub mod tables;
pub mod text;

pub use content::{DemoReport, Figure, Section};
pub use demo::{run_demo, Demo, DemoOptions, Progress, Replayer};
pub use error::{Error, Result};
