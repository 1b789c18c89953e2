//! A seeded run of 1 000 mutants of a ROS 2 bag with uncompressed chunks through the
//! importer: never a panic, never an output left behind, every error naming the bag, and
//! bounded memory (docs/import.md, "What holds on hostile input").
//!
//! In-process, through `flexlab_import::import` — the library call `flexlab import` makes
//! (the CLI adds only argument parsing, the temporary name and the rename, which
//! `cli/tests/import.rs` runs as a process on the mutant of the issue): 1 000 processes of
//! the debug binary would cost more CI time than the imports themselves, and in-process
//! the peak resident memory (`VmHWM`) is this test's own. It is the only test of its
//! binary, so no other test's allocations count towards that peak.

use std::path::PathBuf;

use flexlab_tests::fuzz_bodies::import_bag;
use flexlab_tests::ros2_bag::{bag, message_length_fields};

/// xorshift64*: a seeded stream, the same on every machine.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Peak resident memory of this process (kB), from /proc/self/status.
fn peak_rss_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// Peak RSS the run may reach: the test binary, one bag, one output session being
/// written, the reader's buffers (19 MB measured); far below what one length taken at its
/// word would cost (a record may declare up to 256 MiB).
const PEAK_LIMIT_KB: u64 = 64 * 1024;

#[test]
fn a_thousand_mutants_of_a_bag_import_or_fail_cleanly_in_bounded_memory() {
    let dir = std::env::temp_dir().join(format!("flexlab-import-mutants-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let good = bag(300, 4096);
    let lengths = message_length_fields(&good);
    assert!(lengths.len() >= 600, "{} message records", lengths.len());
    // The unchanged bag imports whole (the mutants, cut or not, run under every policy:
    // the body picks it by the input's length).
    let r = import_bag(&good, &dir).expect("the unchanged bag imports");
    assert_eq!(r.timing.samples, 300, "{:?}", r.timing);

    let mut rng = Rng(0x1a6b_a6f0_0d5e_ed01);
    let (mut ok, mut errors, mut length_errors) = (0u32, 0u32, 0u32);
    let t0 = std::time::Instant::now();
    for n in 0..1000 {
        let mut bytes = good.clone();
        let kind = n % 4;
        match kind {
            // The mutant: one byte of a message record's length changed.
            0 => {
                let at = lengths[rng.below(lengths.len())] + rng.below(8);
                let old = bytes[at];
                while bytes[at] == old {
                    bytes[at] = rng.next() as u8;
                }
            }
            // A few bytes anywhere.
            1 | 2 => {
                for _ in 0..=rng.below(4) {
                    let at = rng.below(bytes.len());
                    bytes[at] = rng.next() as u8;
                }
            }
            // Cut short.
            _ => bytes.truncate(rng.below(bytes.len())),
        }
        match import_bag(&bytes, &dir) {
            Ok(_) => ok += 1,
            Err(e) => {
                errors += 1;
                if kind == 0 {
                    length_errors += 1;
                    let e = e.to_string();
                    assert!(!e.contains("panicked"), "{e}");
                }
            }
        }
    }
    let elapsed = t0.elapsed();
    // Every changed message length is found out (the chunk no longer splits into its
    // records), every cut is (no footer); random bytes mostly land in payloads, which
    // decode to other numbers.
    assert_eq!(
        length_errors, 250,
        "{length_errors} of 250 length mutants refused"
    );
    assert!(errors >= 500 && ok > 0, "{ok} imported, {errors} refused");
    let peak = peak_rss_kb().expect("VmHWM in /proc/self/status");
    eprintln!(
        "1000 mutants: {ok} imported, {errors} refused in {:.1} s; peak RSS {peak} kB",
        elapsed.as_secs_f64()
    );
    assert!(peak < PEAK_LIMIT_KB, "peak RSS {peak} kB");
    let left: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| !p.ends_with("fuzz-bag.mcap"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
