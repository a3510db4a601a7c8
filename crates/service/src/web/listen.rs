//! The web display's connections: accepted in a loop that never waits on one client, capped in
//! total and per address (`service.web.max_connections`, `max_connections_per_addr`; past them a
//! connection is closed at once), each served by a task of its own — the TLS handshake there,
//! with `tls_handshake_timeout_ms`, so a silent client delays nobody else — over HTTP/1.1 with a
//! header-read timeout (`header_timeout_ms`, also the limit for the next request on a kept-alive
//! connection) and an idle timeout (`idle_timeout_ms`: no byte moved either way). Refused
//! connections and failed handshakes are logged, at most one line per 5 s.

use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::extract::ConnectInfo;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpListener;
use tower::ServiceExt;

use super::handlers::Peer;
use crate::config::WebSection;
use crate::hub::Hub;
use crate::limits::{Held, PerAddress, RateLimitedLog};

/// After the shutdown signal, a connection still open this long is dropped.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

static REFUSED: RateLimitedLog = RateLimitedLog::new();
static HANDSHAKES: RateLimitedLog = RateLimitedLog::new();

/// The connection settings of `[service.web]`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Settings {
    max_connections: usize,
    max_connections_per_addr: usize,
    header_timeout: Duration,
    idle_timeout: Duration,
    handshake_timeout: Duration,
}

impl Settings {
    pub fn of(w: &WebSection) -> Self {
        let ms = |v: u32| Duration::from_millis(u64::from(v));
        Settings {
            max_connections: w.max_connections as usize,
            max_connections_per_addr: w.max_connections_per_addr as usize,
            header_timeout: ms(w.header_timeout_ms),
            idle_timeout: ms(w.idle_timeout_ms),
            handshake_timeout: ms(w.tls_handshake_timeout_ms),
        }
    }
}

/// Accepts connections on `listener` until the hub shuts down, serving `app` on each.
pub(super) async fn serve(
    hub: Arc<Hub>,
    listener: TcpListener,
    tls: Option<tokio_rustls::TlsAcceptor>,
    settings: Settings,
    app: Router,
) -> std::io::Result<()> {
    let conns = PerAddress::new(
        "connections",
        "service.web.max_connections",
        settings.max_connections,
        "service.web.max_connections_per_addr",
        settings.max_connections_per_addr,
    );
    let mut shutdown = hub.on_shutdown();
    loop {
        let (tcp, addr) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of descriptors and the like: wait a little rather than spin.
                    tracing::warn!("web display: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = Hub::stopped(&mut shutdown) => break,
        };
        let held = match conns.take(addr.ip()) {
            Ok(h) => h,
            Err(why) => {
                REFUSED.note(|| format!("web display: connection from {addr} closed: {why}"));
                drop(tcp);
                continue;
            }
        };
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!("web display: TCP_NODELAY for {addr}: {e}");
        }
        let (hub2, app, tls) = (hub.clone(), app.clone(), tls.clone());
        hub.tasks().spawn(connection(hub2, tcp, addr, held, tls, settings, app));
    }
    Ok(())
}

/// One connection: the handshake (with TLS), then HTTP/1.1 until either side closes, a timeout,
/// or the shutdown (graceful for [`SHUTDOWN_GRACE`]).
async fn connection(
    hub: Arc<Hub>,
    tcp: tokio::net::TcpStream,
    peer: SocketAddr,
    held: Held,
    tls: Option<tokio_rustls::TlsAcceptor>,
    settings: Settings,
    app: Router,
) {
    let _held = held;
    match tls {
        None => http(hub, tcp, peer, settings, app).await,
        Some(acceptor) => match tokio::time::timeout(settings.handshake_timeout, acceptor.accept(tcp)).await {
            Ok(Ok(stream)) => http(hub, stream, peer, settings, app).await,
            Ok(Err(e)) => HANDSHAKES.note(|| format!("web display: TLS handshake with {peer} refused: {e}")),
            Err(_) => HANDSHAKES.note(|| {
                format!(
                    "web display: TLS handshake with {peer} timed out after {} ms (service.web.tls_handshake_timeout_ms)",
                    settings.handshake_timeout.as_millis()
                )
            }),
        },
    }
}

async fn http<Io>(hub: Arc<Hub>, io: Io, peer: SocketAddr, settings: Settings, app: Router)
where
    Io: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let start = Instant::now();
    let moved = Arc::new(AtomicU64::new(0));
    let io = Activity { inner: io, start, last_ms: moved.clone() };
    let service = hyper::service::service_fn(move |mut req: hyper::Request<hyper::body::Incoming>| {
        req.extensions_mut().insert(ConnectInfo(Peer(peer)));
        app.clone().oneshot(req)
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(settings.header_timeout)
        .keep_alive(true)
        .serve_connection(TokioIo::new(io), service);
    tokio::pin!(conn);
    let mut shutdown = hub.on_shutdown();
    let mut stopping: Option<tokio::time::Instant> = None;
    loop {
        let idle_at = start + Duration::from_millis(moved.load(Ordering::Relaxed)) + settings.idle_timeout;
        let until = stopping.map_or(tokio::time::Instant::from_std(idle_at), |s| s.min(idle_at.into()));
        tokio::select! {
            r = conn.as_mut() => {
                if let Err(e) = r {
                    tracing::debug!("web display: connection from {peer}: {e}");
                }
                return;
            }
            () = Hub::stopped(&mut shutdown), if stopping.is_none() => {
                conn.as_mut().graceful_shutdown();
                stopping = Some(tokio::time::Instant::now() + SHUTDOWN_GRACE);
            }
            () = tokio::time::sleep_until(until) => {
                let last = start + Duration::from_millis(moved.load(Ordering::Relaxed));
                if stopping.is_some_and(|s| tokio::time::Instant::now() >= s) || last.elapsed() >= settings.idle_timeout {
                    tracing::debug!("web display: connection from {peer} closed (idle or shutting down)");
                    return;
                }
            }
        }
    }
}

/// A connection's stream that notes when a byte last moved (ms since `start`).
struct Activity<Io> {
    inner: Io,
    start: Instant,
    last_ms: Arc<AtomicU64>,
}

impl<Io> Activity<Io> {
    fn touch(&self) {
        self.last_ms.store(self.start.elapsed().as_millis() as u64, Ordering::Relaxed);
    }
}

impl<Io: AsyncRead + Unpin> AsyncRead for Activity<Io> {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let this = self.get_mut();
        let before = buf.filled().len();
        let r = Pin::new(&mut this.inner).poll_read(cx, buf);
        if buf.filled().len() > before {
            this.touch();
        }
        r
    }
}

impl<Io: AsyncWrite + Unpin> AsyncWrite for Activity<Io> {
    fn poll_write(self: Pin<&mut Self>, cx: &mut Context<'_>, data: &[u8]) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let r = Pin::new(&mut this.inner).poll_write(cx, data);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            this.touch();
        }
        r
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        let this = self.get_mut();
        let r = Pin::new(&mut this.inner).poll_write_vectored(cx, bufs);
        if matches!(r, Poll::Ready(Ok(n)) if n > 0) {
            this.touch();
        }
        r
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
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
