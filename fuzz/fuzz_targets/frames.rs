//! Any record sequence through frame reassembly: frames come out in index order, never a
//! panic, memory bounded by the window.
#![no_main]

use flexlab_replay::frames::{Event, FrameAssembler, RecordRef, Signal};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut a = FrameAssembler::new(8);
    let mut last = None;
    for (n, c) in data.chunks_exact(4).enumerate() {
        let index = u64::from(u16::from_le_bytes([c[0], c[1]]));
        let value = f64::from(c[2] as i8) / 7.0;
        let aux = vec![value; (c[3] % 5) as usize];
        let signal = match c[3] % 3 {
            0 => Signal::Current(value),
            1 => Signal::Encoder { position: value, velocity: -value },
            _ => Signal::Aux(&aux),
        };
        a.push(index, index * 1000, signal, RecordRef { channel: "fuzz".into(), record: n as u64 });
        while let Some(e) = a.pop() {
            if let Event::Frame(f) = e {
                assert!(last.is_none_or(|l| f.index > l), "frames out of order");
                last = Some(f.index);
            }
        }
    }
    a.finish();
    while a.pop().is_some() {}
});
