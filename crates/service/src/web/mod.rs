//! The web display (`[service.web]`): a page embedded in the binary that shows any view live
//! (`auto` or one picked), the reason it is shown, the vehicle's signals, capture faults, fps and
//! latency — and marks the image STALE when no new frame has come for `stale_ms`. docs/web.md.
//!
//! Transport (docs/web.md says why): the page *pulls* each frame — `GET /api/frame?session=S&
//! view=V&after=T` answers with the newest JPEG of the view published after the page's last one
//! (waiting for it), so a slow tab asks less often and skips frames, and nothing ever queues on
//! the server or in a socket; the frame's metadata rides in the `X-Mirrorview-Frame` header
//! (JSON), its `token` naming the publication (the channel's epoch and index: a token from before
//! a restart is not mistaken for a recent one). The vehicle state and the units' status come as
//! Server-Sent Events (`/api/events`).
//!
//! The parts: [`handlers`] (the routes and the checks of where a request comes from),
//! [`sessions`] (server-issued sessions, capped per address, leased per request), [`listen`]
//! (connections: caps, TLS handshakes, header and idle timeouts).

mod handlers;
mod listen;
mod sessions;

use std::sync::Arc;

use axum::routing::{get, post};
use axum::Router;
use tokio::net::TcpListener;

pub(crate) use listen::tls_acceptor;

use crate::config::WebSection;
use crate::hub::Hub;
use crate::limits::{Limits, PerAddress, RateLimiter};

/// The web display's state, shared by its handlers.
#[derive(Clone)]
struct Web {
    hub: Arc<Hub>,
    rates: Arc<RateLimiter>,
    sessions: Arc<sessions::Sessions>,
    event_streams: Arc<PerAddress>,
    status: Arc<handlers::StatusCache>,
    /// The JPEG qualities a page may ask for.
    qualities: Arc<Vec<u32>>,
    /// Host names allowed besides addresses and `localhost`.
    allowed_hosts: Arc<Vec<String>>,
    /// The listening port (Host and Origin must name it).
    port: u16,
    tls: bool,
    stale_ms: u32,
}

/// Serves the web display on `listener` (through TLS with `tls`) until the hub shuts down; the
/// sessions are closed when it returns.
pub(crate) async fn serve(
    hub: Arc<Hub>,
    listener: TcpListener,
    tls: Option<tokio_rustls::TlsAcceptor>,
    cfg: &WebSection,
    limits: Limits,
    rates: Arc<RateLimiter>,
) -> std::io::Result<()> {
    let port = listener.local_addr()?.port();
    let mut qualities =
        if cfg.qualities.is_empty() { vec![hub.catalog().default_quality()] } else { cfg.qualities.clone() };
    qualities.sort_unstable();
    qualities.dedup();
    let web = Web {
        hub: hub.clone(),
        rates,
        sessions: sessions::Sessions::new(
            hub.clone(),
            limits,
            cfg.max_sessions as usize,
            cfg.max_sessions_per_addr as usize,
        ),
        event_streams: PerAddress::new(
            "event streams",
            "service.web.max_event_streams",
            cfg.max_event_streams as usize,
            "service.web.max_event_streams_per_addr",
            cfg.max_event_streams_per_addr as usize,
        ),
        status: Arc::default(),
        qualities: Arc::new(qualities),
        allowed_hosts: Arc::new(cfg.allowed_hosts.clone()),
        port,
        tls: tls.is_some(),
        stale_ms: cfg.stale_ms,
    };
    hub.tasks().spawn(reap(web.sessions.clone(), hub.clone()));
    let app = Router::new()
        .route("/", get(handlers::index))
        .route("/app.js", get(handlers::app_js))
        .route("/api/views", get(handlers::views))
        .route("/api/session", post(handlers::new_session).delete(handlers::close_session))
        .route("/api/frame", get(handlers::frame))
        .route("/api/events", get(handlers::events))
        .with_state(web.clone());
    let result = listen::serve(hub.clone(), listener, tls, listen::Settings::of(cfg), app).await;
    web.sessions.reap(true);
    result
}

/// Closes sessions idle for [`sessions::SESSION_IDLE`], every one at shutdown.
async fn reap(sessions: Arc<sessions::Sessions>, hub: Arc<Hub>) {
    let mut shutdown = hub.on_shutdown();
    loop {
        tokio::select! {
            _ = tokio::time::sleep(sessions::SESSION_IDLE / 5) => {}
            _ = shutdown.changed() => {}
        }
        let ending = *shutdown.borrow();
        sessions.reap(ending);
        if ending {
            return;
        }
    }
}
