//! The web display against careless and hostile clients, over real connections from several
//! loopback source addresses (127.0.0.2, ...: each its own "client address" to the server):
//! server-issued sessions and publication tokens a restart cannot confuse, the checks of where a
//! request comes from, the caps on sessions, event streams and connections, the header timeout,
//! TLS handshakes that do not wait on each other, and subscriptions that a cancelled request
//! cannot leak.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use common::*;
use mirrorview_service::proto;
use mirrorview_service::{ServiceConfig, WebSection};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

/// A TCP connection to `to` from the loopback address `from` (e.g. "127.0.0.2").
async fn connect_from(from: &str, to: SocketAddr) -> TcpStream {
    let sock = TcpSocket::new_v4().unwrap();
    sock.bind(format!("{from}:0").parse().unwrap()).unwrap();
    sock.connect(to).await.unwrap()
}

struct Reply {
    status: u16,
    head: String,
    body: Vec<u8>,
}

impl Reply {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn header(&self, name: &str) -> Option<String> {
        self.head.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.trim().eq_ignore_ascii_case(name).then(|| v.trim().to_owned())
        })
    }
    fn meta(&self) -> serde_json::Value {
        serde_json::from_str(&self.header("x-mirrorview-frame").expect("frame metadata")).unwrap()
    }
}

/// One HTTP/1.1 request from `from` (`Connection: close`), `host` as the Host header (None: the
/// server's address), `extra` more header lines.
async fn request(
    from: &str,
    to: SocketAddr,
    method: &str,
    path: &str,
    host: Option<&str>,
    extra: &[&str],
) -> Reply {
    let mut tcp = connect_from(from, to).await;
    let host = host.map_or_else(|| to.to_string(), str::to_owned);
    let mut req =
        format!("{method} {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\nContent-Length: 0\r\n");
    for e in extra {
        req.push_str(e);
        req.push_str("\r\n");
    }
    req.push_str("\r\n");
    tcp.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(20), tcp.read_to_end(&mut out)).await.expect("a reply").unwrap();
    let split = out.windows(4).position(|w| w == b"\r\n\r\n").expect("a complete head");
    let head = String::from_utf8_lossy(&out[..split]).into_owned();
    let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("a status");
    Reply { status, head, body: out[split + 4..].to_vec() }
}

async fn new_session(from: &str, to: SocketAddr) -> Reply {
    request(from, to, "POST", "/api/session", None, &[]).await
}

fn session_id(r: &Reply) -> String {
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    v["session"].as_str().unwrap().to_owned()
}

fn web_config(fps: u32, tweak: impl FnOnce(&mut ServiceConfig, &mut WebSection)) -> ServiceConfig {
    let mut cfg = config(fps);
    let mut web = WebSection::on("127.0.0.1:0");
    tweak(&mut cfg, &mut web);
    cfg.service.web = Some(web);
    cfg
}

async fn start_web(cfg: &ServiceConfig) -> (Running, SocketAddr) {
    let s = start_with(cfg).await;
    let probe = s.probe.clone();
    wait_until(|| probe.web_addr().is_some()).await;
    let at = s.probe.web_addr().unwrap();
    (s, at)
}

/// Sessions come from the server, and a page's `after` counts only when this server issued it
/// for the view's current channel: a made-up session is 410 (the page opens a new one), a token
/// from another epoch or beyond what was published is "no frame yet" (a frame at once, not the
/// 5 s wait and 204 that a stale index got before), a second request of a session in progress is
/// 409.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_are_the_servers_and_an_after_it_did_not_issue_counts_as_none() {
    let (s, at) = start_web(&web_config(2, |_, _| {})).await;
    let made_up = "00112233445566778899aabbccddeeff";
    let r =
        request("127.0.0.1", at, "GET", &format!("/api/frame?session={made_up}&view=panorama"), None, &[])
            .await;
    assert_eq!(r.status, 410, "{}", r.text());
    let r = new_session("127.0.0.1", at).await;
    assert_eq!(r.status, 201, "{}", r.text());
    let id = session_id(&r);
    assert_eq!(id.len(), 32);
    assert!(id.bytes().all(|b| b.is_ascii_hexdigit()), "{id}");
    let get = |after: String| {
        let id = id.clone();
        async move {
            request(
                "127.0.0.1",
                at,
                "GET",
                &format!("/api/frame?session={id}&view=panorama&after={after}"),
                None,
                &[],
            )
            .await
        }
    };
    let first = get(String::new()).await;
    assert_eq!(first.status, 200, "{}", first.text());
    assert_eq!(&first.body[..2], b"\xff\xd8", "a JPEG");
    let token = first.meta()["token"].as_str().unwrap().to_owned();
    let (epoch, index) = token.split_once('-').unwrap();
    let index: u64 = index.parse().unwrap();
    // The next frame after the one the page has.
    let next = get(token.clone()).await;
    assert_eq!(next.status, 200);
    assert!(next.meta()["index"].as_u64().unwrap() > index);
    // Tokens this channel never issued: another epoch (a restart), an index not reached yet
    // (an `after` of 10^12), garbage. Each gets the newest frame now.
    for bogus in [format!("0123456789abcdef-{index}"), format!("{epoch}-1000000000000"), "banana".into()] {
        let r = get(bogus.clone()).await;
        assert_eq!(r.status, 200, "after={bogus}: {}", r.text());
        assert_eq!(r.meta()["token"].as_str().unwrap().split_once('-').unwrap().0, epoch);
    }
    // A request of the session while another waits (2 fps: it waits up to half a second).
    let newest = next.meta()["token"].as_str().unwrap().to_owned();
    let waiting = tokio::spawn(get(newest));
    tokio::time::sleep(Duration::from_millis(100)).await;
    let busy = get(String::new()).await;
    let waited = waiting.await.unwrap();
    assert!(busy.status == 409 || waited.status == 200, "busy {} waited {}", busy.status, waited.status);
    if busy.status == 409 {
        assert!(busy.text().contains("in progress"), "{}", busy.text());
    }
    // A session is its address's: from another it is unknown, and cannot be closed.
    let r =
        request("127.0.0.2", at, "GET", &format!("/api/frame?session={id}&view=panorama"), None, &[]).await;
    assert_eq!(r.status, 410);
    let r = request("127.0.0.2", at, "DELETE", &format!("/api/session?session={id}"), None, &[]).await;
    assert_eq!(r.status, 410);
    // Its page closes it: the client slot and the subscription go at once.
    let r = request("127.0.0.1", at, "DELETE", &format!("/api/session?session={id}"), None, &[]).await;
    assert_eq!(r.status, 204, "{}", r.text());
    assert_eq!(s.probe.client_count(), 0);
    assert_eq!(s.probe.channel_count(), 0);
    let r =
        request("127.0.0.1", at, "GET", &format!("/api/frame?session={id}&view=panorama"), None, &[]).await;
    assert_eq!(r.status, 410);
    s.shutdown().await;
}

/// Requests that do not come from this display's own page are refused with a 403 naming the
/// check: a Host that is a name (DNS rebinding), another site's Origin, a cross-site fetch; a
/// quality outside the configured set is 400 naming the setting.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_from_elsewhere_are_refused_by_name() {
    let (s, at) = start_web(&web_config(10, |_, w| w.qualities = vec![60, 80])).await;
    let r = request("127.0.0.1", at, "GET", "/api/views", Some("attacker.example:80"), &[]).await;
    assert_eq!(r.status, 403);
    assert!(r.text().starts_with("host:"), "{}", r.text());
    let r = request("127.0.0.1", at, "GET", "/", Some(&format!("rebind.example:{}", at.port())), &[]).await;
    assert_eq!(r.status, 403, "the page itself under a name");
    let r =
        request("127.0.0.1", at, "POST", "/api/session", None, &["Origin: http://attacker.example"]).await;
    assert_eq!(r.status, 403);
    assert!(r.text().starts_with("origin:"), "{}", r.text());
    let r = request("127.0.0.1", at, "POST", "/api/session", None, &["Sec-Fetch-Site: cross-site"]).await;
    assert_eq!(r.status, 403);
    assert!(r.text().starts_with("sec-fetch-site:"), "{}", r.text());
    // The page's own requests pass.
    let own = format!("Origin: http://{at}");
    let r = request(
        "127.0.0.1",
        at,
        "POST",
        "/api/session",
        Some(&format!("localhost:{}", at.port())),
        &[&own, "Sec-Fetch-Site: same-origin"],
    )
    .await;
    assert_eq!(r.status, 201, "{}", r.text());
    let id = session_id(&r);
    let r = request(
        "127.0.0.1",
        at,
        "GET",
        &format!("/api/frame?session={id}&view=panorama&quality=55"),
        None,
        &[],
    )
    .await;
    assert_eq!(r.status, 400);
    assert!(r.text().contains("service.web.qualities = [60, 80]"), "{}", r.text());
    let r = request(
        "127.0.0.1",
        at,
        "GET",
        &format!("/api/frame?session={id}&view=panorama&quality=60"),
        None,
        &[],
    )
    .await;
    assert_eq!(r.status, 200);
    let r =
        request("127.0.0.1", at, "GET", &format!("/api/frame?session={id}&view=nowhere"), None, &[]).await;
    assert_eq!(r.status, 404);
    assert!(r.text().contains("no view named \"nowhere\""), "{}", r.text());
    s.shutdown().await;
}

/// 300 invented sessions from 8 other addresses take at most `service.web.max_sessions` slots;
/// a gRPC display is still admitted (here with max_clients one more than the web's share).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_sessions_cannot_lock_out_a_grpc_display() {
    let (mut s, at) = start_web(&web_config(10, |c, w| {
        c.service.max_clients = 9;
        w.max_sessions = 8;
        w.max_sessions_per_addr = 2;
    }))
    .await;
    let (mut created, mut refused) = (0, Vec::new());
    for k in 0..300 {
        // The first three from one address (its cap is 2), then round the 8.
        let from = if k < 3 { "127.0.0.2".to_string() } else { format!("127.0.0.{}", 2 + k % 8) };
        let r = new_session(&from, at).await;
        match r.status {
            201 => created += 1,
            503 => refused.push(r.text()),
            other => panic!("{other}: {}", r.text()),
        }
    }
    assert_eq!(created, 8, "the web's share");
    assert!(refused.iter().all(|t| t.contains("service.web.max_sessions")), "{:?}", &refused[..3]);
    assert!(refused.iter().any(|t| t.contains("max_sessions_per_addr")), "a per-address refusal");
    let mut st = s.frames("panorama", proto::Encoding::Jpeg).await;
    let f = tokio::time::timeout(Duration::from_secs(10), st.message()).await.unwrap().unwrap().unwrap();
    assert!(!f.data.is_empty(), "the gRPC display is served");
    s.shutdown().await;
}

/// Event streams are counted: past `max_event_streams_per_addr` an address gets 503 naming it;
/// a closed stream gives its slot back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn event_streams_are_capped_and_freed() {
    let (s, at) = start_web(&web_config(10, |_, w| w.max_event_streams_per_addr = 2)).await;
    let open = || async move {
        let mut tcp = connect_from("127.0.0.2", at).await;
        let req = format!("GET /api/events HTTP/1.1\r\nHost: {at}\r\n\r\n");
        tcp.write_all(req.as_bytes()).await.unwrap();
        let mut buf = vec![0u8; 512];
        let n = tokio::time::timeout(Duration::from_secs(10), tcp.read(&mut buf)).await.unwrap().unwrap();
        (String::from_utf8_lossy(&buf[..n]).into_owned(), tcp)
    };
    let (a, first) = open().await;
    let (b, _second) = open().await;
    assert!(a.starts_with("HTTP/1.1 200") && b.starts_with("HTTP/1.1 200"), "{a}\n{b}");
    let (c, _) = open().await;
    assert!(c.starts_with("HTTP/1.1 503") && c.contains("service.web.max_event_streams_per_addr = 2"), "{c}");
    drop(first);
    // The server notices at its next event (every 500 ms) and frees the slot.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let (d, _keep) = open().await;
        if d.starts_with("HTTP/1.1 200") {
            break;
        }
        assert!(Instant::now() < deadline, "the closed stream's slot never came back: {d}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    s.shutdown().await;
}

/// A page that switches views moves its one subscription; an idle session is reaped (its
/// subscription and client slot freed).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_follows_its_view_and_is_reaped_when_idle() {
    let (mut s, at) = start_web(&web_config(10, |_, _| {})).await;
    let id = session_id(&new_session("127.0.0.1", at).await);
    let r =
        request("127.0.0.1", at, "GET", &format!("/api/frame?session={id}&view=panorama"), None, &[]).await;
    assert_eq!(r.meta()["view"], "panorama");
    let r =
        request("127.0.0.1", at, "GET", &format!("/api/frame?session={id}&view=blindspot-left"), None, &[])
            .await;
    assert_eq!(r.status, 200);
    assert_eq!(r.meta()["view"], "blindspot-left");
    let st = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let views: Vec<&str> = st.streams.iter().map(|c| c.view.as_str()).collect();
    assert_eq!(views, ["blindspot-left"], "the old view's subscription went with the switch");
    assert_eq!(st.streams[0].subscribers, 1);
    assert_eq!(s.probe.client_count(), 1);
    // Idle: closed after 5 s (the reaper looks every second).
    let probe = s.probe.clone();
    wait_until(|| probe.client_count() == 0 && probe.channel_count() == 0).await;
    let r =
        request("127.0.0.1", at, "GET", &format!("/api/frame?session={id}&view=panorama"), None, &[]).await;
    assert_eq!(r.status, 410, "a reaped session is gone");
    s.shutdown().await;
}

/// 50 GetSnapshot calls cancelled by a 1 ms deadline leave no subscription: afterwards no
/// channel is open, so no view is restored or encoded for nobody.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelled_snapshots_leave_no_subscription() {
    let mut s = start(10).await;
    let mut cancelled = 0;
    for k in 0..50 {
        let view = ["panorama", "blindspot-left", "blindspot-right", "reverse"][k % 4];
        let mut req = tonic::Request::new(proto::SnapshotRequest {
            view: view.into(),
            encoding: proto::Encoding::Jpeg as i32,
            jpeg_quality: 0,
        });
        req.set_timeout(Duration::from_millis(1));
        if s.client.get_snapshot(req).await.is_err() {
            cancelled += 1;
        }
    }
    assert!(cancelled > 0, "at least some of the 1 ms deadlines expired before a frame");
    let probe = s.probe.clone();
    wait_until(|| probe.channel_count() == 0).await;
    let st = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    assert!(st.streams.is_empty(), "{:?}", st.streams);
    // And a snapshot that completes leaves none either.
    let f = s
        .client
        .get_snapshot(proto::SnapshotRequest { view: "panorama".into(), encoding: 1, jpeg_quality: 0 })
        .await;
    assert!(!f.unwrap().into_inner().data.is_empty());
    wait_until(|| probe.channel_count() == 0).await;
    s.shutdown().await;
}

/// 300 connections from one address that never finish their headers: those past
/// `max_connections_per_addr` are closed at once, the rest when `header_timeout_ms` runs out;
/// a page from another address is served meanwhile.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unfinished_headers_are_cut_off_and_others_served() {
    let (s, at) = start_web(&web_config(10, |_, w| {
        w.header_timeout_ms = 500;
        w.max_connections_per_addr = 16;
    }))
    .await;
    let mut slow = Vec::new();
    for _ in 0..300 {
        let mut tcp = connect_from("127.0.0.2", at).await;
        // Errors here are connections the server already closed (past the cap).
        let _ = tcp.write_all(b"GET /api/views HTTP/1.1\r\nHost: ").await;
        slow.push(tcp);
    }
    let r = request("127.0.0.1", at, "GET", "/api/views", None, &[]).await;
    assert_eq!(r.status, 200, "{}", r.text());
    // Every one of them is closed by the server: EOF or a reset, never a reply.
    for mut tcp in slow {
        let mut buf = [0u8; 64];
        match tokio::time::timeout(Duration::from_secs(10), tcp.read(&mut buf)).await {
            Ok(Ok(n)) => assert!(
                n == 0 || buf.starts_with(b"HTTP/1.1 408"),
                "{:?}",
                String::from_utf8_lossy(&buf[..n])
            ),
            Ok(Err(_)) => {}
            Err(_) => {
                panic!("a connection with unfinished headers still open after 10 s (header timeout 0.5 s)")
            }
        }
    }
    s.shutdown().await;
}

/// Past `service.max_requests_per_s` from one address: 429 naming the setting; another address
/// is not affected.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn too_many_requests_from_one_address_are_429() {
    let (s, at) = start_web(&web_config(10, |c, _| c.service.max_requests_per_s = 2)).await;
    let mut codes = Vec::new();
    for _ in 0..8 {
        codes.push(request("127.0.0.2", at, "GET", "/api/views", None, &[]).await);
    }
    let limited: Vec<&Reply> = codes.iter().filter(|r| r.status == 429).collect();
    assert!(!limited.is_empty(), "{:?}", codes.iter().map(|r| r.status).collect::<Vec<_>>());
    assert!(limited[0].text().contains("service.max_requests_per_s = 2"), "{}", limited[0].text());
    assert_eq!(request("127.0.0.3", at, "GET", "/api/views", None, &[]).await.status, 200);
    s.shutdown().await;
}
