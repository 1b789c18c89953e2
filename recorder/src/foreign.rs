//! Channels of a session file that are not flexlab's (another schema or encoding, no schema,
//! a key outside `flexlab/<rig-id>/…`): what the reader lists and skips, and what the writer
//! copies whole when a tool keeps them (`recover`, an importer).

use std::collections::BTreeMap;

/// A channel of the file that is not flexlab's (module docs): listed, its messages counted
/// and skipped.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ForeignChannel {
    /// MCAP channel id.
    pub id: u16,
    /// The channel's topic (key).
    pub topic: String,
    /// MCAP schema id (0: the channel has no schema).
    pub schema_id: u16,
    /// Schema name (empty without a schema).
    pub schema: String,
    /// Schema encoding (`ros2msg`, `jsonschema`, …; empty without a schema).
    pub schema_encoding: String,
    /// Message encoding (`cdr`, `json`, …).
    pub message_encoding: String,
    /// Channel metadata.
    pub metadata: BTreeMap<String, String>,
    /// Why flexlab does not read it.
    pub why: String,
    /// Messages on it read so far.
    pub messages: u64,
    /// The schema's bytes (empty without a schema), so that a copy can keep the channel.
    #[serde(skip)]
    pub schema_data: Vec<u8>,
}
