//! Decoding the sample messages straight from the protobuf wire format, into messages the
//! caller keeps and reuses: what replay does for every record. Same results as `prost`'s
//! generated `merge` for every payload `prost` accepts (a test compares both on random
//! messages and on garbage): the last value of a scalar field wins, repeated doubles are
//! appended (packed or not), unknown fields are skipped, a wrong wire type or a cut-short
//! field is an error; unknown groups (wire types 3 and 4, deprecated since proto2) are
//! skipped as `prost` does. Never panics, never allocates beyond the fields' own contents.
//!
//! [`WireMerge::merge_wire`] does not clear the message first (like `prost`'s `merge`);
//! call `clear()` (from `prost::Message`) before reusing one.

use crate::{
    read_varint, ActuatorEncoder, AuxEncoders, ControllerEstimate, CurrentCommand, MotorCurrent,
    WireError,
};

/// A field's value as it is on the wire.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WireValue<'a> {
    Varint(u64),
    Fixed64(u64),
    Bytes(&'a [u8]),
    Fixed32(u32),
    /// A group (its contents skipped).
    Group,
}

impl WireValue<'_> {
    fn wire_type(&self) -> u8 {
        match self {
            Self::Varint(_) => 0,
            Self::Fixed64(_) => 1,
            Self::Bytes(_) => 2,
            Self::Group => 3,
            Self::Fixed32(_) => 5,
        }
    }
}

/// The fields of a payload in wire order: `(field number, value, byte offset)`.
#[derive(Debug, Clone)]
pub struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    /// The fields of `buf`.
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    #[inline(always)]
    fn take(&mut self, n: usize, at: usize) -> Result<&'a [u8], WireError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or(WireError::Truncated(at))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    #[inline(always)]
    fn next_field(&mut self) -> Result<(u64, WireValue<'a>, usize), WireError> {
        let at = self.pos;
        let tag = read_varint(self.buf, &mut self.pos)?;
        if tag > u64::from(u32::MAX) {
            return Err(WireError::FieldNumber(at));
        }
        let field = tag >> 3;
        let value = match (tag & 7) as u8 {
            0 => WireValue::Varint(read_varint(self.buf, &mut self.pos)?),
            1 => {
                let b = self.take(8, at)?;
                WireValue::Fixed64(u64::from_le_bytes(
                    b.try_into().map_err(|_| WireError::Truncated(at))?,
                ))
            }
            2 => {
                let len = read_varint(self.buf, &mut self.pos)?;
                let len = usize::try_from(len).map_err(|_| WireError::Truncated(at))?;
                WireValue::Bytes(self.take(len, at)?)
            }
            5 => {
                let b = self.take(4, at)?;
                WireValue::Fixed32(u32::from_le_bytes(
                    b.try_into().map_err(|_| WireError::Truncated(at))?,
                ))
            }
            3 => {
                self.skip_group(field, at, 0)?;
                WireValue::Group
            }
            wire_type => {
                return Err(WireError::WireType {
                    field,
                    wire_type,
                    offset: at,
                })
            }
        };
        if field == 0 {
            return Err(WireError::WireType {
                field,
                wire_type: value.wire_type(),
                offset: at,
            });
        }
        Ok((field, value, at))
    }
}

impl Fields<'_> {
    /// Skip to the end of group `field` (nested groups included, 100 deep at most).
    fn skip_group(&mut self, field: u64, at: usize, depth: u32) -> Result<(), WireError> {
        if depth >= 100 {
            return Err(WireError::WireType {
                field,
                wire_type: 3,
                offset: at,
            });
        }
        loop {
            if self.pos >= self.buf.len() {
                return Err(WireError::Truncated(at));
            }
            let inner_at = self.pos;
            let tag = read_varint(self.buf, &mut self.pos)?;
            if tag > u64::from(u32::MAX) {
                return Err(WireError::FieldNumber(inner_at));
            }
            let inner = tag >> 3;
            if inner == 0 {
                return Err(WireError::FieldNumber(inner_at));
            }
            match (tag & 7) as u8 {
                0 => {
                    read_varint(self.buf, &mut self.pos)?;
                }
                1 => {
                    self.take(8, inner_at)?;
                }
                2 => {
                    let len = read_varint(self.buf, &mut self.pos)?;
                    let len = usize::try_from(len).map_err(|_| WireError::Truncated(inner_at))?;
                    self.take(len, inner_at)?;
                }
                3 => self.skip_group(inner, inner_at, depth + 1)?,
                4 if inner == field => return Ok(()),
                5 => {
                    self.take(4, inner_at)?;
                }
                wire_type => {
                    return Err(WireError::WireType {
                        field: inner,
                        wire_type,
                        offset: inner_at,
                    })
                }
            }
        }
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = Result<(u64, WireValue<'a>, usize), WireError>;

    #[inline(always)]
    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.buf.len() {
            return None;
        }
        let r = self.next_field();
        if r.is_err() {
            // Stop after an error.
            self.pos = self.buf.len();
        }
        Some(r)
    }
}

/// The field had another wire type than its declaration.
fn mistyped(field: u64, value: &WireValue<'_>, at: usize) -> WireError {
    WireError::WireType {
        field,
        wire_type: value.wire_type(),
        offset: at,
    }
}

#[inline]
fn uint64(field: u64, v: &WireValue<'_>, at: usize) -> Result<u64, WireError> {
    match *v {
        WireValue::Varint(x) => Ok(x),
        _ => Err(mistyped(field, v, at)),
    }
}

#[inline]
fn double(field: u64, v: &WireValue<'_>, at: usize) -> Result<f64, WireError> {
    match *v {
        WireValue::Fixed64(x) => Ok(f64::from_bits(x)),
        _ => Err(mistyped(field, v, at)),
    }
}

/// A `repeated double`: packed (one length-delimited run) or one value per field.
#[inline]
fn doubles(field: u64, v: &WireValue<'_>, at: usize, out: &mut Vec<f64>) -> Result<(), WireError> {
    match *v {
        WireValue::Fixed64(x) => out.push(f64::from_bits(x)),
        WireValue::Bytes(b) => {
            if b.len() % 8 != 0 {
                return Err(WireError::Truncated(at));
            }
            out.extend(b.chunks_exact(8).map(|c| {
                let mut w = [0u8; 8];
                w.copy_from_slice(c);
                f64::from_le_bytes(w)
            }));
        }
        _ => return Err(mistyped(field, v, at)),
    }
    Ok(())
}

/// Merge a payload into a message (module docs).
pub trait WireMerge {
    /// Merge the fields of `buf` into `self`.
    fn merge_wire(&mut self, buf: &[u8]) -> Result<(), WireError>;
}

/// Walk the fields of `buf`: the stamp (`index`, `time_ns`, fields 1 and 2 of every
/// flexlab message) into its two places, every other field to `other`.
#[inline(always)]
fn merge_stamped(
    buf: &[u8],
    index: &mut u64,
    time_ns: &mut u64,
    mut other: impl FnMut(u64, &WireValue<'_>, usize) -> Result<(), WireError>,
) -> Result<(), WireError> {
    for f in Fields::new(buf) {
        let (field, v, at) = f?;
        match field {
            1 => *index = uint64(field, &v, at)?,
            2 => *time_ns = uint64(field, &v, at)?,
            _ => other(field, &v, at)?,
        }
    }
    Ok(())
}

impl WireMerge for MotorCurrent {
    fn merge_wire(&mut self, buf: &[u8]) -> Result<(), WireError> {
        let current = &mut self.current;
        merge_stamped(buf, &mut self.index, &mut self.time_ns, |field, v, at| {
            if field == 3 {
                *current = Some(double(field, v, at)?);
            }
            Ok(())
        })
    }
}

impl WireMerge for ActuatorEncoder {
    fn merge_wire(&mut self, buf: &[u8]) -> Result<(), WireError> {
        let (position, velocity) = (&mut self.position, &mut self.velocity);
        merge_stamped(buf, &mut self.index, &mut self.time_ns, |field, v, at| {
            match field {
                3 => *position = Some(double(field, v, at)?),
                4 => *velocity = Some(double(field, v, at)?),
                _ => {}
            }
            Ok(())
        })
    }
}

impl WireMerge for AuxEncoders {
    fn merge_wire(&mut self, buf: &[u8]) -> Result<(), WireError> {
        let positions = &mut self.positions;
        merge_stamped(buf, &mut self.index, &mut self.time_ns, |field, v, at| {
            if field == 3 {
                doubles(field, v, at, positions)?;
            }
            Ok(())
        })
    }
}

impl WireMerge for CurrentCommand {
    fn merge_wire(&mut self, buf: &[u8]) -> Result<(), WireError> {
        let (current, saturated) = (&mut self.current, &mut self.saturated);
        merge_stamped(buf, &mut self.index, &mut self.time_ns, |field, v, at| {
            match field {
                3 => *current = Some(double(field, v, at)?),
                4 => *saturated = uint64(field, v, at)? != 0,
                _ => {}
            }
            Ok(())
        })
    }
}

impl WireMerge for ControllerEstimate {
    fn merge_wire(&mut self, buf: &[u8]) -> Result<(), WireError> {
        let Self {
            index,
            time_ns,
            disturbance,
            reaction_force,
            state,
            command,
            mode,
            target,
        } = self;
        merge_stamped(buf, index, time_ns, |field, v, at| {
            match field {
                3 => *disturbance = Some(double(field, v, at)?),
                4 => *reaction_force = Some(double(field, v, at)?),
                5 => doubles(field, v, at, state)?,
                6 => *command = Some(double(field, v, at)?),
                7 => match *v {
                    WireValue::Bytes(b) => {
                        let s = std::str::from_utf8(b).map_err(|_| WireError::Utf8(at))?;
                        mode.clear();
                        mode.push_str(s);
                    }
                    _ => return Err(mistyped(field, v, at)),
                },
                8 => *target = Some(double(field, v, at)?),
                _ => {}
            }
            Ok(())
        })
    }
}
