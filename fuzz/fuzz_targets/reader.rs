//! Any bytes through the session reader: errors, never a panic, a hang or an allocation
//! beyond what the input holds. The body is `flexlab_tests::fuzz_bodies::read_any`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = flexlab_tests::fuzz_bodies::read_any(data);
});
