//! The service config: the optics, mount and views of `mirrorview-restore`, plus `[service]`.

use std::path::Path;

use mirrorview_optics::{CameraConfig, MirrorConfig};
use mirrorview_restore::{MountConfig, ViewConfig};

use crate::error::{Error, Result};

/// A `mirrorview serve` config file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceConfig {
    /// The mirror.
    pub mirror: MirrorConfig,
    /// The camera.
    pub camera: CameraConfig,
    /// The mount.
    #[serde(default)]
    pub mount: Option<MountConfig>,
    /// The views.
    pub views: Vec<ViewConfig>,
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
    /// The config file's folder (relative paths in `[can]` are taken from it).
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
    /// Listen on a non-loopback address without TLS (off: that is refused).
    #[serde(default)]
    pub allow_insecure_listen: bool,
}

/// `[[units]]`: another camera of the same service.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitConfig {
    /// Its name (status, logs), e.g. `right`.
    pub name: String,
    /// Its frame source (as `service.source`).
    pub source: String,
    /// Its mirror.
    pub mirror: MirrorConfig,
    /// Its camera.
    pub camera: CameraConfig,
    /// Its mount.
    #[serde(default)]
    pub mount: Option<MountConfig>,
    /// Its views (names unique across the service).
    pub views: Vec<ViewConfig>,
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

impl ServiceConfig {
    /// Reads a config file; relative source paths are taken from the file's folder.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| Error::Io { what: format!("reading {}", path.display()), source })?;
        let mut cfg: ServiceConfig = toml::from_str(&text)
            .map_err(|e| Error::ConfigSyntax { path: path.display().to_string(), source: e })?;
        // Files are relative to the config; a camera is named by a device node, card or bus.
        if let Some((kind @ ("still" | "dir" | "sim"), rest)) = cfg.service.source.split_once(':') {
            let p = Path::new(rest);
            if p.is_relative() {
                let base = path.parent().unwrap_or(Path::new("."));
                cfg.service.source = format!("{kind}:{}", base.join(p).display());
            }
        }
        for u in &mut cfg.units {
            if let Some((kind @ ("still" | "dir" | "sim"), rest)) = u.source.split_once(':') {
                let p = Path::new(rest);
                if p.is_relative() {
                    let base = path.parent().unwrap_or(Path::new("."));
                    u.source = format!("{kind}:{}", base.join(p).display());
                }
            }
        }
        cfg.base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(cfg)
    }

    /// Checks `[service]`'s ranges (views and optics are checked when built).
    pub fn check(&self) -> Result<()> {
        let s = &self.service;
        if !(1..=100).contains(&s.jpeg_quality) {
            return Err(Error::Config {
                field: "service.jpeg_quality",
                value: s.jpeg_quality.to_string(),
                allowed: "in [1, 100]".into(),
            });
        }
        if s.max_message_bytes < (7 << 20) || s.max_message_bytes > (256 << 20) {
            return Err(Error::Config {
                field: "service.max_message_bytes",
                value: s.max_message_bytes.to_string(),
                allowed: "in [7 MiB, 256 MiB] (a raw 1080p frame is 6.2 MB)".into(),
            });
        }
        let range = |field: &'static str, v: u32, lo: u32, hi: u32, zero_ok: bool| -> Result<()> {
            if (zero_ok && v == 0) || (lo..=hi).contains(&v) {
                return Ok(());
            }
            Err(Error::Config {
                field,
                value: v.to_string(),
                allowed: format!("in [{lo}, {hi}]{}", if zero_ok { ", or 0 for no cap" } else { "" }),
            })
        };
        range("service.max_clients", s.max_clients, 1, 1024, false)?;
        range("service.max_client_fps", s.max_client_fps, 1, 240, true)?;
        range("service.max_requests_per_s", s.max_requests_per_s, 1, 10_000, false)?;
        if !(1..=3_600_000).contains(&s.override_default_ms) {
            return Err(Error::Config {
                field: "service.override_default_ms",
                value: s.override_default_ms.to_string(),
                allowed: "in [1, 3600000]".into(),
            });
        }
        Ok(())
    }
}
