//! One client's pushed frame stream (a gRPC `StreamFrames`): the task follows its key's channel
//! latest-frame-wins into a one-slot channel the transport drains, so a slow client skips frames
//! (counted as `missed`) and the server never queues them — what the transport and the client
//! buffer beyond that slot is theirs (docs/web.md measures it; the web display pulls instead);
//! the per-stream fps cap applies; the client is registered while its stream is open.
//!
//! An H.264 stream cannot skip frames: a P-frame after a gap refers to a picture the client
//! never got. So an H.264 follower sends nothing until an IDR — from its first frame, and again
//! after any frame it missed (a slow client) — and asks the key's encoder for one (the encoder
//! honours such requests at most once per `[service.h264] min_idr_interval_ms`, so clients
//! joining together cost one IDR). The frames it waits through count as missed. The per-stream
//! fps cap does not apply to H.264 (a skipped frame would break the stream; the encoder's
//! bitrate is what bounds its bandwidth).

use std::sync::Arc;

use tokio::sync::{mpsc, watch};

use crate::hub::Hub;
use crate::limits::{FrameGate, Limits};
use crate::proto;
use crate::streams::Key;

/// What a stream task woke up for.
pub(crate) enum Wake {
    /// A new value on the followed channel.
    Changed,
    /// The channel closed or the service is shutting down.
    Ended,
    /// The client went away.
    ClientGone,
}

/// Waits for the next value on `rx`, the shutdown, or the client's going away.
pub(crate) async fn wake<T, U>(
    rx: &mut watch::Receiver<T>,
    shutdown: &mut watch::Receiver<bool>,
    tx: &mpsc::Sender<U>,
) -> Wake {
    tokio::select! {
        r = rx.changed() => if r.is_err() { Wake::Ended } else { Wake::Changed },
        _ = shutdown.changed() => Wake::Ended,
        _ = tx.closed() => Wake::ClientGone,
    }
}

/// What to send for one frame.
pub(crate) enum Item<T> {
    /// Send it and go on.
    Send(T),
    /// Send it and end the stream (an error the client must see).
    Last(T),
}

/// A registered client's stream of `key`: spawns the task that follows the key's channel and
/// sends `make(frame with its missed count)` into `tx` (capacity 1), until the client goes,
/// the service shuts down or `make` says `Last`. Unregisters client `id` at the end.
pub(crate) fn spawn<T: Send + 'static>(
    hub: Arc<Hub>,
    key: Key,
    id: u64,
    limits: Limits,
    tx: mpsc::Sender<T>,
    make: impl Fn(proto::Frame) -> Item<T> + Send + 'static,
) {
    let mut sub = hub.streams().subscribe(&key);
    let h264 = key.encoding == proto::Encoding::H264;
    if h264 {
        hub.streams().want_idr(&key);
    }
    let mut shutdown = hub.on_shutdown();
    let tasks = hub.tasks().clone();
    tasks.spawn(async move {
        let rx = sub.rx();
        let mut last: Option<u64> = None;
        let mut missed = 0u64;
        let mut sent = 0u64;
        let mut gate = FrameGate::new(&limits);
        // H.264: the client has every access unit since an IDR (it can decode what comes next).
        let mut in_sync = false;
        // The client went away while the stream was open (not a shutdown of ours).
        let mut gone = false;
        loop {
            if *shutdown.borrow() {
                break;
            }
            match wake(rx, &mut shutdown, &tx).await {
                Wake::Changed => {}
                Wake::Ended => break,
                Wake::ClientGone => {
                    gone = true;
                    break;
                }
            }
            let Some(p) = rx.borrow_and_update().clone() else { continue };
            if let Some(l) = last {
                let gap = p.index.saturating_sub(l + 1);
                missed += gap;
                in_sync &= gap == 0;
            }
            last = Some(p.index);
            if h264 {
                in_sync |= p.frame.keyframe;
                if !in_sync {
                    missed += 1;
                    hub.streams().want_idr(&key);
                    continue;
                }
            } else if !gate.pass() {
                // The per-client frame-rate cap: frames inside the gap are skipped (missed).
                missed += 1;
                continue;
            }
            let mut f = p.frame.clone();
            f.missed = missed;
            let (item, end) = match make(f) {
                Item::Send(t) => (t, false),
                Item::Last(t) => (t, true),
            };
            // A client that does not read keeps this send waiting; the shutdown does not wait
            // for it.
            tokio::select! {
                r = tx.send(item) => if r.is_err() {
                    gone = true;
                    break;
                },
                _ = shutdown.changed() => break,
            }
            if end {
                break;
            }
            sent += 1;
            hub.clients().progress(id, sent, missed);
        }
        drop(sub);
        let info = hub.clients().remove(id);
        if let Some(c) = &info {
            tracing::info!(
                "client {id} ({}) closed its stream of {}: {} frames sent, {} skipped{}",
                c.peer,
                c.view,
                c.sent,
                c.dropped,
                if gone { " (went away)" } else { "" }
            );
        }
        if gone {
            if let Some(c) = info {
                hub.clients().gone(format!(
                    "client {id} ({}) on {} went away mid-stream after {} frames",
                    c.peer, c.view, c.sent
                ));
            }
        }
    });
}
