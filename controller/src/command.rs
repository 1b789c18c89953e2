//! The current command every online law returns (docs/method.md §2: clipped to the
//! limit and held over `[t_k, t_{k+1})`).

use serde::{Deserialize, Serialize};

/// One sample's current command.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Command {
    /// The current to apply (A), already clipped to `±current_limit`.
    pub current: f64,
    /// True when the unclipped command exceeded the limit.
    pub saturated: bool,
}

impl Command {
    /// `sat(u)`: clip `u` to `±limit` and flag the clipping.
    #[inline]
    pub fn saturate(u: f64, limit: f64) -> Self {
        // `limit` is positive (every law checks it), so this is `clamp` without its
        // assertion; a NaN passes through unchanged, as with `clamp`.
        let current = if u > limit {
            limit
        } else if u < -limit {
            -limit
        } else {
            u
        };
        Self {
            current,
            saturated: current != u,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn saturation_clips_and_flags() {
        assert_eq!(
            Command::saturate(0.5, 2.0),
            Command {
                current: 0.5,
                saturated: false
            }
        );
        assert_eq!(
            Command::saturate(-3.0, 2.0),
            Command {
                current: -2.0,
                saturated: true
            }
        );
        assert!(!Command::saturate(2.0, 2.0).saturated);
    }
}
