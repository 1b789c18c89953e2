//! Any bytes as a ROS 2 bag through the importer (`flexlab_import::import`, the call
//! `flexlab import` makes): an import or an error naming the bag, never a panic, a hang, an
//! allocation beyond what the input holds, or an output left behind. Seed it with a bag of
//! uncompressed chunks without CRCs, so mutations reach the record lengths and the CDR
//! decoder: `cargo run -p flexlab-tests --example ros2_bag -- fuzz/corpus/import/bag.mcap`.
//! The body is `flexlab_tests::fuzz_bodies::import_bag`.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

/// A folder of this process for the bag and the output.
fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = std::env::temp_dir().join(format!("flexlab-fuzz-import-{}", std::process::id()));
        std::fs::create_dir_all(&d).expect("a temporary folder");
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let _ = flexlab_tests::fuzz_bodies::import_bag(data, dir());
});
