//! Per-client limits: how many streams, how fast each may receive, how many requests per second
//! one address may make, the largest message, and how many connections, sessions and event
//! streams one address may hold.

use std::collections::{HashMap, VecDeque};
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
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

/// Client addresses the rate limiter tracks at once; an address idle for a second has a full
/// bucket, which is what a forgotten address gets, so entries older than that are dropped
/// without changing any answer. With this many addresses each active within the last second, a
/// new address is refused (the table never grows past it).
pub(crate) const RATE_ADDRESSES: usize = 4096;
/// Entries examined for eviction per admission (bounds the work: O(1) per request).
const EVICT_PER_ADMIT: usize = 2;

/// Request tokens per client address (a token bucket: `max_requests_per_s`, bursts of as many),
/// in at most [`RATE_ADDRESSES`] entries, each admission O(1).
pub(crate) struct RateLimiter {
    rate: u32,
    table: Mutex<RateTable>,
}

#[derive(Default)]
struct RateTable {
    buckets: HashMap<IpAddr, Bucket>,
    /// Addresses in the order they were added (each once), the oldest first.
    order: VecDeque<IpAddr>,
}

struct Bucket {
    tokens: f64,
    last: Instant,
}

impl RateLimiter {
    pub fn new(rate: u32) -> Self {
        RateLimiter { rate, table: Mutex::new(RateTable::default()) }
    }

    /// Addresses tracked now (tests: the bound holds).
    #[cfg(test)]
    pub fn tracked(&self) -> usize {
        lock(&self.table).buckets.len()
    }

    /// Takes a token for `ip` at `now`; the message to refuse the request with when it has none
    /// left (or when [`RATE_ADDRESSES`] other addresses were all active within the last second).
    pub fn admit_at(&self, ip: IpAddr, now: Instant) -> Result<(), String> {
        let rate = f64::from(self.rate);
        let mut t = lock(&self.table);
        if !t.buckets.contains_key(&ip) {
            // Forget up to EVICT_PER_ADMIT addresses idle for a second (a full bucket: the same
            // as a new one); an address still active goes to the back.
            for _ in 0..EVICT_PER_ADMIT {
                let Some(old) = t.order.pop_front() else { break };
                let idle = t
                    .buckets
                    .get(&old)
                    .is_none_or(|b| now.saturating_duration_since(b.last) >= Duration::from_secs(1));
                if idle {
                    t.buckets.remove(&old);
                } else {
                    t.order.push_back(old);
                }
            }
            if t.buckets.len() >= RATE_ADDRESSES {
                return Err(format!(
                    "more than {RATE_ADDRESSES} client addresses made requests in the last second; {ip} refused"
                ));
            }
            t.buckets.insert(ip, Bucket { tokens: rate, last: now });
            t.order.push_back(ip);
        }
        let Some(b) = t.buckets.get_mut(&ip) else { return Ok(()) };
        b.tokens = (b.tokens + now.saturating_duration_since(b.last).as_secs_f64() * rate).min(rate);
        b.last = now;
        if b.tokens < 1.0 {
            return Err(format!(
                "more than service.max_requests_per_s = {} requests per second from {ip}; slow down",
                self.rate
            ));
        }
        b.tokens -= 1.0;
        Ok(())
    }

    /// [`RateLimiter::admit_at`] now.
    pub fn admit(&self, ip: IpAddr) -> Result<(), String> {
        self.admit_at(ip, Instant::now())
    }
}

/// Things held per client address (connections, sessions, event streams): at most `total` at
/// once and `per_addr` from one address. A [`Held`] is one of them; dropping it gives it back.
pub(crate) struct PerAddress {
    what: &'static str,
    total_key: &'static str,
    per_addr_key: &'static str,
    total: usize,
    per_addr: usize,
    counts: Mutex<(usize, HashMap<IpAddr, usize>)>,
}

impl PerAddress {
    /// `what` names the thing in refusals, the keys the settings that bound it.
    pub fn new(
        what: &'static str,
        total_key: &'static str,
        total: usize,
        per_addr_key: &'static str,
        per_addr: usize,
    ) -> Arc<Self> {
        Arc::new(PerAddress { what, total_key, per_addr_key, total, per_addr, counts: Mutex::default() })
    }

    /// One more for `ip`, or why not (naming the setting).
    pub fn take(self: &Arc<Self>, ip: IpAddr) -> Result<Held, String> {
        let mut c = lock(&self.counts);
        let mine = c.1.get(&ip).copied().unwrap_or(0);
        if mine >= self.per_addr {
            return Err(format!(
                "{} = {} {} from {ip} are open; close one",
                self.per_addr_key, self.per_addr, self.what
            ));
        }
        if c.0 >= self.total {
            return Err(format!(
                "{} = {} {} are open; try again later",
                self.total_key, self.total, self.what
            ));
        }
        *c.1.entry(ip).or_insert(0) += 1;
        c.0 += 1;
        Ok(Held { of: self.clone(), ip })
    }

    /// How many are held now.
    #[cfg(test)]
    pub fn count(&self) -> usize {
        lock(&self.counts).0
    }

    fn give_back(&self, ip: IpAddr) {
        let mut c = lock(&self.counts);
        c.0 = c.0.saturating_sub(1);
        if let Some(n) = c.1.get_mut(&ip) {
            *n -= 1;
            if *n == 0 {
                c.1.remove(&ip);
            }
        }
    }
}

/// One held connection, session or stream of a [`PerAddress`]; given back when dropped.
pub(crate) struct Held {
    of: Arc<PerAddress>,
    ip: IpAddr,
}

impl Drop for Held {
    fn drop(&mut self) {
        self.of.give_back(self.ip);
    }
}

/// A warning that may repeat fast (a refused connection, a failed handshake): logged at most
/// once per [`LOG_EVERY`], saying how many like it were left out since.
pub(crate) struct RateLimitedLog {
    state: Mutex<(Option<Instant>, u64)>,
}

/// The shortest time between two lines of one [`RateLimitedLog`].
pub(crate) const LOG_EVERY: Duration = Duration::from_secs(5);

impl RateLimitedLog {
    pub const fn new() -> Self {
        RateLimitedLog { state: Mutex::new((None, 0)) }
    }

    /// Logs `message()` at info unless a line went out within [`LOG_EVERY`] (then counts it).
    pub fn note(&self, message: impl FnOnce() -> String) {
        let now = Instant::now();
        let left_out = {
            let mut s = lock(&self.state);
            if s.0.is_some_and(|t| now.duration_since(t) < LOG_EVERY) {
                s.1 += 1;
                return;
            }
            s.0 = Some(now);
            std::mem::take(&mut s.1)
        };
        if left_out > 0 {
            tracing::info!(
                "{} ({left_out} more like it in the last {} s not logged)",
                message(),
                LOG_EVERY.as_secs()
            );
        } else {
            tracing::info!("{}", message());
        }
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::net::Ipv4Addr;

    fn ip(k: u32) -> IpAddr {
        IpAddr::V4(Ipv4Addr::from(0x7f00_0000 + k))
    }

    #[test]
    fn a_bucket_allows_its_rate_then_refills_at_it() {
        let r = RateLimiter::new(10);
        let t0 = Instant::now();
        for _ in 0..10 {
            r.admit_at(ip(1), t0).unwrap();
        }
        assert!(r.admit_at(ip(1), t0).is_err(), "the 11th request in the same instant");
        // 100 ms at 10/s: one token back (a little more, for float rounding).
        assert!(r.admit_at(ip(1), t0 + Duration::from_millis(101)).is_ok());
        assert!(r.admit_at(ip(1), t0 + Duration::from_millis(101)).is_err());
        // Another address has its own bucket.
        assert!(r.admit_at(ip(2), t0).is_ok());
    }

    #[test]
    fn the_table_never_holds_more_than_its_bound_and_forgets_only_idle_addresses() {
        let r = RateLimiter::new(5);
        let t0 = Instant::now();
        // A flood of new addresses within one second: the table fills, then refuses.
        let mut refused = 0;
        for k in 0..(RATE_ADDRESSES as u32 + 500) {
            if r.admit_at(ip(10 + k), t0 + Duration::from_micros(u64::from(k))).is_err() {
                refused += 1;
            }
            assert!(r.tracked() <= RATE_ADDRESSES);
        }
        assert_eq!(refused, 500, "every address past the bound refused while all are active");
        // Later every entry is idle: as many new addresses take their place (each admission
        // forgets two idle ones), the bound holds, and one more in the same instant is refused.
        let t1 = t0 + Duration::from_secs(2);
        for k in 0..RATE_ADDRESSES as u32 {
            r.admit_at(ip(100_000 + k), t1).unwrap();
            assert!(r.tracked() <= RATE_ADDRESSES);
        }
        assert_eq!(r.tracked(), RATE_ADDRESSES);
        assert!(r.admit_at(ip(99_999), t1).is_err());
    }

    #[test]
    fn an_evicted_address_would_have_had_a_full_bucket() {
        // Forgetting an address idle for a second changes no answer: its bucket had refilled.
        let r = RateLimiter::new(3);
        let t0 = Instant::now();
        for _ in 0..3 {
            r.admit_at(ip(1), t0).unwrap();
        }
        assert!(r.admit_at(ip(1), t0).is_err());
        let t1 = t0 + Duration::from_secs(1);
        // Two new addresses evict ip(1) (idle for exactly a second) ...
        r.admit_at(ip(2), t1).unwrap();
        r.admit_at(ip(3), t1).unwrap();
        // ... and it gets the burst it would have had anyway, no more.
        for _ in 0..3 {
            r.admit_at(ip(1), t1).unwrap();
        }
        assert!(r.admit_at(ip(1), t1).is_err());
    }

    #[test]
    fn per_address_caps_count_and_give_back() {
        let p = PerAddress::new("things", "total_key", 3, "per_key", 2);
        let a1 = p.take(ip(1)).unwrap();
        let _a2 = p.take(ip(1)).unwrap();
        let e = p.take(ip(1)).err().unwrap();
        assert!(e.contains("per_key = 2"), "{e}");
        let _b1 = p.take(ip(2)).unwrap();
        let e = p.take(ip(3)).err().unwrap();
        assert!(e.contains("total_key = 3"), "{e}");
        drop(a1);
        assert_eq!(p.count(), 2);
        let _a3 = p.take(ip(1)).unwrap();
    }
}
