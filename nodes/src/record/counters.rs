//! The recorder's live per-channel counters.

/// Live counters of one channel, as messages arrive (the authoritative gap report is the
/// log layer's, at close).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ChannelCounters {
    /// Messages accepted and written.
    pub messages: u64,
    /// Payload bytes written.
    pub bytes: u64,
    /// First and last sample index written.
    pub first_index: Option<u64>,
    pub last_index: Option<u64>,
    /// Indices skipped (`index > last + 1` adds `index − last − 1`), saturating.
    pub missing: u64,
    /// Messages whose index was not above the last one (repeats, or a rig that restarted
    /// its numbering).
    pub repeated: u64,
    /// Messages kept off the channel (unreadable, undecodable, implausible).
    pub quarantined: u64,
}

impl ChannelCounters {
    /// A message written on the channel.
    pub fn observe(&mut self, index: u64, bytes: usize, track_gaps: bool) {
        self.messages = self.messages.saturating_add(1);
        self.bytes = self
            .bytes
            .saturating_add(u64::try_from(bytes).unwrap_or(u64::MAX));
        if self.first_index.is_none() {
            self.first_index = Some(index);
        }
        if track_gaps {
            if let Some(last) = self.last_index {
                match last.checked_add(1) {
                    Some(next) if index > next => {
                        self.missing = self.missing.saturating_add(index - next);
                    }
                    Some(next) if index == next => {}
                    _ => self.repeated = self.repeated.saturating_add(1),
                }
            }
        }
        self.last_index = Some(index);
    }

    /// A message kept off the channel.
    pub fn quarantine(&mut self) {
        self.quarantined = self.quarantined.saturating_add(1);
    }

    /// Messages received on the channel: written + quarantined.
    pub fn received(&self) -> u64 {
        self.messages.saturating_add(self.quarantined)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_see_gaps_and_repeats() {
        let mut c = ChannelCounters::default();
        for i in [0, 1, 2, 5, 6, 6, 3, 4] {
            c.observe(i, 10, true);
        }
        assert_eq!(c.messages, 8);
        assert_eq!(c.missing, 2);
        assert_eq!(c.repeated, 2);
        assert_eq!((c.first_index, c.last_index), (Some(0), Some(4)));
    }

    #[test]
    fn counters_at_the_end_of_u64_do_not_overflow() {
        let mut c = ChannelCounters::default();
        for i in [0, u64::MAX, u64::MAX, 0, u64::MAX - 1, u64::MAX] {
            c.observe(i, 10, true);
        }
        // MAX − 1 skipped, then MAX − 2 more: saturated, not wrapped.
        assert_eq!(c.missing, u64::MAX);
        assert_eq!(c.repeated, 2);
    }
}
