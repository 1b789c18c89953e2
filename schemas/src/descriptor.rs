//! The `FileDescriptorSet` of `flexlab.proto`, built in code (no protoc).

use std::sync::OnceLock;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{
    DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet,
    OneofDescriptorProto,
};

/// File name of the schema inside the descriptor set (and under `schemas/proto/`).
pub const PROTO_FILE_NAME: &str = "flexlab.proto";

/// The text of `schemas/proto/flexlab.proto`, the reference the descriptor is checked against.
pub const PROTO_SOURCE: &str = include_str!("../proto/flexlab.proto");

/// How a field is declared.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    /// Plain proto3 singular field (implicit presence).
    Plain,
    /// proto3 `optional` (explicit presence, a synthetic oneof `_<name>`).
    Optional,
    /// `repeated` (packed for doubles).
    Repeated,
}
use Kind::{Optional as Opt, Plain, Repeated as Rep};

/// One field: name, number, type, declaration.
type FieldSpec = (&'static str, i32, Type, Kind);

const STAMP: [FieldSpec; 2] = [
    ("index", 1, Type::Uint64, Plain),
    ("time_ns", 2, Type::Uint64, Plain),
];

/// The messages of `flexlab.proto` in file order, without the two stamp fields.
const MESSAGES: [(&str, &[FieldSpec]); 6] = [
    ("MotorCurrent", &[("current", 3, Type::Double, Opt)]),
    (
        "ActuatorEncoder",
        &[
            ("position", 3, Type::Double, Opt),
            ("velocity", 4, Type::Double, Opt),
        ],
    ),
    ("AuxEncoders", &[("positions", 3, Type::Double, Rep)]),
    (
        "CurrentCommand",
        &[
            ("current", 3, Type::Double, Opt),
            ("saturated", 4, Type::Bool, Plain),
        ],
    ),
    (
        "ControllerEstimate",
        &[
            ("disturbance", 3, Type::Double, Opt),
            ("reaction_force", 4, Type::Double, Opt),
            ("state", 5, Type::Double, Rep),
            ("command", 6, Type::Double, Opt),
            ("mode", 7, Type::String, Plain),
            ("target", 8, Type::Double, Opt),
        ],
    ),
    (
        "SessionEvent",
        &[
            ("kind", 3, Type::String, Plain),
            ("detail", 4, Type::String, Plain),
        ],
    ),
];

/// protoc's `json_name`: lowerCamelCase of the field name.
fn json_name(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for ch in name.chars() {
        if ch == '_' {
            upper = true;
        } else if upper {
            out.extend(ch.to_uppercase());
            upper = false;
        } else {
            out.push(ch);
        }
    }
    out
}

/// One message as protoc describes it: proto3 `optional` fields get a synthetic oneof each
/// (declared after the real oneofs, of which flexlab has none) and `proto3_optional`.
fn message(name: &str, fields: &[FieldSpec]) -> DescriptorProto {
    let mut msg = DescriptorProto {
        name: Some(name.to_string()),
        ..Default::default()
    };
    for &(fname, number, ty, kind) in STAMP.iter().chain(fields.iter()) {
        let mut f = FieldDescriptorProto {
            name: Some(fname.to_string()),
            number: Some(number),
            label: Some(if kind == Rep {
                Label::Repeated
            } else {
                Label::Optional
            } as i32),
            r#type: Some(ty as i32),
            json_name: Some(json_name(fname)),
            ..Default::default()
        };
        if kind == Opt {
            f.oneof_index = i32::try_from(msg.oneof_decl.len()).ok();
            f.proto3_optional = Some(true);
            msg.oneof_decl.push(OneofDescriptorProto {
                name: Some(format!("_{fname}")),
                ..Default::default()
            });
        }
        msg.field.push(f);
    }
    msg
}

/// The descriptor of `flexlab.proto` (proto3, package `flexlab`).
pub fn file_descriptor_proto() -> FileDescriptorProto {
    FileDescriptorProto {
        name: Some(PROTO_FILE_NAME.to_string()),
        package: Some(crate::PACKAGE.to_string()),
        syntax: Some("proto3".to_string()),
        message_type: MESSAGES
            .iter()
            .map(|(name, fields)| message(name, fields))
            .collect(),
        ..Default::default()
    }
}

/// The encoded `FileDescriptorSet` holding `flexlab.proto`: the MCAP schema data of every
/// flexlab channel (schema encoding `protobuf`, schema name `flexlab.<Message>`).
pub fn file_descriptor_set() -> &'static [u8] {
    static FDS: OnceLock<Vec<u8>> = OnceLock::new();
    FDS.get_or_init(|| {
        FileDescriptorSet {
            file: vec![file_descriptor_proto()],
        }
        .encode_to_vec()
    })
}
