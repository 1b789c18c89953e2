//! The names of the `flexlab.*` metadata records a session holds: the writer writes them,
//! the reader and `recover` look them up.

/// The rig configuration: `toml` (exact text), `rig_id`, `revision`.
pub const RIG: &str = "flexlab.rig";
/// The recorder: `version`, `host`, `start_time_ns`, chunking options, extras.
pub const RECORDER: &str = "flexlab.recorder";
/// At close: one entry per channel key, the channel's `ChannelGaps` as JSON.
pub const GAPS: &str = "flexlab.gaps";
/// At close: counts, chunks, time bounds (`channels` holds per-channel counts as JSON).
pub const SUMMARY: &str = "flexlab.summary";
/// Written by `recover`: where the source stopped being readable and why.
pub const RECOVERY: &str = "flexlab.recovery";
/// At close, when the recorder kept messages off the sample channels: one entry per
/// `<key> <reason>` with its count, and up to [`crate::writer::QUARANTINE_EXAMPLES`] examples
/// (`example.<n>`: key, reason, log time and the first bytes of the payload in hex).
pub const QUARANTINE: &str = "flexlab.quarantine";
