//! The state every client, capture thread and task shares, one part per concern: the catalogue
//! of views and their maps (fixed at start), the units, the frame streams, the vehicle side, the
//! clients, the latency figures and the shutdown signal.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mirrorview_can::PolicyConfig;
use mirrorview_restore::{FixedMap, MapGeometry, MapRef, SubMap};
use tokio::sync::watch;
use tokio_util::task::TaskTracker;

use crate::proto;
use crate::stats::{Clients, LatencyWindow, Unit};
use crate::streams::Streams;
use crate::vehicle::VehicleHub;

/// A view's map, as `[service] map_step` chose: fixed-point cells for every output pixel, or
/// subsampled (nodes every `step` pixels, the cells interpolated per frame: at step 8 the 720p
/// panorama's 0.41 MB against 5.5 MB; its cells within `MapBuilder::sub_map`'s bound of the
/// exact map's, tests/maps.rs of the restore crate).
pub(crate) enum ViewMap {
    Fixed(FixedMap),
    Sub(SubMap),
}

impl ViewMap {
    pub fn as_ref(&self) -> MapRef<'_> {
        match self {
            ViewMap::Fixed(m) => MapRef::Fixed(m),
            ViewMap::Sub(m) => MapRef::Sub(m),
        }
    }

    pub fn geometry(&self) -> MapGeometry {
        self.as_ref().geometry()
    }

    /// Bytes the map holds.
    pub fn bytes(&self) -> usize {
        match self {
            ViewMap::Fixed(m) => m.bytes(),
            ViewMap::Sub(m) => m.bytes(),
        }
    }
}

/// Every view of every unit and how to restore and encode it: fixed once the service starts.
pub(crate) struct Catalog {
    /// Every view of every unit, for ListViews (in config order).
    view_info: Vec<proto::ViewInfo>,
    maps: HashMap<String, ViewMap>,
    /// Colour where the mirror sees nothing.
    fill: [u8; 3],
    /// JPEG quality of a stream that asks for none.
    default_quality: u32,
    /// Compress JPEG from YUV 4:2:0 planes restored directly (`[service] jpeg_from_planes`).
    jpeg_from_planes: bool,
    /// The H.264 streams' encoder settings (`[service.h264]`).
    h264: H264Settings,
}

/// `[service.h264]` as the capture loops use it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct H264Settings {
    pub config: crate::h264::H264Config,
    /// Shortest time between two IDRs that clients ask for.
    pub min_idr_interval: Duration,
}

impl Catalog {
    pub fn new(
        view_info: Vec<proto::ViewInfo>,
        maps: HashMap<String, ViewMap>,
        fill: [u8; 3],
        default_quality: u32,
        jpeg_from_planes: bool,
        h264: H264Settings,
    ) -> Self {
        Catalog { view_info, maps, fill, default_quality, jpeg_from_planes, h264 }
    }

    /// The H.264 encoder's settings.
    pub fn h264(&self) -> &H264Settings {
        &self.h264
    }

    /// Why `view` (every view it may show: all of them for `auto`) cannot be streamed as
    /// H.264, if it cannot: a build without the encoder, or a view of a size it cannot take.
    /// gRPC and the page refuse with this reason.
    pub fn h264_refusal(&self, view: &str) -> Option<String> {
        if !crate::h264::AVAILABLE {
            return Some(crate::h264::UNAVAILABLE.into());
        }
        self.view_info.iter().filter(|v| view == "auto" || v.name == view).find_map(|v| {
            crate::h264::check_size(v.width, v.height)
                .err()
                .map(|e| format!("view {:?} is {}x{} ({e})", v.name, v.width, v.height))
        })
    }

    /// Whether JPEG-only views (of a width that is a multiple of 16) are restored into YUV 4:2:0
    /// planes and compressed from them.
    pub fn jpeg_from_planes(&self) -> bool {
        self.jpeg_from_planes
    }

    /// Every view, in config order.
    pub fn view_info(&self) -> &[proto::ViewInfo] {
        &self.view_info
    }

    /// The map of `view`, if it is one.
    pub fn map(&self, view: &str) -> Option<&ViewMap> {
        self.maps.get(view)
    }

    /// The maps' kind and the memory they hold, for the start-up log: "fixed-point, 16.6 MiB
    /// for 4 views" or "subsampled (step 8), 2.3 MiB for 4 views".
    pub fn maps_summary(&self) -> String {
        let bytes: usize = self.maps.values().map(ViewMap::bytes).sum();
        let kind = match self.maps.values().next() {
            Some(ViewMap::Sub(m)) => format!("subsampled (step {})", m.step),
            _ => "fixed-point".to_string(),
        };
        format!("{kind}, {:.1} MiB for {} views", bytes as f64 / f64::from(1 << 20), self.maps.len())
    }

    /// The configured views' names, sorted (for error messages).
    pub fn names(&self) -> String {
        let mut known: Vec<&str> = self.view_info.iter().map(|v| v.name.as_str()).collect();
        known.sort_unstable();
        known.join(", ")
    }

    pub fn fill(&self) -> [u8; 3] {
        self.fill
    }

    pub fn default_quality(&self) -> u32 {
        self.default_quality
    }
}

/// Shared state.
pub(crate) struct Hub {
    catalog: Catalog,
    /// The cameras: one capture thread each.
    units: Vec<Unit>,
    streams: Arc<Streams>,
    vehicle: VehicleHub,
    /// The camera's blind-spot monitor.
    monitor: crate::monitoring::MonitorHub,
    clients: Clients,
    /// Capture → publish (µs).
    latency: LatencyWindow,
    start: Instant,
    shutdown: watch::Sender<bool>,
    /// Every task the service spawns (client streams, web connections and sessions, CAN, the
    /// notifier): `serve` waits for them after the shutdown.
    tasks: TaskTracker,
}

impl Hub {
    /// The hub of `units` restoring `catalog`'s views; `auto` chooses among `views` under
    /// `policy`, an override without a duration lasting `default_override`.
    pub fn new(
        catalog: Catalog,
        units: Vec<Unit>,
        views: mirrorview_can::Views,
        policy: PolicyConfig,
        default_override: Duration,
        monitor: crate::monitoring::MonitorHub,
    ) -> Self {
        let vehicle = VehicleHub::new(units.len(), views, policy, default_override);
        Hub {
            monitor,
            catalog,
            units,
            streams: Arc::default(),
            vehicle,
            clients: Clients::default(),
            latency: LatencyWindow::default(),
            start: Instant::now(),
            shutdown: watch::channel(false).0,
            tasks: TaskTracker::new(),
        }
    }

    pub fn catalog(&self) -> &Catalog {
        &self.catalog
    }

    pub fn units(&self) -> &[Unit] {
        &self.units
    }

    pub fn streams(&self) -> &Arc<Streams> {
        &self.streams
    }

    pub fn vehicle(&self) -> &VehicleHub {
        &self.vehicle
    }

    pub fn monitor(&self) -> &crate::monitoring::MonitorHub {
        &self.monitor
    }

    /// The monitor's states after a change, handed to the vehicle side (for `auto` and the
    /// vehicle state).
    pub fn monitor_changed(&self) {
        let status = self.monitor.status(Instant::now());
        self.vehicle.set_camera(crate::monitoring::MonitorHub::states(&status));
        self.monitor.publish(status);
    }

    pub fn clients(&self) -> &Clients {
        &self.clients
    }

    /// Capture → publish latencies (µs).
    pub fn latency(&self) -> &LatencyWindow {
        &self.latency
    }

    /// Since the hub was made.
    pub fn uptime(&self) -> Duration {
        self.start.elapsed()
    }

    /// Ends every stream and task that watches it.
    pub fn shut_down(&self) {
        self.shutdown.send_replace(true);
    }

    /// Where the service's tasks are spawned (`hub.tasks().spawn(..)`), to be waited for.
    pub fn tasks(&self) -> &TaskTracker {
        &self.tasks
    }

    /// Resolves once the service shuts down (`rx` from [`Hub::on_shutdown`]; at once if it has).
    pub async fn stopped(rx: &mut watch::Receiver<bool>) {
        // An error: the hub is gone, which is a shutdown too.
        let _ = rx.wait_for(|s| *s).await;
    }

    /// Follows the shutdown signal (`true` once [`Hub::shut_down`]).
    pub fn on_shutdown(&self) -> watch::Receiver<bool> {
        self.shutdown.subscribe()
    }
}
