//! Per-sender sequence tracking: every message carries its sender's sequence number, so
//! a receiver sees gaps (loss) and duplicates instead of trusting the transport.

use std::collections::HashMap;

#[derive(Default, Debug)]
pub struct SeqTracker {
    /// Highest sequence number seen per sender.
    last: HashMap<String, u64>,
    pub gaps: u64,
    pub duplicates: u64,
    /// Of `gaps`, the messages a sender had sent before the first one seen from it: what
    /// a late joiner missed before the history it got.
    pub missed_before_first: u64,
}

/// What one arrival means.
#[derive(Debug, PartialEq, Eq)]
pub enum Arrival {
    InOrder,
    /// `missing` messages were skipped before this one.
    AfterGap {
        missing: u64,
    },
    /// Seen before (or older than the newest): not delivered again.
    Duplicate,
}

impl SeqTracker {
    /// Publishers number from 0.
    pub fn observe(&mut self, sender: &str, seq: u64) -> Arrival {
        let arrival = match self.last.get(sender) {
            None if seq == 0 => Arrival::InOrder,
            None => Arrival::AfterGap { missing: seq },
            Some(&last) if seq == last + 1 => Arrival::InOrder,
            Some(&last) if seq <= last => Arrival::Duplicate,
            Some(&last) => Arrival::AfterGap { missing: seq - last - 1 },
        };
        match arrival {
            Arrival::Duplicate => self.duplicates += 1,
            Arrival::AfterGap { missing } => {
                self.gaps += missing;
                if !self.last.contains_key(sender) {
                    self.missed_before_first += missing;
                }
                self.last.insert(sender.to_string(), seq);
            }
            Arrival::InOrder => {
                self.last.insert(sender.to_string(), seq);
            }
        }
        arrival
    }

    /// Highest sequence number seen from `sender`.
    pub fn last(&self, sender: &str) -> Option<u64> {
        self.last.get(sender).copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_gaps_and_duplicates() {
        let mut t = SeqTracker::default();
        assert_eq!(t.observe("a", 0), Arrival::InOrder);
        assert_eq!(t.observe("a", 1), Arrival::InOrder);
        assert_eq!(t.observe("a", 4), Arrival::AfterGap { missing: 2 });
        assert_eq!(t.observe("a", 3), Arrival::Duplicate);
        assert_eq!(t.observe("b", 0), Arrival::InOrder);
        assert_eq!((t.gaps, t.duplicates, t.last("a")), (2, 1, Some(4)));
        assert_eq!(t.missed_before_first, 0, "both senders were seen from their first message");
    }

    #[test]
    fn a_late_joiner_counts_what_it_missed_before_its_first_message_apart() {
        let mut t = SeqTracker::default();
        assert_eq!(t.observe("a", 7), Arrival::AfterGap { missing: 7 });
        assert_eq!(t.observe("a", 9), Arrival::AfterGap { missing: 1 });
        assert_eq!((t.gaps, t.missed_before_first), (8, 7));
    }
}
