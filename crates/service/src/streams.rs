//! Frame fan-out: one `watch` channel per published key (view or `auto`, encoding, quality),
//! latest-frame-wins. A channel lives while someone subscribes to it; what nobody watches is
//! neither restored nor encoded (the capture loop asks [`Streams::demanded`] each frame).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use tokio::sync::watch;

use crate::proto;
use crate::sync::lock;

/// A published stream: a view name or `auto`, an encoding and a JPEG quality.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub(crate) struct Key {
    pub view: String,
    pub encoding: proto::Encoding,
    pub quality: u32,
}

/// A frame as published on one key's channel; `index` counts publications on that channel.
#[derive(Debug)]
pub(crate) struct Published {
    pub index: u64,
    pub frame: proto::Frame,
}

/// What a subscriber holds: the latest frame published on its key, if any yet.
pub(crate) type Latest = watch::Receiver<Option<Arc<Published>>>;

struct Channel {
    tx: watch::Sender<Option<Arc<Published>>>,
    subscribers: usize,
    index: u64,
}

/// The channels of every key someone watches.
#[derive(Default)]
pub(crate) struct Streams {
    channels: Mutex<HashMap<Key, Channel>>,
}

impl Streams {
    /// Starts watching `key`: the receiver sees the latest frame published on it.
    pub fn subscribe(&self, key: &Key) -> Latest {
        let mut ch = lock(&self.channels);
        let c = ch.entry(key.clone()).or_insert_with(|| Channel {
            tx: watch::channel(None).0,
            subscribers: 0,
            index: 0,
        });
        c.subscribers += 1;
        c.tx.subscribe()
    }

    /// Stops watching `key`; the channel goes when its last subscriber does.
    pub fn unsubscribe(&self, key: &Key) {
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

    /// Publishes `frame` on `key`'s channel (if someone still watches it), replacing the last.
    pub fn publish(&self, key: &Key, mut frame: proto::Frame) {
        let mut ch = lock(&self.channels);
        if let Some(c) = ch.get_mut(key) {
            c.index += 1;
            frame.missed = 0;
            c.tx.send_replace(Some(Arc::new(Published { index: c.index, frame })));
        }
    }
}
