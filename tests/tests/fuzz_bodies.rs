//! The fuzz targets' bodies (`flexlab_tests::fuzz_bodies`) on the broken-file corpus, on
//! structured inputs with known answers, and on seeded random and mutated inputs: never a
//! panic, every error names its source, and well-formed input gives the expected result.

use std::path::PathBuf;

use flexlab_tests::fuzz_bodies::{
    assemble_any, fuzzed_session, import_bag, read_any, replay_fuzzed, NAME,
};
use flexlab_tests::ros2_bag::{bag, message_length_fields};

/// xorshift64*: a seeded stream of bytes, the same on every machine.
struct Bytes(u64);

impl Bytes {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn fill(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.next() as u8).collect()
    }
}

fn corpus() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("corpus");
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

#[test]
fn the_reader_body_reads_the_corpus_and_names_the_source_of_every_error() {
    let mut errors = 0;
    for f in corpus() {
        let bytes = std::fs::read(&f).unwrap();
        let (_, e) = read_any(&bytes);
        if let Some(e) = e {
            errors += 1;
            assert!(e.to_string().starts_with(NAME), "{}: {e}", f.display());
        }
    }
    // Truncated, not MCAP, empty, unknown schema, huge length at least.
    assert!(errors >= 5, "{errors}");
    let (_, e) = read_any(&std::fs::read(corpus_file("huge-length.mcap")).unwrap());
    let e = e.expect("an error").to_string();
    assert!(e.contains("metadata name declares 4294967295 bytes"), "{e}");
}

fn corpus_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("corpus")
        .join(name)
}

/// A session of `samples` complete samples (current, encoder, three aux positions).
fn records(samples: u64) -> Vec<u8> {
    let mut r = Vec::new();
    for k in 0..samples {
        let v = (k as f64 * 1e-5).to_le_bytes();
        for (channel, extra) in [(0u8, 0u8), (1, 64), (2, 3)] {
            let step = u8::from(channel == 0 && k > 0);
            r.push(channel);
            r.push(step);
            r.extend_from_slice(&v);
            r.push(extra);
        }
    }
    r
}

#[test]
fn well_formed_fuzzed_sessions_read_and_replay_whole() {
    let bytes = fuzzed_session(0, &records(300));
    let (n, e) = read_any(&bytes);
    assert!(e.is_none(), "{e:?}");
    assert_eq!(n, 900);
    for flags in [0u8, 1] {
        let mut input = vec![flags];
        input.extend(records(300));
        let r = replay_fuzzed(&input).unwrap().unwrap();
        assert_eq!(r.file, NAME);
        assert_eq!(r.summary.frames, 300, "flags {flags}");
        assert!(r.gaps.is_empty() && r.read_error.is_none(), "{r:?}");
    }
}

#[test]
fn the_frames_body_releases_every_complete_sample_in_order() {
    // Indexes 0..100, each with a current (kind 0) and an encoder (kind 1) record.
    let mut input = Vec::new();
    for k in 0u16..100 {
        for kind in [0u8, 1] {
            input.extend_from_slice(&k.to_le_bytes());
            input.extend([7, kind]);
        }
    }
    assert_eq!(assemble_any(&input), (0..100).collect::<Vec<u64>>());
    // Random records: the body itself asserts the order.
    let mut rng = Bytes(0x5eed_f00d);
    for _ in 0..300 {
        let n = (rng.next() % 2000) as usize;
        let _ = assemble_any(&rng.fill(n));
    }
}

#[test]
fn random_and_mutated_inputs_give_errors_that_name_their_source() {
    let mut rng = Bytes(0x00c0_ffee);
    let good = fuzzed_session(1, &records(200));
    for _ in 0..300 {
        // A well-formed session with a few bytes changed, or cut short.
        let mut bytes = good.clone();
        for _ in 0..(1 + rng.next() % 4) {
            let at = (rng.next() % bytes.len() as u64) as usize;
            bytes[at] = rng.next() as u8;
        }
        if rng.next().is_multiple_of(4) {
            bytes.truncate((rng.next() % bytes.len() as u64) as usize);
        }
        if let (_, Some(e)) = read_any(&bytes) {
            assert!(e.to_string().starts_with(NAME), "{e}");
        }
    }
    for _ in 0..150 {
        let n = (rng.next() % 3000) as usize;
        match replay_fuzzed(&rng.fill(n)) {
            None => assert_eq!(n, 0),
            Some(Ok(r)) => assert_eq!(r.file, NAME),
            Some(Err(e)) => assert!(e.to_string().starts_with(NAME), "{e}"),
        }
    }
}

#[test]
fn the_reader_and_import_bodies_take_uncompressed_ros2_bags_and_their_mutants() {
    let good = bag(120, 2048);
    // The reader: a bag is all foreign channels (no flexlab message, no error).
    assert!(matches!(read_any(&good), (0, None)));
    let dir = std::env::temp_dir().join(format!("flexlab-fuzz-bodies-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let r = import_bag(&good, &dir).expect("the bag imports");
    assert_eq!(r.timing.samples, 120);
    let lengths = message_length_fields(&good);
    let mut rng = Bytes(0x0b06_5eed);
    for n in 0..120 {
        let mut bytes = good.clone();
        if n % 2 == 0 {
            // A message record's length, one byte changed.
            let at = lengths[(rng.next() % lengths.len() as u64) as usize] + n % 8;
            bytes[at] ^= 1 + (rng.next() % 255) as u8;
            let e = import_bag(&bytes, &dir).expect_err("a changed length is refused");
            assert!(e.to_string().contains("fuzz-bag.mcap"), "{e}");
        } else {
            let at = (rng.next() % bytes.len() as u64) as usize;
            bytes[at] = rng.next() as u8;
            // The body itself asserts: no leftover output, errors naming the bag.
            let _ = import_bag(&bytes, &dir);
        }
        if let (_, Some(e)) = read_any(&bytes) {
            assert!(e.to_string().starts_with(NAME), "{e}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
