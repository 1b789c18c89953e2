//! Whole replays of well-formed sessions with fuzzed content: the `lab` rig configuration
//! and (on the first byte's low bit) the logged pipeline coefficients, then records whose
//! channel, sample index, time and values come from the fuzzer — NaN, ±Inf and huge values,
//! indexes that jump, repeat or go backwards, times that go backwards, short aux and
//! estimate vectors, set-point and start events. Every one replays to a report or an error,
//! never a panic. The body is `flexlab_tests::fuzz_bodies::replay_fuzzed`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = flexlab_tests::fuzz_bodies::replay_fuzzed(data);
});
