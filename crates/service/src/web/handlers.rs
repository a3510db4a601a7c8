//! The web display's routes: the page and its script, the views, sessions, frames (pulled) and
//! events (Server-Sent Events), each request first checked for where it comes from (Host,
//! Origin, `Sec-Fetch-Site`) and admitted by the per-address rate limit.

use std::convert::Infallible;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::extract::{ConnectInfo, Query, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};

use super::sessions::{LeaseError, SessionId, SESSION_IDLE};
use super::Web;
use crate::proto;
use crate::streams::{Key, Published, Token};

/// The page, its script and style (no CDN, nothing fetched from elsewhere).
const INDEX_HTML: &str = include_str!("../../web/index.html");
const APP_JS: &str = include_str!("../../web/app.js");

/// How long one frame request waits for a new frame before answering 204 (the page asks again).
const FRAME_WAIT: Duration = Duration::from_secs(5);
/// How often the status event is sent.
const STATUS_PERIOD: Duration = Duration::from_millis(500);
/// The event stream's keep-alive comment (below `service.web.idle_timeout_ms`'s least, 10 s).
const EVENT_KEEP_ALIVE: Duration = Duration::from_secs(5);
/// An event the client does not take within this ends its stream (its slot freed).
const EVENT_SEND_TIMEOUT: Duration = Duration::from_secs(10);

/// The connecting address (inserted by the listener into every request).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Peer(pub SocketAddr);

pub(super) fn text(code: StatusCode, body: String) -> Response {
    (code, [(header::CONTENT_TYPE, "text/plain; charset=utf-8")], body).into_response()
}

fn no_store(mut r: Response) -> Response {
    r.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

fn json(code: StatusCode, v: &serde_json::Value) -> Response {
    no_store((code, [(header::CONTENT_TYPE, "application/json")], v.to_string()).into_response())
}

/// Whether `host` (a Host header, or an Origin's host) names this display: an IP address
/// literal (a rebinding attack needs a name), `localhost`, or a configured name — each with the
/// listening port (or none, for a name in `allowed_hosts` given without one).
pub(super) fn host_allowed(host: &str, port: u16, allowed: &[String]) -> bool {
    let host = host.to_ascii_lowercase();
    let (name, p) = match host.rsplit_once(':') {
        // `[::1]:8080`, `127.0.0.1:8080`, `name:8080`; a bare `[::1]` or IPv6 without brackets
        // has no port.
        Some((n, p)) if !n.is_empty() && (n.ends_with(']') || !n.contains(':')) => (n, p.parse::<u16>().ok()),
        _ => (host.as_str(), None),
    };
    let port_ok = p.is_none_or(|p| p == port);
    let bare = name.trim_start_matches('[').trim_end_matches(']');
    if port_ok && (bare.parse::<IpAddr>().is_ok() || bare == "localhost") {
        return true;
    }
    allowed.iter().any(|a| {
        let a = a.to_ascii_lowercase();
        a == host || (port_ok && a == name)
    })
}

/// 403 unless the request comes from this display's own page (or a user typing its address):
/// the Host header names this display, and on the API an Origin (when sent) is this display's
/// and `Sec-Fetch-Site` (when sent) is `same-origin` or `none`.
fn guard(w: &Web, headers: &HeaderMap, api: bool) -> Result<(), Response> {
    let forbid = |what: String| Err(text(StatusCode::FORBIDDEN, what));
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("");
    if !host_allowed(host, w.port, &w.allowed_hosts) {
        return forbid(format!(
            "host: {host:?} is not this display's address (an IP address, localhost, or a name in service.web.allowed_hosts)"
        ));
    }
    if !api {
        return Ok(());
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        let scheme = if w.tls { "https://" } else { "http://" };
        let ok = origin.strip_prefix(scheme).is_some_and(|h| host_allowed(h, w.port, &w.allowed_hosts));
        if !ok {
            return forbid(format!("origin: requests from {origin:?} are refused (not this display's page)"));
        }
    }
    if let Some(site) = headers.get("sec-fetch-site") {
        let site = site.to_str().unwrap_or("");
        if site != "same-origin" && site != "none" {
            return forbid(format!(
                "sec-fetch-site: {site:?} requests are refused (only this display's page may call the API)"
            ));
        }
    }
    Ok(())
}

impl Web {
    /// The checks every request passes: where it comes from, then the rate limit (429).
    fn admit(&self, peer: SocketAddr, headers: &HeaderMap, api: bool) -> Result<(), Response> {
        guard(self, headers, api)?;
        self.rates.admit(peer.ip()).map_err(|m| text(StatusCode::TOO_MANY_REQUESTS, m))
    }
}

pub(super) async fn index(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, false) {
        return r;
    }
    let mut r = ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML).into_response();
    // The page loads only its own script and talks only to this server.
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(
            "default-src 'none'; script-src 'self'; style-src 'unsafe-inline'; img-src 'self' blob:; connect-src 'self'; frame-ancestors 'none'",
        ),
    );
    r.headers_mut().insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    no_store(r)
}

pub(super) async fn app_js(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, false) {
        return r;
    }
    no_store(([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], APP_JS).into_response())
}

/// `{"views": [{name, kind, width, height, unit}], "default_view": s, "stale_ms": n,
/// "qualities": [q]}`.
pub(super) async fn views(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, true) {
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
    let body = serde_json::json!({
        "views": views,
        "default_view": w.hub.vehicle().views().default,
        "stale_ms": w.stale_ms,
        "qualities": w.qualities.as_slice(),
        // 0: this build has no H.264 encoder (the page shows JPEG).
        "h264_bitrate_kbps": if crate::h264::AVAILABLE { w.hub.catalog().h264().config.bitrate_kbps } else { 0 },
    });
    json(StatusCode::OK, &body)
}

/// `POST /api/session`: a new session for this address, `{"session": id, "idle_ms": n,
/// "stale_ms": n}` (201); 503 naming the cap when this address or all hold as many as allowed.
pub(super) async fn new_session(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, true) {
        return r;
    }
    match w.sessions.open(peer.ip()) {
        Ok(id) => json(
            StatusCode::CREATED,
            &serde_json::json!({"session": id.to_string(), "idle_ms": SESSION_IDLE.as_millis() as u64, "stale_ms": w.stale_ms}),
        ),
        Err(why) => text(StatusCode::SERVICE_UNAVAILABLE, why),
    }
}

#[derive(serde::Deserialize)]
pub(super) struct SessionQuery {
    session: String,
}

/// `DELETE /api/session?session=S`: the page went away; its session closes now (204).
pub(super) async fn close_session(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
    Query(q): Query<SessionQuery>,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, true) {
        return r;
    }
    let closed = SessionId::parse(&q.session)
        .ok_or(LeaseError::Unknown)
        .and_then(|id| w.sessions.close(id, peer.ip()));
    match closed {
        Ok(()) => no_store(StatusCode::NO_CONTENT.into_response()),
        Err(LeaseError::Unknown) => text(StatusCode::GONE, "session: unknown or closed".into()),
        Err(LeaseError::Busy) => {
            text(StatusCode::CONFLICT, "session: a frame request of this session is in progress".into())
        }
    }
}

#[derive(serde::Deserialize)]
pub(super) struct FrameQuery {
    session: String,
    view: String,
    /// The `token` of the last frame the page has (absent or empty: none yet). A token this
    /// server did not issue for the view's current channel counts as none.
    #[serde(default)]
    after: String,
    /// JPEG quality: one of `service.web.qualities` (0 or absent: the server's default).
    #[serde(default)]
    quality: u32,
    /// `jpeg` (absent: the same) or `h264`: one access unit per response (Annex B), the first
    /// an IDR, then each the successor of `after` or, where the page missed one, the next IDR.
    #[serde(default)]
    encoding: String,
}

/// The frame's metadata as the page reads it (`X-Mirrorview-Frame`).
fn frame_meta(f: &proto::Frame, token: Token) -> serde_json::Value {
    let signal = proto::Signal::try_from(f.signal)
        .map_or("unspecified", |s| s.as_str_name())
        .trim_start_matches("SIGNAL_")
        .to_ascii_lowercase();
    serde_json::json!({
        "token": token.to_string(),
        "index": token.index,
        "view": f.view,
        "reason": f.reason,
        "signal": signal,
        "sequence": f.sequence,
        "capture_unix_ns": f.capture_unix_ns,
        "server_latency_us": f.server_latency_us,
        "missed": f.missed,
        "width": f.width,
        "height": f.height,
        "encoding": if f.encoding == proto::Encoding::H264 as i32 { "h264" } else { "jpeg" },
        "keyframe": f.keyframe,
    })
}

/// `GET /api/frame`: the newest frame of the view published after the page's `after` (waiting up
/// to [`FRAME_WAIT`]); 204 when none came. 410 for a session the server does not hold (the page
/// opens a new one), 409 while another request of the session is in progress.
pub(super) async fn frame(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
    Query(q): Query<FrameQuery>,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, true) {
        return r;
    }
    if q.view != "auto" && w.hub.catalog().map(&q.view).is_none() {
        return text(
            StatusCode::NOT_FOUND,
            format!("no view named {:?} (configured: {}; or \"auto\")", q.view, w.hub.catalog().names()),
        );
    }
    let h264 = match q.encoding.as_str() {
        "" | "jpeg" => false,
        "h264" => true,
        other => {
            return text(
                StatusCode::BAD_REQUEST,
                format!("encoding = {other:?}: must be \"jpeg\" or \"h264\""),
            )
        }
    };
    if h264 {
        if let Some(why) = w.hub.catalog().h264_refusal(&q.view) {
            return text(StatusCode::BAD_REQUEST, format!("encoding = \"h264\": {why}; ask for JPEG"));
        }
        if q.quality != 0 {
            return text(
                StatusCode::BAD_REQUEST,
                format!(
                    "quality = {}: only for JPEG (an H.264 stream's rate is [service.h264] bitrate_kbps)",
                    q.quality
                ),
            );
        }
    }
    let quality = if h264 {
        w.hub.catalog().h264().config.bitrate_kbps
    } else if q.quality == 0 {
        w.hub.catalog().default_quality()
    } else {
        q.quality
    };
    if !h264 && !w.qualities.contains(&quality) {
        return text(
            StatusCode::BAD_REQUEST,
            format!(
                "quality = {}: must be one of service.web.qualities = {:?}, or 0 for the server's default",
                q.quality, w.qualities
            ),
        );
    }
    let Some(id) = SessionId::parse(&q.session) else {
        return text(
            StatusCode::GONE,
            "session: not one this server issued (POST /api/session for one)".into(),
        );
    };
    let mut s = match w.sessions.lease(id, peer.ip()) {
        Ok(s) => s,
        Err(LeaseError::Unknown) => {
            return text(
                StatusCode::GONE,
                "session: unknown or closed (idle for 5 s, or the server restarted); POST /api/session for a new one"
                    .into(),
            )
        }
        Err(LeaseError::Busy) => {
            return text(StatusCode::CONFLICT, "session: another frame request of this session is in progress".into())
        }
    };
    let encoding = if h264 { proto::Encoding::H264 } else { proto::Encoding::Jpeg };
    let key = Key { view: q.view.clone(), encoding, quality };
    s.seen = Instant::now();
    let sub = s.follow(&key);
    // The page's `after` counts only if this channel issued it: after a restart, or with the
    // channel made again, the page's old index means nothing here — it gets the newest frame.
    let after = Token::parse(&q.after).filter(|t| sub.issued(*t));
    // H.264: what the page can decode — the access unit right after its last, or an IDR.
    let decodable = |p: &Published| p.frame.keyframe || after.is_some_and(|a| p.index == a.index + 1);
    let mut shutdown = w.hub.on_shutdown();
    let deadline = tokio::time::Instant::now() + FRAME_WAIT;
    let mut asked = false;
    let published = loop {
        let newest = sub.rx().borrow_and_update().clone();
        if let Some(p) = newest.filter(|p| after.is_none_or(|a| p.index > a.index)) {
            if !h264 || decodable(&p) {
                break Some(p);
            }
            // It missed one (or has none yet): the next IDR, asked for once per request.
            if !asked {
                w.hub.streams().want_idr(&key);
                asked = true;
            }
        } else if h264 && after.is_none() && !asked {
            w.hub.streams().want_idr(&key);
            asked = true;
        }
        let changed = tokio::select! {
            r = sub.rx().changed() => r.is_ok(),
            _ = shutdown.changed() => false,
            _ = tokio::time::sleep_until(deadline) => false,
        };
        if !changed {
            break None;
        }
    };
    let Some(p) = published else {
        return no_store(StatusCode::NO_CONTENT.into_response());
    };
    // The per-stream fps cap: a page asking faster waits for its turn, then gets the newest
    // (not for H.264: a skipped access unit would break the page's stream).
    let p = if h264 {
        p
    } else {
        while !s.gate.pass() {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        s.sub
            .as_mut()
            .and_then(|sub| sub.rx().borrow().clone())
            .filter(|n| n.epoch == p.epoch && n.index > p.index)
            .unwrap_or(p)
    };
    if let Some(l) = s.last.filter(|l| l.epoch == p.epoch) {
        s.missed += p.index.saturating_sub(l.index + 1);
    }
    s.last = Some(p.token());
    s.sent += 1;
    w.hub.clients().progress(s.client, s.sent, s.missed);
    let mut f = p.frame.clone();
    f.missed = s.missed;
    let meta = frame_meta(&f, p.token()).to_string();
    drop(s);
    let mut r = Response::new(Body::from(f.data));
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(if h264 { "video/h264" } else { "image/jpeg" }));
    if let Ok(v) = HeaderValue::from_str(&meta) {
        h.insert("x-mirrorview-frame", v);
    }
    no_store(r)
}

/// `GET /api/events`, Server-Sent Events: `vehicle` (the vehicle state, on every change) and
/// `status` (the units' capture state, fps and the latency figures, every [`STATUS_PERIOD`]);
/// counted under `service.web.max_event_streams` (and per address), 503 past them.
pub(super) async fn events(
    State(w): State<Web>,
    ConnectInfo(Peer(peer)): ConnectInfo<Peer>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = w.admit(peer, &headers, true) {
        return r;
    }
    let held = match w.event_streams.take(peer.ip()) {
        Ok(h) => h,
        Err(why) => return text(StatusCode::SERVICE_UNAVAILABLE, why),
    };
    let hub = w.hub.clone();
    let status = w.status.clone();
    let (tx, rx) = tokio::sync::mpsc::channel::<Result<Event, Infallible>>(8);
    w.hub.tasks().spawn(async move {
        let _held = held;
        let mut vehicle = hub.vehicle().watch();
        let mut blind_spot = hub.monitor().watch();
        let mut shutdown = hub.on_shutdown();
        // The monitor reports after every camera frame; the page redraws its outlines at most
        // this often (a slow page skips to the newest).
        let mut last_blind_spot: Option<std::time::Instant> = None;
        let mut tick = tokio::time::interval(STATUS_PERIOD);
        let mut first = true;
        loop {
            let event = tokio::select! {
                r = vehicle.changed(), if !first => match r {
                    Ok(()) => Event::default().event("vehicle").data(vehicle_json(&vehicle.borrow_and_update()).to_string()),
                    Err(_) => break,
                },
                _ = tick.tick() => Event::default().event("status").data(status.get(&hub).as_str()),
                r = blind_spot.changed(), if !first && hub.monitor().enabled() => match r {
                    Ok(()) => {
                        if let Some(t) = last_blind_spot {
                            let wait = BLIND_SPOT_PERIOD.saturating_sub(t.elapsed());
                            tokio::time::sleep(wait).await;
                        }
                        last_blind_spot = Some(std::time::Instant::now());
                        let b = blind_spot.borrow_and_update().clone();
                        Event::default().event("blindspot").data(blind_spot_json(&hub, &b).to_string())
                    }
                    Err(_) => break,
                },
                _ = shutdown.changed() => break,
                () = std::future::ready(()), if first => {
                    first = false;
                    Event::default().event("vehicle").data(vehicle_json(&vehicle.borrow_and_update()).to_string())
                }
            };
            if *shutdown.borrow() {
                break;
            }
            match tokio::time::timeout(EVENT_SEND_TIMEOUT, tx.send(Ok(event))).await {
                Ok(Ok(())) => {}
                // The client went away, or does not read: the stream ends, its slot is freed.
                _ => break,
            }
        }
    });
    let stream = tokio_stream::wrappers::ReceiverStream::new(rx);
    no_store(Sse::new(stream).keep_alive(KeepAlive::new().interval(EVENT_KEEP_ALIVE)).into_response())
}

/// Shortest interval between two `blindspot` events to one page (ms): 20 Hz.
const BLIND_SPOT_PERIOD: std::time::Duration = std::time::Duration::from_millis(50);

/// The monitor's status for the page: each side's state, reason and objects, each object with
/// its outline on every view of the unit that sees it (`boxes`: view → `[i0, j0, i1, j1]`).
fn blind_spot_json(hub: &crate::hub::Hub, b: &proto::BlindSpotStatus) -> serde_json::Value {
    let side = |s: &Option<proto::BlindSpotSide>| {
        let Some(s) = s else { return serde_json::Value::Null };
        let objects: Vec<serde_json::Value> = s
            .objects
            .iter()
            .map(|o| {
                let boxes: serde_json::Map<String, serde_json::Value> = hub
                    .monitor()
                    .outlines(&s.unit, o.x_m, o.y_m)
                    .into_iter()
                    .map(|(view, r)| (view, serde_json::json!(r)))
                    .collect();
                serde_json::json!({
                    "id": o.id, "x_m": o.x_m, "y_m": o.y_m, "vx_mps": o.vx_mps,
                    "ttc_s": if o.has_ttc { serde_json::json!(o.ttc_s) } else { serde_json::Value::Null },
                    "in_blind": o.in_blind_zone, "closing": o.closing, "boxes": boxes,
                })
            })
            .collect();
        serde_json::json!({
            "state": s.state_name, "reason": s.reason, "unit": s.unit, "sequence": s.sequence,
            "capture_unix_ns": s.capture_unix_ns, "objects": objects,
        })
    };
    serde_json::json!({ "enabled": b.enabled, "left": side(&b.left), "right": side(&b.right) })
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

/// The status event's JSON, built at most once per half [`STATUS_PERIOD`] for every event stream.
#[derive(Default)]
pub(super) struct StatusCache(std::sync::Mutex<Option<(Instant, Arc<String>)>>);

impl StatusCache {
    fn get(&self, hub: &crate::hub::Hub) -> Arc<String> {
        if let Some((at, s)) = crate::sync::lock(&self.0).as_ref() {
            if at.elapsed() < STATUS_PERIOD / 2 {
                return s.clone();
            }
        }
        let s = Arc::new(status_json(hub).to_string());
        *crate::sync::lock(&self.0) = Some((Instant::now(), s.clone()));
        s
    }
}

fn status_json(h: &crate::hub::Hub) -> serde_json::Value {
    let st = crate::report::status(h);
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

#[cfg(test)]
mod tests {
    use super::host_allowed;

    #[test]
    fn hosts_are_addresses_localhost_or_configured_names() {
        let none: Vec<String> = Vec::new();
        for ok in [
            "127.0.0.1:8080",
            "127.0.0.2:8080",
            "[::1]:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "10.1.2.3:8080",
            "127.0.0.1",
        ] {
            assert!(host_allowed(ok, 8080, &none), "{ok}");
        }
        for bad in [
            "evil.example:8080",
            "evil.example",
            "127.0.0.1:9999",
            "localhost.evil.example:8080",
            "",
            "[::1]:80",
        ] {
            assert!(!host_allowed(bad, 8080, &none), "{bad}");
        }
        let named = vec!["mirror.local".to_string(), "display.car:9000".to_string()];
        assert!(host_allowed("mirror.local:8080", 8080, &named));
        assert!(host_allowed("mirror.local", 8080, &named));
        assert!(!host_allowed("mirror.local:8081", 8080, &named));
        assert!(host_allowed("display.car:9000", 8080, &named));
        assert!(!host_allowed("display.car:8080", 8080, &named));
    }
}
