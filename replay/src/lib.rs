//! Replay of logged sessions: reassemble per-sample frames from interleaved
//! channels ([`frames`]), run the same pipeline code as online, compare with the logged
//! estimates bit for bit and with the auxiliary encoders.

pub mod compare;
pub mod engine;
pub mod frames;
pub mod gaps;
pub mod identify;
pub mod log;
pub mod outputs;
pub mod params;
pub mod rigid;
pub mod session;
pub mod simulated;
pub mod sink;

/// The one line an error reads as (what `flexlab` prints after `error: `, and the Python
/// package's exceptions carry): the error and its causes, `: `-separated, a cause whose
/// text the message already carries left out (the libraries' errors name their source in
/// their own message).
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}
