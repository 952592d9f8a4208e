//! Our second chance after zenoh-ext's recovery gives up. zenoh-ext asks the publisher's
//! cache once when it sees a gap; after a cut link that query can go out while the router
//! still routes to the publisher's old, dead session (until its lease ends), and the
//! messages are given up although the cache still holds them. Here a gap in our own
//! sequence numbers (per sender, from the envelope) holds later messages and asks the
//! sender's cache again for just the missing range, with backoff, until the messages
//! arrive, the cache shows it no longer holds them (its oldest is newer), or `patience`
//! runs out. Whatever is still missing then reaches the actor's sequence check, which
//! fails with the clear loss error. A message damaged on the way (its checksum does not
//! match) is asked for the same way, and so is a tail zenoh-ext gave up (its miss
//! listener fires and no later message shows the gap).

use super::zenoh_bus::received;
use super::Received;
use crate::codec;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::{Duration, Instant};
use zenoh::key_expr::OwnedKeyExpr;
use zenoh::sample::Sample;
use zenoh::session::EntityGlobalId;

/// How long one query of a cache may take before it is asked again: short, since a
/// query routed to a dead session gets no answer at all.
const QUERY_TIMEOUT: Duration = Duration::from_secs(3);

pub(super) struct Refilling {
    /// zenoh-ext's deliveries; kept draining while the caches are asked, since a full
    /// queue would stall the session that brings their replies.
    queue: flume::Receiver<Sample>,
    /// The publishers zenoh-ext gave messages up from.
    misses: flume::Receiver<EntityGlobalId>,
    session: zenoh::Session,
    key: OwnedKeyExpr,
    patience: Duration,
    senders: HashMap<String, Position>,
    /// Arrived, not yet looked at (held while a gap was filled).
    incoming: VecDeque<Sample>,
    /// In order, to hand on.
    ready: VecDeque<Received>,
}

/// Where a sender stands: our next sequence number to hand on, and the publisher (and
/// its zenoh-ext number) of the last one handed on.
struct Position {
    next: u64,
    source: Option<(EntityGlobalId, u32)>,
    /// Its messages carry checksums: one without is damaged (seen after a cut link: a
    /// payload that opens as an envelope, its checksum field gone with the rest).
    checksummed: bool,
}

/// What the caches answered of one sender.
#[derive(Default)]
struct Cached {
    by_seq: BTreeMap<u64, Received>,
    oldest: Option<u64>,
}

/// What a message's envelope says of it.
enum Opened {
    /// Whole, or written without a checksum (recordings from before it existed).
    Intact { sender: String, seq: u64, checksummed: bool },
    /// Its body's checksum does not match: damaged on the way.
    Damaged(String, u64),
    /// Not an envelope of ours.
    Unreadable,
}

fn opened(payload: &[u8]) -> Opened {
    match codec::open_checked(payload) {
        Ok(e) => Opened::Intact { checksummed: e.crc.is_some(), sender: e.sender, seq: e.seq },
        Err(codec::CodecError::Damaged { sender, seq, .. }) => Opened::Damaged(sender, seq),
        Err(_) => Opened::Unreadable,
    }
}

fn source_of(sample: &Sample) -> Option<(EntityGlobalId, u32)> {
    sample.source_info().map(|s| (*s.source_id(), s.source_sn()))
}

impl Refilling {
    pub(super) fn new(
        queue: flume::Receiver<Sample>,
        misses: flume::Receiver<EntityGlobalId>,
        session: zenoh::Session,
        key: OwnedKeyExpr,
        patience: Duration,
    ) -> Refilling {
        Refilling {
            queue,
            misses,
            session,
            key,
            patience,
            senders: HashMap::new(),
            incoming: VecDeque::new(),
            ready: VecDeque::new(),
        }
    }

    /// Starts with `history` (a late joiner's query of the caches) as if it had arrived.
    pub(super) fn after(mut self, history: VecDeque<Sample>) -> Refilling {
        self.incoming = history;
        self
    }

    pub(super) async fn recv(&mut self) -> Option<Received> {
        loop {
            if let Some(r) = self.ready.pop_front() {
                return Some(r);
            }
            if let Some(sample) = self.incoming.pop_front() {
                self.arrive(sample).await;
                continue;
            }
            tokio::select! {
                sample = self.queue.recv_async() => match sample {
                    Ok(sample) => self.incoming.push_back(sample),
                    Err(_) => return None,
                },
                Ok(source) = self.misses.recv_async() => self.refill_tail(source).await,
            }
        }
    }

    /// Hands `sample` on, after the messages of its sender that a gap before it lacks.
    async fn arrive(&mut self, sample: Sample) {
        let r = received(&sample);
        let source = source_of(&sample);
        let (sender, seq, damaged, checksummed) = match opened(&r.payload) {
            Opened::Intact { sender, seq, checksummed } => {
                let was = self.senders.get(&sender).is_some_and(|p| p.checksummed);
                (sender, seq, was && !checksummed, checksummed)
            }
            Opened::Damaged(sender, seq) => (sender, seq, true, true),
            // Not ours to judge: the actor rejects (and counts) what it cannot open. If
            // it was damaged on the way, the sender's next message shows the gap.
            Opened::Unreadable => return self.ready.push_back(r),
        };
        // A sender's first message is taken as it comes: zenoh-ext's history at
        // declaration brings what was published before, and a restarted actor's own
        // sequence check knows where it stood.
        let next = self.senders.get(&sender).map_or(seq, |p| p.next);
        if seq < next {
            // Duplicates go on (the actor drops them by number and counts them); a
            // damaged copy of one handed on already is dropped here.
            if !damaged {
                self.ready.push_back(r);
            }
            return;
        }
        let upto = if damaged { seq + 1 } else { seq };
        if upto > next {
            if damaged {
                tracing::warn!(key = %self.key, %sender, seq, "a message damaged on the way; asking its cache for it");
            } else {
                tracing::info!(key = %self.key, %sender, missing = seq - next, "asking the recovery cache again");
            }
            let at = source.map(|(id, sn)| (id, sn, seq));
            let found = self.refill(&sender, next, upto, at).await;
            tracing::info!(key = %self.key, %sender, recovered = found.len(), of = upto - next, "the cache answered");
            let position = self.senders.entry(sender.clone()).or_insert(Position { next, source: None, checksummed });
            if let Some(&last) = found.keys().next_back() {
                position.next = last + 1;
                if last == seq {
                    position.source = source;
                }
            }
            self.ready.extend(found.into_values());
        }
        if !damaged {
            self.senders.insert(sender, Position { next: seq + 1, source, checksummed });
            self.ready.push_back(r);
        }
    }

    /// Messages `from..to` of `sender` from its cache, in order (as many as it holds).
    /// `at` is a publisher, a zenoh-ext number of it and our number of the same message
    /// (the numbers run one to one, so the range to ask for follows).
    async fn refill(
        &mut self,
        sender: &str,
        from: u64,
        to: u64,
        at: Option<(EntityGlobalId, u32, u64)>,
    ) -> BTreeMap<u64, Received> {
        let deadline = Instant::now() + self.patience;
        let mut wait = Duration::from_millis(250);
        let mut found = BTreeMap::new();
        loop {
            let first_missing = (from..to).find(|s| !found.contains_key(s)).unwrap_or(to);
            if first_missing == to {
                return found;
            }
            let selector = match at {
                Some((id, sn, seq)) => {
                    let back = |s: u64| sn.wrapping_sub((seq - s) as u32);
                    cache_selector(&self.key, &id, back(first_missing), Some(back(to - 1)))
                }
                None => format!("{}/@adv/**", self.key),
            };
            let mut cached = self.ask(&selector).await.remove(sender).unwrap_or_default();
            found.extend(cached.by_seq.split_off(&from).into_iter().filter(|(s, _)| *s < to));
            match cached.oldest {
                // The cache has moved past it: no later look will find it.
                Some(oldest) if oldest > first_missing && !found.contains_key(&first_missing) => return found,
                _ if Instant::now() + wait > deadline => return found,
                _ => {}
            }
            if (from..to).all(|s| found.contains_key(&s)) {
                return found;
            }
            self.drain_for(wait).await;
            wait = (wait * 2).min(Duration::from_secs(1));
        }
    }

    /// After zenoh-ext gave up messages of `source`: what its cache holds past the
    /// sender's last one handed on goes on in order (a lost tail shows no gap).
    async fn refill_tail(&mut self, source: EntityGlobalId) {
        let Some((sender, next, sn)) = self
            .senders
            .iter()
            .find_map(|(name, p)| p.source.filter(|(id, _)| *id == source).map(|(_, sn)| (name.clone(), p.next, sn)))
        else {
            return; // nothing of it handed on yet: its first message will show the gap
        };
        let deadline = Instant::now() + self.patience;
        let mut wait = Duration::from_millis(250);
        loop {
            let selector = cache_selector(&self.key, &source, sn.wrapping_add(1), None);
            let mut cached = self.ask(&selector).await.remove(&sender).unwrap_or_default();
            let now_next = self.senders.get(&sender).map_or(next, |p| p.next);
            let mut n = now_next;
            while let Some(r) = cached.by_seq.remove(&n) {
                self.ready.push_back(r);
                n += 1;
            }
            if n > now_next {
                tracing::info!(key = %self.key, %sender, recovered = n - now_next, "a tail from the recovery cache");
                let sn = sn.wrapping_add((n - next) as u32);
                let checksummed = self.senders.get(&sender).is_some_and(|p| p.checksummed);
                self.senders.insert(sender, Position { next: n, source: Some((source, sn)), checksummed });
                return;
            }
            // An answer with nothing new: what zenoh-ext missed arrived after all.
            if cached.oldest.is_some() || Instant::now() + wait > deadline {
                return;
            }
            self.drain_for(wait).await;
            wait = (wait * 2).min(Duration::from_secs(1));
        }
    }

    /// Every message the caches answer `selector` with, by sender.
    async fn ask(&mut self, selector: &str) -> HashMap<String, Cached> {
        let mut out: HashMap<String, Cached> = HashMap::new();
        let query = self
            .session
            .get(selector)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .accept_replies(zenoh::query::ReplyKeyExpr::Any)
            .target(zenoh::query::QueryTarget::All)
            .timeout(QUERY_TIMEOUT);
        let query = std::future::IntoFuture::into_future(query);
        // Draining while the query is declared too: zenoh's receiving thread may be
        // blocked on a full queue, holding what the declaration waits for.
        tokio::pin!(query);
        let declared = loop {
            tokio::select! {
                declared = &mut query => break declared,
                sample = self.queue.recv_async() => match sample {
                    Ok(sample) => self.incoming.push_back(sample),
                    Err(_) => return out,
                },
            }
        };
        let replies = match declared {
            Ok(replies) => replies,
            Err(e) => {
                tracing::debug!(selector, error = %e, "asking the recovery caches");
                return out;
            }
        };
        loop {
            tokio::select! {
                reply = replies.recv_async() => {
                    let Ok(reply) = reply else { break };
                    let Ok(sample) = reply.into_result() else { continue };
                    if !self.key.intersects(sample.key_expr()) {
                        continue;
                    }
                    let r = received(&sample);
                    if let Opened::Intact { sender, seq, .. } = opened(&r.payload) {
                        let c = out.entry(sender).or_default();
                        c.oldest = Some(c.oldest.map_or(seq, |o| o.min(seq)));
                        c.by_seq.insert(seq, r);
                    }
                }
                sample = self.queue.recv_async() => match sample {
                    Ok(sample) => self.incoming.push_back(sample),
                    Err(_) => break,
                },
            }
        }
        tracing::debug!(selector, senders = out.len(), "a look at the caches");
        out
    }

    /// Waits `d` while what zenoh-ext delivers is held for later.
    async fn drain_for(&mut self, d: Duration) {
        let until = tokio::time::Instant::now() + d;
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(until) => return,
                sample = self.queue.recv_async() => match sample {
                    Ok(sample) => self.incoming.push_back(sample),
                    Err(_) => return,
                },
            }
        }
    }
}

/// The selector of `source`'s cache for its zenoh-ext numbers `from..=to` (zenoh-ext's
/// own recovery query: `<key>/@adv/*/<zid>/<eid>/**?_sn=<from>..<to>`).
fn cache_selector(key: &OwnedKeyExpr, source: &EntityGlobalId, from: u32, to: Option<u32>) -> String {
    let to = to.map(|t| t.to_string()).unwrap_or_default();
    format!("{key}/@adv/*/{}/{}/**?_sn={from}..{to}", source.zid(), source.eid())
}
