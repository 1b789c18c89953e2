use super::*;
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::FileDescriptorSet;

/// Awkward doubles: every one must survive bit for bit.
const ODD: [f64; 8] = [
    -0.0,
    f64::MIN_POSITIVE / 3.0,
    f64::MAX,
    f64::INFINITY,
    f64::NEG_INFINITY,
    1e-300,
    -123.456_789_012_345_68,
    std::f64::consts::PI,
];

fn nan_payload() -> f64 {
    f64::from_bits(0x7ff8_dead_beef_0001)
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn round_trip<M: FlexlabMessage + std::fmt::Debug>(m: &M) -> M {
    let bytes = m.encode_to_vec();
    let back = M::decode(bytes.as_slice()).expect("decode");
    let stamp = peek_stamp(&bytes).expect("peek");
    assert_eq!(stamp.index, m.index());
    assert_eq!(stamp.time_ns, m.time_ns());
    back
}

#[test]
fn every_message_round_trips_bit_exactly() {
    for (i, &x) in ODD.iter().chain([nan_payload()].iter()).enumerate() {
        let index = u64::MAX - i as u64;
        let time_ns = 1_000_000 * i as u64;
        let m = MotorCurrent::new(index, time_ns, x);
        assert_eq!(round_trip(&m).current().to_bits(), x.to_bits());
        let m = ActuatorEncoder::new(index, time_ns, x, -x);
        let b = round_trip(&m);
        assert_eq!(
            bits(&[b.position(), b.velocity()]),
            bits(&[m.position(), m.velocity()])
        );
        let m = AuxEncoders {
            index,
            time_ns,
            positions: vec![x, 0.0, -x, nan_payload()],
        };
        assert_eq!(bits(&round_trip(&m).positions), bits(&m.positions));
        let m = CurrentCommand::new(index, time_ns, x, i % 2 == 0);
        let b = round_trip(&m);
        assert_eq!(b.current().to_bits(), x.to_bits());
        assert_eq!(b.saturated, m.saturated);
        let m =
            ControllerEstimate::new(index, time_ns, x, -x, ODD.to_vec(), x * 0.5, "lqr-schedulé");
        let b = round_trip(&m);
        assert_eq!(
            bits(&[b.disturbance(), b.reaction_force(), b.command()]),
            bits(&[m.disturbance(), m.reaction_force(), m.command()])
        );
        assert_eq!(bits(&b.state), bits(&m.state));
        assert_eq!(b.mode, m.mode);
        let m = SessionEvent::new(index, time_ns, "restart", format!("case {i}"));
        let b = round_trip(&m);
        assert_eq!((b.kind, b.detail), (m.kind, m.detail));
    }
    // Defaults (all fields omitted on the wire) round-trip too.
    assert_eq!(
        round_trip(&MotorCurrent::default()),
        MotorCurrent::default()
    );
    // -0.0 and +0.0 are both on the wire (explicit presence), and stay distinct.
    for z in [0.0, -0.0] {
        let b = round_trip(&ActuatorEncoder::new(1, 1, z, z));
        assert_eq!(b.position.map(f64::to_bits), Some(z.to_bits()));
    }
}

fn decoded_set() -> FileDescriptorSet {
    FileDescriptorSet::decode(file_descriptor_set()).expect("descriptor set decodes")
}

#[test]
fn descriptor_set_lists_every_message_with_the_right_field_types() {
    let set = decoded_set();
    assert_eq!(set.file.len(), 1);
    let file = &set.file[0];
    assert_eq!(file.name(), "flexlab.proto");
    assert_eq!(file.package(), "flexlab");
    assert_eq!(file.syntax(), "proto3");
    let names: Vec<String> = file
        .message_type
        .iter()
        .map(|m| format!("{}.{}", file.package(), m.name()))
        .collect();
    assert_eq!(names, SCHEMA_NAMES.to_vec());
    // (name, number, type, label, proto3 optional)
    type F = (&'static str, i32, Type, Label, bool);
    let expect: &[(&str, &[F])] = &[
        (
            "MotorCurrent",
            &[("current", 3, Type::Double, Label::Optional, true)],
        ),
        (
            "ActuatorEncoder",
            &[
                ("position", 3, Type::Double, Label::Optional, true),
                ("velocity", 4, Type::Double, Label::Optional, true),
            ],
        ),
        (
            "AuxEncoders",
            &[("positions", 3, Type::Double, Label::Repeated, false)],
        ),
        (
            "CurrentCommand",
            &[
                ("current", 3, Type::Double, Label::Optional, true),
                ("saturated", 4, Type::Bool, Label::Optional, false),
            ],
        ),
        (
            "ControllerEstimate",
            &[
                ("disturbance", 3, Type::Double, Label::Optional, true),
                ("reaction_force", 4, Type::Double, Label::Optional, true),
                ("state", 5, Type::Double, Label::Repeated, false),
                ("command", 6, Type::Double, Label::Optional, true),
                ("mode", 7, Type::String, Label::Optional, false),
                ("target", 8, Type::Double, Label::Optional, true),
            ],
        ),
        (
            "SessionEvent",
            &[
                ("kind", 3, Type::String, Label::Optional, false),
                ("detail", 4, Type::String, Label::Optional, false),
            ],
        ),
    ];
    for (msg, (name, fields)) in file.message_type.iter().zip(expect) {
        assert_eq!(msg.name(), *name);
        assert_eq!(msg.field.len(), fields.len() + 2, "{name}");
        for (f, (fname, num)) in msg.field.iter().zip([("index", 1), ("time_ns", 2)]) {
            assert_eq!(
                (f.name(), f.number(), f.r#type()),
                (fname, num, Type::Uint64)
            );
            assert_eq!(f.label(), Label::Optional);
        }
        for (f, (fname, num, ty, label, opt)) in msg.field[2..].iter().zip(fields.iter()) {
            assert_eq!(
                (
                    f.name(),
                    f.number(),
                    f.r#type(),
                    f.label(),
                    f.proto3_optional()
                ),
                (*fname, *num, *ty, *label, *opt),
                "{name}.{fname}"
            );
            if *opt {
                let oneof = &msg.oneof_decl[f.oneof_index() as usize];
                assert_eq!(oneof.name(), format!("_{fname}"));
            } else {
                assert_eq!(f.oneof_index, None);
            }
        }
    }
    assert_eq!(
        file.message_type[4].field[3].json_name(),
        "reactionForce",
        "protoc-style json_name"
    );
}

/// Tokens of a `.proto` text, comments dropped.
fn proto_tokens(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let mut word = String::new();
        for ch in code.chars() {
            if ch.is_alphanumeric() || ch == '_' || ch == '.' {
                word.push(ch);
            } else {
                if !word.is_empty() {
                    out.push(std::mem::take(&mut word));
                }
                if ch == '"' {
                    // keep quotes out: `syntax = "proto3"` → syntax = proto3
                } else if !ch.is_whitespace() {
                    out.push(ch.to_string());
                }
            }
        }
        if !word.is_empty() {
            out.push(word);
        }
    }
    out
}

/// The descriptor rendered as `.proto` tokens.
fn descriptor_tokens() -> Vec<String> {
    let file = &decoded_set().file[0];
    let mut t: Vec<String> = [
        "syntax",
        "=",
        file.syntax(),
        ";",
        "package",
        file.package(),
        ";",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for msg in &file.message_type {
        t.extend(["message".into(), msg.name().to_string(), "{".into()]);
        for f in &msg.field {
            if f.label() == Label::Repeated {
                t.push("repeated".into());
            }
            if f.proto3_optional() {
                t.push("optional".into());
            }
            let ty = match f.r#type() {
                Type::Double => "double",
                Type::Uint64 => "uint64",
                Type::Bool => "bool",
                Type::String => "string",
                other => panic!("unexpected type {other:?}"),
            };
            t.extend([
                ty.to_string(),
                f.name().to_string(),
                "=".into(),
                f.number().to_string(),
                ";".into(),
            ]);
        }
        t.push("}".into());
    }
    t
}

#[test]
fn descriptor_matches_the_proto_file_token_for_token() {
    assert_eq!(proto_tokens(PROTO_SOURCE), descriptor_tokens());
}

/// Walk an encoded message and check every field against the descriptor: the wire type
/// follows from the declared type (double → fixed64, uint64/bool → varint, string and packed
/// repeated double → length-delimited), and every declared field with a non-default value
/// is present. This ties the prost derives to the descriptor.
fn check_wire(schema: &str, bytes: &[u8], expected_fields: &[i32]) {
    let file = &decoded_set().file[0];
    let msg = file
        .message_type
        .iter()
        .find(|m| format!("flexlab.{}", m.name()) == schema)
        .expect("message in descriptor");
    let mut pos = 0;
    let mut seen = Vec::new();
    while pos < bytes.len() {
        let tag = read_varint(bytes, &mut pos).expect("tag");
        let (num, wt) = ((tag >> 3) as i32, tag & 7);
        let f = msg
            .field
            .iter()
            .find(|f| f.number() == num)
            .unwrap_or_else(|| panic!("{schema}: field {num} not in descriptor"));
        let want = match (f.r#type(), f.label()) {
            (Type::Double, Label::Repeated) => 2,
            (Type::Double, _) => 1,
            (Type::Uint64 | Type::Bool, _) => 0,
            (Type::String, _) => 2,
            (other, _) => panic!("{other:?}"),
        };
        assert_eq!(wt, want, "{schema}.{}: wire type", f.name());
        match wt {
            0 => {
                read_varint(bytes, &mut pos).expect("varint");
            }
            1 => pos += 8,
            _ => {
                let len = read_varint(bytes, &mut pos).expect("len") as usize;
                if f.r#type() == Type::Double {
                    assert_eq!(len % 8, 0, "packed doubles");
                }
                pos += len;
            }
        }
        seen.push(num);
    }
    assert_eq!(pos, bytes.len());
    assert_eq!(seen, expected_fields, "{schema}: fields present");
}

#[test]
fn prost_structs_encode_as_the_descriptor_declares() {
    let (index, time_ns) = (7, 7_000_000);
    check_wire(
        MOTOR_CURRENT,
        &MotorCurrent::new(index, time_ns, 0.0).encode_to_vec(),
        &[1, 2, 3],
    );
    check_wire(
        ACTUATOR_ENCODER,
        &ActuatorEncoder::new(index, time_ns, -0.0, 2.0).encode_to_vec(),
        &[1, 2, 3, 4],
    );
    check_wire(
        AUX_ENCODERS,
        &AuxEncoders {
            index,
            time_ns,
            positions: vec![1.0, 2.0, 3.0],
        }
        .encode_to_vec(),
        &[1, 2, 3],
    );
    check_wire(
        CURRENT_COMMAND,
        &CurrentCommand::new(index, time_ns, 1.0, true).encode_to_vec(),
        &[1, 2, 3, 4],
    );
    check_wire(
        CONTROLLER_ESTIMATE,
        &ControllerEstimate::new(index, time_ns, 0.0, 2.0, vec![1.0; 8], 3.0, "lqr")
            .encode_to_vec(),
        &[1, 2, 3, 4, 5, 6, 7],
    );
    check_wire(
        SESSION_EVENT,
        &SessionEvent {
            index,
            time_ns,
            kind: "k".into(),
            detail: "d".into(),
        }
        .encode_to_vec(),
        &[1, 2, 3, 4],
    );
}

#[test]
fn keys_round_trip_and_aux_is_outside_actuator() {
    for topic in Topic::ALL {
        let key = topic.key("lab1");
        assert_eq!(Topic::from_key(&key), Some(("lab1", topic)), "{key}");
        assert_eq!(topic.try_key("lab1").as_deref(), Ok(key.as_str()));
        if let Some(name) = topic.schema_name() {
            assert_eq!(Topic::from_schema_name(name), Some(topic));
        }
        let under_actuator = key.starts_with("flexlab/lab1/actuator/");
        assert_eq!(
            under_actuator,
            matches!(topic, Topic::ActuatorCurrent | Topic::ActuatorEncoder),
            "{key}"
        );
    }
    assert_eq!(Topic::AuxEncoders.key("lab1"), "flexlab/lab1/aux/encoders");
    assert_eq!(Topic::Config.schema_name(), None);
    assert_eq!(actuator_wildcard("lab1"), "flexlab/lab1/actuator/**");
    assert_eq!(rig_wildcard("lab1"), "flexlab/lab1/**");
    for bad in [
        "",
        "flexlab",
        "flexlab/lab1",
        "flexlab/lab1/actuator",
        "flexlab/lab1/actuator/voltage",
        "flexlab//actuator/current",
        "other/lab1/actuator/current",
        "flexlab/l*b/actuator/current",
        "flexlab/lab1/actuator/current/extra",
    ] {
        assert_eq!(Topic::from_key(bad), None, "{bad}");
    }
}

#[test]
fn rig_ids_are_validated() {
    assert!(validate_rig_id("lab1").is_ok());
    assert!(validate_rig_id("rig-2_b.x").is_ok());
    assert_eq!(validate_rig_id(""), Err(RigIdError::Empty));
    for bad in ["a/b", "a*", "$x", "x?", "#1", "a b", "tab\t"] {
        let err = validate_rig_id(bad).expect_err(bad);
        assert!(err.to_string().contains(bad.trim_end()), "{err}");
        assert!(Topic::ActuatorCurrent.try_key(bad).is_err());
    }
}

#[test]
fn peek_stamp_never_panics_on_garbage() {
    let good = ControllerEstimate {
        index: 123_456,
        time_ns: 123_456_000_000,
        state: vec![1.0; 8],
        mode: "lqr".into(),
        ..Default::default()
    }
    .encode_to_vec();
    assert_eq!(
        peek_stamp(&good),
        Ok(Stamp {
            index: 123_456,
            time_ns: 123_456_000_000,
            lead: 11,
        })
    );
    for cut in 0..good.len() {
        let _ = peek_stamp(&good[..cut]);
    }
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    for len in 0..512 {
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        let _ = peek_stamp(&bytes);
    }
    assert!(matches!(
        peek_stamp(&[0x0a, 0x01, 0x00]),
        Err(WireError::StampType { field: 1, .. })
    ));
    assert_eq!(peek_stamp(&[0x08]), Err(WireError::Truncated(1)));
    assert_eq!(peek_stamp(&[0xff; 11]), Err(WireError::VarintOverflow(0)));
    // Index 0 is not on the wire (proto3): the walk reads the whole payload for it.
    let first = ControllerEstimate {
        index: 0,
        time_ns: 7,
        state: vec![2.0; 3],
        ..Default::default()
    }
    .encode_to_vec();
    assert_eq!(
        peek_stamp(&first),
        Ok(Stamp {
            index: 0,
            time_ns: 7,
            lead: 2
        })
    );
    // What follows the leading stamp fields decodes to the rest of the message.
    let rest = ControllerEstimate::decode(&first[2..]).expect("rest");
    assert_eq!(rest.state, vec![2.0; 3]);
    assert_eq!((rest.index, rest.time_ns), (0, 0));
    // Once both are read the rest is not looked at (a damaged tail is the decoder's to
    // report); a repeated stamp field counts at its first occurrence.
    let mut tail = good.clone();
    tail.extend_from_slice(&[0xff; 11]);
    assert_eq!(peek_stamp(&tail).map(|s| s.index), Ok(123_456));
    let mut again = good.clone();
    again.extend_from_slice(&[0x08, 0x05]);
    assert_eq!(peek_stamp(&again).map(|s| s.index), Ok(123_456));
}

/// Fields 1 and 2 of any flexlab message.
#[derive(Clone, PartialEq, prost::Message)]
struct StampOnly {
    #[prost(uint64, tag = "1")]
    index: u64,
    #[prost(uint64, tag = "2")]
    time_ns: u64,
}

/// Both decoders on `bytes`: the same message, or both refuse.
fn same_as_prost<M>(bytes: &[u8]) -> bool
where
    M: prost::Message + Default + crate::wire::WireMerge + PartialEq + std::fmt::Debug,
{
    let mut fast = M::default();
    let fast_result = fast.merge_wire(bytes);
    match (fast_result, M::decode(bytes)) {
        (Ok(()), Ok(slow)) => {
            // Compared re-encoded: bit for bit, NaNs included.
            assert_eq!(
                fast.encode_to_vec(),
                slow.encode_to_vec(),
                "{fast:?} vs {slow:?} from {bytes:02x?}"
            );
            true
        }
        (Err(_), Err(_)) => false,
        (f, p) => panic!("wire {f:?} vs prost {p:?} on {bytes:02x?}"),
    }
}

#[test]
fn wire_decoders_agree_with_prost() {
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut valid = 0;
    let mut refused = 0;
    for trial in 0..3000u64 {
        let r = next();
        let maybe = |bit: u64, v: f64| (r >> bit & 1 == 1).then_some(v);
        let state: Vec<f64> = (0..(r % 10)).map(|i| i as f64 * 0.25 - 1.0).collect();
        let messages: Vec<Vec<u8>> = vec![
            MotorCurrent {
                index: r % 1_000_000,
                time_ns: r >> 20,
                current: maybe(1, -0.5),
            }
            .encode_to_vec(),
            ActuatorEncoder {
                index: r >> 40,
                time_ns: r,
                position: maybe(2, 1e-3),
                velocity: maybe(3, f64::NAN),
            }
            .encode_to_vec(),
            AuxEncoders {
                index: trial,
                time_ns: 0,
                positions: state.clone(),
            }
            .encode_to_vec(),
            CurrentCommand {
                index: trial,
                time_ns: r,
                current: maybe(4, 2.0),
                saturated: r >> 5 & 1 == 1,
            }
            .encode_to_vec(),
            ControllerEstimate {
                index: trial,
                time_ns: r,
                disturbance: maybe(6, 0.1),
                reaction_force: maybe(7, -0.2),
                state,
                command: maybe(8, 0.3),
                mode: ["lqr", "pid", "", "é"][(r >> 9) as usize % 4].into(),
                target: maybe(10, 0.015),
            }
            .encode_to_vec(),
        ];
        for good in &messages {
            // The stamp peek against a decode of the stamp fields alone; the bytes before
            // `lead` hold the whole stamp and those after it none of it.
            let full = StampOnly::decode(good.as_slice()).expect("decodes");
            let stamp = peek_stamp(good).expect("peek");
            assert_eq!((stamp.index, stamp.time_ns), (full.index, full.time_ns));
            let head = StampOnly::decode(&good[..stamp.lead]).expect("head");
            assert_eq!((head.index, head.time_ns), (full.index, full.time_ns));
            let rest = StampOnly::decode(&good[stamp.lead..]).expect("rest");
            assert_eq!((rest.index, rest.time_ns), (0, 0));
        }
        for (kind, good) in messages.iter().enumerate() {
            // The message itself, two of them merged, an unknown field and an unknown
            // group appended, then damaged copies: cut short, a byte flipped.
            let mut variants = vec![
                good.clone(),
                [good.clone(), messages[kind].clone()].concat(),
            ];
            variants.push([good.as_slice(), &[0x98, 0x06, 0x2a]].concat()); // field 99 = 42
            variants.push([good.as_slice(), &[0x9b, 0x06, 0x08, 0x01, 0x9c, 0x06]].concat());
            if !good.is_empty() {
                variants.push(good[..(r as usize % good.len())].to_vec());
                let mut flipped = good.clone();
                let at = (r >> 16) as usize % good.len();
                flipped[at] ^= 1 << (r >> 30 & 7);
                variants.push(flipped);
            }
            variants.push((0..(r % 24)).map(|_| next() as u8).collect());
            for v in &variants {
                let ok = match kind {
                    0 => same_as_prost::<MotorCurrent>(v),
                    1 => same_as_prost::<ActuatorEncoder>(v),
                    2 => same_as_prost::<AuxEncoders>(v),
                    3 => same_as_prost::<CurrentCommand>(v),
                    _ => same_as_prost::<ControllerEstimate>(v),
                };
                if ok {
                    valid += 1;
                } else {
                    refused += 1;
                }
            }
        }
    }
    // Both kinds of input were exercised.
    assert!(
        valid > 30_000 && refused > 3_000,
        "{valid} decoded, {refused} refused"
    );
}

#[test]
fn varints_of_every_length_read_back() {
    // Against prost's encoder, at every length from 1 to 10 bytes, with and without
    // trailing bytes (the eight-at-a-time path needs eight readable bytes).
    let mut values = vec![0u64, 1, 127, 128, 300, u64::MAX, u64::MAX - 1];
    for bits in 0..64 {
        values.push(1u64 << bits);
        values.push((1u64 << bits) - 1);
        values.push((1u64 << bits) | 0x55);
    }
    for v in values {
        let mut enc = Vec::new();
        prost::encoding::encode_varint(v, &mut enc);
        for pad in [0usize, 3, 9] {
            let mut buf = enc.clone();
            buf.extend(std::iter::repeat_n(0xffu8, pad));
            let mut pos = 0;
            assert_eq!(crate::read_varint(&buf, &mut pos), Ok(v), "{v} pad {pad}");
            assert_eq!(pos, enc.len(), "{v} pad {pad}");
        }
    }
    // Cut short, at every length: an error, never a wrong value.
    for len in 1..10 {
        let buf = vec![0x80u8; len];
        assert!(crate::read_varint(&buf, &mut 0).is_err(), "{len}");
    }
}

/// A rig's `start` announces its planned length; other events and bad counts give none.
#[test]
fn a_rig_start_names_its_planned_samples() {
    let ev = |kind: &str, detail: &str| SessionEvent {
        kind: kind.into(),
        detail: detail.into(),
        ..SessionEvent::default()
    };
    let start =
        "rig=lab pace=realtime input=multisine start_index=7 chain=attached calibration_mass=0";
    assert_eq!(
        ev("start", &format!("{start} samples=10000")).rig_planned_samples(),
        Some(10000)
    );
    assert_eq!(ev("start", start).rig_planned_samples(), None);
    assert_eq!(
        ev("start", &format!("{start} samples=-3")).rig_planned_samples(),
        None
    );
    assert_eq!(ev("stop", "samples=10").rig_planned_samples(), None);
    assert_eq!(
        ev("start", "experiment=pid samples=10").rig_planned_samples(),
        None
    );
}
