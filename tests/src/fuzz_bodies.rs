//! What each fuzz target does with its input. Each returns what it saw, so a test can check
//! more than "no panic".

use std::io::Cursor;
use std::path::Path;
use std::sync::OnceLock;

use flexlab_import::mapping::{ExperimentSpec, Mapping};
use flexlab_import::{import, ImportError, ImportOptions, ImportReport, Rig};

use flexlab_model::RigConfig;
use flexlab_pipeline::{Design, LawKind, PipelineParams};
use flexlab_recorder::{Compression, ReadError, SessionInfo, SessionReader, SessionWriter, Topic};
use flexlab_replay::frames::{Event, FrameAssembler, RecordRef, Signal};
use flexlab_replay::session::{replay_session, ReplayError, ReplayOptions, ReplayReport};
use flexlab_schemas::{
    ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent, SessionEvent,
};
use prost::Message;

/// The name the fuzzed sources go by in errors.
pub const NAME: &str = "fuzz";

/// `reader`: any bytes through the session reader, up to 100 000 messages. Returns the
/// messages read and the error that ended the reading, if any.
pub fn read_any(data: &[u8]) -> (u64, Option<ReadError>) {
    let reader = SessionReader::new(Cursor::new(data), NAME).skip_damaged_chunks(true);
    let mut n = 0;
    for m in reader.take(100_000) {
        match m {
            Ok(_) => n += 1,
            Err(e) => return (n, Some(e)),
        }
    }
    (n, None)
}

/// `frames`: any record sequence through frame reassembly (4 bytes a record: index, value,
/// signal kind). Returns the frames released, in order; panics if one is out of order.
pub fn assemble_any(data: &[u8]) -> Vec<u64> {
    let mut a = FrameAssembler::new(8);
    let mut out: Vec<u64> = Vec::new();
    let take = |a: &mut FrameAssembler, out: &mut Vec<u64>| {
        while let Some(e) = a.pop() {
            if let Event::Frame(f) = e {
                assert!(
                    out.last().is_none_or(|&l| f.index > l),
                    "frames out of order"
                );
                out.push(f.index);
            }
        }
    };
    for (n, c) in data.chunks_exact(4).enumerate() {
        let index = u64::from(u16::from_le_bytes([c[0], c[1]]));
        let value = f64::from(c[2] as i8) / 7.0;
        let aux = vec![value; usize::from(c[3] % 5)];
        let signal = match c[3] % 3 {
            0 => Signal::Current(value),
            1 => Signal::Encoder {
                position: value,
                velocity: -value,
            },
            _ => Signal::Aux(&aux),
        };
        let at = RecordRef {
            channel: NAME.into(),
            record: n as u64,
        };
        a.push(index, index * 1000, signal, at);
        take(&mut a, &mut out);
    }
    a.finish();
    take(&mut a, &mut out);
    out
}

/// The `lab` design's coefficients as logged (designed once: a design is a Riccati solve).
fn coefficients() -> &'static str {
    static JSON: OnceLock<String> = OnceLock::new();
    JSON.get_or_init(|| {
        let cfg = RigConfig::lab();
        let design = Design::new(PipelineParams::from_truth(&cfg)).expect("lab design");
        let pipe = design
            .pipeline(LawKind::Lqr, cfg.target)
            .expect("lab pipeline");
        serde_json::to_string(&pipe.coefficients()).expect("coefficients JSON")
    })
}

/// A well-formed session of the `lab` rig whose records come from `records` (11 bytes a
/// record: channel, index step, value bits, extra), with the logged coefficients when
/// `flags & 1`. Written to memory, uncompressed.
pub fn fuzzed_session(flags: u8, records: &[u8]) -> Vec<u8> {
    let mut info = SessionInfo::new(NAME, 0);
    info.rig_id = Some("f".into());
    info.rig_config_toml = Some(RigConfig::lab().to_toml());
    info.options.compression = Compression::None;
    let mut w = SessionWriter::new(Cursor::new(Vec::new()), NAME, info).expect("writer");
    if flags & 1 != 0 {
        let md = [("coefficients".to_string(), coefficients().to_string())].into();
        w.write_raw_metadata("flexlab.pipeline", md)
            .expect("metadata");
    }
    let mut index = 0u64;
    let mut buf = Vec::new();
    for r in records.chunks_exact(11) {
        index = index.wrapping_add_signed(i64::from(r[1] as i8));
        let v = f64::from_le_bytes([r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9]]);
        let extra = r[10];
        // Mostly on the sample grid; now and then a time of its own.
        let time = if extra & 0x80 == 0 {
            index.wrapping_mul(1_000_000)
        } else {
            v.to_bits()
        };
        buf.clear();
        let topic = match r[0] % 6 {
            0 => MotorCurrent::new(index, time, v)
                .encode(&mut buf)
                .map(|_| Topic::ActuatorCurrent),
            1 => ActuatorEncoder::new(index, time, v, f64::from(extra) - 64.0)
                .encode(&mut buf)
                .map(|_| Topic::ActuatorEncoder),
            2 => AuxEncoders::new(index, time, vec![v; usize::from(extra % 5)])
                .encode(&mut buf)
                .map(|_| Topic::AuxEncoders),
            3 => CurrentCommand::new(index, time, v, extra & 1 == 1)
                .encode(&mut buf)
                .map(|_| Topic::CommandCurrent),
            4 => {
                let state = vec![v; usize::from(extra % 10)];
                let mut e = ControllerEstimate::new(index, time, v, -v, state, v, "lqr");
                if extra & 0x40 != 0 {
                    e = e.with_target(v);
                }
                e.encode(&mut buf).map(|_| Topic::ControllerEstimate)
            }
            _ => {
                let (kind, detail) = match extra % 3 {
                    0 => ("target", format!("target={v}")),
                    1 => (
                        "start",
                        format!(
                            "rig=lab {} calibration_mass=0",
                            SessionEvent::chain_word(false)
                        ),
                    ),
                    _ => ("stop", format!("reason={v}")),
                };
                SessionEvent::new(index, time, kind, detail)
                    .encode(&mut buf)
                    .map(|_| Topic::Events)
            }
        };
        let Ok(topic) = topic else { continue };
        if w.write(topic, "f", time, time, index, &buf).is_err() {
            break;
        }
    }
    let (_, out) = w.finish_into_inner().expect("finish");
    out.into_inner()
}

/// `replay`: the session [`fuzzed_session`] makes of `data` (first byte: flags, also the
/// convergence time and the reassembly window), replayed whole.
pub fn replay_fuzzed(data: &[u8]) -> Option<Result<ReplayReport, ReplayError>> {
    let (&flags, records) = data.split_first()?;
    let bytes = fuzzed_session(flags, records);
    let opts = ReplayOptions {
        convergence_time: f64::from(flags >> 4) * 0.001,
        window: u64::from((flags >> 1) & 7) * 9,
        ..ReplayOptions::default()
    };
    let reader = SessionReader::new(Cursor::new(bytes), NAME);
    Some(replay_session(reader, &opts, |_| {}))
}

/// The mappings [`import_bag`] uses, parsed once: `keep`, `reject`, `resample`.
fn bag_mappings() -> &'static [Mapping; 3] {
    static M: OnceLock<[Mapping; 3]> = OnceLock::new();
    M.get_or_init(|| {
        ["keep", "reject", "resample"].map(|p| {
            Mapping::parse(&crate::ros2_bag::mapping(p), "fuzz-mapping.toml").expect("mapping")
        })
    })
}

/// `import`: any bytes as a ROS 2 bag through [`flexlab_import::import`], the call
/// `flexlab import` makes (the `lab` rig, the mapping of [`crate::ros2_bag::mapping`] with
/// the timing policy the input's length picks, so all three run), from
/// `dir/fuzz-bag.mcap` into a temporary output as the CLI names it. Panics if an error does
/// not name the input or leaves the output behind: what the command guarantees
/// (docs/import.md, "What holds on hostile input").
pub fn import_bag(data: &[u8], dir: &Path) -> Result<ImportReport, ImportError> {
    static RIG: OnceLock<Rig> = OnceLock::new();
    let rig = RIG.get_or_init(|| Rig::preset("lab").expect("lab rig"));
    let input = dir.join("fuzz-bag.mcap");
    let output = dir.join(".fuzz-out.mcap.partial-0");
    std::fs::write(&input, data).expect("writing the input");
    let _ = std::fs::remove_file(&output);
    let opts = ImportOptions {
        rig: rig.clone(),
        rig_id: None,
        experiment: ExperimentSpec::default(),
    };
    let mapping = &bag_mappings()[data.len() % 3];
    let r = import(&input, mapping, &opts, &output);
    match &r {
        Ok(report) => {
            assert!(output.is_file(), "an import that succeeded wrote nothing");
            assert!(report.timing.samples > 0, "{report:?}");
        }
        Err(e) => {
            assert!(!output.exists(), "a failed import left its output: {e}");
            let name = input.display().to_string();
            assert!(
                matches!(e, ImportError::Write(_)) || e.to_string().contains(&name),
                "the error does not name {name}: {e}"
            );
        }
    }
    let _ = std::fs::remove_file(&output);
    r
}
