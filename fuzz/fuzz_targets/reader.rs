//! Any bytes through the session reader: errors, never a panic or a hang.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let reader = flexlab_recorder::SessionReader::new(std::io::Cursor::new(data.to_vec()), "fuzz")
        .skip_damaged_chunks(true);
    for m in reader.take(100_000) {
        if m.is_err() {
            break;
        }
    }
});
