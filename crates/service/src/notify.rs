//! systemd's notify protocol (`Type=notify`): `READY=1` once the service listens, `STATUS=` with
//! the capture and CAN states, and `WATCHDOG=1` at half the `WatchdogSec` interval — only while
//! the capture thread is making progress, so a wedged pipeline gets the unit restarted. Without
//! `$NOTIFY_SOCKET` (not under systemd) nothing is sent.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::hub::Hub;
use crate::sync::lock;

/// A connection to `$NOTIFY_SOCKET`, if there is one.
pub(crate) struct Notifier {
    sock: UnixDatagram,
    addr: String,
}

impl Notifier {
    /// From the environment (`NOTIFY_SOCKET`: a path, or `@name` for the abstract namespace).
    pub fn from_env() -> Option<Self> {
        let addr = std::env::var("NOTIFY_SOCKET").ok().filter(|a| !a.is_empty())?;
        let sock = UnixDatagram::unbound().ok()?;
        Some(Notifier { sock, addr })
    }

    /// Sends one message (`READY=1`, `STATUS=...`, `WATCHDOG=1`); failures are logged, not fatal.
    pub fn send(&self, msg: &str) {
        let r = if let Some(name) = self.addr.strip_prefix('@') {
            abstract_addr(name).and_then(|a| self.sock.send_to_addr(msg.as_bytes(), &a))
        } else {
            self.sock.send_to(msg.as_bytes(), &self.addr)
        };
        if let Err(e) = r {
            tracing::warn!("sd_notify {msg:?} to {}: {e}", self.addr);
        }
    }
}

#[cfg(target_os = "linux")]
fn abstract_addr(name: &str) -> std::io::Result<std::os::unix::net::SocketAddr> {
    use std::os::linux::net::SocketAddrExt;
    std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())
}

#[cfg(not(target_os = "linux"))]
fn abstract_addr(_: &str) -> std::io::Result<std::os::unix::net::SocketAddr> {
    Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "abstract socket names need Linux"))
}

/// The watchdog interval systemd asks for (`WATCHDOG_USEC`, for this process per `WATCHDOG_PID`).
fn watchdog_interval() -> Option<Duration> {
    if let Ok(pid) = std::env::var("WATCHDOG_PID") {
        if pid.parse::<u32>().ok() != Some(std::process::id()) {
            return None;
        }
    }
    let us = std::env::var("WATCHDOG_USEC").ok()?.parse::<u64>().ok().filter(|&u| u > 0)?;
    Some(Duration::from_micros(us))
}

/// Tells systemd the service is ready, then keeps STATUS current and pings the watchdog while the
/// capture thread loops (frames or fault reports alike: a missing camera is a reported state, not
/// a hang). Ends with the service.
pub(crate) async fn run(hub: Arc<Hub>) {
    let Some(n) = Notifier::from_env() else { return };
    n.send("READY=1");
    let wd = watchdog_interval();
    let period = wd.map_or(Duration::from_secs(2), |w| (w / 2).max(Duration::from_millis(10)));
    let mut shutdown = hub.on_shutdown();
    let loops_now = |hub: &Hub| -> Vec<u64> {
        hub.units().iter().map(|u| u.capture_loops.load(Ordering::Relaxed)).collect()
    };
    let mut last_loops = loops_now(&hub);
    let mut last_progress = Instant::now();
    let mut last_status = String::new();
    loop {
        tokio::select! {
            _ = tokio::time::sleep(period) => {}
            _ = shutdown.changed() => {
                n.send("STOPPING=1");
                return;
            }
        }
        // Progress = every unit's capture loop moved (one stuck camera thread stops the pings).
        let loops = loops_now(&hub);
        if loops.iter().zip(&last_loops).all(|(a, b)| a != b) {
            last_loops = loops;
            last_progress = Instant::now();
        }
        let status = {
            let units: Vec<String> =
                hub.units().iter().map(|u| format!("{} {}", u.name, lock(&u.capture).state())).collect();
            format!("capture {}; CAN {}", units.join(", "), hub.vehicle().can().state())
        };
        if status != last_status {
            n.send(&format!("STATUS={status}"));
            last_status = status;
        }
        // The capture loop returns at least every few seconds (a frame, a fault, a retry); a
        // thread stuck for longer than the watchdog interval stops the pings.
        if let Some(w) = wd {
            if last_progress.elapsed() < w {
                n.send("WATCHDOG=1");
            }
        }
    }
}
