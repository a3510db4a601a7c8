//! The service config: the first unit's optics, mount and views (`mirrorview-restore`'s config,
//! flattened into the top level), `[service]`, more units in `[[units]]` (each the same unit
//! type), and `[can]`. [`ServiceConfig::build`] validates all of it into a [`Plan`]; errors name
//! the key path (`units[1].views[2].hfov_deg`).

use std::path::Path;

use mirrorview_can::{BusSource, Mapping, PolicyConfig, Views};
use mirrorview_capture::SourceSpec;
use mirrorview_restore::Restorer;

use crate::error::{Error, Result};

/// A `mirrorview serve` config file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(from = "RawServiceConfig")]
pub struct ServiceConfig {
    /// The first unit's `[mirror]`, `[camera]`, `[mount]` and `[[views]]` (its name is
    /// `service.unit_name`, its source `service.source`).
    #[serde(flatten)]
    pub optics: mirrorview_restore::Config,
    /// The service.
    pub service: ServiceSection,
    /// More cameras in the same service (`[[units]]`: a right unit beside the left one), each with
    /// its own source, optics, mount and views; view names are unique across all units.
    #[serde(default)]
    pub units: Vec<UnitConfig>,
    /// Vehicle signals from CAN (optional; without it, `auto` follows overrides and the input
    /// channel only).
    #[serde(default)]
    pub can: Option<mirrorview_can::CanConfig>,
    /// The camera's own blind-spot monitor (optional; absent: off, both sides `unavailable`,
    /// reason `disabled`).
    #[serde(default)]
    pub monitor: Option<MonitorSection>,
    /// The config file's folder (relative paths in `[can]` and `[service.tls]` are taken from it).
    #[serde(skip)]
    pub base: std::path::PathBuf,
}

/// `[service]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceSection {
    /// Address to listen on (loopback by default).
    #[serde(default = "default_listen")]
    pub listen: String,
    /// Frame source: `v4l2:DEVICE[@OPTIONS]` (a camera: `/dev/video0`, `card=NAME`, `bus=INFO`),
    /// `still:PATH@FPS`, `dir:PATH@FPS`, `sim:SCENE[@prerender][,yuyv]` (file paths relative to the
    /// config file).
    pub source: String,
    /// The view `auto` shows when nothing is selected (default: the first view).
    #[serde(default)]
    pub default_view: Option<String>,
    /// View for a left turn signal.
    #[serde(default = "left")]
    pub turn_left_view: String,
    /// View for a right turn signal.
    #[serde(default = "right")]
    pub turn_right_view: String,
    /// View for reverse gear.
    #[serde(default = "reverse")]
    pub reverse_view: String,
    /// Default JPEG quality, 1..=100.
    #[serde(default = "quality")]
    pub jpeg_quality: u32,
    /// Restore JPEG-only views straight into YUV 4:2:0 planes and compress from them (off: from
    /// RGB8). The JPEG bytes are the same either way (for view widths that are a multiple of 16;
    /// other widths stay on RGB8); which is faster depends on the CPU: `mirrorview bench pipeline
    /// --dump` times both (on the 2-core AMD Zen 3 VM of docs/pipeline.md, RGB8 was).
    #[serde(default)]
    pub jpeg_from_planes: bool,
    /// The views' maps: 0 (the default), fixed-point cells for every output pixel (6 bytes a
    /// pixel: 5.5 MB for a 1280×720 view); 2..=64, subsampled maps with a node every `map_step`
    /// output pixels, the cells interpolated per frame (`MapBuilder::sub_map`: cells whose
    /// corners see different parts of the mirror are stored exact; at 8, 0.41 MB for the 720p
    /// panorama; the start-up log gives the maps' total). Memory for CPU: on the 2-core VM of docs/pipeline.md a subsampled view costs more
    /// to restore than a fixed one (`mirrorview bench remap --map sub8`, docs/accuracy-vs-time.md);
    /// two cameras × 8 views took 54–56 % of both cores with fixed maps, 58–60 % at step 8 (RSS
    /// 312 → 272 MiB; `mirrorview bench pipeline --cameras 2 --clients 8 --map-step N`).
    #[serde(default)]
    pub map_step: u32,
    /// Threads that restore and encode the views (the service's own pool; 1..=256; 0, the
    /// default: one per core; unpinned (`pin_restore_threads = false`), one more when the
    /// service has a single camera). Measured on the 2-core VM of docs/pipeline.md (`mirrorview
    /// bench pipeline --restore-threads N --pin-restore-threads B`, 8 alternated rounds).
    /// Unpinned, the kernel often ran both threads on one CPU while the other idled (`perf
    /// sched`); one camera, 2 unpinned → 3 unpinned → 2 pinned: 1 client p50 7.0 → 5.3 → 5.1
    /// ms, 4 clients on 4 views p99 16.4 → 16.9 → 15.2 ms (medians; single runs 13–20 ms).
    /// Two cameras, 8 clients, pinned vs unpinned: within the runs' spread (p99 medians 17.2 vs
    /// 18.8 ms at a random phase between the cameras; 14–22 ms either way half a frame period
    /// apart, 28–38 ms aligned); a third thread there lengthened it (medians 15.3 → 21.7 ms).
    #[serde(default)]
    pub restore_threads: u32,
    /// Bind each restore thread to one CPU of the process's allowed set (thread K to its K-th
    /// CPU, cycling when there are more threads than CPUs); the default. Off: the kernel places
    /// them (and may stack them on one CPU: see `restore_threads`).
    #[serde(default = "yes")]
    pub pin_restore_threads: bool,
    /// Largest gRPC message (bytes); the default fits a raw RGB8 1920×1080 frame.
    #[serde(default = "max_message")]
    pub max_message_bytes: usize,
    /// Default duration of a manual override (ms).
    #[serde(default = "override_ms")]
    pub override_default_ms: u32,
    /// Fill colour where the mirror sees nothing.
    #[serde(default)]
    pub fill: [u8; 3],
    /// Most concurrent frame streams (1..=1024); more get RESOURCE_EXHAUSTED.
    #[serde(default = "max_clients")]
    pub max_clients: u32,
    /// Per-stream frame-rate cap (fps, 1..=240; 0 = the camera's rate): a display that asks for
    /// less bandwidth than the camera delivers; skipped frames count as missed.
    #[serde(default)]
    pub max_client_fps: u32,
    /// Requests per second one client address may make (all RPCs, 1..=10000; a burst of as many).
    #[serde(default = "max_rps")]
    pub max_requests_per_s: u32,
    /// TLS for in-vehicle Ethernet; with `client_ca`, mutual TLS (clients need a certificate
    /// signed by it).
    #[serde(default)]
    pub tls: Option<TlsSection>,
    /// The name of the unit the top-level `[mirror]`, `[camera]`, `[mount]`, `[[views]]` and
    /// `source` describe (status, logs; default `main`).
    #[serde(default = "main_unit")]
    pub unit_name: String,
    /// Listen on a non-loopback address without TLS (off: that is refused); the web display's
    /// too.
    #[serde(default)]
    pub allow_insecure_listen: bool,
    /// The web display (off unless set): the live views in a browser, docs/web.md.
    #[serde(default)]
    pub web: Option<WebSection>,
    /// Let any client that reaches the service change state (`SetViewOverride`). Off (the
    /// default): only a loopback client, or one that presented a certificate from
    /// `[service.tls] client_ca`, may; others get PERMISSION_DENIED naming this key.
    #[serde(default)]
    pub allow_remote_override: bool,
    /// The encoder of `ENCODING_H264` streams (docs/video.md); its defaults when absent.
    #[serde(default)]
    pub h264: H264Section,
}

/// `[service.h264]`: the H.264 streams' encoder. One encoder per (view or `auto`) watched in
/// H.264, shared by all its clients.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct H264Section {
    /// Target bitrate (kbit/s, 50..=50000). On the simulated highway with sensor noise, 1000
    /// was 3.5 dB closer to the noise-free scene than JPEG at quality 80 (26.7 Mbit/s);
    /// more than 2000 bought nothing (docs/video.md).
    #[serde(default = "h264_bitrate")]
    pub bitrate_kbps: u32,
    /// The frame rate the rate control budgets for (fps, (0, 120]): the camera's.
    #[serde(default = "h264_fps")]
    pub fps: f32,
    /// An IDR at least every this many frames (1..=3600): the latest a client that missed frames
    /// resumes, if no IDR is asked for.
    #[serde(default = "h264_interval")]
    pub keyframe_interval: u32,
    /// OpenH264's search effort: `low` (the default), `medium` or `high`. On the 720p highway
    /// with sensor noise at 1000 kbit/s, `low` matched `medium` within 0.05 dB (PSNR and SSIM
    /// against the scene) and encoded no slower (`scripts/video-report`, docs/video.md).
    #[serde(default = "h264_effort")]
    pub effort: String,
    /// Shortest time between two IDRs asked for by clients (ms, 0..=10000): many clients
    /// joining at once cost one IDR; a client waits at most this long (plus a frame) for its
    /// first picture.
    #[serde(default = "h264_min_idr")]
    pub min_idr_interval_ms: u32,
}

impl Default for H264Section {
    fn default() -> Self {
        H264Section {
            bitrate_kbps: h264_bitrate(),
            fps: h264_fps(),
            keyframe_interval: h264_interval(),
            effort: h264_effort(),
            min_idr_interval_ms: h264_min_idr(),
        }
    }
}

fn h264_bitrate() -> u32 {
    1000
}
fn h264_fps() -> f32 {
    30.0
}
fn h264_interval() -> u32 {
    60
}
fn h264_effort() -> String {
    "low".into()
}
fn h264_min_idr() -> u32 {
    250
}

impl H264Section {
    /// The encoder's settings; an error names the `service.h264.` key and its range.
    pub fn encoder_config(&self) -> Result<crate::h264::H264Config> {
        let effort = crate::h264::Effort::parse(&self.effort).map_err(|_| Error::Config {
            field: "service.h264.effort".into(),
            value: format!("{:?}", self.effort),
            allowed: "\"low\", \"medium\" or \"high\"".into(),
        })?;
        let c = crate::h264::H264Config {
            bitrate_kbps: self.bitrate_kbps,
            fps: self.fps,
            keyframe_interval: self.keyframe_interval,
            effort,
        };
        c.check().map_err(|e| Error::Config {
            field: format!("service.h264.{}", e.field),
            value: e.value,
            allowed: format!("in {}", e.allowed),
        })?;
        check_range(
            "service.h264.min_idr_interval_ms",
            self.min_idr_interval_ms.into(),
            0,
            10_000,
            "in [0, 10000] ms",
        )?;
        Ok(c)
    }
}

/// `[service.web]`: the browser display, under the same rules and limits as gRPC.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WebSection {
    /// Address to listen on, e.g. `127.0.0.1:8080` (a non-loopback one needs `allow_insecure_listen`).
    pub listen: String,
    /// The page marks its image STALE when no new frame has come for this long (ms, 50..=10000).
    #[serde(default = "stale_ms")]
    pub stale_ms: u32,
    /// Web sessions open at once, from all addresses (1..=256, and fewer than
    /// `service.max_clients`: the rest of those slots stay for gRPC displays).
    #[serde(default = "web_sessions")]
    pub max_sessions: u32,
    /// Web sessions one client address may hold (1..=64).
    #[serde(default = "per_addr")]
    pub max_sessions_per_addr: u32,
    /// Event streams (`/api/events`) open at once (1..=256).
    #[serde(default = "web_sessions")]
    pub max_event_streams: u32,
    /// Event streams one client address may hold (1..=64).
    #[serde(default = "per_addr")]
    pub max_event_streams_per_addr: u32,
    /// The JPEG qualities a page may ask for (each 1..=100; empty, the default: only
    /// `service.jpeg_quality`). Each (view, quality) watched costs one encode per frame.
    #[serde(default)]
    pub qualities: Vec<u32>,
    /// Host names (`name` or `name:port`) the page may be reached under besides the listening
    /// address, `localhost` and the loopback addresses; any other Host header is refused (403,
    /// DNS rebinding).
    #[serde(default)]
    pub allowed_hosts: Vec<String>,
    /// Open connections at once (1..=4096); more are closed at once.
    #[serde(default = "web_connections")]
    pub max_connections: u32,
    /// Open connections from one client address (1..=1024).
    #[serde(default = "web_connections_per_addr")]
    pub max_connections_per_addr: u32,
    /// A request's headers must arrive within this (ms, 100..=60000), and so must the next
    /// request's on a kept-alive connection.
    #[serde(default = "header_timeout_ms")]
    pub header_timeout_ms: u32,
    /// A connection on which no byte moved for this long is closed (ms, 10000..=3600000: above
    /// the frame request's 5 s wait and the event stream's 5 s keep-alive).
    #[serde(default = "idle_timeout_ms")]
    pub idle_timeout_ms: u32,
    /// A TLS handshake must finish within this (ms, 100..=60000); handshakes run concurrently.
    #[serde(default = "header_timeout_ms")]
    pub tls_handshake_timeout_ms: u32,
}

fn stale_ms() -> u32 {
    300
}
fn web_sessions() -> u32 {
    8
}
fn per_addr() -> u32 {
    4
}
fn web_connections() -> u32 {
    64
}
fn web_connections_per_addr() -> u32 {
    16
}
fn header_timeout_ms() -> u32 {
    5000
}
fn idle_timeout_ms() -> u32 {
    30_000
}

impl WebSection {
    /// A web display on `listen` with every other setting at its default.
    pub fn on(listen: &str) -> Self {
        WebSection {
            listen: listen.to_owned(),
            stale_ms: stale_ms(),
            max_sessions: web_sessions(),
            max_sessions_per_addr: per_addr(),
            max_event_streams: web_sessions(),
            max_event_streams_per_addr: per_addr(),
            qualities: Vec::new(),
            allowed_hosts: Vec::new(),
            max_connections: web_connections(),
            max_connections_per_addr: web_connections_per_addr(),
            header_timeout_ms: header_timeout_ms(),
            idle_timeout_ms: idle_timeout_ms(),
            tls_handshake_timeout_ms: header_timeout_ms(),
        }
    }

    /// Checks every range (keys named `service.web.…`); `max_clients` bounds `max_sessions`.
    fn check(&self, max_clients: u32) -> Result<()> {
        let w = "service.web.";
        check_range(&format!("{w}stale_ms"), self.stale_ms.into(), 50, 10_000, "in [50, 10000] ms")?;
        let hi = 256.min(max_clients.saturating_sub(1));
        if hi == 0 {
            return Err(Error::Config {
                field: "service.max_clients".into(),
                value: max_clients.to_string(),
                allowed: "at least 2 with [service.web] (web sessions take fewer slots than max_clients, the rest stay for gRPC displays)".into(),
            });
        }
        check_range(
            &format!("{w}max_sessions"),
            self.max_sessions.into(),
            1,
            hi.into(),
            &format!("in [1, {hi}] (fewer than service.max_clients = {max_clients}: the rest stay for gRPC displays)"),
        )?;
        check_range(
            &format!("{w}max_sessions_per_addr"),
            self.max_sessions_per_addr.into(),
            1,
            64,
            "in [1, 64]",
        )?;
        check_range(&format!("{w}max_event_streams"), self.max_event_streams.into(), 1, 256, "in [1, 256]")?;
        check_range(
            &format!("{w}max_event_streams_per_addr"),
            self.max_event_streams_per_addr.into(),
            1,
            64,
            "in [1, 64]",
        )?;
        for (k, q) in self.qualities.iter().enumerate() {
            check_range(&format!("{w}qualities[{k}]"), (*q).into(), 1, 100, "in [1, 100]")?;
        }
        for (k, h) in self.allowed_hosts.iter().enumerate() {
            let ok = !h.is_empty()
                && h.len() <= 255
                && h.bytes().all(|b| b.is_ascii_alphanumeric() || b".-:[]".contains(&b));
            if !ok {
                return Err(Error::Config {
                    field: format!("{w}allowed_hosts[{k}]"),
                    value: format!("{h:?}"),
                    allowed: "a host name or address, optionally with :port (letters, digits, . - : [ ])"
                        .into(),
                });
            }
        }
        check_range(&format!("{w}max_connections"), self.max_connections.into(), 1, 4096, "in [1, 4096]")?;
        check_range(
            &format!("{w}max_connections_per_addr"),
            self.max_connections_per_addr.into(),
            1,
            1024,
            "in [1, 1024]",
        )?;
        check_range(
            &format!("{w}header_timeout_ms"),
            self.header_timeout_ms.into(),
            100,
            60_000,
            "in [100, 60000] ms",
        )?;
        check_range(
            &format!("{w}idle_timeout_ms"),
            self.idle_timeout_ms.into(),
            10_000,
            3_600_000,
            "in [10000, 3600000] ms (above the frame request's 5 s wait)",
        )?;
        check_range(
            &format!("{w}tls_handshake_timeout_ms"),
            self.tls_handshake_timeout_ms.into(),
            100,
            60_000,
            "in [100, 60000] ms",
        )
    }
}

/// The file as read: the optics' keys spelled out, so that an error inside them keeps its place
/// in the file (serde's `flatten` buffers the keys and loses it), unknown keys refused.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawServiceConfig {
    mirror: mirrorview_optics::MirrorConfig,
    camera: mirrorview_optics::CameraConfig,
    #[serde(default)]
    mount: Option<mirrorview_restore::MountConfig>,
    #[serde(default)]
    views: Vec<mirrorview_restore::ViewConfig>,
    service: ServiceSection,
    #[serde(default)]
    units: Vec<UnitConfig>,
    #[serde(default)]
    can: Option<mirrorview_can::CanConfig>,
    #[serde(default)]
    monitor: Option<MonitorSection>,
}

/// `[monitor]`: the camera's own blind-spot monitor, run on every frame of every unit whose
/// camera sees a side's blind-spot zone (docs/monitoring.md).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorSection {
    /// Run it (default true when the table is present).
    #[serde(default = "yes")]
    pub enabled: bool,
    /// A side whose camera's monitor has not reported for this long is `unavailable`
    /// (`stale`), [50, 5000] ms.
    #[serde(default = "monitor_stale_ms")]
    pub stale_ms: u32,
    /// `auto` shows a side while the camera warns for it, the way `[can]
    /// switch_on_blind_spot_warning` takes a radar's warning (after turn signals and reverse).
    #[serde(default)]
    pub switch_view: bool,
    /// Bit-identical frames in a row after which a camera counts as frozen, [2, 1000].
    #[serde(default = "frozen_frames")]
    pub frozen_frames: u32,
    /// The ego vehicle's outline (`[monitor.ego]`).
    #[serde(default)]
    pub ego: mirrorview_monitor::EgoConfig,
    /// The zones (`[monitor.zones]`).
    #[serde(default)]
    pub zones: mirrorview_monitor::ZonesConfig,
}

fn monitor_stale_ms() -> u32 {
    300
}
fn frozen_frames() -> u32 {
    10
}

impl MonitorSection {
    /// The monitor's own config.
    pub fn monitor_config(&self) -> mirrorview_monitor::MonitorConfig {
        mirrorview_monitor::MonitorConfig {
            ego: self.ego,
            zones: self.zones,
            frozen_frames: self.frozen_frames,
        }
    }

    fn check(&self) -> Result<()> {
        check_range("monitor.stale_ms", self.stale_ms.into(), 50, 5000, "in [50, 5000] ms")?;
        check_range("monitor.frozen_frames", self.frozen_frames.into(), 2, 1000, "in [2, 1000]")?;
        self.zones.build(&self.ego).map_err(|e| Error::Config {
            field: "monitor".into(),
            value: String::new(),
            allowed: e.to_string(),
        })?;
        Ok(())
    }
}

impl From<RawServiceConfig> for ServiceConfig {
    fn from(r: RawServiceConfig) -> Self {
        ServiceConfig {
            optics: mirrorview_restore::Config {
                mirror: r.mirror,
                camera: r.camera,
                mount: r.mount,
                views: r.views,
            },
            service: r.service,
            units: r.units,
            can: r.can,
            monitor: r.monitor,
            base: std::path::PathBuf::new(),
        }
    }
}

/// `[[units]]` as read (see [`RawServiceConfig`]).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RawUnitConfig {
    name: String,
    source: String,
    mirror: mirrorview_optics::MirrorConfig,
    camera: mirrorview_optics::CameraConfig,
    #[serde(default)]
    mount: Option<mirrorview_restore::MountConfig>,
    #[serde(default)]
    views: Vec<mirrorview_restore::ViewConfig>,
}

impl From<RawUnitConfig> for UnitConfig {
    fn from(r: RawUnitConfig) -> Self {
        UnitConfig {
            name: r.name,
            source: r.source,
            optics: mirrorview_restore::Config {
                mirror: r.mirror,
                camera: r.camera,
                mount: r.mount,
                views: r.views,
            },
        }
    }
}

/// A camera of the service: `[[units]]`, or the top level's (`service.unit_name`,
/// `service.source` and the flattened optics) as [`ServiceConfig::unit_configs`] gives it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(from = "RawUnitConfig")]
pub struct UnitConfig {
    /// Its name (status, logs), e.g. `right`.
    pub name: String,
    /// Its frame source (as `service.source`).
    pub source: String,
    /// Its `[mirror]`, `[camera]`, `[mount]` and `[[views]]` (view names unique across the
    /// service).
    #[serde(flatten)]
    pub optics: mirrorview_restore::Config,
}

/// `[service.tls]` (PEM files, relative to the config file).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsSection {
    /// The server's certificate chain.
    pub cert: std::path::PathBuf,
    /// Its private key.
    pub key: std::path::PathBuf,
    /// CA certificate(s) client certificates must chain to (mutual TLS); absent = server TLS only.
    #[serde(default)]
    pub client_ca: Option<std::path::PathBuf>,
}

fn default_listen() -> String {
    "127.0.0.1:50051".into()
}
fn left() -> String {
    "blindspot-left".into()
}
fn right() -> String {
    "blindspot-right".into()
}
fn reverse() -> String {
    "reverse".into()
}
fn yes() -> bool {
    true
}
fn quality() -> u32 {
    80
}
fn max_message() -> usize {
    16 << 20
}
fn override_ms() -> u32 {
    10_000
}
fn main_unit() -> String {
    "main".into()
}
fn max_clients() -> u32 {
    64
}
fn max_rps() -> u32 {
    100
}

/// A validated service config: every unit's optics built and its source parsed, the views
/// `auto` switches among checked, the CAN mapping resolved and the TLS files read. What
/// [`crate::Service::new`] starts from (it builds the maps and opens the sources).
#[derive(Debug)]
pub struct Plan {
    /// Every unit, the top-level one first.
    pub units: Vec<PlannedUnit>,
    /// The views `auto` switches among.
    pub views: Views,
    /// The signal policy (CAN's; without CAN, the input channel's values are taken as is).
    pub policy: PolicyConfig,
    /// The CAN source and mapping.
    pub can: Option<(BusSource, Mapping)>,
    /// `[can.transmit]`, resolved: the camera's warning sent on the bus.
    pub can_tx: Option<mirrorview_can::Transmitter>,
    /// `[service.tls]`, read.
    pub tls: Option<tonic::transport::ServerTlsConfig>,
    /// `[service.web]`'s address.
    pub web: Option<std::net::SocketAddr>,
    /// `[service.tls]`'s PEM files, for the web display.
    pub web_tls: Option<TlsFiles>,
    /// `[service]`, checked.
    pub service: ServiceSection,
    /// `[monitor]`, checked, when enabled.
    pub monitor: Option<MonitorSection>,
}

/// `[service.tls]`'s PEM files, read. Its `Debug` leaves the private key out.
#[derive(Clone)]
pub struct TlsFiles {
    /// The certificate chain.
    pub cert: Vec<u8>,
    /// The private key.
    pub key: Vec<u8>,
    /// The CA client certificates must chain to (mutual TLS).
    pub client_ca: Option<Vec<u8>>,
}

impl std::fmt::Debug for TlsFiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlsFiles")
            .field("cert", &format_args!("{} bytes of PEM", self.cert.len()))
            .field("key", &format_args!("(redacted)"))
            .field("client_ca", &self.client_ca.as_ref().map(|c| format!("{} bytes of PEM", c.len())))
            .finish()
    }
}

/// One unit of a [`Plan`].
#[derive(Debug)]
pub struct PlannedUnit {
    /// Its name.
    pub name: String,
    /// Its source.
    pub source: SourceSpec,
    /// The key of its source in the config (`service.source`, `units[0].source`).
    pub source_key: String,
    /// Its optics, mount and views.
    pub restorer: Restorer,
}

/// `service.source` and `[[units]]`' sources: a file path is taken from the config's folder (a
/// camera is named by a device node, card or bus, left as is).
fn source_from(base: &Path, source: &str) -> String {
    match source.split_once(':') {
        Some((kind @ ("still" | "dir" | "sim"), rest)) if Path::new(rest).is_relative() => {
            format!("{kind}:{}", base.join(rest).display())
        }
        _ => source.to_owned(),
    }
}

/// `key`'s value `v` must lie in `[lo, hi]` (`allowed` says so in words).
fn check_range(key: &str, v: u64, lo: u64, hi: u64, allowed: &str) -> Result<()> {
    if (lo..=hi).contains(&v) {
        return Ok(());
    }
    Err(Error::Config { field: key.to_owned(), value: v.to_string(), allowed: allowed.to_owned() })
}

impl ServiceConfig {
    /// Reads a config file; relative source paths are taken from the file's folder.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| Error::Io { what: format!("reading {}", path.display()), source })?;
        let mut cfg: ServiceConfig = toml::from_str(&text)
            .map_err(|e| Error::ConfigSyntax { path: path.display().to_string(), source: e })?;
        let base = path.parent().unwrap_or(Path::new("."));
        cfg.service.source = source_from(base, &cfg.service.source);
        for u in &mut cfg.units {
            u.source = source_from(base, &u.source);
        }
        cfg.base = base.to_path_buf();
        Ok(cfg)
    }

    /// Every unit, the top-level one first (the status's `units[0]`), with the key path its
    /// fields are under (`""` at the top level, `units[0].` for the first of `[[units]]`).
    pub fn unit_configs(&self) -> Vec<(String, UnitConfig)> {
        let top = UnitConfig {
            name: self.service.unit_name.clone(),
            source: self.service.source.clone(),
            optics: self.optics.clone(),
        };
        std::iter::once((String::new(), top))
            .chain(self.units.iter().enumerate().map(|(k, u)| (format!("units[{k}]."), u.clone())))
            .collect()
    }

    /// Validates everything: `[service]`'s ranges, each unit's optics, mount and views (their
    /// errors prefixed with the unit's key path), unique unit and view names, the views `auto`
    /// switches among, each source's syntax, `[can]` and `[service.tls]`.
    pub fn build(&self) -> Result<Plan> {
        let s = &self.service;
        check_range("service.jpeg_quality", s.jpeg_quality.into(), 1, 100, "in [1, 100]")?;
        s.h264.encoder_config()?;
        check_range(
            "service.max_message_bytes",
            s.max_message_bytes as u64,
            7 << 20,
            256 << 20,
            "in [7 MiB, 256 MiB] (a raw 1080p frame is 6.2 MB)",
        )?;
        check_range("service.max_clients", s.max_clients.into(), 1, 1024, "in [1, 1024]")?;
        if s.map_step != 0 {
            check_range(
                "service.map_step",
                s.map_step.into(),
                2,
                64,
                "in [2, 64] (a subsampled map), or 0 for fixed-point maps",
            )?;
        }
        // 0 (the default) or a count in range.
        for (key, v, hi, zero) in [
            (
                "service.restore_threads",
                s.restore_threads,
                256,
                "one per core (unpinned with a single camera: one more)",
            ),
            ("service.max_client_fps", s.max_client_fps, 240, "no cap"),
        ] {
            if v != 0 {
                check_range(key, v.into(), 1, hi, &format!("in [1, {hi}], or 0 for {zero}"))?;
            }
        }
        check_range("service.max_requests_per_s", s.max_requests_per_s.into(), 1, 10_000, "in [1, 10000]")?;
        check_range(
            "service.override_default_ms",
            s.override_default_ms.into(),
            1,
            3_600_000,
            "in [1, 3600000]",
        )?;
        let web = match &s.web {
            Some(w) => {
                let at = w.listen.parse::<std::net::SocketAddr>().map_err(|e| Error::Config {
                    field: "service.web.listen".into(),
                    value: format!("{:?}", w.listen),
                    allowed: format!("an IP address and port, e.g. \"127.0.0.1:8080\" ({e})"),
                })?;
                w.check(s.max_clients)?;
                Some(at)
            }
            None => None,
        };
        let mut units: Vec<PlannedUnit> = Vec::new();
        let mut names: Vec<String> = Vec::new();
        for (at, u) in self.unit_configs() {
            let name_key = if at.is_empty() { "service.unit_name".to_owned() } else { format!("{at}name") };
            if units.iter().any(|p| p.name == u.name) {
                return Err(Error::Config {
                    field: name_key,
                    value: format!("{:?}", u.name),
                    allowed: "a name no other unit has (the top-level unit is service.unit_name)".into(),
                });
            }
            let restorer =
                u.optics.build().map_err(|e| Error::Unit { at: at.clone(), source: Box::new(e) })?;
            for (k, v) in restorer.views.iter().enumerate() {
                if names.contains(&v.name) {
                    return Err(Error::Config {
                        field: format!("{at}views[{k}].name"),
                        value: format!("{:?}", v.name),
                        allowed: "names unique across all units".into(),
                    });
                }
                names.push(v.name.clone());
            }
            let source_key = if at.is_empty() { "service.source".to_owned() } else { format!("{at}source") };
            let source = SourceSpec::parse(&u.source)
                .map_err(|e| Error::Source { key: source_key.clone(), source: Box::new(e) })?;
            units.push(PlannedUnit { name: u.name, source, source_key, restorer });
        }
        let known = names.join(", ");
        let check_view = |key: &str, name: &str| -> Result<()> {
            if names.iter().any(|n| n == name) {
                return Ok(());
            }
            Err(Error::Config {
                field: key.to_owned(),
                value: format!("{name:?}"),
                allowed: format!("one of the views: {known}"),
            })
        };
        let default_view = match &s.default_view {
            Some(v) => v.clone(),
            None => names.first().cloned().ok_or_else(|| Error::Config {
                field: "views".into(),
                value: "[]".into(),
                allowed: "at least one view".into(),
            })?,
        };
        check_view("service.default_view", &default_view)?;
        check_view("service.turn_left_view", &s.turn_left_view)?;
        check_view("service.turn_right_view", &s.turn_right_view)?;
        check_view("service.reverse_view", &s.reverse_view)?;
        let views = Views {
            default: default_view,
            left: s.turn_left_view.clone(),
            right: s.turn_right_view.clone(),
            reverse: s.reverse_view.clone(),
        };
        let can = match &self.can {
            Some(c) => Some((BusSource::parse(&c.source, &self.base)?, c.resolve(&self.base)?)),
            None => None,
        };
        // Without CAN, the input channel's values are taken as is (no blink hold, no time-out).
        let mut policy = can
            .as_ref()
            .map_or(PolicyConfig { timeout: None, lamp: Vec::new(), ..PolicyConfig::default() }, |(_, m)| {
                m.policy.clone()
            });
        let monitor = match &self.monitor {
            Some(m) if m.enabled => {
                m.check()?;
                policy.camera_switch = m.switch_view;
                Some(m.clone())
            }
            _ => None,
        };
        let can_tx = match (&self.can, &can) {
            (Some(c), Some((source, mapping))) => match &c.transmit {
                Some(t) => {
                    if monitor.is_none() {
                        return Err(Error::Config {
                            field: "can.transmit".into(),
                            value: String::new(),
                            allowed: "a [monitor] that is enabled: without it both sides would be sent as \
                                      unavailable forever"
                                .into(),
                        });
                    }
                    let iface = match source {
                        BusSource::SocketCan(i) => Some(i.as_str()),
                        BusSource::Candump { .. } => None,
                    };
                    Some(t.resolve(mapping.database(), iface, &mapping.ids)?)
                }
                None => None,
            },
            _ => None,
        };
        let (tls, web_tls) = match self.tls()? {
            Some((t, pems)) => (Some(t), Some(pems)),
            None => (None, None),
        };
        Ok(Plan { units, views, policy, can, can_tx, tls, web, web_tls, service: s.clone(), monitor })
    }

    /// Reads `[service.tls]`'s PEM files: tonic's config, and the files (for the web display).
    fn tls(&self) -> Result<Option<(tonic::transport::ServerTlsConfig, TlsFiles)>> {
        let Some(t) = &self.service.tls else { return Ok(None) };
        let read = |key: &str, p: &Path| -> Result<Vec<u8>> {
            let path = self.base.join(p);
            std::fs::read(&path).map_err(|e| Error::Config {
                field: key.to_owned(),
                value: path.display().to_string(),
                allowed: format!("a readable PEM file ({e})"),
            })
        };
        let (cert, key) = (read("service.tls.cert", &t.cert)?, read("service.tls.key", &t.key)?);
        let ca = t.client_ca.as_ref().map(|ca| read("service.tls.client_ca", ca)).transpose()?;
        let identity = tonic::transport::Identity::from_pem(&cert, &key);
        let mut tls = tonic::transport::ServerTlsConfig::new().identity(identity);
        if let Some(ca) = &ca {
            tls = tls.client_ca_root(tonic::transport::Certificate::from_pem(ca));
        }
        Ok(Some((tls, TlsFiles { cert, key, client_ca: ca })))
    }
}
