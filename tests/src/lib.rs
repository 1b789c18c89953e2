//! End-to-end tests live in `tests/tests/`. The library holds the bodies of the cargo-fuzz
//! targets (`fuzz/`), so the regular test suite runs them too (`tests/tests/fuzz_bodies.rs`:
//! the broken-file corpus and seeded random inputs) and they cannot rot unbuilt.

pub mod fuzz_bodies;
pub mod ros2_bag;
