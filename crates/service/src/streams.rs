//! Frame fan-out: one `watch` channel per published key (view or `auto`, encoding, quality),
//! latest-frame-wins. A channel lives while someone subscribes to it; what nobody watches is
//! neither restored nor encoded (the capture loop asks [`Streams::demanded`] each frame).
//!
//! Every subscriber holds a [`Subscription`]: dropping it unsubscribes, exactly once, whatever
//! ends its holder (a stream closing, a request future dropped by a client's deadline, a
//! session reaped, a task cancelled at shutdown) — no path calls `unsubscribe` by hand.
//!
//! Each channel has an `epoch`, random when the channel is made: a publication is named by
//! (epoch, index), so an index that a client kept from an earlier channel of the same key (the
//! channel was dropped and made again, or the service restarted) is recognised as not this
//! channel's ([`Token`]) instead of being compared with this channel's count.
//!
//! An H.264 channel also carries what its encoder needs from its subscribers and what GetStatus
//! reports of it: whether a subscriber waits for an IDR (joined, or missed frames), the IDRs
//! published, and the encode times.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use tokio::sync::watch;

use crate::proto;
use crate::stats::LatencyWindow;
use crate::sync::lock;

/// A published stream: a view name or `auto`, an encoding and a JPEG quality (for H.264: the
/// encoder's bitrate, kbit/s).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(crate) struct Key {
    pub view: String,
    pub encoding: proto::Encoding,
    pub quality: u32,
}

/// A frame as published on one key's channel; `index` counts publications on that channel
/// (from 1), `epoch` names the channel.
#[derive(Debug)]
pub(crate) struct Published {
    pub epoch: u64,
    pub index: u64,
    pub frame: proto::Frame,
}

impl Published {
    /// The token naming this publication, for a client to send back (`after`).
    pub fn token(&self) -> Token {
        Token { epoch: self.epoch, index: self.index }
    }
}

/// A publication's name as a client holds it: `EPOCH-INDEX` in hexadecimal and decimal
/// (`9f3c0a17d2e4b651-120`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Token {
    pub epoch: u64,
    pub index: u64,
}

impl Token {
    /// Parses `EPOCH-INDEX`; `None` for anything else (a token from an older page, garbage).
    pub fn parse(s: &str) -> Option<Token> {
        let (e, i) = s.split_once('-')?;
        if e.is_empty() || e.len() > 16 || i.is_empty() || i.len() > 20 {
            return None;
        }
        Some(Token { epoch: u64::from_str_radix(e, 16).ok()?, index: i.parse().ok()? })
    }
}

impl std::fmt::Display for Token {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:016x}-{}", self.epoch, self.index)
    }
}

/// What a subscriber holds: the latest frame published on its key, if any yet.
pub(crate) type Latest = watch::Receiver<Option<Arc<Published>>>;

struct Channel {
    tx: watch::Sender<Option<Arc<Published>>>,
    subscribers: usize,
    epoch: u64,
    index: u64,
    /// A subscriber waits for an IDR (H.264).
    idr_wanted: bool,
    /// IDRs asked for (H.264).
    idr_requests: u64,
    /// Key frames published (H.264).
    keyframes: u64,
    /// Encode times (H.264).
    encode: Arc<LatencyWindow>,
    /// Encodes longer than the camera's frame period (H.264).
    encodes_late: u64,
}

/// The channels of every key someone watches.
#[derive(Default)]
pub(crate) struct Streams {
    channels: Mutex<HashMap<Key, Channel>>,
}

/// One subscriber's hold on a key's channel: the receiver of its latest frame. Dropping it
/// unsubscribes (once); the channel goes with its last subscription.
pub(crate) struct Subscription {
    streams: Arc<Streams>,
    key: Key,
    rx: Latest,
    /// The channel's epoch when this subscription was taken.
    epoch: u64,
}

impl Subscription {
    /// The key watched.
    pub fn key(&self) -> &Key {
        &self.key
    }

    /// The receiver of the key's latest frame.
    pub fn rx(&mut self) -> &mut Latest {
        &mut self.rx
    }

    /// Whether `t` names a publication this channel made (its epoch, an index it reached): a
    /// token from an earlier channel of the key, another run of the service, or one never issued
    /// is not.
    pub fn issued(&self, t: Token) -> bool {
        t.epoch == self.epoch && self.rx.borrow().as_ref().is_some_and(|p| t.index <= p.index)
    }
}

impl Drop for Subscription {
    fn drop(&mut self) {
        self.streams.unsubscribe(&self.key);
    }
}

impl std::fmt::Debug for Subscription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Subscription").field("key", &self.key).finish_non_exhaustive()
    }
}

/// One key's channel as `GetStatus` reports it.
#[derive(Clone)]
pub(crate) struct ChannelInfo {
    pub key: Key,
    pub subscribers: usize,
    pub published: u64,
    pub keyframes: u64,
    pub idr_requests: u64,
    pub encode: proto::LatencyStats,
    pub encodes_late: u64,
}

/// A channel's epoch: 64 bits from the OS's random source, so that two channels of one key
/// (in one run or across restarts) differ but for a 2^-64 chance.
fn new_epoch() -> u64 {
    let mut b = [0u8; 8];
    crate::random::fill(&mut b);
    u64::from_le_bytes(b)
}

impl Streams {
    /// Starts watching `key`: the subscription's receiver sees the latest frame published on it.
    pub fn subscribe(self: &Arc<Self>, key: &Key) -> Subscription {
        let mut ch = lock(&self.channels);
        let c = ch.entry(key.clone()).or_insert_with(|| Channel {
            tx: watch::channel(None).0,
            subscribers: 0,
            epoch: new_epoch(),
            index: 0,
            idr_wanted: false,
            idr_requests: 0,
            keyframes: 0,
            encode: Arc::default(),
            encodes_late: 0,
        });
        c.subscribers += 1;
        Subscription { streams: self.clone(), key: key.clone(), rx: c.tx.subscribe(), epoch: c.epoch }
    }

    /// Every open channel with its subscribers and publications, sorted by key (GetStatus).
    pub fn channels(&self) -> Vec<ChannelInfo> {
        let mut v: Vec<ChannelInfo> = lock(&self.channels)
            .iter()
            .map(|(k, c)| ChannelInfo {
                key: k.clone(),
                subscribers: c.subscribers,
                published: c.index,
                keyframes: c.keyframes,
                idr_requests: c.idr_requests,
                encode: c.encode.stats(),
                encodes_late: c.encodes_late,
            })
            .collect();
        v.sort_by(|a, b| {
            (&a.key.view, a.key.encoding as i32, a.key.quality).cmp(&(
                &b.key.view,
                b.key.encoding as i32,
                b.key.quality,
            ))
        });
        v
    }

    /// Stops watching `key` (only [`Subscription`]'s drop calls it); the channel goes when its
    /// last subscriber does.
    fn unsubscribe(&self, key: &Key) {
        let mut ch = lock(&self.channels);
        if let Some(c) = ch.get_mut(key) {
            c.subscribers = c.subscribers.saturating_sub(1);
            if c.subscribers == 0 {
                ch.remove(key);
            }
        }
    }

    /// Keys someone watches.
    pub fn demanded(&self) -> Vec<Key> {
        lock(&self.channels).keys().cloned().collect()
    }

    /// Number of open channels (tests: nothing leaks).
    pub fn channel_count(&self) -> usize {
        lock(&self.channels).len()
    }

    /// Publishes `frame` on `key`'s channel (if someone still watches it), replacing the last;
    /// the publication's (epoch, index), `None` when nobody watches the key any more.
    pub fn publish(&self, key: &Key, mut frame: proto::Frame) -> Option<(u64, u64)> {
        let mut ch = lock(&self.channels);
        let c = ch.get_mut(key)?;
        c.index += 1;
        if frame.keyframe && key.encoding == proto::Encoding::H264 {
            c.keyframes += 1;
        }
        frame.missed = 0;
        c.tx.send_replace(Some(Arc::new(Published { epoch: c.epoch, index: c.index, frame })));
        Some((c.epoch, c.index))
    }

    /// The (epoch, index) of `key`'s last publication (`index` 0: none yet); `None` without a
    /// channel. An encoder that made the last publication continues the stream; otherwise
    /// (another unit's thread published on an `auto` key, or the channel is new) it starts at
    /// an IDR.
    pub fn last(&self, key: &Key) -> Option<(u64, u64)> {
        lock(&self.channels).get(key).map(|c| (c.epoch, c.index))
    }

    /// A subscriber of `key` waits for an IDR (it joined, or missed frames).
    pub fn want_idr(&self, key: &Key) {
        if let Some(c) = lock(&self.channels).get_mut(key) {
            if !c.idr_wanted {
                c.idr_wanted = true;
                c.idr_requests += 1;
            }
        }
    }

    /// Whether a subscriber of `key` waits for an IDR; clears the request (the encoder is about
    /// to make one).
    pub fn take_idr_request(&self, key: &Key) -> bool {
        lock(&self.channels).get_mut(key).is_some_and(|c| std::mem::take(&mut c.idr_wanted))
    }

    /// Records one encode of `key` (µs); `late`: it took longer than the camera's frame period.
    pub fn record_encode(&self, key: &Key, us: u64, late: bool) {
        let w = match lock(&self.channels).get_mut(key) {
            Some(c) => {
                c.encodes_late += u64::from(late);
                c.encode.clone()
            }
            None => return,
        };
        w.record(us);
    }
}
