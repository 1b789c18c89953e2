//! The reproducer of `import/UPSTREAM-mcap-linear-reader.md`: mcap 0.26's sans-io
//! `LinearReader` trusts the length of a record inside an uncompressed chunk. The smallest
//! file that shows it, built here (`FLEXLAB_MCAP_REPRO=FILE` keeps a copy to attach to the
//! report), makes mcap's reader panic in a build with overflow checks, while the recorder's
//! reader — the one `flexlab import` now reads bags through — refuses it with an error
//! naming the record (docs/import.md, "What holds on hostile input").

use flexlab_recorder::SessionReader;
use mcap::sans_io::{LinearReadEvent, LinearReader};

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

fn record(out: &mut Vec<u8>, opcode: u8, declared: u64, body: &[u8]) {
    out.push(opcode);
    out.extend_from_slice(&declared.to_le_bytes());
    out.extend_from_slice(body);
}

fn string(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

/// Magic, header, one uncompressed chunk (CRC 0: not computed) holding one message record
/// of 22 bytes whose length field says 38, data end, footer, magic: 160 bytes. The 16 bytes
/// the length claims beyond the chunk are there in the file (the data end and the footer
/// after it), so the reader does not stop at the end of the input.
pub fn reproducer() -> Vec<u8> {
    let mut f = MAGIC.to_vec();
    let mut header = Vec::new();
    string(&mut header, "");
    string(&mut header, "repro");
    record(&mut f, 0x01, header.len() as u64, &header);
    // Message: channel 1, sequence 0, log time 0, publish time 0, no payload.
    let message_body = [0u8; 22];
    let mut records = Vec::new();
    record(&mut records, 0x05, 22 + 16, &message_body);
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message start time
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message end time
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes()); // uncompressed size
    chunk.extend_from_slice(&0u32.to_le_bytes()); // uncompressed CRC: none
    string(&mut chunk, ""); // compression: none
    chunk.extend_from_slice(&(records.len() as u64).to_le_bytes()); // records length
    chunk.extend_from_slice(&records);
    record(&mut f, 0x06, chunk.len() as u64, &chunk);
    record(&mut f, 0x0f, 4, &0u32.to_le_bytes()); // data end, CRC none
    record(&mut f, 0x02, 20, &[0u8; 20]); // footer: no summary
    f.extend_from_slice(MAGIC);
    f
}

/// mcap's linear reader over `file`, as the importer used it (records inside chunks):
/// how many records it yielded, or its error.
fn mcap_linear(file: &[u8]) -> Result<u64, String> {
    let mut r = LinearReader::new();
    let (mut pos, mut records) = (0usize, 0u64);
    while let Some(event) = r.next_event() {
        match event.map_err(|e| e.to_string())? {
            LinearReadEvent::ReadRequest(n) => {
                let k = n.min(file.len() - pos);
                r.insert(n)[..k].copy_from_slice(&file[pos..pos + k]);
                r.notify_read(k);
                pos += k;
            }
            LinearReadEvent::Record { .. } => records += 1,
        }
    }
    Ok(records)
}

#[test]
fn mcaps_linear_reader_trusts_a_record_length_inside_an_uncompressed_chunk() {
    let file = reproducer();
    assert_eq!(file.len(), 160);
    if let Some(p) = std::env::var_os("FLEXLAB_MCAP_REPRO") {
        std::fs::write(p, &file).unwrap();
    }
    // The recorder's reader splits the chunk itself and checks the length first.
    let mut reader = SessionReader::new(std::io::Cursor::new(&file), "repro.mcap");
    let e = reader.find_map(Result::err).expect("refused").to_string();
    assert_eq!(
        e,
        "repro.mcap: record 0 of chunk 0 (file record 1) at byte 30: record at chunk byte 0 \
         overruns the chunk"
    );
    // mcap 0.26: `compressed_remaining -= 9 + len` with len past the chunk.
    std::panic::set_hook(Box::new(|_| {}));
    let outcome = std::panic::catch_unwind(|| mcap_linear(&file));
    let _ = std::panic::take_hook();
    if cfg!(debug_assertions) {
        // Overflow checks on (the dev profile): "attempt to subtract with overflow". When
        // this fails, mcap has been fixed: update UPSTREAM-mcap-linear-reader.md.
        let panic = outcome.expect_err("mcap's linear reader no longer panics");
        let text = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        assert!(text.contains("subtract with overflow"), "{text}");
    }
}
