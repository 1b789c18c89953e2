//! Any record sequence through frame reassembly: frames come out in index order, never a
//! panic, memory bounded by the window. The body is
//! `flexlab_tests::fuzz_bodies::assemble_any`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = flexlab_tests::fuzz_bodies::assemble_any(data);
});
