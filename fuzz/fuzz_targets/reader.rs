//! Any bytes through the session reader: errors, never a panic, a hang or an allocation
//! beyond what the input holds. Seed it with the broken-file corpus (`tests/corpus/`) and a
//! ROS 2 bag of uncompressed chunks without CRCs, which the importer reads through the same
//! reader: `cargo run -p flexlab-tests --example ros2_bag -- fuzz/corpus/reader/bag.mcap`.
//! The body is `flexlab_tests::fuzz_bodies::read_any`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = flexlab_tests::fuzz_bodies::read_any(data);
});
