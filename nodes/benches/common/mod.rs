//! What the benchmarks over zenoh share: the machine's own timer baseline, printed beside
//! each real-time figure so a reader can tell the machine's jitter from flexlab's.

use std::time::{Duration, Instant};

/// A bare sleep loop to absolute deadlines at `ts` for `seconds`: how late the machine
/// wakes up with nothing else of flexlab running.
pub fn timer_baseline(ts: f64, seconds: f64) {
    let period = Duration::from_secs_f64(ts);
    let n = (seconds / ts).round() as usize;
    let mut late = Vec::with_capacity(n);
    let start = Instant::now();
    for k in 1..=n {
        let deadline = start + period * k as u32;
        if let Some(d) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        late.push(Instant::now().saturating_duration_since(deadline));
    }
    late.sort();
    let q = |p: f64| late[((late.len() - 1) as f64 * p) as usize].as_secs_f64() * 1e6;
    let missed = late.iter().filter(|l| **l > period).count();
    println!(
        "  machine baseline ({seconds} s of a bare {:.0} Hz sleep loop): wake-up late p50 {:.1} µs, \
         p99 {:.1} µs, max {:.1} µs; {missed} of {n} wake-ups more than a period late",
        1.0 / ts,
        q(0.5),
        q(0.99),
        q(1.0),
    );
}
