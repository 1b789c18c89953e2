//! ROS 2 bags for the importer's fuzz body and tests: rosbag2-style MCAP (profile `ros2`,
//! `ros2msg` schemas, little-endian CDR payloads) with **uncompressed chunks and no CRCs**,
//! so a changed byte reaches the record lengths and the CDR decoder instead of being caught
//! by a checksum (docs/import.md, "What holds on hostile input").

use std::collections::BTreeMap;
use std::io::Cursor;

use flexlab_import::ros2::msgdef::known;
use re_cdr::{CdrWriter, LittleEndian};

/// The stamp of the first sample (ns).
pub const T0_NS: u64 = 1_767_225_600_000_000_000;

/// The rig period the bag is stamped on (the `lab` preset's, 1 ms).
pub const PERIOD_NS: u64 = 1_000_000;

fn cdr(f: impl FnOnce(&mut CdrWriter<'_, LittleEndian>)) -> Vec<u8> {
    let mut body = Vec::new();
    f(&mut CdrWriter::<LittleEndian>::new(&mut body));
    let mut p = vec![0u8, 1, 0, 0];
    p.extend_from_slice(&body);
    p
}

/// A bag of `samples` samples at 1 kHz: `/joint_states` (`sensor_msgs/JointState`, joints
/// `mover` and `tip`, its header stamped), `/motor/command` (`std_msgs/Float64`), in
/// chunks of about `chunk_bytes` bytes, with message indexes and a summary as the mcap
/// writer makes them.
pub fn bag(samples: u64, chunk_bytes: u64) -> Vec<u8> {
    let opts = mcap::WriteOptions::new()
        .profile("ros2")
        .library("flexlab-tests ros2_bag (rosbag2-like)")
        .compression(None)
        .calculate_chunk_crcs(false)
        .calculate_data_section_crc(false)
        .calculate_summary_section_crc(false)
        .chunk_size(Some(chunk_bytes));
    let mut w = opts.create(Cursor::new(Vec::new())).expect("writer");
    let js = w
        .add_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            known::joint_state().as_bytes(),
        )
        .expect("schema");
    let f64s = w
        .add_schema(
            "std_msgs/msg/Float64",
            "ros2msg",
            known::float64().as_bytes(),
        )
        .expect("schema");
    let md = BTreeMap::new();
    let c_js = w
        .add_channel(js, "/joint_states", "cdr", &md)
        .expect("channel");
    let c_cmd = w
        .add_channel(f64s, "/motor/command", "cdr", &md)
        .expect("channel");
    for k in 0..samples {
        let t = T0_NS + k * PERIOD_NS;
        let x = (k as f64 * 0.01).sin() * 1e-3;
        let head = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: k as u32,
            log_time: t,
            publish_time: t,
        };
        let p = cdr(|w| {
            w.write_i32((t / 1_000_000_000) as i32);
            w.write_u32((t % 1_000_000_000) as u32);
            w.write_string("rig");
            w.write_sequence_length(2);
            w.write_string("mover");
            w.write_string("tip");
            for v in [[x, 2.0 * x], [-x, 0.0], [0.1 + x, 0.0]] {
                w.write_sequence_length(2);
                for y in v {
                    w.write_f64(y);
                }
            }
        });
        w.write_to_known_channel(&head(c_js), &p).expect("message");
        let p = cdr(|w| w.write_f64(0.1));
        w.write_to_known_channel(&head(c_cmd), &p).expect("message");
    }
    w.finish().expect("finish");
    w.into_inner().into_inner()
}

/// The mapping that reads [`bag`]: current, position, velocity from the JointState
/// (header stamps), the command from `/motor/command`; `policy` is the timing policy
/// (`resample` resamples linearly).
pub fn mapping(policy: &str) -> String {
    let method = if policy == "resample" {
        "method = \"linear\""
    } else {
        ""
    };
    format!(
        r#"
[source]
format = "ros2"
[time]
stamp = "header"
topic = "/joint_states"
[timing]
policy = "{policy}"
{method}
[experiment]
kind = "regulate"
[signals.current]
topic = "/joint_states"
field = "effort"
joint = "mover"
[signals.position]
topic = "/joint_states"
field = "position[0]"
[signals.velocity]
topic = "/joint_states"
field = "velocity"
joint = "mover"
[signals.command]
topic = "/motor/command"
field = "data"
"#
    )
}

/// Byte offsets of the length fields (8 bytes, little-endian) of the message records
/// inside the chunks of an MCAP file with uncompressed chunks, found by walking its
/// records (the file is trusted: one this module wrote).
pub fn message_length_fields(file: &[u8]) -> Vec<usize> {
    let u64_at = |at: usize| -> Option<u64> {
        Some(u64::from_le_bytes(file.get(at..at + 8)?.try_into().ok()?))
    };
    let mut out = Vec::new();
    let mut pos = 8;
    while let (Some(&opcode), Some(len)) = (file.get(pos), u64_at(pos + 1)) {
        let body = pos + 9;
        if opcode == 0x06 {
            // Chunk: start, end, uncompressed size, CRC, compression, records.
            let Some(clen) = file.get(body + 28..body + 32) else {
                break;
            };
            let clen = u32::from_le_bytes(clen.try_into().unwrap_or_default()) as usize;
            let records_len = u64_at(body + 32 + clen).unwrap_or(0) as usize;
            let start = body + 32 + clen + 8;
            let mut r = start;
            while r + 9 <= start + records_len {
                let rlen = u64_at(r + 1).unwrap_or(u64::MAX) as usize;
                if file[r] == 0x05 {
                    out.push(r + 1);
                }
                r = r.saturating_add(9).saturating_add(rlen);
            }
        }
        pos = body.saturating_add(len as usize);
    }
    out
}
