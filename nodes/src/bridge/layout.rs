//! The fixed layout of the datagrams a real-time target exchanges with
//! `flexlab bridge udp`: one datagram per sample from the target, one per command back.
//!
//! A layout file (TOML, unknown keys refused) names the fields in order, with their type
//! and scale, and the byte order:
//!
//! ```toml
//! endian = "little"                   # or "big"; one byte order for both directions
//!
//! [[sample]]                          # target → bridge, in this order
//! field = "index"                     # the target's sample counter (must not wrap)
//! type = "f64"
//! [[sample]]
//! field = "current"                   # measured motor current, A = raw × scale
//! type = "f64"
//! scale = 1.0
//! [[sample]]
//! field = "position"                  # actuator encoder x0 (m)
//! type = "f64"
//! [[sample]]
//! field = "velocity"                  # drive velocity v0 (m/s)
//! type = "f64"
//! [[sample]]
//! field = "aux"                       # auxiliary encoder of mass 1, 2, … (m), in order
//! type = "f64"
//!
//! [[command]]                         # bridge → target
//! field = "index"                     # the sample the command answers
//! type = "f64"
//! [[command]]
//! field = "current"                   # commanded current, raw = A / scale
//! type = "f64"
//! ```
//!
//! [`Layout::simulink_doubles`] is the default: the packing of Simulink's and dSPACE's
//! "UDP Send" block fed with a vector of doubles, little-endian, no header:
//! `[index, current, position, velocity, aux_1 … aux_n]` in, `[index, current]` out.
//!
//! Fields: `index`, `current`, `position`, `velocity` exactly once each in a sample;
//! `aux` either never (the target has no auxiliary encoders: `…/aux/encoders` is not
//! published) or once per chain mass; `pad` (ignored bytes of its type's size) anywhere.
//! A command has `index` and `current` once each and `pad`. Types: `f64`, `f32`, `i8`,
//! `i16`, `i32`, `i64`, `u8`, `u16`, `u32`, `u64`. An index is an integer type or `f64`
//! (an integral value in `[0, 2^53]`); `f32` cannot hold a run's indexes and is refused.
//! `scale` (default 1) is for the value fields only, finite and non-zero; a command's
//! integer current type must hold the current limit at its scale.
//!
//! Decoding treats every datagram as hostile: a wrong length, a non-finite value or an
//! index that is not a non-negative integer is refused ([`Refusal`]), never a panic.

use serde::Deserialize;

/// Byte order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    /// Least significant byte first (x86, ARM, Simulink's default).
    Little,
    /// Network byte order.
    Big,
}

/// A field's wire type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WireType {
    F64,
    F32,
    I8,
    I16,
    I32,
    I64,
    U8,
    U16,
    U32,
    U64,
}

impl WireType {
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            WireType::I8 | WireType::U8 => 1,
            WireType::I16 | WireType::U16 => 2,
            WireType::F32 | WireType::I32 | WireType::U32 => 4,
            WireType::F64 | WireType::I64 | WireType::U64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, WireType::F64 | WireType::F32)
    }

    /// The range an integer type holds, as f64 (floats: ±f64::MAX).
    fn range(self) -> (f64, f64) {
        match self {
            WireType::F64 | WireType::F32 => (-f64::MAX, f64::MAX),
            WireType::I8 => (i8::MIN as f64, i8::MAX as f64),
            WireType::I16 => (i16::MIN as f64, i16::MAX as f64),
            WireType::I32 => (i32::MIN as f64, i32::MAX as f64),
            WireType::I64 => (i64::MIN as f64, i64::MAX as f64),
            WireType::U8 => (0.0, u8::MAX as f64),
            WireType::U16 => (0.0, u16::MAX as f64),
            WireType::U32 => (0.0, u32::MAX as f64),
            WireType::U64 => (0.0, u64::MAX as f64),
        }
    }
}

/// What a field carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FieldKind {
    Index,
    Current,
    Position,
    Velocity,
    Aux,
    Pad,
}

/// One field of a datagram.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Field {
    /// What it carries.
    pub field: FieldKind,
    /// Its wire type.
    #[serde(rename = "type")]
    pub ty: WireType,
    /// SI value = raw × scale (value fields only).
    pub scale: Option<f64>,
}

/// A datagram layout, as read from its file (check it with [`Layout::check`]).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// Byte order of every field.
    pub endian: Endian,
    /// The sample datagram (target → bridge).
    pub sample: Vec<Field>,
    /// The command datagram (bridge → target).
    pub command: Vec<Field>,
}

/// Why a layout is refused.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("datagram layout {origin}: {what}")]
pub struct LayoutError {
    pub origin: String,
    pub what: String,
}

/// Why a sample datagram was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Not the layout's length.
    WrongLength { got: usize },
    /// A value field is NaN or infinite (after scaling).
    NonFinite,
    /// The index is not an integer in `[0, 2^53]` (f64) or negative (signed types).
    BadIndex,
}

/// A decoded sample datagram, in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleDatagram {
    pub index: u64,
    pub current: f64,
    pub position: f64,
    pub velocity: f64,
    /// Empty when the layout has no `aux` field.
    pub aux: Vec<f64>,
}

/// The largest integer an f64 index may carry (every integer up to it is exact).
const F64_INDEX_MAX: f64 = 9_007_199_254_740_992.0;

fn read(ty: WireType, endian: Endian, b: &[u8]) -> Raw {
    macro_rules! get {
        ($t:ty) => {{
            let mut a = [0u8; std::mem::size_of::<$t>()];
            a.copy_from_slice(b);
            match endian {
                Endian::Little => <$t>::from_le_bytes(a),
                Endian::Big => <$t>::from_be_bytes(a),
            }
        }};
    }
    match ty {
        WireType::F64 => Raw::F(get!(f64)),
        WireType::F32 => Raw::F(f64::from(get!(f32))),
        WireType::I8 => Raw::I(i64::from(get!(i8))),
        WireType::I16 => Raw::I(i64::from(get!(i16))),
        WireType::I32 => Raw::I(i64::from(get!(i32))),
        WireType::I64 => Raw::I(get!(i64)),
        WireType::U8 => Raw::U(u64::from(get!(u8))),
        WireType::U16 => Raw::U(u64::from(get!(u16))),
        WireType::U32 => Raw::U(u64::from(get!(u32))),
        WireType::U64 => Raw::U(get!(u64)),
    }
}

#[derive(Debug, Clone, Copy)]
enum Raw {
    F(f64),
    I(i64),
    U(u64),
}

impl Raw {
    fn value(self) -> f64 {
        match self {
            Raw::F(v) => v,
            Raw::I(v) => v as f64,
            Raw::U(v) => v as f64,
        }
    }

    fn index(self) -> Option<u64> {
        match self {
            Raw::F(v) => (v.is_finite() && (0.0..=F64_INDEX_MAX).contains(&v) && v.fract() == 0.0)
                .then_some(v as u64),
            Raw::I(v) => u64::try_from(v).ok(),
            Raw::U(v) => Some(v),
        }
    }
}

fn write(ty: WireType, endian: Endian, v: Raw, out: &mut Vec<u8>) {
    macro_rules! put {
        ($x:expr) => {{
            let x = $x;
            match endian {
                Endian::Little => out.extend_from_slice(&x.to_le_bytes()),
                Endian::Big => out.extend_from_slice(&x.to_be_bytes()),
            }
        }};
    }
    // Integer conversions saturate (`as` on f64); callers check the range first.
    let f = v.value();
    match ty {
        WireType::F64 => put!(f),
        WireType::F32 => put!(f as f32),
        WireType::I8 => put!(f.round() as i8),
        WireType::I16 => put!(f.round() as i16),
        WireType::I32 => put!(f.round() as i32),
        WireType::I64 => match v {
            Raw::U(u) => put!(i64::try_from(u).unwrap_or(i64::MAX)),
            Raw::I(i) => put!(i),
            Raw::F(x) => put!(x.round() as i64),
        },
        WireType::U8 => put!(f.round() as u8),
        WireType::U16 => put!(f.round() as u16),
        WireType::U32 => put!(f.round() as u32),
        WireType::U64 => match v {
            Raw::U(u) => put!(u),
            Raw::I(i) => put!(u64::try_from(i).unwrap_or(0)),
            Raw::F(x) => put!(x.round() as u64),
        },
    }
}

impl Layout {
    /// The default: Simulink/dSPACE "UDP Send" of little-endian doubles,
    /// `[index, current, position, velocity, aux_1 … aux_n]` in, `[index, current]` out.
    pub fn simulink_doubles(aux: usize) -> Self {
        let f = |field| Field {
            field,
            ty: WireType::F64,
            scale: None,
        };
        let mut sample = vec![
            f(FieldKind::Index),
            f(FieldKind::Current),
            f(FieldKind::Position),
            f(FieldKind::Velocity),
        ];
        sample.extend((0..aux).map(|_| f(FieldKind::Aux)));
        Self {
            endian: Endian::Little,
            sample,
            command: vec![f(FieldKind::Index), f(FieldKind::Current)],
        }
    }

    /// Parse a layout file's text (unknown keys refused) and check it for a chain of
    /// `masses` masses and a current limit of `current_limit` A.
    pub fn from_toml(
        text: &str,
        origin: &str,
        masses: usize,
        current_limit: f64,
    ) -> Result<Self, LayoutError> {
        let layout: Layout = toml::from_str(text).map_err(|e| LayoutError {
            origin: origin.to_string(),
            what: e.to_string(),
        })?;
        layout.check(origin, masses, current_limit)?;
        Ok(layout)
    }

    /// The TOML text of this layout (what `from_toml` reads back).
    pub fn to_toml(&self) -> String {
        let word = |s: &str| s.to_lowercase();
        let mut s = format!("endian = \"{}\"\n", word(&format!("{:?}", self.endian)));
        for (name, fields) in [("sample", &self.sample), ("command", &self.command)] {
            for f in fields {
                s.push_str(&format!(
                    "\n[[{name}]]\nfield = \"{}\"\ntype = \"{}\"\n",
                    word(&format!("{:?}", f.field)),
                    word(&format!("{:?}", f.ty))
                ));
                if let Some(scale) = f.scale {
                    s.push_str(&format!("scale = {scale:?}\n"));
                }
            }
        }
        s
    }

    /// Check the layout for a chain of `masses` masses and a current limit (A).
    pub fn check(
        &self,
        origin: &str,
        masses: usize,
        current_limit: f64,
    ) -> Result<(), LayoutError> {
        let err = |what: String| LayoutError {
            origin: origin.to_string(),
            what,
        };
        let count = |fields: &[Field], k: FieldKind| fields.iter().filter(|f| f.field == k).count();
        for k in [
            FieldKind::Index,
            FieldKind::Current,
            FieldKind::Position,
            FieldKind::Velocity,
        ] {
            let n = count(&self.sample, k);
            if n != 1 {
                return Err(err(format!(
                    "the sample datagram has {n} `{k:?}` fields; it needs exactly one"
                )));
            }
        }
        let aux = count(&self.sample, FieldKind::Aux);
        if aux != 0 && aux != masses {
            return Err(err(format!(
                "the sample datagram has {aux} `aux` fields; the rig's chain has {masses} \
                 masses (give one per mass, in order, or none)"
            )));
        }
        for k in [FieldKind::Index, FieldKind::Current] {
            let n = count(&self.command, k);
            if n != 1 {
                return Err(err(format!(
                    "the command datagram has {n} `{k:?}` fields; it needs exactly one"
                )));
            }
        }
        if let Some(f) = self.command.iter().find(|f| {
            !matches!(
                f.field,
                FieldKind::Index | FieldKind::Current | FieldKind::Pad
            )
        }) {
            return Err(err(format!(
                "the command datagram carries only `index`, `current` and `pad`, not `{:?}`",
                f.field
            )));
        }
        for (dir, fields) in [("sample", &self.sample), ("command", &self.command)] {
            for f in fields.iter() {
                match f.field {
                    FieldKind::Index | FieldKind::Pad => {
                        if f.scale.is_some() {
                            return Err(err(format!(
                                "{dir}: a `{:?}` field has no scale",
                                f.field
                            )));
                        }
                        if f.field == FieldKind::Index && f.ty == WireType::F32 {
                            return Err(err(format!(
                                "{dir}: an `f32` index holds integers only up to 2^24 (4.6 \
                                 hours at 1 kHz); use f64 or an integer type"
                            )));
                        }
                    }
                    _ => {
                        let s = f.scale.unwrap_or(1.0);
                        if !(s.is_finite() && s != 0.0) {
                            return Err(err(format!(
                                "{dir}: the scale of `{:?}` is {s}; it must be finite and \
                                 non-zero",
                                f.field
                            )));
                        }
                    }
                }
            }
        }
        if let Some(f) = self.command.iter().find(|f| f.field == FieldKind::Current) {
            let raw = current_limit / f.scale.unwrap_or(1.0);
            let (lo, hi) = f.ty.range();
            // An integer field must hold ±raw (a NaN raw fails the comparisons: refused).
            let holds = raw.abs() <= hi && -raw.abs() >= lo;
            if !f.ty.is_float() && !holds {
                return Err(err(format!(
                    "command: the current limit {current_limit} A at scale {} is {raw} raw, \
                     which a `{:?}` does not hold (±{} needed)",
                    f.scale.unwrap_or(1.0),
                    f.ty,
                    raw.abs()
                )));
            }
        }
        Ok(())
    }

    /// Bytes of a sample datagram.
    pub fn sample_len(&self) -> usize {
        self.sample.iter().map(|f| f.ty.size()).sum()
    }

    /// Bytes of a command datagram.
    pub fn command_len(&self) -> usize {
        self.command.iter().map(|f| f.ty.size()).sum()
    }

    /// Whether the target sends auxiliary encoders.
    pub fn has_aux(&self) -> bool {
        self.sample.iter().any(|f| f.field == FieldKind::Aux)
    }

    /// Decode a sample datagram (any bytes).
    pub fn decode_sample(&self, bytes: &[u8]) -> Result<SampleDatagram, Refusal> {
        if bytes.len() != self.sample_len() {
            return Err(Refusal::WrongLength { got: bytes.len() });
        }
        let mut s = SampleDatagram {
            index: 0,
            current: 0.0,
            position: 0.0,
            velocity: 0.0,
            aux: Vec::new(),
        };
        let mut at = 0;
        for f in &self.sample {
            let n = f.ty.size();
            let Some(b) = bytes.get(at..at + n) else {
                return Err(Refusal::WrongLength { got: bytes.len() });
            };
            at += n;
            let raw = read(f.ty, self.endian, b);
            let value = || {
                let v = raw.value() * f.scale.unwrap_or(1.0);
                if v.is_finite() {
                    Ok(v)
                } else {
                    Err(Refusal::NonFinite)
                }
            };
            match f.field {
                FieldKind::Index => s.index = raw.index().ok_or(Refusal::BadIndex)?,
                FieldKind::Current => s.current = value()?,
                FieldKind::Position => s.position = value()?,
                FieldKind::Velocity => s.velocity = value()?,
                FieldKind::Aux => s.aux.push(value()?),
                FieldKind::Pad => {}
            }
        }
        Ok(s)
    }

    /// Encode a command datagram; `None` when `index` does not fit the index field (the
    /// current is the caller's, already within the limit the layout was checked against).
    pub fn encode_command(&self, index: u64, current: f64) -> Option<Vec<u8>> {
        let mut out = Vec::with_capacity(self.command_len());
        for f in &self.command {
            match f.field {
                FieldKind::Index => {
                    let fits = match f.ty {
                        WireType::F64 => index as f64 <= F64_INDEX_MAX,
                        WireType::U64 => true,
                        t => (index as f64) <= t.range().1,
                    };
                    if !fits {
                        return None;
                    }
                    write(f.ty, self.endian, Raw::U(index), &mut out);
                }
                FieldKind::Current => write(
                    f.ty,
                    self.endian,
                    Raw::F(current / f.scale.unwrap_or(1.0)),
                    &mut out,
                ),
                _ => out.resize(out.len() + f.ty.size(), 0),
            }
        }
        Some(out)
    }

    /// Encode a sample datagram (the simulated target's side; tests and benchmarks).
    pub fn encode_sample(&self, s: &SampleDatagram) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.sample_len());
        let mut aux = s.aux.iter();
        for f in &self.sample {
            let scaled = |v: f64| Raw::F(v / f.scale.unwrap_or(1.0));
            match f.field {
                FieldKind::Index => write(f.ty, self.endian, Raw::U(s.index), &mut out),
                FieldKind::Current => write(f.ty, self.endian, scaled(s.current), &mut out),
                FieldKind::Position => write(f.ty, self.endian, scaled(s.position), &mut out),
                FieldKind::Velocity => write(f.ty, self.endian, scaled(s.velocity), &mut out),
                FieldKind::Aux => {
                    let v = aux.next().copied().unwrap_or(0.0);
                    write(f.ty, self.endian, scaled(v), &mut out)
                }
                FieldKind::Pad => out.resize(out.len() + f.ty.size(), 0),
            }
        }
        out
    }

    /// Decode a command datagram (the simulated target's side): `(index, current A)`.
    pub fn decode_command(&self, bytes: &[u8]) -> Option<(u64, f64)> {
        if bytes.len() != self.command_len() {
            return None;
        }
        let (mut index, mut current) = (None, None);
        let mut at = 0;
        for f in &self.command {
            let n = f.ty.size();
            let b = bytes.get(at..at + n)?;
            at += n;
            let raw = read(f.ty, self.endian, b);
            match f.field {
                FieldKind::Index => index = raw.index(),
                FieldKind::Current => {
                    current = Some(raw.value() * f.scale.unwrap_or(1.0)).filter(|v| v.is_finite())
                }
                _ => {}
            }
        }
        Some((index?, current?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(index: u64) -> SampleDatagram {
        SampleDatagram {
            index,
            current: -0.25,
            position: 1.5e-3,
            velocity: -2.0e-2,
            aux: vec![1e-3, 2e-3, 3e-3],
        }
    }

    #[test]
    fn the_default_is_little_endian_doubles() {
        let l = Layout::simulink_doubles(3);
        l.check("default", 3, 2.0).unwrap();
        assert_eq!(l.sample_len(), 7 * 8);
        assert_eq!(l.command_len(), 16);
        let bytes = l.encode_sample(&sample(42));
        assert_eq!(&bytes[..8], &42.0f64.to_le_bytes());
        assert_eq!(&bytes[8..16], &(-0.25f64).to_le_bytes());
        assert_eq!(l.decode_sample(&bytes).unwrap(), sample(42));
        let c = l.encode_command(7, 0.5).unwrap();
        assert_eq!(&c[..8], &7.0f64.to_le_bytes());
        assert_eq!(&c[8..], &0.5f64.to_le_bytes());
        assert_eq!(l.decode_command(&c), Some((7, 0.5)));
        // The text form reads back the same.
        let back = Layout::from_toml(&l.to_toml(), "text", 3, 2.0).unwrap();
        assert_eq!(back, l);
    }

    #[test]
    fn scaled_integers_big_endian() {
        let text = r#"
endian = "big"
[[sample]]
field = "index"
type = "u32"
[[sample]]
field = "pad"
type = "u16"
[[sample]]
field = "current"
type = "i16"
scale = 0.001
[[sample]]
field = "position"
type = "i32"
scale = 1e-6
[[sample]]
field = "velocity"
type = "f32"
[[command]]
field = "index"
type = "u32"
[[command]]
field = "current"
type = "i16"
scale = 0.001
"#;
        let l = Layout::from_toml(text, "t", 3, 2.0).unwrap();
        assert!(!l.has_aux());
        assert_eq!(l.sample_len(), 4 + 2 + 2 + 4 + 4);
        let mut b = Vec::new();
        b.extend(9u32.to_be_bytes());
        b.extend([0xff, 0xff]);
        b.extend((-250i16).to_be_bytes());
        b.extend(1500i32.to_be_bytes());
        b.extend(0.5f32.to_be_bytes());
        let s = l.decode_sample(&b).unwrap();
        assert_eq!(s.index, 9);
        assert!((s.current + 0.25).abs() < 1e-12);
        assert!((s.position - 1.5e-3).abs() < 1e-12);
        assert_eq!(s.velocity, 0.5);
        let c = l.encode_command(9, -1.234).unwrap();
        assert_eq!(c, [0, 0, 0, 9, 0xfb, 0x2e]); // -1234
        assert_eq!(l.encode_command(u64::from(u32::MAX) + 1, 0.0), None);
    }

    #[test]
    fn bad_layouts_are_refused_with_the_reason() {
        let base = Layout::simulink_doubles(3);
        let refuse = |l: Layout, masses: usize, limit: f64, word: &str| {
            let e = l.check("f", masses, limit).unwrap_err().to_string();
            assert!(e.contains(word), "{e} should name {word}");
        };
        let mut l = base.clone();
        l.sample.remove(0);
        refuse(l, 3, 2.0, "Index");
        refuse(base.clone(), 2, 2.0, "aux");
        let mut l = base.clone();
        l.sample[1].scale = Some(0.0);
        refuse(l, 3, 2.0, "scale");
        let mut l = base.clone();
        l.sample[1].scale = Some(f64::NAN);
        refuse(l, 3, 2.0, "scale");
        let mut l = base.clone();
        l.sample[0].ty = WireType::F32;
        refuse(l, 3, 2.0, "f32");
        let mut l = base.clone();
        l.command[1].ty = WireType::I8;
        l.command[1].scale = Some(0.001);
        refuse(l, 3, 2.0, "does not hold");
        let mut l = base.clone();
        l.command.push(Field {
            field: FieldKind::Position,
            ty: WireType::F64,
            scale: None,
        });
        refuse(l, 3, 2.0, "Position");
        // Unknown keys and unknown words.
        let t = base.to_toml().replace("endian", "endianness");
        assert!(Layout::from_toml(&t, "f", 3, 2.0).is_err());
        let t = base
            .to_toml()
            .replacen("type = \"f64\"", "type = \"f128\"", 1);
        assert!(Layout::from_toml(&t, "f", 3, 2.0).is_err());
        let t = format!("{}\nextra = 1\n", base.to_toml());
        assert!(Layout::from_toml(&t, "f", 3, 2.0).is_err());
    }

    #[test]
    fn hostile_datagrams_are_refused_never_a_panic() {
        let l = Layout::simulink_doubles(3);
        let good = l.encode_sample(&sample(5));
        for n in [0, 1, 7, 55, 57, 1000] {
            let b = vec![0u8; n];
            assert_eq!(l.decode_sample(&b), Err(Refusal::WrongLength { got: n }));
        }
        let with = |at: usize, v: f64| {
            let mut b = good.clone();
            b[at..at + 8].copy_from_slice(&v.to_le_bytes());
            l.decode_sample(&b)
        };
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(with(8, v), Err(Refusal::NonFinite));
            assert_eq!(with(48, v), Err(Refusal::NonFinite));
            assert_eq!(with(0, v), Err(Refusal::BadIndex));
        }
        for v in [-1.0, 0.5, 2f64.powi(53) + 2.0, 1e300, -1e-300] {
            assert_eq!(with(0, v), Err(Refusal::BadIndex), "{v}");
        }
        assert_eq!(with(0, 2f64.powi(53)).unwrap().index, 1 << 53);
        // Seeded random bytes of every length around the right one: no panic.
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        for n in 0..200usize {
            let b: Vec<u8> = (0..(n % 70))
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect();
            let _ = l.decode_sample(&b);
            let _ = l.decode_command(&b);
        }
        // A signed index below zero.
        let mut li = l.clone();
        li.sample[0].ty = WireType::I64;
        let mut b = vec![0u8; li.sample_len()];
        b[..8].copy_from_slice(&(-3i64).to_le_bytes());
        assert_eq!(li.decode_sample(&b), Err(Refusal::BadIndex));
    }
}
