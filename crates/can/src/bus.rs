//! Where CAN frames come from: a SocketCAN interface (kernel filters for the listened-to IDs,
//! error frames counted, CAN FD accepted, reconnect with backoff when the interface goes down), or
//! a candump log replayed in real time or as fast as possible.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tokio::sync::{watch, Notify};

use crate::candump::{parse_log, CanMsg, Kind, LogEntry};
use crate::error::{Error, Result};

/// CAN_ERR_BUSOFF: the controller went bus-off.
const ERR_BUSOFF: u32 = 0x40;

/// A frame as it arrived.
#[derive(Clone, Copy, Debug)]
pub struct BusEvent {
    /// The frame.
    pub msg: CanMsg,
    /// When it was read (monotonic).
    pub at: Instant,
    /// The same on the wall clock, ns since the Unix epoch.
    pub unix_ns: u64,
}

/// The bus as `GetStatus` and the vehicle-state stream report it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BusStatus {
    /// `socketcan:vcan0`, `candump:drive.log (real time)`.
    pub source: String,
    /// `connecting`, `up`, `down: ...`, `bus-off`, `replaying`, `replay finished`.
    pub state: String,
    /// Data frames received (all IDs the filters let through).
    pub frames: u64,
    /// Error frames received.
    pub error_frames: u64,
    /// Bus-off events among them.
    pub bus_off: u64,
    /// Times the interface was reopened after going down.
    pub reconnects: u64,
    /// Wall-clock time of the last frame (ns since the epoch; 0 = none yet).
    pub last_frame_unix_ns: u64,
    /// Data frames dropped from the decoder's queue because it was full (oldest first).
    pub overflowed: u64,
}

/// Frames the bus task has read and the decoder has not taken yet, at most.
pub const QUEUE_FRAMES: usize = 1024;

/// The bus task → decoder queue: bounded, and when full the *oldest* frame goes, so the newest
/// (what the bus says now) always gets through and a flood cannot grow memory. Single consumer.
#[derive(Debug)]
pub struct FrameQueue {
    frames: Mutex<VecDeque<BusEvent>>,
    cap: usize,
    ready: Notify,
    closed: AtomicBool,
}

impl FrameQueue {
    /// An empty queue holding at most `cap` frames (at least 1).
    pub fn new(cap: usize) -> Arc<Self> {
        Arc::new(FrameQueue {
            frames: Mutex::new(VecDeque::with_capacity(cap.max(1))),
            cap: cap.max(1),
            ready: Notify::new(),
            closed: AtomicBool::new(false),
        })
    }

    /// Appends `ev`; returns the oldest frame if it had to go to make room.
    pub fn push(&self, ev: BusEvent) -> Option<BusEvent> {
        let dropped = {
            let mut q = self.frames.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            let dropped = if q.len() >= self.cap { q.pop_front() } else { None };
            q.push_back(ev);
            dropped
        };
        self.ready.notify_one();
        dropped
    }

    /// The oldest frame, waiting for one; `None` once closed and empty.
    pub async fn pop(&self) -> Option<BusEvent> {
        loop {
            let notified = self.ready.notified();
            if let Some(ev) =
                self.frames.lock().unwrap_or_else(std::sync::PoisonError::into_inner).pop_front()
            {
                return Some(ev);
            }
            if self.closed.load(Ordering::Acquire) {
                return None;
            }
            notified.await;
        }
    }

    /// Frames waiting.
    pub fn len(&self) -> usize {
        self.frames.lock().unwrap_or_else(std::sync::PoisonError::into_inner).len()
    }

    /// Whether no frame is waiting.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// No more frames will come: `pop` returns `None` once the queue is empty.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Release);
        self.ready.notify_one();
    }
}

/// Hands a read frame to the decoder's queue, counting (and now and then logging) an overflow.
fn forward(tx: &FrameQueue, status: &Mutex<BusStatus>, ev: BusEvent, warn: &crate::throttle::Throttle) {
    if tx.push(ev).is_some() {
        let mut total = 0;
        set(status, |s| {
            s.overflowed += 1;
            total = s.overflowed;
        });
        warn.warn(|skipped| {
            tracing::warn!(
                "CAN: the decoder is {QUEUE_FRAMES} frames behind (a flood?): oldest frames dropped, \
                 {total} so far ({skipped} more since the last warning)"
            )
        });
    }
}

/// Where frames come from, as configured.
#[derive(Clone, Debug, PartialEq)]
pub enum BusSource {
    /// A SocketCAN interface.
    SocketCan(String),
    /// A candump `-L` log, replayed once (`fast`: without its pauses), then the bus goes quiet.
    Candump {
        /// The log.
        path: PathBuf,
        /// As fast as possible instead of in real time.
        fast: bool,
        /// Replay again from the start when it ends (the demo).
        looped: bool,
    },
}

impl BusSource {
    /// Parses `socketcan:IFACE` or `candump:FILE[@fast]` (FILE relative to `base`).
    pub fn parse(spec: &str, base: &Path) -> Result<Self> {
        let bad = |why: &str| Error::Config { field: "source".into(), why: format!("{spec:?}: {why}") };
        match spec.split_once(':') {
            Some(("socketcan", iface)) if !iface.is_empty() && iface.len() < 16 && !iface.contains('/') => {
                Ok(BusSource::SocketCan(iface.to_owned()))
            }
            Some(("socketcan", _)) => {
                Err(bad("the interface name must be 1..=15 characters, e.g. socketcan:can0"))
            }
            Some(("candump", rest)) => {
                let (file, fast) = match rest.rsplit_once('@') {
                    Some((f, "fast")) => (f, true),
                    Some((_, o)) => return Err(bad(&format!("@{o}: the only option is @fast"))),
                    None => (rest, false),
                };
                if file.is_empty() {
                    return Err(bad("the log path is empty"));
                }
                Ok(BusSource::Candump { path: base.join(file), fast, looped: false })
            }
            _ => Err(bad("expected socketcan:IFACE or candump:FILE[@fast]")),
        }
    }

    /// A description for the status.
    pub fn describe(&self) -> String {
        match self {
            BusSource::SocketCan(i) => format!("socketcan:{i}"),
            BusSource::Candump { path, fast, looped } => format!(
                "candump:{} ({}{})",
                path.display(),
                if *fast { "as fast as possible" } else { "real time" },
                if *looped { ", looped" } else { "" }
            ),
        }
    }

    /// Reads frames until `stop` turns true, sending each (data and error frames) to `tx` and
    /// keeping `status` current. Errors only for a log that cannot be read; a bus that is down is
    /// retried.
    /// Closes `tx` when it returns.
    pub async fn run(
        self,
        ids: Vec<u32>,
        tx: Arc<FrameQueue>,
        status: Arc<Mutex<BusStatus>>,
        stop: watch::Receiver<bool>,
    ) -> Result<()> {
        set(&status, |s| {
            s.source = self.describe();
            s.state = "connecting".into();
        });
        struct CloseOnDrop(Arc<FrameQueue>);
        impl Drop for CloseOnDrop {
            fn drop(&mut self) {
                self.0.close();
            }
        }
        let _close = CloseOnDrop(tx.clone());
        match self {
            BusSource::SocketCan(iface) => {
                socketcan_loop(&iface, &ids, tx, status, stop).await;
                Ok(())
            }
            BusSource::Candump { path, fast, looped } => {
                let text = std::fs::read_to_string(&path)
                    .map_err(|source| Error::Io { path: path.display().to_string(), source })?;
                let log = parse_log(&text)?;
                replay(&log, fast, looped, &tx, &status, stop).await;
                Ok(())
            }
        }
    }
}

/// Sets the state, logging a change at info (up, replaying, finished) or warn (down, bus-off).
fn set_state(status: &Mutex<BusStatus>, state: String) {
    let mut s = status.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if s.state != state {
        if state.starts_with("down") || state == "bus-off" {
            tracing::warn!("CAN bus {}: {state}", s.source);
        } else {
            tracing::info!("CAN bus {}: {state}", s.source);
        }
        s.state = state;
    }
}

fn set(status: &Mutex<BusStatus>, f: impl FnOnce(&mut BusStatus)) {
    let mut s = status.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    f(&mut s);
}

fn unix_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Counts a frame in the status; `true` to forward it.
fn count(status: &Mutex<BusStatus>, msg: &CanMsg, unix: u64) -> bool {
    let mut forward = true;
    set(status, |s| match msg.kind {
        Kind::Error => {
            s.error_frames += 1;
            if msg.id & ERR_BUSOFF != 0 {
                s.bus_off += 1;
                if s.state != "bus-off" {
                    tracing::warn!("CAN bus {}: bus-off", s.source);
                }
                s.state = "bus-off".into();
            }
            forward = false;
        }
        Kind::Remote => forward = false,
        _ => {
            s.frames += 1;
            s.last_frame_unix_ns = unix;
            if s.state == "bus-off" {
                tracing::info!("CAN bus {}: up again after bus-off", s.source);
                s.state = "up".into();
            }
        }
    });
    forward
}

async fn replay(
    log: &[LogEntry],
    fast: bool,
    looped: bool,
    tx: &FrameQueue,
    status: &Mutex<BusStatus>,
    mut stop: watch::Receiver<bool>,
) {
    set_state(status, "replaying".into());
    let warn = crate::throttle::Throttle::new(Duration::from_secs(10));
    loop {
        let start = Instant::now();
        let t0 = log.first().map_or(0.0, |e| e.t);
        for e in log {
            if *stop.borrow() {
                return;
            }
            if !fast {
                let due = start + Duration::from_secs_f64((e.t - t0).max(0.0));
                tokio::select! {
                    _ = tokio::time::sleep_until(due.into()) => {}
                    _ = stop.changed() => return,
                }
            }
            let (at, unix) = (Instant::now(), unix_ns());
            if count(status, &e.msg, unix) {
                forward(tx, status, BusEvent { msg: e.msg, at, unix_ns: unix }, &warn);
            }
        }
        if !looped || log.is_empty() {
            break;
        }
    }
    set_state(status, "replay finished".into());
}

/// Whether a network interface is administratively up (`/sys/class/net/IFACE/flags` has
/// IFF_UP): a socket bound to a down interface opens fine and then just never receives.
#[cfg(target_os = "linux")]
pub(crate) fn iface_up(iface: &str) -> std::result::Result<bool, String> {
    let p = format!("/sys/class/net/{iface}/flags");
    let text = std::fs::read_to_string(&p).map_err(|e| format!("no interface {iface} ({e})"))?;
    let flags =
        u32::from_str_radix(text.trim().trim_start_matches("0x"), 16).map_err(|e| format!("{p}: {e}"))?;
    Ok(flags & 1 != 0)
}

#[cfg(target_os = "linux")]
async fn socketcan_loop(
    iface: &str,
    ids: &[u32],
    tx: Arc<FrameQueue>,
    status: Arc<Mutex<BusStatus>>,
    mut stop: watch::Receiver<bool>,
) {
    use socketcan::{CanAnyFrame, CanFilter, EmbeddedFrame, Frame, SocketOptions};
    let warn = crate::throttle::Throttle::new(Duration::from_secs(10));
    let mut backoff = Duration::from_millis(100);
    let mut opened_once = false;
    loop {
        if *stop.borrow() {
            return;
        }
        let down = match iface_up(iface) {
            Ok(true) => None,
            Ok(false) => Some(format!("down: {iface} is down")),
            Err(e) => Some(format!("down: {e}")),
        };
        if let Some(d) = down {
            set_state(&status, d);
        } else {
            let opened = socketcan::tokio::CanFdSocket::open(iface).and_then(|sock| {
                // Kernel filters: exactly the listened-to IDs (29-bit ones with the EFF flag).
                let filters: Vec<CanFilter> = ids
                    .iter()
                    .map(|&id| {
                        if id & crate::candump::EFF_FLAG != 0 {
                            CanFilter::new(id, 0x8000_0000 | 0x1FFF_FFFF)
                        } else {
                            CanFilter::new(id, 0x8000_0000 | 0x7FF)
                        }
                    })
                    .collect();
                if filters.is_empty() {
                    sock.set_filter_drop_all()?;
                } else {
                    sock.set_filters(&filters)?;
                }
                sock.set_error_filter(0x1FFF_FFFF)?; // every error class
                Ok(sock)
            });
            match opened {
                Ok(sock) => {
                    if opened_once {
                        set(&status, |s| s.reconnects += 1);
                    }
                    opened_once = true;
                    backoff = Duration::from_millis(100);
                    set_state(&status, "up".into());
                    tracing::info!("CAN: listening on {iface} for {} IDs", ids.len());
                    let mut check = tokio::time::interval(Duration::from_millis(250));
                    loop {
                        let r = tokio::select! {
                            r = sock.read_frame() => r,
                            _ = check.tick() => {
                                if iface_up(iface).unwrap_or(false) {
                                    continue;
                                }
                                set_state(&status, format!("down: {iface} went down"));
                                break;
                            }
                            _ = stop.changed() => return,
                        };
                        let frame = match r {
                            Ok(f) => f,
                            Err(e) => {
                                set_state(&status, format!("down: {e}"));
                                break;
                            }
                        };
                        let (at, unix) = (Instant::now(), unix_ns());
                        let word = frame.id_word();
                        let extended = word & crate::candump::EFF_FLAG != 0;
                        let msg = match &frame {
                            CanAnyFrame::Normal(f) => CanMsg::new(f.raw_id(), extended, Kind::Data, f.data()),
                            CanAnyFrame::Fd(f) => CanMsg::new(f.raw_id(), extended, Kind::Fd, f.data()),
                            CanAnyFrame::Remote(f) => CanMsg::new(f.raw_id(), extended, Kind::Remote, &[]),
                            CanAnyFrame::Error(f) => {
                                CanMsg::new(word & 0x1FFF_FFFF, true, Kind::Error, f.data())
                            }
                        };
                        let Ok(msg) = msg else { continue };
                        if count(&status, &msg, unix) {
                            forward(&tx, &status, BusEvent { msg, at, unix_ns: unix }, &warn);
                        }
                    }
                }
                Err(e) => {
                    set_state(&status, format!("down: cannot open {iface}: {e}"));
                }
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff) => {}
            _ = stop.changed() => return,
        }
        backoff = (backoff * 2).min(Duration::from_secs(2));
    }
}

#[cfg(not(target_os = "linux"))]
async fn socketcan_loop(
    iface: &str,
    _ids: &[u32],
    _tx: Arc<FrameQueue>,
    status: Arc<Mutex<BusStatus>>,
    _stop: watch::Receiver<bool>,
) {
    set_state(&status, format!("down: SocketCAN ({iface}) needs Linux"));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse_and_say_what_is_wrong() {
        let base = Path::new("/cfg");
        assert_eq!(BusSource::parse("socketcan:vcan0", base).unwrap(), BusSource::SocketCan("vcan0".into()));
        assert_eq!(
            BusSource::parse("candump:logs/a.log@fast", base).unwrap(),
            BusSource::Candump { path: "/cfg/logs/a.log".into(), fast: true, looped: false }
        );
        for (bad, why) in [
            ("vcan0", "expected socketcan:IFACE"),
            ("socketcan:", "1..=15 characters"),
            ("socketcan:averyverylongname0", "1..=15 characters"),
            ("candump:a.log@slow", "the only option is @fast"),
            ("candump:", "the log path is empty"),
        ] {
            let e = BusSource::parse(bad, base).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[tokio::test]
    async fn replay_in_real_time_keeps_the_spacing_and_counts() {
        let log = parse_log(
            "(10.000) vcan0 3E8#01\n(10.050) vcan0 20000040#0000000000000000\n(10.100) vcan0 3E8#00\n(10.150) vcan0 123#R\n",
        )
        .unwrap();
        let q = FrameQueue::new(QUEUE_FRAMES);
        let status = Arc::new(Mutex::new(BusStatus::default()));
        let (_stop_tx, stop) = watch::channel(false);
        let t0 = Instant::now();
        replay(&log, false, false, &q, &status, stop).await;
        let a = q.pop().await.unwrap();
        let b = q.pop().await.unwrap();
        assert!(q.is_empty(), "error and remote frames are counted, not forwarded");
        let gap = (b.at - a.at).as_secs_f64();
        // Tokio timers: within 20 ms of the log's 100 ms (a loaded 2-core machine).
        assert!((0.08..0.12).contains(&gap), "gap {gap}");
        assert!(t0.elapsed() >= Duration::from_millis(100));
        let s = status.lock().unwrap().clone();
        assert_eq!((s.frames, s.error_frames, s.bus_off, s.state.as_str()), (2, 1, 1, "replay finished"));
    }

    #[tokio::test]
    async fn a_flood_keeps_the_newest_frames_and_counts_the_dropped() {
        // 10 000 frames replayed as fast as possible into a queue of 1024 that nobody drains:
        // the queue holds exactly the newest 1024, in order, and the 8976 others are counted.
        let text: String =
            (0..10_000u32).map(|k| format!("({k}.0) vcan0 3E8#{:04X}\n", k % 0x1_0000)).collect();
        let log = parse_log(&text).unwrap();
        let q = FrameQueue::new(QUEUE_FRAMES);
        let status = Arc::new(Mutex::new(BusStatus::default()));
        let (_stop_tx, stop) = watch::channel(false);
        replay(&log, true, false, &q, &status, stop).await;
        let s = status.lock().unwrap().clone();
        assert_eq!((s.frames, s.overflowed), (10_000, 10_000 - QUEUE_FRAMES as u64));
        assert_eq!(q.len(), QUEUE_FRAMES);
        let first = q.pop().await.unwrap();
        assert_eq!(first.msg.data(), ((10_000 - QUEUE_FRAMES) as u16).to_be_bytes());
        let mut last = first;
        while let Some(ev) = tokio::time::timeout(Duration::from_millis(10), q.pop()).await.ok().flatten() {
            last = ev;
        }
        assert_eq!(last.msg.data(), 9_999u16.to_be_bytes());
    }

    #[tokio::test]
    async fn a_closed_queue_hands_out_what_it_holds_then_ends() {
        let q = FrameQueue::new(4);
        let msg = CanMsg::new(0x3E8, false, Kind::Data, &[1]).unwrap();
        q.push(BusEvent { msg, at: Instant::now(), unix_ns: 0 });
        q.close();
        assert!(q.pop().await.is_some());
        assert!(q.pop().await.is_none());
    }
}
