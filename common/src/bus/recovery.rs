//! What the zenoh bus keeps so that a reliable stream survives a restarted router or a
//! cut link: zenoh-ext's `AdvancedPublisher` cache of the last messages sent, with
//! heartbeats that tell subscribers the newest sequence number, and the
//! `AdvancedSubscriber`'s recovery of what it missed from that cache (and, for a late
//! joiner, the history the cache still holds).

use std::time::Duration;

/// The recovery settings every reliable publisher and subscriber of a process uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Recovery {
    /// Recovery on: advanced publishers and subscribers; off: plain zenoh ones (no cache;
    /// a loss fails the receiver, as before recovery existed).
    pub enabled: bool,
    /// At most this many messages per publisher's cache...
    pub cache_messages: usize,
    /// ...and about this many bytes: the count is sized from a stream's first message
    /// (a stream carries one schema, so its messages are of one size class).
    pub cache_bytes: usize,
    /// How often a publisher announces its newest sequence number, so that a subscriber
    /// also recovers a lost tail (no later message would show the gap).
    pub heartbeat: Duration,
    /// How long a subscriber keeps asking a cache again for messages zenoh-ext's own
    /// recovery gave up (`refill.rs`): past a dead session's 10 s lease, below the
    /// runtime's 30 s wait for a stream's tail.
    pub patience: Duration,
}

/// Default byte budget per publisher: 256 MiB, about 440 Go1 tasks of 600 KB.
pub const DEFAULT_CACHE_BYTES: usize = 256 << 20;
/// Default message bound per publisher (small messages: control streams, sine tasks).
pub const DEFAULT_CACHE_MESSAGES: usize = 4096;

impl Default for Recovery {
    fn default() -> Self {
        Recovery {
            enabled: true,
            cache_messages: DEFAULT_CACHE_MESSAGES,
            cache_bytes: DEFAULT_CACHE_BYTES,
            heartbeat: Duration::from_millis(500),
            patience: Duration::from_secs(20),
        }
    }
}

impl Recovery {
    /// Plain zenoh publishing: no cache, no recovery.
    pub fn off() -> Recovery {
        Recovery { enabled: false, ..Recovery::default() }
    }

    /// The cache's length in messages for a stream whose messages are `message_len` bytes.
    pub fn cache_for(&self, message_len: usize) -> usize {
        (self.cache_bytes / message_len.max(1)).clamp(1, self.cache_messages.max(1))
    }

    /// What the settings can cover, for an error after a loss they did not.
    pub fn describe(&self) -> String {
        if self.enabled {
            format!(
                "each publisher's recovery cache holds at most {} messages and about {} MB \
                 (--recovery-cache-messages, --recovery-cache-mb)",
                self.cache_messages,
                self.cache_bytes >> 20
            )
        } else {
            "recovery is off (--no-recovery)".to_string()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cache_holds_the_byte_budget_in_messages_within_the_message_bound() {
        let r = Recovery::default();
        assert_eq!(r.cache_for(600_000), (256 << 20) / 600_000, "Go1 tasks: the bytes bind");
        assert_eq!(r.cache_for(100), DEFAULT_CACHE_MESSAGES, "small messages: the count binds");
        assert_eq!(Recovery { cache_bytes: 10, ..r }.cache_for(600_000), 1, "never an empty cache");
        assert_eq!(r.cache_for(0), DEFAULT_CACHE_MESSAGES);
    }
}
