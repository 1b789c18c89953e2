//! ROS 2 message definitions as a rosbag2 MCAP carries them (schema encoding `ros2msg`):
//! the `.msg` text of the message, then each message type it uses after a line of `=`
//! and a `MSG: pkg/Type` line. Parsed into a tree the CDR decoder walks.
//!
//! Supported: every primitive (`bool byte char int8…uint64 float32 float64 string`),
//! bounded strings (`string<=N`), fixed (`T[N]`), bounded (`T[<=N]`) and unbounded (`T[]`)
//! arrays, and nested messages (`std_msgs/Header`, `builtin_interfaces/Time`, …, named in
//! full or, inside a package, by their short name). Constants (`int32 X=1`) and default
//! values are skipped; comments are removed. `wstring` is refused.

use std::collections::BTreeMap;

use crate::quote;

/// A primitive type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F32,
    F64,
    String,
}

/// A field's element type.
#[derive(Debug, Clone, PartialEq)]
pub enum Ty {
    Prim(Prim),
    Msg(Box<MsgDef>),
}

/// Array-ness of a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arity {
    One,
    /// `T[N]`: no length on the wire.
    Fixed(usize),
    /// `T[]`, `T[<=N]`: a u32 length first.
    Sequence,
}

/// One field.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub name: String,
    pub ty: Ty,
    pub arity: Arity,
}

/// A message type, its nested types resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct MsgDef {
    pub name: String,
    pub fields: Vec<Field>,
}

/// Nesting bound (a recursive or absurd definition is refused, not followed).
const MAX_DEPTH: usize = 16;

/// Bound on the fields of a definition, nested messages' included: a message of ten fields
/// of a type of ten fields … sixteen deep would otherwise take 10^16 steps to resolve
/// (docs/import.md, "What holds on hostile input").
const MAX_FIELDS: usize = 4096;

fn prim(name: &str) -> Option<Prim> {
    Some(match name {
        "bool" => Prim::Bool,
        "byte" | "uint8" | "char" => Prim::U8,
        "int8" => Prim::I8,
        "uint16" => Prim::U16,
        "int16" => Prim::I16,
        "uint32" => Prim::U32,
        "int32" => Prim::I32,
        "uint64" => Prim::U64,
        "int64" => Prim::I64,
        "float32" => Prim::F32,
        "float64" => Prim::F64,
        "string" => Prim::String,
        _ => return None,
    })
}

/// `pkg/msg/Type` → `pkg/Type`.
fn normalise(name: &str) -> String {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", ty] => format!("{pkg}/{ty}"),
        _ => name.to_string(),
    }
}

struct RawField {
    ty: String,
    arity: Arity,
    name: String,
}

fn parse_fields(text: &str, type_name: &str) -> Result<Vec<RawField>, String> {
    let type_name = &quote(type_name);
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut words = line.split_whitespace();
        let (Some(ty), Some(name)) = (words.next(), words.next()) else {
            return Err(format!(
                "{type_name} line {}: `{}` is not `type name`",
                i + 1,
                quote(line)
            ));
        };
        // A constant: `int32 X=1` or `int32 X = 1`.
        if name.contains('=') || words.next().is_some_and(|w| w.starts_with('=')) {
            continue;
        }
        let (base, arity) = match ty.find('[') {
            None => (ty, Arity::One),
            Some(p) => {
                let inner = ty[p + 1..]
                    .strip_suffix(']')
                    .ok_or_else(|| format!("{type_name}: bad array type `{}`", quote(ty)))?;
                let arity = if inner.is_empty() || inner.starts_with("<=") {
                    Arity::Sequence
                } else {
                    let n: usize = inner
                        .parse()
                        .map_err(|_| format!("{type_name}: bad array size in `{}`", quote(ty)))?;
                    if n > 1 << 20 {
                        return Err(format!(
                            "{type_name}: array size {n} in `{}` is absurd",
                            quote(ty)
                        ));
                    }
                    Arity::Fixed(n)
                };
                (&ty[..p], arity)
            }
        };
        // Bounded strings `string<=N`.
        let base = base.split("<=").next().unwrap_or(base);
        if base == "wstring" {
            return Err(format!(
                "{type_name}: field `{}`: wstring is not supported",
                quote(name)
            ));
        }
        out.push(RawField {
            ty: base.to_string(),
            arity,
            name: name.to_string(),
        });
    }
    Ok(out)
}

/// Parse the schema text of `type_name` (`sensor_msgs/msg/JointState`).
pub fn parse(type_name: &str, text: &str) -> Result<MsgDef, String> {
    let main = normalise(type_name);
    let mut sections: BTreeMap<String, String> = BTreeMap::new();
    let mut current = main.clone();
    let mut body = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.len() >= 3 && t.chars().all(|c| c == '=') {
            sections.insert(std::mem::take(&mut current), std::mem::take(&mut body));
            continue;
        }
        if let Some(name) = t.strip_prefix("MSG:") {
            current = normalise(name.trim());
            continue;
        }
        body.push_str(line);
        body.push('\n');
    }
    sections.insert(current, body);
    sections.remove("");
    let mut budget = MAX_FIELDS;
    resolve(&main, &sections, 0, &mut budget)
}

fn resolve(
    name: &str,
    sections: &BTreeMap<String, String>,
    depth: usize,
    budget: &mut usize,
) -> Result<MsgDef, String> {
    if depth > MAX_DEPTH {
        return Err(format!(
            "{}: nested more than {MAX_DEPTH} deep",
            quote(name)
        ));
    }
    let text = sections
        .get(name)
        .ok_or_else(|| format!("the schema does not define `{}`", quote(name)))?;
    let pkg = name.split('/').next().unwrap_or("");
    let mut fields = Vec::new();
    for f in parse_fields(text, name)? {
        *budget = budget.checked_sub(1).ok_or_else(|| {
            format!(
                "{}: more than {MAX_FIELDS} fields in all, nested ones included",
                quote(name)
            )
        })?;
        let ty = match prim(&f.ty) {
            Some(p) => Ty::Prim(p),
            None => {
                let full = if f.ty == "Header" {
                    "std_msgs/Header".to_string()
                } else if f.ty.contains('/') {
                    normalise(&f.ty)
                } else {
                    format!("{pkg}/{}", f.ty)
                };
                Ty::Msg(Box::new(resolve(&full, sections, depth + 1, budget)?))
            }
        };
        fields.push(Field {
            name: f.name,
            ty,
            arity: f.arity,
        });
    }
    Ok(MsgDef {
        name: name.to_string(),
        fields,
    })
}

/// The schema texts of the message types flexlab's tests and examples write, as rosbag2
/// stores them (the message, then its dependencies).
pub mod known {
    /// `builtin_interfaces/msg/Time`.
    pub const TIME: &str = "int32 sec\nuint32 nanosec\n";
    /// `std_msgs/msg/Header` with its dependency.
    pub const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
    const SEP: &str =
        "\n================================================================================\n";

    /// `sensor_msgs/msg/JointState`.
    pub fn joint_state() -> String {
        format!(
            "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
             {SEP}MSG: std_msgs/Header\n{HEADER}{SEP}MSG: builtin_interfaces/Time\n{TIME}"
        )
    }

    /// `std_msgs/msg/Float64`.
    pub fn float64() -> String {
        "float64 data\n".to_string()
    }

    /// `std_msgs/msg/Float64MultiArray`.
    pub fn float64_multi_array() -> String {
        format!(
            "MultiArrayLayout layout\nfloat64[] data\n{SEP}MSG: std_msgs/MultiArrayLayout\n\
             MultiArrayDimension[] dim\nuint32 data_offset\n{SEP}MSG: std_msgs/MultiArrayDimension\n\
             string label\nuint32 size\nuint32 stride\n"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_state_resolves_its_header() {
        let d = parse("sensor_msgs/msg/JointState", &known::joint_state()).unwrap();
        let names: Vec<&str> = d.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["header", "name", "position", "velocity", "effort"]);
        let Ty::Msg(h) = &d.fields[0].ty else {
            panic!("header is a message")
        };
        let Ty::Msg(t) = &h.fields[0].ty else {
            panic!("stamp is a message")
        };
        assert_eq!(t.fields[1].ty, Ty::Prim(Prim::U32));
        assert_eq!(d.fields[2].arity, Arity::Sequence);
    }

    #[test]
    fn short_names_constants_bounds_and_comments() {
        let text = "# a comment\nint32 FOO=3\nfloat64[3] v  # trailing\nstring<=8 s\nuint8[<=4] b\nMultiArrayLayout layout\n";
        let d = parse(
            "std_msgs/msg/X",
            &format!("{text}\n====\nMSG: std_msgs/MultiArrayLayout\nuint32 data_offset\n"),
        )
        .unwrap();
        assert_eq!(d.fields.len(), 4);
        assert_eq!(d.fields[0].arity, Arity::Fixed(3));
        assert_eq!(d.fields[1].ty, Ty::Prim(Prim::String));
        assert_eq!(d.fields[2].arity, Arity::Sequence);
        assert!(parse("a/X", "wstring w\n").is_err());
        assert!(parse("a/X", "Y y\n").unwrap_err().contains("a/Y"));
        // A self-referencing definition is refused, not followed forever.
        assert!(parse("a/X", "X x\n").is_err());
    }
}
