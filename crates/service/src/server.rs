//! The gRPC server: a [`Service`] assembled from a validated config, then served — health and
//! reflection beside the `Mirrorview` RPCs, one capture thread per unit, the CAN tasks, the
//! systemd notifier, and a graceful shutdown.

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mirrorview_can::{BusSource, Mapping};
use tokio::net::TcpListener;
use tokio::sync::mpsc;

use crate::api::Api;
use crate::config::ServiceConfig;
use crate::error::{Error, Result};
use crate::hub::Hub;
use crate::limits::{Limits, RateLimiter};
use crate::proto;
use crate::proto::mirrorview_server::MirrorviewServer;
use crate::selection::VehicleInput;
use crate::sync::lock;

/// A configured service: views built, maps built, source open; not yet listening.
pub struct Service {
    hub: Arc<Hub>,
    sources: Vec<Box<dyn mirrorview_capture::FrameSource>>,
    vehicle_tx: mpsc::Sender<VehicleInput>,
    vehicle_rx: Option<mpsc::Receiver<VehicleInput>>,
    can: Option<(BusSource, Mapping)>,
    can_tx: Option<mirrorview_can::Transmitter>,
    limits: Limits,
    rates: Arc<RateLimiter>,
    tls: Option<tonic::transport::ServerTlsConfig>,
    allow_insecure_listen: bool,
    /// `[service.web]`'s address and settings, and where it is bound once serving.
    web: Option<(std::net::SocketAddr, crate::config::WebSection)>,
    web_tls: Option<tokio_rustls::TlsAcceptor>,
    web_bound: Arc<std::sync::OnceLock<std::net::SocketAddr>>,
    /// The threads that restore and encode the views (`[service] restore_threads`).
    restore_pool: Arc<rayon::ThreadPool>,
    /// Whether each restore thread is bound to a CPU (`[service] pin_restore_threads`).
    pin_restore_threads: bool,
    /// `[service] allow_remote_override`.
    allow_remote_override: bool,
}

/// The pool of `[service] restore_threads` threads, named `mirrorview-restore-K`; 0: one per
/// core, and unpinned with a single camera (`units`) one more. With `pin`, thread K is bound to
/// the K-th CPU of the allowed set the service started with (cycling).
fn restore_pool(threads: u32, units: usize, pin: bool) -> Result<Arc<rayon::ThreadPool>> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let n = match threads {
        0 => cores + usize::from(units == 1 && !pin),
        t => t as usize,
    };
    let cpus = if pin { affinity::allowed()? } else { Vec::new() };
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|k| format!("mirrorview-restore-{k}"))
        .start_handler(move |k| {
            if let Some(&cpu) = cpus.get(k % cpus.len().max(1)) {
                if let Err(e) = affinity::pin(cpu) {
                    tracing::warn!("restore thread {k} left unpinned: binding it to CPU {cpu}: {e}");
                }
            }
        })
        .build()
        .map(Arc::new)
        .map_err(|e| Error::Io {
            what: format!("starting {n} restore threads"),
            source: std::io::Error::other(e),
        })
}

/// CPU affinity of the calling thread (`sched_getaffinity` / `sched_setaffinity`).
#[cfg(target_os = "linux")]
mod affinity {
    use rustix::thread::{sched_getaffinity, sched_setaffinity, CpuSet};

    use crate::error::{Error, Result};

    /// The CPUs the calling thread may run on, in order.
    pub fn allowed() -> Result<Vec<usize>> {
        let set = sched_getaffinity(None).map_err(|e| Error::Io {
            what: "reading the CPUs the service may run on (service.pin_restore_threads)".into(),
            source: e.into(),
        })?;
        Ok((0..CpuSet::MAX_CPU).filter(|&c| set.is_set(c)).collect())
    }

    /// Binds the calling thread to `cpu`.
    pub fn pin(cpu: usize) -> std::io::Result<()> {
        let mut set = CpuSet::new();
        set.set(cpu);
        Ok(sched_setaffinity(None, &set)?)
    }
}

/// Elsewhere the threads are not pinned.
#[cfg(not(target_os = "linux"))]
mod affinity {
    use crate::error::Result;

    pub fn allowed() -> Result<Vec<usize>> {
        tracing::warn!("service.pin_restore_threads: thread pinning is Linux-only; left unpinned");
        Ok(Vec::new())
    }

    pub fn pin(_cpu: usize) -> std::io::Result<()> {
        Ok(())
    }
}

impl Service {
    /// Validates the config ([`ServiceConfig::build`]), builds every view's map once and opens
    /// the sources.
    pub fn new(cfg: &ServiceConfig) -> Result<Self> {
        let mut plan = cfg.build()?;
        let limits = Limits::of(&plan.service);
        let allow_insecure_listen = plan.service.allow_insecure_listen;
        let restore_threads = plan.service.restore_threads;
        let pin_restore_threads = plan.service.pin_restore_threads;
        let tls = plan.tls.take();
        let web = plan.web.zip(plan.service.web.clone());
        let allow_remote_override = plan.service.allow_remote_override;
        let web_tls = match (web.as_ref().map(|w| w.0), plan.web_tls.take()) {
            (Some(_), Some(f)) => {
                Some(crate::web::tls_acceptor(&f.cert, &f.key, f.client_ca.as_deref()).map_err(|why| {
                    Error::Config {
                        field: "service.tls".into(),
                        value: "(the PEM files)".into(),
                        allowed: format!("a certificate and key rustls accepts for the web display: {why}"),
                    }
                })?)
            }
            _ => None,
        };
        let parts = crate::assembly::assemble(plan)?;
        let restore_pool = restore_pool(restore_threads, parts.hub.units().len(), pin_restore_threads)?;
        let (vehicle_tx, vehicle_rx) = mpsc::channel(64);
        Ok(Service {
            hub: Arc::new(parts.hub),
            sources: parts.sources,
            vehicle_tx,
            vehicle_rx: Some(vehicle_rx),
            can: parts.can,
            can_tx: parts.can_tx,
            limits,
            rates: Arc::new(RateLimiter::new(limits.max_requests_per_s)),
            tls,
            allow_insecure_listen,
            web,
            web_tls,
            web_bound: Arc::default(),
            restore_pool,
            pin_restore_threads,
            allow_remote_override,
        })
    }

    /// Replaces unit `unit`'s frame source with one of the caller's (an application embedding the
    /// service with a source of its own); it must deliver frames of the unit's camera size.
    pub fn set_source(
        &mut self,
        unit: usize,
        source: Box<dyn mirrorview_capture::FrameSource>,
    ) -> Result<()> {
        let n = self.sources.len();
        let slot = self.sources.get_mut(unit).ok_or_else(|| Error::BadArgument {
            field: "unit",
            value: unit.to_string(),
            allowed: format!("in 0..{n} (the configured units), before serve"),
        })?;
        if source.size() != slot.size() {
            return Err(Error::BadArgument {
                field: "source",
                value: format!("{}x{}", source.size().0, source.size().1),
                allowed: format!("frames of the unit's camera size, {}x{}", slot.size().0, slot.size().1),
            });
        }
        *lock(&self.hub.units()[unit].source_desc) = source.describe();
        *slot = source;
        Ok(())
    }

    /// Replaces the configured CAN source (the demo's built-in replay), keeping the mapping.
    pub fn set_can_source(&mut self, source: BusSource) -> Result<()> {
        match self.can.as_mut() {
            Some((s, _)) => {
                *s = source;
                Ok(())
            }
            None => Err(Error::NoCan),
        }
    }

    /// The programmatic vehicle-state input (an integration without CAN, tests): each value is
    /// taken as is. With `[can]`, CAN frames feed the same policy.
    pub fn vehicle_input(&self) -> mpsc::Sender<VehicleInput> {
        self.vehicle_tx.clone()
    }

    /// The threads that restore and encode the views (`[service] restore_threads`, resolved).
    pub fn restore_threads(&self) -> usize {
        self.restore_pool.current_num_threads()
    }

    /// Open streaming channels (tests: nothing leaks after clients leave).
    pub fn channel_count(&self) -> usize {
        self.hub.streams().channel_count()
    }

    /// A handle for tests and the CLI to inspect the running service.
    pub fn probe(&self) -> Probe {
        Probe { hub: self.hub.clone(), web: self.web_bound.clone() }
    }

    /// The configuration in a few info lines, at start.
    fn log_summary(&self, addr: std::net::SocketAddr) {
        let l = &self.limits;
        tracing::info!(
            "serving on {addr} ({}); restore_threads {} ({}), max_clients {}, max_client_fps {}, max_requests_per_s {}, max_message_bytes {}",
            if self.tls.is_some() { "TLS" } else { "plaintext" },
            self.restore_threads(),
            if self.pin_restore_threads { "pinned, one CPU each" } else { "unpinned" },
            l.max_clients,
            if l.max_client_fps == 0 { "unlimited".to_string() } else { l.max_client_fps.to_string() },
            l.max_requests_per_s,
            l.max_message_bytes
        );
        tracing::info!("view maps: {}", self.hub.catalog().maps_summary());
        for (u, src) in self.hub.units().iter().zip(&self.sources) {
            let (w, h) = src.size();
            tracing::info!(
                "unit {:?}: source {} ({w}x{h} at {:.1} fps), views {}",
                u.name,
                src.describe(),
                src.fps(),
                u.views.join(", ")
            );
        }
        let v = self.hub.vehicle().views();
        tracing::info!(
            "auto: default {}, left {}, right {}, reverse {}",
            v.default,
            v.left,
            v.right,
            v.reverse
        );
        match &self.can {
            Some((source, mapping)) => {
                let mapped: Vec<&str> = mirrorview_can::Signal::KEYS
                    .iter()
                    .copied()
                    .filter(|k| mirrorview_can::Signal::from_key(k).is_some_and(|s| mapping.is_mapped(s)))
                    .collect();
                tracing::info!(
                    "CAN: {} ({} message IDs), signals mapped: {}",
                    source.describe(),
                    mapping.ids.len(),
                    mapped.join(", ")
                );
            }
            None => tracing::info!("CAN: none (the view follows the input channel and overrides only)"),
        }
    }

    /// Serves on `listener` until `shutdown` resolves; then ends every stream, stops capture,
    /// waits for the service's tasks and returns. Everything that can fail is set up before the
    /// capture threads start; an error after that (the server's own) stops them before it
    /// returns.
    pub async fn serve(
        mut self,
        listener: TcpListener,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<()> {
        let addr = listener
            .local_addr()
            .map_err(|source| Error::Io { what: "the listener's address".into(), source })?;
        if !addr.ip().is_loopback() && self.tls.is_none() && !self.allow_insecure_listen {
            return Err(Error::Config {
                field: "service.listen".into(),
                value: addr.to_string(),
                allowed: "a loopback address, or [service.tls] for another interface (allow_insecure_listen = true to serve it in the clear)".into(),
            });
        }
        if self.sources.is_empty() {
            return Err(Error::AlreadyServed);
        }
        // The web display: the same rule as gRPC (another interface only with TLS, or
        // allow_insecure_listen), [service.tls]'s certificate.
        let web = match self.web.take() {
            Some((at, cfg)) => {
                if !at.ip().is_loopback() && self.web_tls.is_none() && !self.allow_insecure_listen {
                    return Err(Error::Config {
                        field: "service.web.listen".into(),
                        value: at.to_string(),
                        allowed: "a loopback address, or [service.tls] for another interface (allow_insecure_listen = true to serve it in the clear)".into(),
                    });
                }
                let l = TcpListener::bind(at).await.map_err(|source| Error::Io {
                    what: format!("binding the web display to {at} (service.web.listen)"),
                    source,
                })?;
                let bound = l
                    .local_addr()
                    .map_err(|source| Error::Io { what: "the web display's address".into(), source })?;
                let _ = self.web_bound.set(bound);
                Some((l, cfg))
            }
            None => None,
        };
        let (health_reporter, health) = tonic_health::server::health_reporter();
        health_reporter.set_serving::<MirrorviewServer<Api>>().await;
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .map_err(Error::Reflection)?;
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = self.tls.take() {
            builder = builder.tls_config(tls).map_err(Error::Tls)?;
        }
        self.log_summary(addr);
        // A capture thread that panics says so here, and the service stops with an error.
        let (failed_tx, mut failed_rx) = mpsc::unbounded_channel::<()>();
        let mut captures = CaptureThreads::default();
        for (k, source) in std::mem::take(&mut self.sources).into_iter().enumerate() {
            let hub = self.hub.clone();
            let stop = captures.stop.clone();
            let failed = failed_tx.clone();
            let pool = self.restore_pool.clone();
            let unit = self.hub.units()[k].name.clone();
            let name = unit.clone();
            let thread = std::thread::Builder::new()
                .name(format!("mirrorview-capture-{unit}"))
                .spawn(move || {
                    let run =
                        std::panic::AssertUnwindSafe(|| crate::capture::run(hub, k, source, stop, &pool));
                    std::panic::catch_unwind(run).map_err(|p| {
                        let message = panic_message(p.as_ref());
                        tracing::error!("capture thread of unit {name:?} panicked: {message}; stopping");
                        // Err only when serve has already returned: nobody left to stop.
                        let _ = failed.send(());
                        message
                    })
                })
                .map_err(|source| Error::Io { what: "starting the capture thread".into(), source })?;
            captures.threads.push((unit, thread));
        }
        drop(failed_tx);
        if let Some((source, mapping)) = self.can.take() {
            crate::can_link::start(self.hub.clone(), source, mapping);
        }
        if let Some(tx) = self.can_tx.take() {
            crate::can_link::start_transmit(self.hub.clone(), tx);
        }
        let tasks = self.hub.tasks().clone();
        // Listening already (the listener is bound): tell systemd, and keep its watchdog fed.
        tasks.spawn(crate::notify::run(self.hub.clone()));
        // The blind-spot monitor's watchdog: a side whose camera stopped reporting turns
        // unavailable (stale) even when no frame comes to say so.
        if self.hub.monitor().enabled() {
            let hub = self.hub.clone();
            let mut stop = self.hub.on_shutdown();
            tasks.spawn(async move {
                let mut tick = tokio::time::interval(crate::monitoring::REFRESH);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                loop {
                    tokio::select! {
                        _ = tick.tick() => {
                            hub.monitor_changed();
                        }
                        () = Hub::stopped(&mut stop) => break,
                    }
                }
            });
        }
        if let Some(mut rx) = self.vehicle_rx.take() {
            let hub = self.hub.clone();
            let mut stop = self.hub.on_shutdown();
            tasks.spawn(async move {
                loop {
                    let input = tokio::select! {
                        i = rx.recv() => i,
                        () = Hub::stopped(&mut stop) => None,
                    };
                    let Some(input) = input else { break };
                    hub.vehicle().set_input(input);
                }
            });
        }
        if let Some((l, cfg)) = web {
            let scheme = if self.web_tls.is_some() { "https" } else { "http" };
            tracing::info!("web display: {scheme}://{}/", self.web_bound.get().copied().unwrap_or(addr));
            let (hub, limits, rates, tls) =
                (self.hub.clone(), self.limits, self.rates.clone(), self.web_tls.take());
            tasks.spawn(async move {
                if let Err(e) = crate::web::serve(hub, l, tls, &cfg, limits, rates).await {
                    tracing::error!("web display: {e}");
                }
            });
        }
        let api = MirrorviewServer::new(Api::new(
            self.hub.clone(),
            self.limits,
            self.rates.clone(),
            self.allow_remote_override,
        ))
        .max_encoding_message_size(self.limits.max_message_bytes)
        .max_decoding_message_size(1 << 20);
        let hub = self.hub.clone();
        let shutdown = async move {
            tokio::select! {
                () = shutdown => {}
                Some(()) = failed_rx.recv() => {}
            }
            // End the streams so the graceful shutdown does not wait on them.
            hub.shut_down();
        };
        let serve = builder
            .add_service(health)
            .add_service(reflection)
            .add_service(api)
            // TCP_NODELAY: a frame goes out at once, not after a delayed ACK (~40 ms).
            .serve_with_incoming_shutdown(
                tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                shutdown,
            );
        // The graceful shutdown waits for every open stream to end, and a stream's end waits
        // behind the frames buffered for its client: a client that stopped reading would hold
        // the service up for ever. After DRAIN_GRACE its connection is closed instead.
        let mut down = self.hub.on_shutdown();
        let drained = async move {
            while !*down.borrow_and_update() {
                if down.changed().await.is_err() {
                    break;
                }
            }
            tokio::time::sleep(DRAIN_GRACE).await;
        };
        let result = tokio::select! {
            r = serve => r,
            () = drained => {
                tracing::warn!(
                    "connections still open {} s after the shutdown (a client that stopped reading?); closing them",
                    DRAIN_GRACE.as_secs()
                );
                Ok(())
            }
        };
        // However tonic returned: every task and thread is told to stop.
        self.hub.shut_down();
        let joined =
            tokio::task::spawn_blocking(move || captures.stop_and_join()).await.map_err(Error::Join)?;
        tasks.close();
        if tokio::time::timeout(TASKS_GRACE, tasks.wait()).await.is_err() {
            tracing::warn!(
                "{} of the service's tasks still running {} s after the shutdown; leaving them",
                tasks.len(),
                TASKS_GRACE.as_secs()
            );
        }
        for r in joined {
            r?;
        }
        result.map_err(Error::from)
    }
}

/// How long `serve` waits for its tasks after the shutdown.
const TASKS_GRACE: Duration = Duration::from_secs(3);

/// How long the graceful shutdown waits for open connections before closing them.
const DRAIN_GRACE: Duration = Duration::from_secs(5);

/// The capture threads and their stop flag; dropped without [`CaptureThreads::stop_and_join`]
/// (an early return), it stops and joins them itself.
#[derive(Default)]
struct CaptureThreads {
    stop: Arc<AtomicBool>,
    threads: Vec<(String, std::thread::JoinHandle<std::result::Result<(), String>>)>,
}

impl CaptureThreads {
    /// Stops every thread and waits for it: each unit's result.
    fn stop_and_join(mut self) -> Vec<Result<()>> {
        self.stop.store(true, Ordering::Relaxed);
        std::mem::take(&mut self.threads)
            .into_iter()
            .map(|(unit, c)| match c.join() {
                Ok(Ok(())) => Ok(()),
                Ok(Err(message)) => Err(Error::CapturePanicked { unit, message }),
                Err(p) => Err(Error::CapturePanicked { unit, message: panic_message(p.as_ref()) }),
            })
            .collect()
    }
}

impl Drop for CaptureThreads {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for (unit, t) in self.threads.drain(..) {
            if t.join().is_err() {
                tracing::error!("capture thread of unit {unit:?} panicked while stopping");
            }
        }
    }
}

/// The message of a panic payload (`&str` or `String`, as `panic!` makes them).
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a non-string panic payload".into())
}

/// Read access to a running service's counters.
#[derive(Clone)]
pub struct Probe {
    hub: Arc<Hub>,
    web: Arc<std::sync::OnceLock<std::net::SocketAddr>>,
}

impl Probe {
    /// Open streaming channels.
    pub fn channel_count(&self) -> usize {
        self.hub.streams().channel_count()
    }
    /// Where the web display listens, once serving (`[service.web]`).
    pub fn web_addr(&self) -> Option<std::net::SocketAddr> {
        self.web.get().copied()
    }
    /// Connected streaming clients.
    pub fn client_count(&self) -> usize {
        self.hub.clients().count()
    }
}

/// Binds nothing itself: serves `cfg` on `listener` until `shutdown` (mini-redis style, so tests
/// bind `127.0.0.1:0`).
pub async fn run(
    cfg: &ServiceConfig,
    listener: TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<()> {
    Service::new(cfg)?.serve(listener, shutdown).await
}
