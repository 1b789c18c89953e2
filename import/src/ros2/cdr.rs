//! CDR payloads decoded from a runtime message definition ([`super::msgdef`]) with
//! `re_cdr`'s aligned primitive reader (Rerun's CDR codec, built for exactly this: ROS 2
//! reflection from the schema an MCAP carries). A payload starts with the 4-byte
//! encapsulation header: `00 01` little-endian or `00 00` big-endian plain CDR (what
//! rosbag2 and `mcap-ros2-support` write); alignment is counted from after it. Lengths are
//! checked against the bytes left before anything is allocated, so a hostile payload
//! cannot make the decoder reserve memory it does not carry.

use re_cdr::{BigEndian, ByteOrder, CdrReader, LittleEndian};

use super::msgdef::{Arity, Field, MsgDef, Prim, Ty};

/// A decoded value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Num(f64),
    Str(String),
    Seq(Vec<Value>),
    Msg(Vec<Value>),
}

/// Decode `payload` (encapsulation header included) as `def`: one value per field.
pub fn decode(def: &MsgDef, payload: &[u8]) -> Result<Vec<Value>, String> {
    let Some((head, body)) = payload.split_first_chunk::<4>() else {
        return Err(format!(
            "{} bytes: no CDR encapsulation header",
            payload.len()
        ));
    };
    match (head[0], head[1]) {
        (0, 1) => decode_msg(&mut CdrReader::<LittleEndian>::new(body), def),
        (0, 0) => decode_msg(&mut CdrReader::<BigEndian>::new(body), def),
        (a, b) => Err(format!(
            "encapsulation {a:02x} {b:02x} is not plain CDR (00 00 or 00 01; XCDR2 is not supported)"
        )),
    }
}

fn err(field: &Field, e: re_cdr::Error) -> String {
    format!("field `{}`: {e}", field.name)
}

fn decode_msg<BO: ByteOrder>(
    r: &mut CdrReader<'_, BO>,
    def: &MsgDef,
) -> Result<Vec<Value>, String> {
    let mut out = Vec::with_capacity(def.fields.len());
    for f in &def.fields {
        out.push(decode_field(r, f)?);
    }
    Ok(out)
}

fn decode_field<BO: ByteOrder>(r: &mut CdrReader<'_, BO>, f: &Field) -> Result<Value, String> {
    let count = match f.arity {
        Arity::One => return decode_one(r, f),
        Arity::Fixed(n) => n,
        Arity::Sequence => r.read_sequence_length().map_err(|e| err(f, e))?,
    };
    // Every element takes at least one byte.
    if count > r.remaining() {
        return Err(format!(
            "field `{}`: {count} elements announced, {} bytes left",
            f.name,
            r.remaining()
        ));
    }
    let mut v = Vec::with_capacity(count);
    for _ in 0..count {
        let before = r.remaining();
        v.push(decode_one(r, f)?);
        // An element of no bytes (a message type without fields) would let nested arrays
        // multiply into work the payload does not bound (docs/import.md, "What holds on
        // hostile input").
        if r.remaining() == before {
            return Err(format!(
                "field `{}`: an array of elements that take no bytes",
                f.name
            ));
        }
    }
    Ok(Value::Seq(v))
}

fn decode_one<BO: ByteOrder>(r: &mut CdrReader<'_, BO>, f: &Field) -> Result<Value, String> {
    let e = |x| err(f, x);
    Ok(match &f.ty {
        Ty::Msg(m) => Value::Msg(decode_msg(r, m)?),
        Ty::Prim(p) => match p {
            Prim::Bool => Value::Num(f64::from(u8::from(r.read_bool().map_err(e)?))),
            Prim::U8 => Value::Num(f64::from(r.read_u8().map_err(e)?)),
            Prim::I8 => Value::Num(f64::from(r.read_i8().map_err(e)?)),
            Prim::U16 => Value::Num(f64::from(r.read_u16().map_err(e)?)),
            Prim::I16 => Value::Num(f64::from(r.read_i16().map_err(e)?)),
            Prim::U32 => Value::Num(f64::from(r.read_u32().map_err(e)?)),
            Prim::I32 => Value::Num(f64::from(r.read_i32().map_err(e)?)),
            // 64-bit integers above 2^53 lose their last bits as f64 (encoder counts do not
            // reach that).
            Prim::U64 => Value::Num(r.read_u64().map_err(e)? as f64),
            Prim::I64 => Value::Num(r.read_i64().map_err(e)? as f64),
            Prim::F32 => Value::Num(f64::from(r.read_f32().map_err(e)?)),
            Prim::F64 => Value::Num(r.read_f64().map_err(e)?),
            Prim::String => Value::Str(r.read_string().map_err(e)?),
        },
    })
}

/// One step of a field path.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    Field(usize),
    Elem(usize),
}

/// A compiled field path (`position[0]`, `header.stamp.sec`, `data`), optionally selecting
/// a `sensor_msgs/JointState` array element by joint name.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    pub steps: Vec<Step>,
    /// Index of the top-level `name` field and the joint to find in it.
    pub joint: Option<(usize, String)>,
}

/// Compile `path` against `def`; errors name what does not exist.
pub fn compile(def: &MsgDef, path: &str, joint: Option<&str>) -> Result<Path, String> {
    let mut steps = Vec::new();
    let mut cur: &MsgDef = def;
    let mut pending: Option<&Field> = None;
    for part in path.split('.') {
        if let Some(f) = pending.take() {
            match &f.ty {
                Ty::Msg(m) => cur = m.as_ref(),
                Ty::Prim(_) => {
                    return Err(format!(
                        "`{}` is a {:?}, it has no field `{part}`",
                        f.name, f.ty
                    ))
                }
            }
        }
        let (name, index) = match part.find('[') {
            Some(p) => {
                let i: usize = part[p + 1..]
                    .strip_suffix(']')
                    .and_then(|s| s.parse().ok())
                    .ok_or_else(|| format!("`{part}`: bad element index"))?;
                (&part[..p], Some(i))
            }
            None => (part, None),
        };
        let (fi, f) = cur
            .fields
            .iter()
            .enumerate()
            .find(|(_, f)| f.name == name)
            .ok_or_else(|| {
                format!(
                    "{} has no field `{name}` (fields: {})",
                    cur.name,
                    cur.fields
                        .iter()
                        .map(|f| f.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            })?;
        steps.push(Step::Field(fi));
        if let Some(i) = index {
            if f.arity == Arity::One {
                return Err(format!("`{name}` is not an array"));
            }
            steps.push(Step::Elem(i));
        }
        pending = Some(f);
    }
    let Some(last) = pending else {
        return Err("empty field path".into());
    };
    let joint = match joint {
        None => None,
        Some(j) => {
            if last.arity == Arity::One || matches!(steps.last(), Some(Step::Elem(_))) {
                return Err(format!(
                    "`joint` selects an element of an array field; `{path}` is not one"
                ));
            }
            let ni = def
                .fields
                .iter()
                .position(|f| f.name == "name" && f.arity != Arity::One)
                .ok_or_else(|| {
                    format!("{} has no `name` array to find joint `{j}` in", def.name)
                })?;
            Some((ni, j.to_string()))
        }
    };
    if !matches!(last.ty, Ty::Prim(p) if p != Prim::String) {
        return Err(format!("`{path}` is not a number"));
    }
    Ok(Path { steps, joint })
}

/// The number at `path` in decoded `values`; `None` when the message lacks it (an array
/// too short, a joint not named).
pub fn extract(values: &[Value], path: &Path) -> Option<f64> {
    let mut steps = path.steps.iter();
    let Some(Step::Field(first)) = steps.next() else {
        return None;
    };
    let mut v = values.get(*first)?;
    for s in steps {
        v = match (s, v) {
            (Step::Field(i), Value::Msg(m)) => m.get(*i)?,
            (Step::Elem(i), Value::Seq(a)) => a.get(*i)?,
            _ => return None,
        };
    }
    if let Some((ni, joint)) = &path.joint {
        let Value::Seq(names) = values.get(*ni)? else {
            return None;
        };
        let k = names
            .iter()
            .position(|n| matches!(n, Value::Str(s) if s == joint))?;
        v = match v {
            Value::Seq(a) => a.get(k)?,
            _ => return None,
        };
    }
    match v {
        Value::Num(x) => Some(*x),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::super::msgdef::{known, parse};
    use super::*;
    use re_cdr::CdrWriter;

    /// A JointState as a ROS 2 publisher serialises it (little-endian CDR).
    pub(crate) fn joint_state(
        sec: i32,
        nanosec: u32,
        names: &[&str],
        pos: &[f64],
        vel: &[f64],
        eff: &[f64],
    ) -> Vec<u8> {
        let mut buf = vec![0u8, 1, 0, 0];
        let mut body = Vec::new();
        let mut w = CdrWriter::<LittleEndian>::new(&mut body);
        w.write_i32(sec);
        w.write_u32(nanosec);
        w.write_string("base");
        w.write_sequence_length(names.len());
        for n in names {
            w.write_string(n);
        }
        for a in [pos, vel, eff] {
            w.write_sequence_length(a.len());
            for x in a {
                w.write_f64(*x);
            }
        }
        buf.extend_from_slice(&body);
        buf
    }

    #[test]
    fn a_joint_state_decodes_and_fields_extract() {
        let def = parse("sensor_msgs/msg/JointState", &known::joint_state()).unwrap();
        let p = joint_state(3, 5, &["slider", "tip"], &[0.25, -1.5], &[2.0, 3.0], &[]);
        let v = decode(&def, &p).unwrap();
        let at =
            |path: &str, joint: Option<&str>| extract(&v, &compile(&def, path, joint).unwrap());
        assert_eq!(at("position[1]", None), Some(-1.5));
        assert_eq!(at("velocity", Some("tip")), Some(3.0));
        assert_eq!(at("velocity", Some("nope")), None);
        assert_eq!(at("effort[0]", None), None);
        assert_eq!(at("header.stamp.sec", None), Some(3.0));
        assert_eq!(at("header.stamp.nanosec", None), Some(5.0));
        assert!(compile(&def, "header.frame_id", None).is_err());
        assert!(compile(&def, "positions", None)
            .unwrap_err()
            .contains("fields: header"));
        // Truncated or hostile payloads are errors, never panics or huge allocations.
        for cut in 0..p.len() {
            assert!(decode(&def, &p[..cut]).is_err(), "cut at {cut}");
        }
        let mut huge = p.clone();
        // The name sequence's length (after the header: 4 + 4 + 4 + "base\0" + pad).
        huge[4 + 20..4 + 24].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode(&def, &huge).is_err());
        let mut xcdr2 = p;
        xcdr2[1] = 7;
        assert!(decode(&def, &xcdr2).unwrap_err().contains("not plain CDR"));
    }

    #[test]
    fn float64_multi_array_and_big_endian() {
        let def = parse(
            "std_msgs/msg/Float64MultiArray",
            &known::float64_multi_array(),
        )
        .unwrap();
        let mut body = Vec::new();
        let mut w = CdrWriter::<BigEndian>::new(&mut body);
        w.write_sequence_length(1);
        w.write_string("x");
        w.write_u32(3);
        w.write_u32(1);
        w.write_u32(0);
        w.write_sequence_length(3);
        for x in [1.0, 2.0, 3.5] {
            w.write_f64(x);
        }
        let mut p = vec![0u8, 0, 0, 0];
        p.extend_from_slice(&body);
        let v = decode(&def, &p).unwrap();
        assert_eq!(
            extract(&v, &compile(&def, "data[2]", None).unwrap()),
            Some(3.5)
        );
        assert_eq!(
            extract(&v, &compile(&def, "layout.dim[0].size", None).unwrap()),
            Some(3.0)
        );
    }
}
