//! The demo's report lives in `flexlab_report`; what other commands print with its number
//! format is re-exported here.

/// A figure's value: integers (counts) without decimals, else 4 decimals or scientific.
pub use flexlab_report::text::fmt;
