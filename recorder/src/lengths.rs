//! The length prefixes inside an MCAP record, checked against the record's own size before
//! the `mcap` crate parses it.
//!
//! mcap's parser reserves a string's or byte array's declared length before it reads the
//! bytes, so a record claiming a 4 GiB topic in 40 bytes made the reader allocate 4 GiB
//! (found by the `reader` fuzz target). [`lengths_fit`] walks the fixed layout of each
//! record kind the reader hands to mcap (MCAP specification, "Records") and refuses any
//! prefix that runs past the end of the record, so a parse never asks for more memory than
//! the record holds.

use mcap::records::op;

/// A cursor over a record body that only checks sizes.
struct Walk<'a> {
    body: &'a [u8],
    pos: usize,
}

/// Widths of the length prefixes: strings, maps and most byte arrays have a `u32`, chunk
/// records and attachment data a `u64`.
const U32: usize = 4;
const U64: usize = 8;

impl<'a> Walk<'a> {
    fn left(&self) -> usize {
        self.body.len() - self.pos
    }

    /// The next `n` bytes (a fixed-size field, `what`).
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if n > self.left() {
            return Err(format!(
                "{what} needs {n} bytes, the record has {} left",
                self.left()
            ));
        }
        let field = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(field)
    }

    /// A field of `width`-byte little-endian length, then that many bytes.
    fn prefixed(&mut self, width: usize, what: &str) -> Result<&'a [u8], String> {
        let mut len = [0u8; 8];
        len[..width].copy_from_slice(self.take(width, what)?);
        let n = u64::from_le_bytes(len);
        if n > self.left() as u64 {
            return Err(format!(
                "{what} declares {n} bytes, the record has {} left",
                self.left()
            ));
        }
        self.take(n as usize, what)
    }

    /// A `Map<string, string>`: a `u32` byte length, then key/value strings within it.
    fn string_map(&mut self, what: &str) -> Result<(), String> {
        let mut inner = Walk {
            body: self.prefixed(U32, what)?,
            pos: 0,
        };
        while inner.left() > 0 {
            inner.prefixed(U32, &format!("{what} key"))?;
            inner.prefixed(U32, &format!("{what} value"))?;
        }
        Ok(())
    }
}

/// Whether every length prefix of a record of kind `opcode` fits in `body`; the error
/// names the field. Kinds without length prefixes (and unknown kinds) always fit.
pub(crate) fn lengths_fit(opcode: u8, body: &[u8]) -> Result<(), String> {
    let mut w = Walk { body, pos: 0 };
    match opcode {
        op::HEADER => {
            w.prefixed(U32, "header profile")?;
            w.prefixed(U32, "header library")?;
        }
        op::SCHEMA => {
            w.take(2, "schema id")?;
            w.prefixed(U32, "schema name")?;
            w.prefixed(U32, "schema encoding")?;
            w.prefixed(U32, "schema data")?;
        }
        op::CHANNEL => {
            w.take(4, "channel ids")?;
            w.prefixed(U32, "channel topic")?;
            w.prefixed(U32, "channel message encoding")?;
            w.string_map("channel metadata")?;
        }
        op::CHUNK => {
            w.take(28, "chunk times, size and CRC")?;
            w.prefixed(U32, "chunk compression")?;
            w.prefixed(U64, "chunk records")?;
        }
        op::ATTACHMENT => {
            w.take(16, "attachment times")?;
            w.prefixed(U32, "attachment name")?;
            w.prefixed(U32, "attachment media type")?;
            w.prefixed(U64, "attachment data")?;
        }
        op::METADATA => {
            w.prefixed(U32, "metadata name")?;
            w.string_map("metadata")?;
        }
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn string(s: &str) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s.as_bytes());
        v
    }

    fn metadata(name: &str, entries: &[(&str, &str)]) -> Vec<u8> {
        let mut map = Vec::new();
        for (k, v) in entries {
            map.extend(string(k));
            map.extend(string(v));
        }
        let mut body = string(name);
        body.extend((map.len() as u32).to_le_bytes());
        body.extend(map);
        body
    }

    #[test]
    fn well_formed_records_fit_and_mcap_parses_them() {
        let body = metadata("flexlab.rig", &[("rig_id", "lab1"), ("revision", "1")]);
        assert_eq!(lengths_fit(op::METADATA, &body), Ok(()));
        assert!(mcap::parse_record(op::METADATA, &body).is_ok());
        let mut header = string("flexlab");
        header.extend(string("flexlab-recorder"));
        assert_eq!(lengths_fit(op::HEADER, &header), Ok(()));
        assert!(mcap::parse_record(op::HEADER, &header).is_ok());
    }

    #[test]
    fn a_prefix_past_the_end_is_named() {
        // The record's name claims u32::MAX bytes.
        let mut body = metadata("x", &[]);
        body[..4].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = lengths_fit(op::METADATA, &body).unwrap_err();
        assert!(e.contains("metadata name declares 4294967295 bytes"), "{e}");
        // A value inside the map.
        let mut body = metadata("x", &[("k", "v")]);
        let value_len_at = body.len() - 5;
        body[value_len_at..value_len_at + 4].copy_from_slice(&1000u32.to_le_bytes());
        let e = lengths_fit(op::METADATA, &body).unwrap_err();
        assert!(e.contains("metadata value declares 1000 bytes"), "{e}");
        // A chunk's compression string; a truncated fixed part.
        let mut chunk = vec![0u8; 28];
        chunk.extend((u32::MAX - 1).to_le_bytes());
        let e = lengths_fit(op::CHUNK, &chunk).unwrap_err();
        assert!(e.contains("chunk compression declares"), "{e}");
        let e = lengths_fit(op::CHANNEL, &[0, 0, 0]).unwrap_err();
        assert!(
            e.contains("channel ids needs 4 bytes, the record has 3 left"),
            "{e}"
        );
    }
}
