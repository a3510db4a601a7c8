//! Security and limits over real connections: TLS and mutual TLS (rustls; certificates made here
//! by rcgen: a CA, a server certificate for 127.0.0.1/localhost, a client certificate), the
//! refusal to serve a non-loopback address in the clear, and the per-client limits — streams,
//! request rate, frame rate, message size — each with its RESOURCE_EXHAUSTED message.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::{Duration, Instant};

use common::*;
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Service, ServiceConfig, TlsSection};
use rcgen::{BasicConstraints, CertificateParams, IsCa, Issuer, KeyPair};
use tokio::net::TcpListener;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

struct Pki {
    ca_pem: String,
    server: (String, String),
    client: (String, String),
    dir: std::path::PathBuf,
}

fn pki() -> Pki {
    let ca_key = KeyPair::generate().unwrap();
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = ca_params.self_signed(&ca_key).unwrap();
    let issuer = Issuer::new(ca_params, ca_key);
    let leaf = |names: Vec<String>| {
        let key = KeyPair::generate().unwrap();
        let cert = CertificateParams::new(names).unwrap().signed_by(&key, &issuer).unwrap();
        (cert.pem(), key.serialize_pem())
    };
    // A folder per PKI: the tests run in parallel in one process.
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-tls-{}-{n}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    Pki {
        ca_pem: ca.pem(),
        server: leaf(vec!["localhost".into(), "127.0.0.1".into()]),
        client: leaf(vec!["display-1".into()]),
        dir,
    }
}

fn tls_config(p: &Pki, mutual: bool) -> ServiceConfig {
    std::fs::write(p.dir.join("server.pem"), &p.server.0).unwrap();
    std::fs::write(p.dir.join("server.key"), &p.server.1).unwrap();
    std::fs::write(p.dir.join("ca.pem"), &p.ca_pem).unwrap();
    let mut cfg = config(20);
    cfg.service.tls = Some(TlsSection {
        cert: p.dir.join("server.pem"),
        key: p.dir.join("server.key"),
        client_ca: mutual.then(|| p.dir.join("ca.pem")),
    });
    cfg
}

async fn serve(cfg: &ServiceConfig) -> (String, tokio::sync::oneshot::Sender<()>) {
    let svc = Service::new(cfg).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(svc.serve(listener, async move {
        let _ = rx.await;
    }));
    (format!("https://localhost:{}", addr.port()), tx)
}

async fn connect(
    url: &str,
    tls: ClientTlsConfig,
) -> Result<MirrorviewClient<tonic::transport::Channel>, String> {
    let ep = Endpoint::from_shared(url.to_owned()).unwrap().tls_config(tls).map_err(|e| e.to_string())?;
    let ch = tokio::time::timeout(Duration::from_secs(10), ep.connect())
        .await
        .map_err(|_| "timeout".to_string())?
        .map_err(|e| format!("{e:?}"))?;
    Ok(MirrorviewClient::new(ch))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_clients_that_trust_the_ca() {
    let p = pki();
    let (url, _stop) = serve(&tls_config(&p, false)).await;
    let trust =
        ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&p.ca_pem)).domain_name("localhost");
    let mut c = connect(&url, trust).await.unwrap();
    let views = c.list_views(proto::ListViewsRequest {}).await.unwrap().into_inner();
    assert_eq!(views.default_view, "panorama");
    let f = c
        .get_snapshot(proto::SnapshotRequest {
            view: "panorama".into(),
            encoding: Encoding::Jpeg as i32,
            jpeg_quality: 0,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(&f.data[..2], &[0xFF, 0xD8], "a JPEG over TLS");
    // A client that does not trust this CA cannot talk to it.
    let other = pki();
    let wrong =
        ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&other.ca_pem)).domain_name("localhost");
    let refused = match connect(&url, wrong).await {
        Err(_) => true,
        Ok(mut c) => c.list_views(proto::ListViewsRequest {}).await.is_err(),
    };
    assert!(refused, "an untrusted server certificate is refused");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_needs_a_client_certificate_from_the_ca() {
    let p = pki();
    let (url, _stop) = serve(&tls_config(&p, true)).await;
    let trust =
        || ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&p.ca_pem)).domain_name("localhost");
    // With a certificate signed by the CA: served.
    let mut c = connect(&url, trust().identity(Identity::from_pem(&p.client.0, &p.client.1))).await.unwrap();
    c.get_status(proto::GetStatusRequest {}).await.unwrap();
    // Without one: the handshake (or the first call) fails.
    let refused = match connect(&url, trust()).await {
        Err(_) => true,
        Ok(mut c) => c.get_status(proto::GetStatusRequest {}).await.is_err(),
    };
    assert!(refused, "no client certificate, no service");
    // With a certificate from another CA: refused too.
    let other = pki();
    let refused =
        match connect(&url, trust().identity(Identity::from_pem(&other.client.0, &other.client.1))).await {
            Err(_) => true,
            Ok(mut c) => c.get_status(proto::GetStatusRequest {}).await.is_err(),
        };
    assert!(refused, "a client certificate of another CA is refused");
    // The refusals were the server's, and it goes on serving: the same client as before, again.
    c.get_status(proto::GetStatusRequest {}).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_non_loopback_address_needs_tls() {
    let svc = Service::new(&config(10)).unwrap();
    let listener = TcpListener::bind("0.0.0.0:0").await.unwrap();
    let e = svc.serve(listener, async {}).await.unwrap_err().to_string();
    assert!(
        e.contains("service.listen") && e.contains("[service.tls]") && e.contains("allow_insecure_listen"),
        "{e}"
    );
    // (Refused before accepting anything: nothing was served beyond loopback.)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn limits_answer_resource_exhausted_naming_the_setting() {
    let mut cfg = config(30);
    cfg.service.max_clients = 2;
    cfg.service.max_requests_per_s = 20;
    cfg.service.max_client_fps = 5;
    let mut s = start_with(&cfg).await;
    let req = proto::StreamFramesRequest {
        view: "panorama".into(),
        encoding: Encoding::Jpeg as i32,
        jpeg_quality: 0,
    };
    let mut a = s.client.stream_frames(req.clone()).await.unwrap().into_inner();
    let _b = s.client.stream_frames(req.clone()).await.unwrap().into_inner();
    wait_until(|| s.probe.client_count() == 2).await;
    let e = s.client.stream_frames(req.clone()).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
    assert!(e.message().contains("service.max_clients = 2"), "{}", e.message());
    // The frame-rate cap: a 30 fps camera, at most 5 fps to this client; the rest count as
    // missed. Judged from the frames themselves, not from how fast this machine ran: every frame
    // the camera produced (consecutive `sequence` numbers; one view, so each is published) was
    // either received or is counted in `missed`, exactly.
    let first = a.message().await.unwrap().unwrap();
    let t0 = Instant::now();
    let mut last = first.clone();
    let n = 10;
    for _ in 0..n {
        last = a.message().await.unwrap().unwrap();
    }
    let produced = last.sequence - first.sequence;
    assert_eq!(
        last.missed - first.missed,
        produced - n,
        "frames {}..={}: {n} received after the first, the rest must be counted as missed",
        first.sequence,
        last.sequence
    );
    // The server spaces frames to this client ≥ 0.95 / 5 s apart: n of them take at least
    // (n − 1) of those gaps here (one may have waited in a buffer); load only makes it longer.
    let min = Duration::from_secs_f64(0.95 / 5.0) * (n as u32 - 1);
    assert!(t0.elapsed() >= min, "{n} frames in {:?} with max_client_fps = 5", t0.elapsed());
    // The request rate: a burst of 20, then 20 per second.
    let mut refused = None;
    for k in 0..60 {
        if let Err(e) = s.client.get_status(proto::GetStatusRequest {}).await {
            refused = Some((k, e));
            break;
        }
    }
    let (k, e) = refused.expect("a burst beyond the rate is refused");
    assert!(k >= 15, "refused after {k} requests");
    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
    assert!(e.message().contains("service.max_requests_per_s = 20"), "{}", e.message());
    tokio::time::sleep(Duration::from_millis(300)).await;
    s.client.get_status(proto::GetStatusRequest {}).await.expect("tokens refill");
    drop(a);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_opens_never_exceed_max_clients() {
    let mut cfg = config(30);
    cfg.service.max_clients = 3;
    cfg.service.max_requests_per_s = 1000;
    let s = start_with(&cfg).await;
    // 40 clients on their own connections open a stream at the same instant, several rounds.
    for round in 0..5 {
        let barrier = std::sync::Arc::new(tokio::sync::Barrier::new(40));
        let mut tasks = Vec::new();
        for _ in 0..40 {
            let (addr, barrier) = (s.addr.clone(), barrier.clone());
            tasks.push(tokio::spawn(async move {
                let mut c = MirrorviewClient::connect(addr).await.unwrap();
                barrier.wait().await;
                c.stream_frames(req("panorama")).await.map(|r| (c, r.into_inner()))
            }));
        }
        let mut open = Vec::new();
        let mut refused = 0;
        for t in tasks {
            match t.await.unwrap() {
                Ok(stream) => open.push(stream),
                Err(e) => {
                    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
                    refused += 1;
                }
            }
        }
        assert_eq!(open.len(), 3, "round {round}: {} streams open with max_clients = 3", open.len());
        assert_eq!(refused, 37);
        assert_eq!(s.probe.client_count(), 3);
        drop(open);
        wait_until(|| s.probe.client_count() == 0).await;
    }
    s.shutdown().await;
}

/// Serves `cfg` (with `[service.web]`) on loopback; the web display's address once it is bound,
/// and the sender that stops the service.
async fn serve_web(cfg: &ServiceConfig) -> (std::net::SocketAddr, tokio::sync::oneshot::Sender<()>) {
    let svc = Service::new(cfg).unwrap();
    let probe = svc.probe();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(svc.serve(listener, async move {
        let _ = rx.await;
    }));
    wait_until(|| probe.web_addr().is_some()).await;
    (probe.web_addr().unwrap(), tx)
}

/// A GET of `path` over TLS trusting `ca_pem`; the status line and the body.
async fn https_get(port: u16, ca_pem: &str, path: &str) -> Result<(String, String), String> {
    https_get_as(port, ca_pem, None, path).await
}

/// [`https_get`] presenting `client` (certificate and key PEM) when given.
async fn https_get_as(
    port: u16,
    ca_pem: &str,
    client: Option<&(String, String)>,
    path: &str,
) -> Result<(String, String), String> {
    use rustls_pki_types::pem::PemObject;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_rustls::rustls;
    let mut roots = rustls::RootCertStore::empty();
    for c in rustls_pki_types::CertificateDer::pem_slice_iter(ca_pem.as_bytes()) {
        roots.add(c.unwrap()).unwrap();
    }
    #[allow(deprecated)] // ring, as the service uses it
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let builder = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots);
    let cfg = match client {
        Some((cert, key)) => {
            let certs = rustls_pki_types::CertificateDer::pem_slice_iter(cert.as_bytes())
                .map(|c| c.unwrap())
                .collect();
            let key = rustls_pki_types::PrivateKeyDer::from_pem_slice(key.as_bytes()).unwrap();
            builder.with_client_auth_cert(certs, key).unwrap()
        }
        None => builder.with_no_client_auth(),
    };
    let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port)).await.map_err(|e| e.to_string())?;
    let name = rustls_pki_types::ServerName::try_from("localhost").unwrap();
    let mut tls = tokio_rustls::TlsConnector::from(std::sync::Arc::new(cfg))
        .connect(name, tcp)
        .await
        .map_err(|e| e.to_string())?;
    let req = format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n");
    tls.write_all(req.as_bytes()).await.map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    tls.read_to_end(&mut out).await.map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&out).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    Ok((head.lines().next().unwrap_or_default().to_owned(), body.to_owned()))
}

/// The web display speaks HTTPS with [service.tls]'s certificate: a browser that trusts the CA is
/// served, one that does not (and a plain-HTTP request) is not.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_web_display_serves_https_with_the_service_certificate() {
    let p = pki();
    let mut cfg = tls_config(&p, false);
    cfg.service.web = Some(mirrorview_service::WebSection::on("127.0.0.1:0"));
    let (at, tx) = serve_web(&cfg).await;
    let port = at.port();
    let mut got = Err(String::new());
    for _ in 0..50 {
        got = https_get(port, &p.ca_pem, "/api/views").await;
        if got.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let (status, body) = got.unwrap();
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    assert!(body.contains("\"default_view\":\"panorama\""), "{body}");
    // Another CA's client refuses the certificate.
    let other = pki();
    assert!(https_get(port, &other.ca_pem, "/api/views").await.is_err(), "an untrusted certificate");
    // Plain HTTP on the TLS port: no HTTP answer.
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut plain = tokio::net::TcpStream::connect(("127.0.0.1", port)).await.unwrap();
    plain.write_all(b"GET /api/views HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").await.unwrap();
    let mut out = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(5), plain.read_to_end(&mut out)).await;
    assert!(!String::from_utf8_lossy(&out).contains("200 OK"), "served in the clear");
    // The server refused those and is still serving.
    let (status, _) = https_get(port, &p.ca_pem, "/api/views").await.unwrap();
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    let _ = tx.send(());
}

/// The web display with `client_ca`: the server refuses a browser without a client certificate
/// or with one of another CA (the handshake or the first read fails from the server's side), serves
/// one with a certificate from the CA, and goes on serving after the refusals.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_web_display_with_client_ca_needs_a_client_certificate() {
    let p = pki();
    let mut cfg = tls_config(&p, true);
    cfg.service.web = Some(mirrorview_service::WebSection::on("127.0.0.1:0"));
    let (at, tx) = serve_web(&cfg).await;
    let port = at.port();
    let mut got = Err(String::new());
    for _ in 0..50 {
        got = https_get_as(port, &p.ca_pem, Some(&p.client), "/api/views").await;
        if got.is_ok() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(got.unwrap().0.starts_with("HTTP/1.1 200"), "a client certificate from the CA is served");
    let none = https_get_as(port, &p.ca_pem, None, "/api/views").await;
    assert!(
        none.as_ref().map_or(true, |(s, _)| !s.contains("200")),
        "served without a client certificate: {none:?}"
    );
    let other = pki();
    let foreign = https_get_as(port, &p.ca_pem, Some(&other.client), "/api/views").await;
    assert!(
        foreign.as_ref().map_or(true, |(s, _)| !s.contains("200")),
        "served another CA's client: {foreign:?}"
    );
    let (status, _) = https_get_as(port, &p.ca_pem, Some(&p.client), "/api/views").await.unwrap();
    assert!(status.starts_with("HTTP/1.1 200"), "still serving after the refusals: {status}");
    let _ = tx.send(());
}

/// The web display on another interface: refused without TLS, naming the key and the ways out.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_web_display_on_another_interface_needs_tls() {
    let mut cfg = config(10);
    cfg.service.web = Some(mirrorview_service::WebSection::on("0.0.0.0:0"));
    let svc = Service::new(&cfg).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let e = svc.serve(listener, async {}).await.unwrap_err().to_string();
    assert!(
        e.contains("service.web.listen")
            && e.contains("[service.tls]")
            && e.contains("allow_insecure_listen"),
        "{e}"
    );
    let mut cfg = config(10);
    cfg.service.web = Some(mirrorview_service::WebSection::on("localhost:80"));
    let e = Service::new(&cfg).err().unwrap().to_string();
    assert!(e.contains("service.web.listen = \"localhost:80\""), "{e}");
}

/// 50 TCP connections that never start their TLS handshake delay nobody: a real HTTPS client
/// from another address is served while they wait (handshakes run concurrently; before, the
/// listener awaited each for up to 10 s in turn). They are closed when the handshake timeout
/// runs out, and the server goes on serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_tls_connections_do_not_hold_up_a_page() {
    let p = pki();
    let mut cfg = tls_config(&p, false);
    let mut web = mirrorview_service::WebSection::on("127.0.0.1:0");
    web.tls_handshake_timeout_ms = 3000;
    web.max_connections_per_addr = 64;
    cfg.service.web = Some(web);
    let (at, tx) = serve_web(&cfg).await;
    let mut silent = Vec::new();
    for _ in 0..50 {
        let s = tokio::net::TcpSocket::new_v4().unwrap();
        s.bind("127.0.0.3:0".parse().unwrap()).unwrap();
        silent.push(s.connect(at).await.unwrap());
    }
    let t0 = Instant::now();
    let (status, _) = https_get(at.port(), &p.ca_pem, "/api/views").await.unwrap();
    let took = t0.elapsed();
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    // Served before any silent connection's handshake time-out ran out (3 s): it did not wait
    // behind them. (The bound is the configured time-out, not this machine's speed.)
    assert!(took < Duration::from_millis(3000), "the page waited {took:?} behind silent connections");
    // The server closes them after the time-out, and still serves.
    use tokio::io::AsyncReadExt;
    for mut s in silent {
        let mut b = [0u8; 16];
        let r = tokio::time::timeout(Duration::from_secs(15), s.read(&mut b)).await;
        assert!(matches!(r, Ok(Ok(0)) | Ok(Err(_))), "a silent connection left open: {r:?}");
    }
    let (status, _) = https_get(at.port(), &p.ca_pem, "/api/views").await.unwrap();
    assert!(status.starts_with("HTTP/1.1 200"), "{status}");
    let _ = tx.send(());
}

/// The plan's Debug output (what a log line or a panic message would show) never holds the
/// private key.
#[test]
fn the_private_key_never_appears_in_debug_output() {
    let p = pki();
    let cfg = tls_config(&p, true);
    let plan = cfg.build().unwrap();
    let shown = format!("{plan:?} {:?}", plan.web_tls);
    let key_body: Vec<&str> = p.server.1.lines().filter(|l| !l.starts_with("-----")).collect();
    assert!(!key_body.is_empty());
    for line in key_body {
        assert!(!shown.contains(line), "a line of the key in: {shown}");
    }
    assert!(shown.contains("(redacted)"), "{shown}");
}
