//! Per-client limits: how many streams, how fast each may receive, how many requests per second
//! one address may make, and the largest message.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::config::ServiceSection;
use crate::sync::lock;

/// The limits of `[service]`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Limits {
    pub max_clients: usize,
    pub max_client_fps: u32,
    pub max_requests_per_s: u32,
    pub max_message_bytes: usize,
}

impl Limits {
    pub fn of(s: &ServiceSection) -> Self {
        Limits {
            max_clients: s.max_clients as usize,
            max_client_fps: s.max_client_fps,
            max_requests_per_s: s.max_requests_per_s,
            max_message_bytes: s.max_message_bytes,
        }
    }

    /// The shortest time between two frames of one stream under `max_client_fps` (5 % slack for
    /// a camera that runs a little fast), or `None` without a cap.
    pub fn min_frame_gap(&self) -> Option<Duration> {
        (self.max_client_fps > 0)
            .then(|| Duration::from_secs_f64(1.0 / f64::from(self.max_client_fps)) * 95 / 100)
    }
}

/// Request tokens per client address (a token bucket: `max_requests_per_s`, bursts of as many).
pub(crate) struct RateLimiter {
    rate: u32,
    buckets: Mutex<HashMap<IpAddr, (f64, Instant)>>,
}

impl RateLimiter {
    pub fn new(rate: u32) -> Self {
        RateLimiter { rate, buckets: Mutex::new(HashMap::new()) }
    }

    /// Takes a token for `ip`; the message to refuse the request with when it has none left.
    pub fn admit(&self, ip: IpAddr) -> Result<(), String> {
        let rate = f64::from(self.rate);
        let now = Instant::now();
        let mut m = lock(&self.buckets);
        if m.len() > 4096 {
            m.retain(|_, (_, t)| now.duration_since(*t).as_secs() < 60);
        }
        let (tokens, last) = m.entry(ip).or_insert((rate, now));
        *tokens = (*tokens + now.duration_since(*last).as_secs_f64() * rate).min(rate);
        *last = now;
        if *tokens < 1.0 {
            return Err(format!(
                "more than service.max_requests_per_s = {} requests per second from {ip}; slow down",
                self.rate
            ));
        }
        *tokens -= 1.0;
        Ok(())
    }
}

/// The per-stream frame-rate cap: frames inside the gap since the last one sent are skipped.
pub(crate) struct FrameGate {
    min_gap: Option<Duration>,
    last_sent: Option<Instant>,
}

impl FrameGate {
    pub fn new(limits: &Limits) -> Self {
        FrameGate { min_gap: limits.min_frame_gap(), last_sent: None }
    }

    /// Whether a frame may go now (if so, it counts as sent now).
    pub fn pass(&mut self) -> bool {
        if let (Some(gap), Some(t)) = (self.min_gap, self.last_sent) {
            if t.elapsed() < gap {
                return false;
            }
        }
        self.last_sent = Some(Instant::now());
        true
    }
}
