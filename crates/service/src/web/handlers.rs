//! The web display (`[service.web]`): a page embedded in the binary that shows any view live
//! (`auto` or one picked), the reason it is shown, the vehicle's signals, capture faults, fps and
//! latency. docs/web.md.
//!
//! Transport (docs/web.md says why): the page *pulls* each frame — `GET /api/frame?session=S&
//! view=V&after=N` answers with the newest JPEG of the view published after the page's last one
//! (waiting for it), so a slow tab asks less often and skips frames, and nothing ever queues on
//! the server or in a socket; the frame's metadata rides in the `X-Mirrorview-Frame` header
//! (JSON). The vehicle state and the units' status come as Server-Sent Events (`/api/events`).
//! A session (the page's random id) holds its subscription between requests, counts against
//! `max_clients` like a gRPC stream, and ends after [`SESSION_IDLE`] without a request.

use std::collections::HashMap;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::extract::{ConnectInfo, Query, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use tokio::net::TcpListener;

use crate::hub::Hub;
use crate::limits::{FrameGate, Limits, RateLimiter};
use crate::proto;
use crate::streams::{Key, Latest};
use crate::sync::lock;

/// The page, its script and style (no CDN, nothing fetched from elsewhere).
const INDEX_HTML: &str = include_str!("../web/index.html");
const APP_JS: &str = include_str!("../web/app.js");

/// A session without a request for this long is closed (its subscription and client slot freed).
pub(crate) const SESSION_IDLE: Duration = Duration::from_secs(5);
/// How long one frame request waits for a new frame before answering 204 (the page asks again).
const FRAME_WAIT: Duration = Duration::from_secs(5);
/// How often the status event is sent.
const STATUS_PERIOD: Duration = Duration::from_millis(500);

/// One page's subscription.
struct Session {
    id: u64,
    key: Key,
    rx: Latest,
    gate: FrameGate,
    /// Publication index of the last frame sent.
    last: Option<u64>,
    missed: u64,
    sent: u64,
    seen: Instant,
}

/// The web display's state.
#[derive(Clone)]
struct Web {
    hub: Arc<Hub>,
    limits: Limits,
    rates: Arc<RateLimiter>,
    sessions: Arc<Mutex<HashMap<String, Arc<tokio::sync::Mutex<Session>>>>>,
}

/// Serves the web display on `listener` (through TLS with `tls`) until the hub shuts down.
pub(crate) async fn serve(
    hub: Arc<Hub>,
    listener: TcpListener,
    tls: Option<tokio_rustls::TlsAcceptor>,
    limits: Limits,
    rates: Arc<RateLimiter>,
) -> std::io::Result<()> {
    let web = Web { hub: hub.clone(), limits, rates, sessions: Arc::default() };
    tokio::spawn(reap(web.clone()));
    let app = Router::new()
        .route("/", get(index))
        .route("/app.js", get(app_js))
        .route("/api/views", get(views))
        .route("/api/frame", get(frame))
        .route("/api/events", get(events))
        .with_state(web);
    let mut shutdown = hub.on_shutdown();
    let stop = async move {
        let _ = shutdown.wait_for(|s| *s).await;
    };
    match tls {
        Some(acceptor) => {
            let l = TlsListener { tcp: listener, acceptor };
            axum::serve(l, app.into_make_service_with_connect_info::<Peer>())
                .with_graceful_shutdown(stop)
                .await
        }
        None => {
            let l = PlainListener(listener);
            axum::serve(l, app.into_make_service_with_connect_info::<Peer>())
                .with_graceful_shutdown(stop)
                .await
        }
    }
}

/// Closes sessions idle for [`SESSION_IDLE`].
async fn reap(web: Web) {
    let mut shutdown = web.hub.on_shutdown();
    loop {
        tokio::select! {
            _ = tokio::time::sleep(SESSION_IDLE / 5) => {}
            _ = shutdown.changed() => {}
        }
        let ending = *shutdown.borrow();
        let idle: Vec<(String, Arc<tokio::sync::Mutex<Session>>)> = {
            let mut m = lock(&web.sessions);
            let gone: Vec<String> = m
                .iter()
                .filter(|(_, s)| ending || s.try_lock().is_ok_and(|s| s.seen.elapsed() > SESSION_IDLE))
                .map(|(k, _)| k.clone())
                .collect();
            gone.into_iter().filter_map(|k| m.remove(&k).map(|s| (k, s))).collect()
        };
        for (_, s) in idle {
            let s = s.lock().await;
            web.hub.streams().unsubscribe(&s.key);
            if let Some(c) = web.hub.clients().remove(s.id) {
                tracing::info!(
                    "web client {} ({}) closed its session on {}: {} frames sent, {} skipped",
                    s.id,
                    c.peer,
                    c.view,
                    c.sent,
                    c.dropped
                );
            }
        }
        if ending {
            return;
        }
    }
}

impl Web {
    /// 429 when this address made more than `max_requests_per_s` requests in the last second.
    fn admit(&self, peer: SocketAddr) -> Result<(), Response> {
        self.rates.admit(peer.ip()).map_err(|m| text(StatusCode::TOO_MANY_REQUESTS, m))
    }
}

fn text(code: StatusCode, body: String) -> Response {
    (code, [(header::CONTENT_TYPE, "text/plain; charset=utf-8")], body).into_response()
}

fn no_store(mut r: Response) -> Response {
    r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

async fn index(State(w): State<Web>, ConnectInfo(Peer(peer)): ConnectInfo<Peer>) -> Response {
    if let Err(r) = w.admit(peer) {
        return r;
    }
    let mut r = ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML).into_response();
    // The page loads only its own script and talks only to this server.
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'none'; script-src 'self'; style-src 'unsafe-inline'; img-src 'self' blob:; connect-src 'self'",
        ),
    );
    no_store(r)
}

async fn app_js(State(w): State<Web>, ConnectInfo(Peer(peer)): ConnectInfo<Peer>) -> Response {
    if let Err(r) = w.admit(peer) {
        return r;
    }
    no_store(([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], APP_JS).into_response())
}

/// `{"views": [{name, kind, width, height, unit}], "default_view": s}`.
async fn views(State(w): State<Web>, ConnectInfo(Peer(peer)): ConnectInfo<Peer>) -> Response {
    if let Err(r) = w.admit(peer) {
        return r;
    }
    let views: Vec<serde_json::Value> = w
        .hub
        .catalog()
        .view_info()
        .iter()
        .map(|v| {
            serde_json::json!({"name": v.name, "kind": v.kind, "width": v.width, "height": v.height, "unit": v.unit})
        })
        .collect();
    let body = serde_json::json!({"views": views, "default_view": w.hub.vehicle().views().default});
    json(&body)
}

fn json(v: &serde_json::Value) -> Response {
    no_store(([(header::CONTENT_TYPE, "application/json")], v.to_string()).into_response())
}

#[derive(serde::Deserialize)]
struct FrameQuery {
    session: String,
    view: String,
    /// The `index` of the last frame the page has (0: none yet).
    #[serde(default)]
    after: u64,
    /// JPEG quality, 1..=100 (0 or absent: the server's default).
    #[serde(default)]
    quality: u32,
}

/// The frame's metadata as the page reads it (`X-Mirrorview-Frame`).
fn frame_meta(f: &proto::Frame, index: u64) -> serde_json::Value {
    let signal = proto::Signal::try_from(f.signal)
        .map_or("unspecified", |s| s.as_str_name())
        .trim_start_matches("SIGNAL_")
        .to_ascii_lowercase();
    serde_json::json!({
        "index": index,
        "view": f.view,
        "reason": f.reason,
        "signal": signal,
        "sequence": f.sequence,
        "capture_unix_ns": f.capture_unix_ns,
        "server_latency_us": f.server_latency_us,
        "missed": f.missed,
        "width": f.width,
        "height": f.height,
    })
}

/// The newest frame of the session's view published after `after` (waiting up to
/// [`FRAME_WAIT`]); 204 when none came.
async fn frame(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    Query(q): Query<FrameQuery>,
) -> Response {
    if let Err(r) = w.admit(peer) {
        return r;
    }
    if q.session.is_empty() || q.session.len() > 64 {
        return text(StatusCode::BAD_REQUEST, "session: must be 1 to 64 characters".into());
    }
    if q.view != "auto" && w.hub.catalog().map(&q.view).is_none() {
        return text(
            StatusCode::NOT_FOUND,
            format!("no view named {:?} (configured: {}; or \"auto\")", q.view, w.hub.catalog().names()),
        );
    }
    if q.quality > 100 {
        return text(
            StatusCode::BAD_REQUEST,
            format!("quality = {}: must be in [1, 100], or 0 for the server's default", q.quality),
        );
    }
    let quality = if q.quality == 0 { w.hub.catalog().default_quality() } else { q.quality };
    let key = Key { view: q.view.clone(), encoding: proto::Encoding::Jpeg, quality };
    let session = match session(&w, &q.session, &key, peer) {
        Ok(s) => s,
        Err(r) => return r,
    };
    let mut s = session.lock().await;
    s.seen = Instant::now();
    if s.key != key {
        // Another view for this page: its subscription moves, its client slot stays.
        w.hub.streams().unsubscribe(&s.key);
        s.rx = w.hub.streams().subscribe(&key);
        s.key = key;
    }
    // The page's `after` is authoritative (0: it has no frame of this view yet).
    s.last = (q.after > 0).then_some(q.after);
    let mut shutdown = w.hub.on_shutdown();
    let deadline = tokio::time::Instant::now() + FRAME_WAIT;
    let published = loop {
        let newest = s.rx.borrow_and_update().clone();
        if let Some(p) = newest.filter(|p| s.last.is_none_or(|l| p.index > l)) {
            break Some(p);
        }
        let changed = tokio::select! {
            r = s.rx.changed() => r.is_ok(),
            _ = shutdown.changed() => false,
            _ = tokio::time::sleep_until(deadline) => false,
        };
        if !changed {
            break None;
        }
    };
    let Some(p) = published else {
        s.seen = Instant::now();
        return no_store(StatusCode::NO_CONTENT.into_response());
    };
    // The per-stream fps cap: a page asking faster waits for its turn, then gets the newest.
    while !s.gate.pass() {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let p = s.rx.borrow().clone().filter(|n| n.index > p.index).unwrap_or(p);
    if let Some(l) = s.last {
        s.missed += p.index.saturating_sub(l + 1);
    }
    s.last = Some(p.index);
    s.sent += 1;
    s.seen = Instant::now();
    w.hub.clients().progress(s.id, s.sent, s.missed);
    let mut f = p.frame.clone();
    f.missed = s.missed;
    let meta = frame_meta(&f, p.index).to_string();
    let mut r = Response::new(Body::from(f.data));
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("image/jpeg"));
    if let Ok(v) = HeaderValue::from_str(&meta) {
        h.insert("x-mirrorview-frame", v);
    }
    no_store(r)
}

/// The session `name`, made on first use: admitted under `max_clients`, subscribed to `key`.
fn session(
    w: &Web,
    name: &str,
    key: &Key,
    peer: SocketAddr,
) -> Result<Arc<tokio::sync::Mutex<Session>>, Response> {
    let mut m = lock(&w.sessions);
    if let Some(s) = m.get(name) {
        return Ok(s.clone());
    }
    let peer = format!("web {peer}");
    let Some(id) = w.hub.clients().admit(w.limits.max_clients, &peer, &key.view) else {
        return Err(text(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "service.max_clients = {} frame streams are open; close one or raise the limit",
                w.limits.max_clients
            ),
        ));
    };
    tracing::info!("web client {id} ({peer}) opened a session on {}", key.view);
    let s = Session {
        id,
        key: key.clone(),
        rx: w.hub.streams().subscribe(key),
        gate: FrameGate::new(&w.limits),
        last: None,
        missed: 0,
        sent: 0,
        seen: Instant::now(),
    };
    let s = Arc::new(tokio::sync::Mutex::new(s));
    m.insert(name.to_owned(), s.clone());
    Ok(s)
}

/// Server-Sent Events: `vehicle` (the vehicle state, on every change) and `status` (the units'
/// capture state, fps and the latency figures, every [`STATUS_PERIOD`]).
async fn events(State(w): State<Web>, ConnectInfo(Peer(peer)): ConnectInfo<Peer>) -> Response {
    if let Err(r) = w.admit(peer) {
        return r;
    }
    let hub = w.hub.clone();
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Event, Infallible>>(8);
    tokio::spawn(async move {
        let mut vehicle = hub.vehicle().watch();
        let mut shutdown = hub.on_shutdown();
        let mut tick = tokio::time::interval(STATUS_PERIOD);
        let mut first = true;
        loop {
            let event = tokio::select! {
                r = vehicle.changed(), if !first => match r {
                    Ok(()) => Event::default().event("vehicle").data(vehicle_json(&vehicle.borrow_and_update()).to_string()),
                    Err(_) => break,
                },
                _ = tick.tick() => Event::default().event("status").data(status_json(&hub).to_string()),
                _ = shutdown.changed() => break,
                () = std::future::ready(()), if first => {
                    first = false;
                    Event::default().event("vehicle").data(vehicle_json(&vehicle.borrow_and_update()).to_string())
                }
            };
            if *shutdown.borrow() || tx.send(Ok(event)).await.is_err() {
                break;
            }
        }
    });
    let stream = tokio_stream::wrappers::ReceiverStream::new(rx);
    no_store(Sse::new(stream).keep_alive(KeepAlive::default()).into_response())
}

fn tri(s: i32) -> &'static str {
    match proto::SignalState::try_from(s) {
        Ok(proto::SignalState::On) => "on",
        Ok(proto::SignalState::Off) => "off",
        Ok(proto::SignalState::NotMapped) => "not_mapped",
        _ => "unknown",
    }
}

fn vehicle_json(v: &proto::VehicleState) -> serde_json::Value {
    serde_json::json!({
        "active_view": v.active_view,
        "reason": v.reason,
        "reason_detail": v.reason_detail,
        "turn_left": tri(v.turn_left_state),
        "turn_right": tri(v.turn_right_state),
        "hazard": tri(v.hazard_state),
        "reverse": tri(v.reverse_state),
        "source": v.source,
        "changed_unix_ns": v.changed_unix_ns,
        "decided_by": v.decided_by,
        "can_state": v.bus.as_ref().map(|b| b.state.clone()).unwrap_or_default(),
    })
}

fn status_json(h: &Hub) -> serde_json::Value {
    let st = crate::stats::status(h);
    let units: Vec<serde_json::Value> = st
        .units
        .iter()
        .map(|u| {
            serde_json::json!({
                "name": u.name, "capture_state": u.capture_state, "capture_detail": u.capture_detail,
                "capture_fps": u.capture_fps, "frames_captured": u.frames_captured,
            })
        })
        .collect();
    let lat = st.latency.unwrap_or_default();
    serde_json::json!({
        "units": units,
        "can_state": st.can_state,
        "clients": st.clients.len(),
        "server_latency_p50_us": lat.p50_us,
        "server_latency_p99_us": lat.p99_us,
    })
}

/// The connecting address, over TCP or TLS.
#[derive(Clone, Copy, Debug)]
struct Peer(SocketAddr);

impl axum::extract::connect_info::Connected<axum::serve::IncomingStream<'_, PlainListener>> for Peer {
    fn connect_info(s: axum::serve::IncomingStream<'_, PlainListener>) -> Self {
        Peer(*s.remote_addr())
    }
}

/// Plain TCP connections, with TCP_NODELAY (a frame goes out at once, not after a delayed ACK).
pub(crate) struct PlainListener(TcpListener);

impl axum::serve::Listener for PlainListener {
    type Io = tokio::net::TcpStream;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            match self.0.accept().await {
                Ok((tcp, addr)) => {
                    let _ = tcp.set_nodelay(true);
                    return (tcp, addr);
                }
                Err(e) => {
                    tracing::warn!("web display: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.0.local_addr()
    }
}

impl axum::extract::connect_info::Connected<axum::serve::IncomingStream<'_, TlsListener>> for Peer {
    fn connect_info(s: axum::serve::IncomingStream<'_, TlsListener>) -> Self {
        Peer(*s.remote_addr())
    }
}

/// TCP connections through a TLS handshake (`[service.tls]`'s certificate; with `client_ca`,
/// a client certificate is required as for gRPC). A failed handshake is logged and dropped.
pub(crate) struct TlsListener {
    tcp: TcpListener,
    acceptor: tokio_rustls::TlsAcceptor,
}

impl axum::serve::Listener for TlsListener {
    type Io = tokio_rustls::server::TlsStream<tokio::net::TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            let (tcp, addr) = match self.tcp.accept().await {
                Ok(c) => c,
                Err(e) => {
                    tracing::warn!("web display: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            };
            let _ = tcp.set_nodelay(true);
            match tokio::time::timeout(Duration::from_secs(10), self.acceptor.accept(tcp)).await {
                Ok(Ok(s)) => return (s, addr),
                Ok(Err(e)) => tracing::info!("web display: TLS handshake with {addr} failed: {e}"),
                Err(_) => tracing::info!("web display: TLS handshake with {addr} timed out"),
            }
        }
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.tcp.local_addr()
    }
}

/// `[service.tls]`'s PEM files as a rustls server config for the web display.
pub(crate) fn tls_acceptor(
    cert_pem: &[u8],
    key_pem: &[u8],
    client_ca_pem: Option<&[u8]>,
) -> Result<tokio_rustls::TlsAcceptor, String> {
    use rustls_pki_types::pem::PemObject;
    use rustls_pki_types::{CertificateDer, PrivateKeyDer};
    use tokio_rustls::rustls;
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(cert_pem)
        .collect::<Result<_, _>>()
        .map_err(|e| format!("service.tls.cert: {e}"))?;
    let key = PrivateKeyDer::from_pem_slice(key_pem).map_err(|e| format!("service.tls.key: {e}"))?;
    // ring, the provider tonic's tls-ring builds (rustls 0.23.48 deprecates this constructor for
    // its lack of post-quantum key exchange; aws-lc-rs would add its C build).
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ServerConfig::builder_with_provider(provider.clone())
        .with_safe_default_protocol_versions()
        .map_err(|e| e.to_string())?;
    let builder = match client_ca_pem {
        Some(ca) => {
            let mut roots = rustls::RootCertStore::empty();
            for c in CertificateDer::pem_slice_iter(ca) {
                roots
                    .add(c.map_err(|e| format!("service.tls.client_ca: {e}"))?)
                    .map_err(|e| e.to_string())?;
            }
            let verifier =
                rustls::server::WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider)
                    .build()
                    .map_err(|e| format!("service.tls.client_ca: {e}"))?;
            builder.with_client_cert_verifier(verifier)
        }
        None => builder.with_no_client_auth(),
    };
    let mut config = builder.with_single_cert(certs, key).map_err(|e| format!("service.tls: {e}"))?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}
