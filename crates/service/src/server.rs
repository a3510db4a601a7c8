//! The gRPC server: the `Mirrorview` service, health and reflection, graceful shutdown.

use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use mirrorview_capture::{open, SourceSpec};
use mirrorview_restore::{Config, MapBuilder};
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

use crate::config::ServiceConfig;
use crate::error::{Error, Result};
use crate::pipeline::{lock, run_pipeline, ClientInfo, Hub, Key};
use crate::proto;
use crate::proto::mirrorview_server::{Mirrorview, MirrorviewServer};
use mirrorview_can::{BusSource, Fed, FrameQueue, Mapping, Override, PolicyConfig, Views};

use crate::selection::{instant_in, unix_ns_in, VehicleInput};

/// A configured service: views built, maps built, source open; not yet listening.
pub struct Service {
    hub: Arc<Hub>,
    sources: Vec<Box<dyn mirrorview_capture::FrameSource>>,
    vehicle_tx: mpsc::Sender<VehicleInput>,
    vehicle_rx: Option<mpsc::Receiver<VehicleInput>>,
    can: Option<(BusSource, Mapping)>,
    max_message_bytes: usize,
    limits: Limits,
    tls: Option<tonic::transport::ServerTlsConfig>,
    allow_insecure_listen: bool,
}

/// Per-client limits.
#[derive(Clone, Copy, Debug)]
struct Limits {
    max_clients: usize,
    max_client_fps: u32,
    max_requests_per_s: u32,
    max_message_bytes: usize,
}

/// A view as ListViews describes it.
fn view_info_of(v: &mirrorview_restore::View, unit: &str) -> proto::ViewInfo {
    proto::ViewInfo {
        name: v.name.clone(),
        kind: match v.projection {
            mirrorview_restore::Projection::Mercator { .. } => "mercator",
            mirrorview_restore::Projection::Equirectangular { .. } => "equirectangular",
            mirrorview_restore::Projection::Cylindrical { .. } => "cylindrical",
            mirrorview_restore::Projection::Perspective { .. } => "perspective",
            mirrorview_restore::Projection::Ground { .. } => "ground",
        }
        .into(),
        width: v.width,
        height: v.height,
        frame: match v.frame {
            mirrorview_restore::ViewFrame::Mirror => "mirror",
            mirrorview_restore::ViewFrame::Vehicle => "vehicle",
        }
        .into(),
        unit: unit.into(),
    }
}

/// Reads `[service.tls]`'s PEM files.
fn tls_config(cfg: &ServiceConfig) -> Result<Option<tonic::transport::ServerTlsConfig>> {
    let Some(t) = &cfg.service.tls else { return Ok(None) };
    let read = |field: &'static str, p: &std::path::Path| -> Result<Vec<u8>> {
        let path = cfg.base.join(p);
        std::fs::read(&path).map_err(|e| Error::Config {
            field,
            value: path.display().to_string(),
            allowed: format!("a readable PEM file ({e})"),
        })
    };
    let identity = tonic::transport::Identity::from_pem(
        read("service.tls.cert", &t.cert)?,
        read("service.tls.key", &t.key)?,
    );
    let mut tls = tonic::transport::ServerTlsConfig::new().identity(identity);
    if let Some(ca) = &t.client_ca {
        tls = tls.client_ca_root(tonic::transport::Certificate::from_pem(read("service.tls.client_ca", ca)?));
    }
    Ok(Some(tls))
}

impl Service {
    /// Validates the config, builds every view's map (in parallel, once) and opens the source.
    pub fn new(cfg: &ServiceConfig) -> Result<Self> {
        cfg.check()?;
        // Every unit: the top-level one, then [[units]]; each with its optics, views and source.
        let mut specs = vec![(
            cfg.service.unit_name.clone(),
            "service.source".to_string(),
            cfg.service.source.clone(),
            Config { mirror: cfg.mirror, camera: cfg.camera, mount: cfg.mount, views: cfg.views.clone() },
        )];
        for (k, u) in cfg.units.iter().enumerate() {
            specs.push((
                u.name.clone(),
                format!("units[{k}].source"),
                u.source.clone(),
                Config { mirror: u.mirror, camera: u.camera, mount: u.mount, views: u.views.clone() },
            ));
        }
        let mut names: Vec<String> = Vec::new();
        let mut view_info = Vec::new();
        let mut maps = HashMap::new();
        let mut units = Vec::new();
        let mut sources = Vec::new();
        for (unit_name, field, source_spec, config) in specs {
            if units.iter().any(|u: &crate::pipeline::Unit| u.name == unit_name) {
                return Err(Error::Config {
                    field: "units.name",
                    value: format!("{unit_name:?}"),
                    allowed: "a name no other unit has (the top-level unit is service.unit_name)".into(),
                });
            }
            let restorer = config.build()?;
            let mut own = Vec::new();
            for v in &restorer.views {
                if names.contains(&v.name) {
                    return Err(Error::Config {
                        field: "views.name",
                        value: format!("{:?} (unit {unit_name:?})", v.name),
                        allowed: "names unique across all units".into(),
                    });
                }
                names.push(v.name.clone());
                own.push(v.name.clone());
                view_info.push(view_info_of(v, &unit_name));
                maps.insert(v.name.clone(), MapBuilder::new(&restorer.rig, v, &restorer.mount).fixed_map());
            }
            let spec = SourceSpec::parse(&source_spec)?;
            let cam = restorer.rig.camera();
            let source = open(&spec, Some((cam.width(), cam.height())))?;
            if source.size() != (cam.width(), cam.height()) {
                return Err(Error::Config {
                    field: if field == "service.source" { "service.source" } else { "units.source" },
                    value: format!("{} ({}x{})", source.describe(), source.size().0, source.size().1),
                    allowed: format!("frames of the unit's camera size, {}x{}", cam.width(), cam.height()),
                });
            }
            units.push(crate::pipeline::Unit::new(unit_name, own, source.describe()));
            sources.push(source);
        }
        let known = names.join(", ");
        let check_view = |field: &'static str, name: &str| -> Result<()> {
            if names.iter().any(|n| n == name) {
                Ok(())
            } else {
                Err(Error::Config {
                    field,
                    value: format!("{name:?}"),
                    allowed: format!("one of the views: {known}"),
                })
            }
        };
        let default_view = match &cfg.service.default_view {
            Some(v) => v.clone(),
            None => names.first().cloned().ok_or_else(|| Error::Config {
                field: "views",
                value: "[]".into(),
                allowed: "at least one view".into(),
            })?,
        };
        check_view("service.default_view", &default_view)?;
        check_view("service.turn_left_view", &cfg.service.turn_left_view)?;
        check_view("service.turn_right_view", &cfg.service.turn_right_view)?;
        check_view("service.reverse_view", &cfg.service.reverse_view)?;
        let views = Views {
            default: default_view,
            left: cfg.service.turn_left_view.clone(),
            right: cfg.service.turn_right_view.clone(),
            reverse: cfg.service.reverse_view.clone(),
        };
        let can = match &cfg.can {
            Some(c) => Some((BusSource::parse(&c.source, &cfg.base)?, c.resolve(&cfg.base)?)),
            None => None,
        };
        // Without CAN, the input channel's values are taken as is (no blink hold, no time-out).
        let policy = can
            .as_ref()
            .map_or(PolicyConfig { timeout: None, lamp: Vec::new(), ..PolicyConfig::default() }, |(_, m)| {
                m.policy.clone()
            });
        let hub = Hub::new(
            view_info,
            maps,
            units,
            views,
            policy,
            cfg.service.jpeg_quality,
            Duration::from_millis(u64::from(cfg.service.override_default_ms)),
            cfg.service.fill,
        );
        let (vehicle_tx, vehicle_rx) = mpsc::channel(64);
        Ok(Service {
            hub: Arc::new(hub),
            sources,
            vehicle_tx,
            vehicle_rx: Some(vehicle_rx),
            can,
            max_message_bytes: cfg.service.max_message_bytes,
            limits: Limits {
                max_clients: cfg.service.max_clients as usize,
                max_client_fps: cfg.service.max_client_fps,
                max_requests_per_s: cfg.service.max_requests_per_s,
                max_message_bytes: cfg.service.max_message_bytes,
            },
            tls: tls_config(cfg)?,
            allow_insecure_listen: cfg.service.allow_insecure_listen,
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
        *lock(&self.hub.units[unit].source_desc) = source.describe();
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

    /// Open streaming channels (tests: nothing leaks after clients leave).
    pub fn channel_count(&self) -> usize {
        self.hub.channel_count()
    }

    /// A handle for tests and the CLI to inspect the running service.
    pub fn probe(&self) -> Probe {
        Probe { hub: self.hub.clone() }
    }

    /// The configuration in a few info lines, at start.
    fn log_summary(&self, addr: std::net::SocketAddr) {
        let l = &self.limits;
        tracing::info!(
            "serving on {addr} ({}); max_clients {}, max_client_fps {}, max_requests_per_s {}, max_message_bytes {}",
            if self.tls.is_some() { "TLS" } else { "plaintext" },
            l.max_clients,
            if l.max_client_fps == 0 { "unlimited".to_string() } else { l.max_client_fps.to_string() },
            l.max_requests_per_s,
            l.max_message_bytes
        );
        for (u, src) in self.hub.units.iter().zip(&self.sources) {
            let (w, h) = src.size();
            tracing::info!(
                "unit {:?}: source {} ({w}x{h} at {:.1} fps), views {}",
                u.name,
                src.describe(),
                src.fps(),
                u.views.join(", ")
            );
        }
        let v = &self.hub.views;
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

    /// Serves on `listener` until `shutdown` resolves; then ends every stream, stops capture and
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
                field: "service.listen",
                value: addr.to_string(),
                allowed: "a loopback address, or [service.tls] for another interface (allow_insecure_listen = true to serve it in the clear)".into(),
            });
        }
        let stop = Arc::new(AtomicBool::new(false));
        if self.sources.is_empty() {
            return Err(Error::AlreadyServed);
        }
        self.log_summary(addr);
        let mut captures = Vec::new();
        // A capture thread that panics says so here, and the service stops with an error.
        let (failed_tx, mut failed_rx) = mpsc::unbounded_channel::<()>();
        for (k, source) in std::mem::take(&mut self.sources).into_iter().enumerate() {
            let hub = self.hub.clone();
            let stop2 = stop.clone();
            let failed = failed_tx.clone();
            let unit = self.hub.units[k].name.clone();
            let name = unit.clone();
            let thread = std::thread::Builder::new()
                .name(format!("mirrorview-capture-{unit}"))
                .spawn(move || {
                    let run = std::panic::AssertUnwindSafe(|| run_pipeline(hub, k, source, stop2));
                    std::panic::catch_unwind(run).map_err(|p| {
                        let message = panic_message(p.as_ref());
                        tracing::error!("capture thread of unit {name:?} panicked: {message}; stopping");
                        // Err only when serve has already returned: nobody left to stop.
                        let _ = failed.send(());
                        message
                    })
                })
                .map_err(|source| Error::Io { what: "starting the capture thread".into(), source })?;
            captures.push((unit, thread));
        }
        drop(failed_tx);
        if let Some((source, mapping)) = self.can.take() {
            start_can(self.hub.clone(), source, mapping);
        }
        // Listening already (the listener is bound): tell systemd, and keep its watchdog fed.
        tokio::spawn(crate::notify::run(self.hub.clone()));
        if let Some(mut rx) = self.vehicle_rx.take() {
            let hub = self.hub.clone();
            tokio::spawn(async move {
                while let Some(input) = rx.recv().await {
                    hub.set_input(input);
                }
            });
        }
        let (health_reporter, health) = tonic_health::server::health_reporter();
        health_reporter.set_serving::<MirrorviewServer<Api>>().await;
        let reflection = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .build_v1()
            .map_err(Error::Reflection)?;
        let api = MirrorviewServer::new(Api {
            hub: self.hub.clone(),
            limits: self.limits,
            rates: Arc::new(std::sync::Mutex::new(HashMap::new())),
        })
        .max_encoding_message_size(self.max_message_bytes)
        .max_decoding_message_size(1 << 20);
        let hub = self.hub.clone();
        let shutdown = async move {
            tokio::select! {
                () = shutdown => {}
                Some(()) = failed_rx.recv() => {}
            }
            // End the streams so the graceful shutdown does not wait on them.
            hub.shutdown.send_replace(true);
        };
        let mut builder = tonic::transport::Server::builder();
        if let Some(tls) = self.tls.take() {
            builder = builder.tls_config(tls).map_err(Error::Tls)?;
        }
        let result = builder
            .add_service(health)
            .add_service(reflection)
            .add_service(api)
            // TCP_NODELAY: a frame goes out at once, not after a delayed ACK (~40 ms).
            .serve_with_incoming_shutdown(
                tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                shutdown,
            )
            .await;
        stop.store(true, Ordering::Relaxed);
        let joined = tokio::task::spawn_blocking(move || {
            captures
                .into_iter()
                .map(|(unit, c)| match c.join() {
                    Ok(Ok(())) => Ok(()),
                    Ok(Err(message)) => Err(Error::CapturePanicked { unit, message }),
                    Err(p) => Err(Error::CapturePanicked { unit, message: panic_message(p.as_ref()) }),
                })
                .collect::<Vec<_>>()
        })
        .await
        .map_err(Error::Join)?;
        for r in joined {
            r?;
        }
        result.map_err(Error::from)
    }
}

/// The CAN tasks: the bus (SocketCAN or a replay) and the decoder feeding the policy.
fn start_can(hub: Arc<Hub>, source: BusSource, mapping: Mapping) {
    // Bounded, newest kept: a flood drops (and counts) the oldest frames instead of growing.
    let queue = FrameQueue::new(mirrorview_can::bus::QUEUE_FRAMES);
    let status = hub.can_bus.clone();
    let stop = hub.shutdown.subscribe();
    hub.set_vehicle_source(format!("can:{}", source.describe()));
    hub.set_speed_unit(mapping.speed_unit().unwrap_or_default());
    let ids = mapping.ids.clone();
    let tx = queue.clone();
    tokio::spawn(async move {
        let st = status.clone();
        if let Err(e) = source.run(ids, tx, status, stop).await {
            tracing::error!("CAN: {e}");
            lock(&st).state = format!("error: {e}");
        }
    });
    tokio::spawn(async move {
        let bad = mirrorview_can::throttle::Throttle::new(Duration::from_secs(10));
        while let Some(ev) = queue.pop().await {
            let _done = DoneGuard(&hub);
            match mapping.feed(&ev.msg) {
                Fed::Ignored => {}
                Fed::WrongLength { message, got, want } => {
                    let n = hub.can_wrong_length.fetch_add(1, Ordering::Relaxed) + 1;
                    bad.warn(|held| {
                        tracing::warn!(
                            "CAN: {message} ({:#X}) with {got} data bytes, the DBC says {want}: ignored \
                             ({n} such frames so far, {held} more since the last warning)",
                            ev.msg.id
                        )
                    });
                }
                Fed::Observed(obs) => {
                    hub.can_decoded.fetch_add(1, Ordering::Relaxed);
                    if !obs.is_empty() {
                        hub.observe(ev.at, ev.unix_ns, obs, || describe_frame(&mapping, &ev.msg));
                    }
                }
            }
        }
    });
}

/// The message of a panic payload (`&str` or `String`, as `panic!` makes them).
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a non-string panic payload".into())
}

/// Counts a CAN frame as finished with when dropped (after its observations are in the tracker).
struct DoneGuard<'a>(&'a Hub);

impl Drop for DoneGuard<'_> {
    fn drop(&mut self) {
        self.0.can_done.fetch_add(1, Ordering::Release);
    }
}

/// `0x3E8 BODY_LIGHTS TURN_LAMP_LEFT=1 TURN_LAMP_RIGHT=0 ...` (the frame that decided a view).
fn describe_frame(mapping: &Mapping, msg: &mirrorview_can::CanMsg) -> String {
    let Some(spec) = mapping.database().message(msg.dbc_id()) else { return msg.to_string() };
    let signals: Vec<String> = spec
        .decode(msg)
        .unwrap_or_default()
        .iter()
        .map(|d| match &d.label {
            Some(l) => format!("{}={l}", d.name),
            None => format!("{}={}", d.name, d.physical),
        })
        .collect();
    format!("{:#X} {} {}", msg.id, spec.name, signals.join(" "))
}

/// Read access to a running service's counters.
#[derive(Clone)]
pub struct Probe {
    hub: Arc<Hub>,
}

impl Probe {
    /// Open streaming channels.
    pub fn channel_count(&self) -> usize {
        self.hub.channel_count()
    }
    /// Connected streaming clients.
    pub fn client_count(&self) -> usize {
        lock(&self.hub.clients).len()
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

struct Api {
    hub: Arc<Hub>,
    limits: Limits,
    /// Request tokens per client address: (tokens, last refill).
    rates: Arc<std::sync::Mutex<HashMap<std::net::IpAddr, (f64, std::time::Instant)>>>,
}

type FrameStream = Pin<Box<dyn Stream<Item = Result<proto::Frame, Status>> + Send>>;
type StateStream = Pin<Box<dyn Stream<Item = Result<proto::VehicleState, Status>> + Send>>;

impl Api {
    /// RESOURCE_EXHAUSTED when this client address made more than `max_requests_per_s` requests
    /// in the last second (a token bucket: that rate, bursts of as many).
    fn admit<T>(&self, req: &Request<T>) -> Result<(), Status> {
        let Some(ip) = req.remote_addr().map(|a| a.ip()) else { return Ok(()) };
        let rate = f64::from(self.limits.max_requests_per_s);
        let now = std::time::Instant::now();
        let mut m = lock(&self.rates);
        if m.len() > 4096 {
            m.retain(|_, (_, t)| now.duration_since(*t).as_secs() < 60);
        }
        let (tokens, last) = m.entry(ip).or_insert((rate, now));
        *tokens = (*tokens + now.duration_since(*last).as_secs_f64() * rate).min(rate);
        *last = now;
        if *tokens < 1.0 {
            return Err(Status::resource_exhausted(format!(
                "more than service.max_requests_per_s = {} requests per second from {ip}; slow down",
                self.limits.max_requests_per_s
            )));
        }
        *tokens -= 1.0;
        Ok(())
    }

    /// `NOT_FOUND` unless `view` is a configured view (`auto` included when `auto_ok`).
    fn check_view(&self, view: &str, auto_ok: bool) -> Result<()> {
        if (auto_ok && view == "auto") || self.hub.maps.contains_key(view) {
            return Ok(());
        }
        let mut known: Vec<&str> = self.hub.view_info.iter().map(|v| v.name.as_str()).collect();
        known.sort_unstable();
        Err(Error::UnknownView { name: view.into(), known: known.join(", ") })
    }

    fn key(&self, view: &str, encoding: i32, jpeg_quality: u32) -> Result<Key> {
        self.check_view(view, true)?;
        let encoding = match proto::Encoding::try_from(encoding) {
            Ok(proto::Encoding::Unspecified) => proto::Encoding::Jpeg,
            Ok(e) => e,
            Err(_) => {
                return Err(Error::BadArgument {
                    field: "encoding",
                    value: encoding.to_string(),
                    allowed: "ENCODING_JPEG (1) or ENCODING_RGB8 (2)".into(),
                })
            }
        };
        if jpeg_quality > 100 {
            return Err(Error::BadArgument {
                field: "jpeg_quality",
                value: jpeg_quality.to_string(),
                allowed: "in [1, 100], or 0 for the server's default".into(),
            });
        }
        let quality = match encoding {
            proto::Encoding::Rgb8 => 0,
            _ if jpeg_quality == 0 => self.hub.default_quality,
            _ => jpeg_quality,
        };
        Ok(Key { view: view.into(), encoding, quality })
    }
}

#[tonic::async_trait]
impl Mirrorview for Api {
    async fn list_views(
        &self,
        req_: Request<proto::ListViewsRequest>,
    ) -> Result<Response<proto::ListViewsResponse>, Status> {
        self.admit(&req_)?;
        let views = self.hub.view_info.clone();
        Ok(Response::new(proto::ListViewsResponse { views, default_view: self.hub.views.default.clone() }))
    }

    type StreamFramesStream = FrameStream;

    async fn stream_frames(
        &self,
        req: Request<proto::StreamFramesRequest>,
    ) -> Result<Response<FrameStream>, Status> {
        self.admit(&req)?;
        let peer = req.remote_addr().map_or_else(|| "?".into(), |a| a.to_string());
        let r = req.into_inner();
        let key = self.key(&r.view, r.encoding, r.jpeg_quality)?;
        let hub = self.hub.clone();
        let limits = self.limits;
        // Checked and taken under one lock: concurrent opens cannot pass the check together.
        let id = {
            let mut clients = lock(&hub.clients);
            if clients.len() >= limits.max_clients {
                return Err(Status::resource_exhausted(format!(
                    "service.max_clients = {} frame streams are open; close one or raise the limit",
                    limits.max_clients
                )));
            }
            let id = hub.next_client.fetch_add(1, Ordering::Relaxed);
            clients
                .insert(id, ClientInfo { peer: peer.clone(), view: r.view.clone(), ..ClientInfo::default() });
            id
        };
        tracing::info!(
            "client {id} ({peer}) opened a stream of {} ({:?}{})",
            r.view,
            key.encoding,
            if key.quality > 0 { format!(", quality {}", key.quality) } else { String::new() }
        );
        let mut rx = hub.subscribe(&key);
        let mut shutdown = hub.shutdown.subscribe();
        let (tx, out) = mpsc::channel(1);
        tokio::spawn(async move {
            let mut last: Option<u64> = None;
            let mut missed = 0u64;
            let min_gap = (limits.max_client_fps > 0)
                .then(|| Duration::from_secs_f64(1.0 / f64::from(limits.max_client_fps)) * 95 / 100);
            let mut last_sent: Option<std::time::Instant> = None;
            // The client went away while the stream was open (not a shutdown of ours).
            let mut gone = false;
            loop {
                if *shutdown.borrow() {
                    break;
                }
                tokio::select! {
                    r = rx.changed() => if r.is_err() { break },
                    _ = shutdown.changed() => break,
                    _ = tx.closed() => {
                        gone = true;
                        break;
                    }
                }
                let Some(p) = rx.borrow_and_update().clone() else { continue };
                if let Some(l) = last {
                    missed += p.index.saturating_sub(l + 1);
                }
                last = Some(p.index);
                // The per-client frame-rate cap: frames inside the gap are skipped (missed).
                if let (Some(gap), Some(t)) = (min_gap, last_sent) {
                    if t.elapsed() < gap {
                        missed += 1;
                        continue;
                    }
                }
                let mut f = p.frame.clone();
                f.missed = missed;
                // 64 bytes cover the other fields' encoding.
                if f.data.len() + 64 > limits.max_message_bytes {
                    let _ = tx
                        .send(Err(Status::resource_exhausted(format!(
                            "a {} frame of {} bytes exceeds service.max_message_bytes = {}; ask for JPEG or raise the limit",
                            f.view,
                            f.data.len(),
                            limits.max_message_bytes
                        ))))
                        .await;
                    break;
                }
                last_sent = Some(std::time::Instant::now());
                if tx.send(Ok(f)).await.is_err() {
                    gone = true;
                    break;
                }
                if let Some(c) = lock(&hub.clients).get_mut(&id) {
                    c.sent += 1;
                    c.dropped = missed;
                }
            }
            hub.unsubscribe(&key);
            let info = lock(&hub.clients).remove(&id);
            if let Some(c) = &info {
                tracing::info!(
                    "client {id} ({}) closed its stream of {}: {} frames sent, {} skipped{}",
                    c.peer,
                    c.view,
                    c.sent,
                    c.dropped,
                    if gone { " (went away)" } else { "" }
                );
            }
            if gone {
                if let Some(c) = info {
                    hub.client_gone(format!(
                        "client {id} ({}) on {} went away mid-stream after {} frames",
                        c.peer, c.view, c.sent
                    ));
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }

    async fn get_snapshot(
        &self,
        req: Request<proto::SnapshotRequest>,
    ) -> Result<Response<proto::Frame>, Status> {
        self.admit(&req)?;
        let r = req.into_inner();
        let key = self.key(&r.view, r.encoding, r.jpeg_quality)?;
        let mut rx = self.hub.subscribe(&key);
        let wait = async {
            loop {
                if let Some(p) = rx.borrow_and_update().clone() {
                    return Some(p.frame.clone());
                }
                if rx.changed().await.is_err() {
                    return None;
                }
            }
        };
        let got = tokio::time::timeout(Duration::from_secs(5), wait).await;
        self.hub.unsubscribe(&key);
        match got {
            Ok(Some(f)) => Ok(Response::new(f)),
            _ => {
                Err(Status::unavailable("no frame within 5 s: the source is not delivering (see GetStatus)"))
            }
        }
    }

    type StreamVehicleStateStream = StateStream;

    async fn stream_vehicle_state(
        &self,
        req_: Request<proto::StreamVehicleStateRequest>,
    ) -> Result<Response<StateStream>, Status> {
        self.admit(&req_)?;
        let mut shutdown = self.hub.shutdown.subscribe();
        let mut rx = self.hub.vehicle_tx.subscribe();
        let (tx, out) = mpsc::channel(4);
        tokio::spawn(async move {
            loop {
                let state = rx.borrow_and_update().clone();
                if *shutdown.borrow() || tx.send(Ok(state)).await.is_err() {
                    break;
                }
                tokio::select! {
                    r = rx.changed() => if r.is_err() { break },
                    _ = shutdown.changed() => break,
                    _ = tx.closed() => break,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }

    async fn set_view_override(
        &self,
        req: Request<proto::SetViewOverrideRequest>,
    ) -> Result<Response<proto::SetViewOverrideResponse>, Status> {
        self.admit(&req)?;
        let r = req.into_inner();
        if r.view.is_empty() {
            let (active, _) = self.hub.set_override(None);
            return Ok(Response::new(proto::SetViewOverrideResponse {
                active_view: active,
                expires_unix_ns: 0,
            }));
        }
        self.check_view(&r.view, false)?;
        if r.duration_ms > 3_600_000 {
            return Err(Error::BadArgument {
                field: "duration_ms",
                value: r.duration_ms.to_string(),
                allowed: "in [1, 3600000], or 0 for the server's default".into(),
            }
            .into());
        }
        let d = if r.duration_ms == 0 {
            self.hub.default_override
        } else {
            Duration::from_millis(u64::from(r.duration_ms))
        };
        let o = Override { view: r.view.clone(), until: instant_in(d), until_unix_ns: unix_ns_in(d) };
        let expires = o.until_unix_ns;
        let (active, _) = self.hub.set_override(Some(o));
        Ok(Response::new(proto::SetViewOverrideResponse { active_view: active, expires_unix_ns: expires }))
    }

    async fn get_status(
        &self,
        req_: Request<proto::GetStatusRequest>,
    ) -> Result<Response<proto::Status>, Status> {
        self.admit(&req_)?;
        let h = &self.hub;
        let clients = lock(&h.clients)
            .iter()
            .map(|(id, c)| proto::ClientStatus {
                id: *id,
                peer: c.peer.clone(),
                view: c.view.clone(),
                frames_sent: c.sent,
                frames_dropped: c.dropped,
            })
            .collect();
        let u0 = &h.units[0];
        let (capture_state, capture_detail, capture_events, capture_faults) = {
            let c = lock(&u0.capture);
            (c.state.as_str().to_owned(), c.detail.clone(), c.events.iter().cloned().collect(), c.faults)
        };
        let units = h
            .units
            .iter()
            .map(|u| {
                let c = lock(&u.capture);
                proto::UnitStatus {
                    name: u.name.clone(),
                    source: lock(&u.source_desc).clone(),
                    capture_state: c.state.as_str().into(),
                    capture_detail: c.detail.clone(),
                    capture_fps: *lock(&u.capture_fps),
                    frames_captured: u.frames_captured.load(Ordering::Relaxed),
                    frames_dropped_by_source: u.source_dropped.load(Ordering::Relaxed),
                    capture_faults: c.faults,
                    views: u.views.clone(),
                    frames_bad: u.frames_bad.load(Ordering::Relaxed),
                    capture_events: c.events.iter().cloned().collect(),
                    capture_state_code: c.state.code() as i32,
                }
            })
            .collect();
        // The deprecated top-level fields are the first unit's, still filled for v1 clients.
        #[allow(deprecated)]
        Ok(Response::new(proto::Status {
            units,
            source: lock(&u0.source_desc).clone(),
            capture_state,
            capture_detail,
            capture_events,
            capture_faults,
            frames_bad: u0.frames_bad.load(Ordering::Relaxed),
            client_events: lock(&h.client_events).iter().cloned().collect(),
            clients_gone: h.clients_gone.load(Ordering::Relaxed),
            capture_fps: *lock(&u0.capture_fps),
            frames_captured: u0.frames_captured.load(Ordering::Relaxed),
            frames_dropped_by_source: u0.source_dropped.load(Ordering::Relaxed),
            clients,
            can_state: {
                let b = lock(&h.can_bus);
                if b.state.is_empty() {
                    "none".into()
                } else {
                    b.state.clone()
                }
            },
            can_bus: Some(crate::pipeline::proto_from_bus(
                &lock(&h.can_bus),
                h.can_wrong_length.load(Ordering::Relaxed),
                h.can_decoded.load(Ordering::Relaxed),
            )),
            can_decision_latency: Some(h.can_latency()),
            vehicle: Some(h.vehicle_tx.borrow().clone()),
            latency: Some(h.latency()),
            uptime_ms: h.start.elapsed().as_millis() as u64,
        }))
    }
}
