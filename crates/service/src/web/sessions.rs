//! The web display's sessions: issued by the server (`POST /api/session`: 128 random bits), held
//! by the address that asked for them, capped in total (`service.web.max_sessions`, fewer than
//! `service.max_clients`, so gRPC displays always keep the rest of those slots) and per address
//! (`max_sessions_per_addr`), and closed after [`SESSION_IDLE`] without a request.
//!
//! A request *leases* its session: the session leaves the table for the request's duration
//! (a second request of the same session meanwhile is refused, 409) and goes back when the lease
//! drops, however the request ends — so no lock is held across an `.await` and a request cut
//! off by its client cannot strand the session. A session ends by being dropped: its
//! subscription unsubscribes and its client slot is freed (its `Drop`), once.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::hub::Hub;
use crate::limits::{FrameGate, Held, Limits, PerAddress};
use crate::streams::{Key, Subscription, Token};
use crate::sync::lock;

/// A session without a request for this long is closed (its subscription and client slot freed).
pub(crate) const SESSION_IDLE: Duration = Duration::from_secs(5);

/// A session's id: 16 bytes from the OS's random source, as 32 lowercase hex digits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) struct SessionId([u8; 16]);

impl SessionId {
    fn new() -> Result<Self, getrandom::Error> {
        let mut b = [0u8; 16];
        crate::random::fill_secure(&mut b)?;
        Ok(SessionId(b))
    }

    /// Parses 32 hex digits; `None` for anything else.
    pub fn parse(s: &str) -> Option<Self> {
        if s.len() != 32 {
            return None;
        }
        let mut b = [0u8; 16];
        for (k, byte) in b.iter_mut().enumerate() {
            *byte = u8::from_str_radix(s.get(2 * k..2 * k + 2)?, 16).ok()?;
        }
        Some(SessionId(b))
    }
}

impl std::fmt::Display for SessionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

/// One page's session.
pub(crate) struct Session {
    hub: Arc<Hub>,
    /// Its row in the clients' table.
    pub client: u64,
    /// The view it follows, once it asked for a frame.
    pub sub: Option<Subscription>,
    pub gate: FrameGate,
    /// The last frame sent.
    pub last: Option<Token>,
    pub missed: u64,
    pub sent: u64,
    pub seen: Instant,
    _held: Held,
}

impl Session {
    /// Follows `key` (a new subscription when the view or quality changed; the old one goes).
    pub fn follow(&mut self, key: &Key) -> &mut Subscription {
        if self.sub.as_ref().is_none_or(|s| s.key() != key) {
            self.sub = None;
            self.last = None;
            self.hub.clients().retarget(self.client, &key.view);
        }
        self.sub.get_or_insert_with(|| self.hub.streams().subscribe(key))
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.sub = None;
        if let Some(c) = self.hub.clients().remove(self.client) {
            tracing::info!(
                "web client {} ({}) closed its session on {}: {} frames sent, {} skipped",
                self.client,
                c.peer,
                c.view,
                c.sent,
                c.dropped
            );
        }
    }
}

/// Why a session cannot be leased.
pub(crate) enum LeaseError {
    /// No such session (never issued, closed for idling, issued to another address).
    Unknown,
    /// Another request of this session is in progress.
    Busy,
}

enum Slot {
    Idle(Box<Session>),
    Leased,
}

/// The sessions.
pub(crate) struct Sessions {
    hub: Arc<Hub>,
    limits: Limits,
    per_addr: Arc<PerAddress>,
    table: Mutex<HashMap<SessionId, (IpAddr, Slot)>>,
}

/// A request's hold on its session: the session is back in the table when this drops.
pub(crate) struct Lease {
    sessions: Arc<Sessions>,
    id: SessionId,
    session: Option<Box<Session>>,
}

impl std::ops::Deref for Lease {
    type Target = Session;
    fn deref(&self) -> &Session {
        // Present from `lease` until `drop`.
        self.session.as_deref().unwrap_or_else(|| unreachable!("a lease holds its session until dropped"))
    }
}

impl std::ops::DerefMut for Lease {
    fn deref_mut(&mut self) -> &mut Session {
        self.session.as_deref_mut().unwrap_or_else(|| unreachable!("a lease holds its session until dropped"))
    }
}

impl Drop for Lease {
    fn drop(&mut self) {
        if let Some(mut s) = self.session.take() {
            s.seen = Instant::now();
            let mut t = lock(&self.sessions.table);
            if let Some(slot) = t.get_mut(&self.id) {
                slot.1 = Slot::Idle(s);
                return;
            }
            // Closed meanwhile (shutdown): the session ends here, outside the table's lock.
            drop(t);
            drop(s);
        }
    }
}

impl Sessions {
    pub fn new(hub: Arc<Hub>, limits: Limits, max: usize, max_per_addr: usize) -> Arc<Self> {
        let per_addr = PerAddress::new(
            "web sessions",
            "service.web.max_sessions",
            max,
            "service.web.max_sessions_per_addr",
            max_per_addr,
        );
        Arc::new(Sessions { hub, limits, per_addr, table: Mutex::default() })
    }

    /// A new session for `owner`, or why not (the caps, naming the setting).
    pub fn open(&self, owner: IpAddr) -> Result<SessionId, String> {
        let held = self.per_addr.take(owner)?;
        let id = SessionId::new().map_err(|e| format!("no random source for a session id: {e}"))?;
        let peer = format!("web {owner}");
        let Some(client) = self.hub.clients().admit(self.limits.max_clients, &peer, "") else {
            return Err(format!(
                "service.max_clients = {} frame streams are open; close one or raise the limit",
                self.limits.max_clients
            ));
        };
        tracing::info!("web client {client} ({peer}) opened a session");
        let s = Session {
            hub: self.hub.clone(),
            client,
            sub: None,
            gate: FrameGate::new(&self.limits),
            last: None,
            missed: 0,
            sent: 0,
            seen: Instant::now(),
            _held: held,
        };
        lock(&self.table).insert(id, (owner, Slot::Idle(Box::new(s))));
        Ok(id)
    }

    /// Takes session `id` for a request from `from`.
    pub fn lease(self: &Arc<Self>, id: SessionId, from: IpAddr) -> Result<Lease, LeaseError> {
        let mut t = lock(&self.table);
        let Some((owner, slot)) = t.get_mut(&id) else { return Err(LeaseError::Unknown) };
        if *owner != from {
            return Err(LeaseError::Unknown);
        }
        match std::mem::replace(slot, Slot::Leased) {
            Slot::Idle(s) => Ok(Lease { sessions: self.clone(), id, session: Some(s) }),
            Slot::Leased => Err(LeaseError::Busy),
        }
    }

    /// Closes session `id` of `from` now (the page went away).
    pub fn close(&self, id: SessionId, from: IpAddr) -> Result<(), LeaseError> {
        let gone = {
            let mut t = lock(&self.table);
            match t.get(&id) {
                Some((owner, Slot::Idle(_))) if *owner == from => t.remove(&id),
                Some((owner, Slot::Leased)) if *owner == from => return Err(LeaseError::Busy),
                _ => return Err(LeaseError::Unknown),
            }
        };
        // Dropped outside the table's lock.
        drop(gone);
        Ok(())
    }

    /// Closes the sessions idle for [`SESSION_IDLE`] (every one with `all`); how many.
    pub fn reap(&self, all: bool) -> usize {
        let gone: Vec<Box<Session>> = {
            let mut t = lock(&self.table);
            let ids: Vec<SessionId> = t
                .iter()
                .filter(|(_, (_, slot))| {
                    all || matches!(slot, Slot::Idle(s) if s.seen.elapsed() > SESSION_IDLE)
                })
                .map(|(id, _)| *id)
                .collect();
            ids.iter()
                .filter_map(|id| match t.remove(id) {
                    Some((_, Slot::Idle(s))) => Some(s),
                    _ => None,
                })
                .collect()
        };
        // Dropped outside the table's lock (each takes the streams' and clients' locks).
        let n = gone.len();
        drop(gone);
        n
    }
}
