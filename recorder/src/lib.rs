//! flexlab's log layer: sessions as MCAP files that standard tools read.
//!
//! * [`GapTracker`]: per-channel sample-index accounting (missing ranges, duplicates,
//!   out-of-order arrivals, rig restarts), a sans-io state machine.
//! * [`SessionWriter`]: one channel per `flexlab/<rig-id>/<topic>` key, protobuf with the
//!   schema embedded, zstd chunks bounded by size and by log time, CRCs, indexes and summary,
//!   `flexlab.*` metadata records. The payload is written as received (never decoded).
//! * [`SessionReader`] / [`read_session`]: a front-to-back reader that needs no summary and
//!   names file, channel, message and byte offset in its errors; it lends each message
//!   ([`MessageView`], no copy) or yields it owned ([`RecordedMessage`]).
//! * [`recover`]: rebuild a complete file from a killed recorder's file.
//!
//! The core does no clock reading: receive times and start times are passed in. The zenoh
//! side (subscribing, the CLI) lives elsewhere and feeds [`SessionWriter::write`].

pub mod foreign;
pub mod gaps;
mod lengths;
pub mod metadata;
pub mod reader;
pub mod recover;
pub mod synthetic;
pub mod writer;

pub use foreign::ForeignChannel;
pub use gaps::{ChannelGaps, GapTracker, IndexRange, Observation, SegmentGaps};
pub use reader::{
    read_session, AnyMessage, ChannelInfo, ForeignView, Location, MessageView, ReadError,
    RecordedMessage, Session, SessionReader,
};
pub use recover::{recover, RecoverError, RecoveredChannel, RecoveryReport};
pub use writer::{
    ChannelSummary, Compression, SessionInfo, SessionSummary, SessionWriter, WriteError,
    WriterOptions, DEFAULT_ZSTD_LEVEL, RECORDER_VERSION,
};

pub use flexlab_schemas::Topic;
