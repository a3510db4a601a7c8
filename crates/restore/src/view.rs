//! Views: what a restored image shows, as a function from output pixel to a world direction (or a
//! ground point) in the mirror frame.
//!
//! Every view is defined in the `mirror` frame or the `vehicle` frame. Both are described by the
//! same horizontal basis: *forward* (azimuth 0), *left* (azimuth +90°) and *up*. In the mirror
//! frame forward is −y (toward the camera: longitude 0), left is +x, up is +z, so azimuth equals
//! the longitude `atan2(x, −y)`; in the vehicle frame (ISO 8855) forward is +x, left +y, up +z.
//!
//! Pixel convention (docs/DESIGN.md §3): output pixel centres at integer coordinates; a range
//! `[min, max]` on `n` pixels puts pixel `i` at `min + (i + 0.5)·(max − min)/n`; rows run from the
//! top edge (max) to the bottom edge (min) in the projection's own vertical coordinate. Columns
//! increase with azimuth — the scene as the mirror (and the camera image) shows it, reversed like
//! the car's own side mirror; `mirror_image = false` reverses the columns to show it as seen
//! directly.

use mirrorview_optics::Vec3;

use crate::error::{Error, Result};
use crate::frame::{Mount, Rot3};

/// Largest view side in pixels.
pub const MAX_VIEW_PX: u32 = 8192;

/// One `[[views]]` entry as written in the config. Which fields apply depends on `kind`; a field
/// that does not apply is an error naming it.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewConfig {
    /// Unique name (`panorama`, `blindspot-left`, ...).
    pub name: String,
    /// `mercator`, `equirectangular`, `cylindrical`, `perspective` or `ground`.
    pub kind: String,
    /// `mirror` (default) or `vehicle`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<String>,
    /// Output width in pixels, 1..=8192.
    pub width: u32,
    /// Output height in pixels, 1..=8192.
    pub height: u32,
    /// Columns increase with azimuth (true, default: as the mirror shows it) or decrease (false).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mirror_image: Option<bool>,
    /// Panoramas: azimuth range `[min, max]` (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lon_deg: Option<[f64; 2]>,
    /// Panoramas: latitude range `[min, max]` (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lat_deg: Option<[f64; 2]>,
    /// Mercator: the centre longitude ψ0 of eq. (10) (x_w = 0 there); default: mid-range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lon0_deg: Option<f64>,
    /// Perspective: azimuth of the boresight (degrees).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yaw_deg: Option<f64>,
    /// Perspective: elevation of the boresight (degrees, positive up), |pitch| < 90.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pitch_deg: Option<f64>,
    /// Perspective: rotation of the image about the boresight (degrees, positive turns the
    /// image's right edge up).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roll_deg: Option<f64>,
    /// Perspective: horizontal field of view, in (0, 180) degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hfov_deg: Option<f64>,
    /// Ground: the ground point at the image centre, `[forward, left]` metres in the view's frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_m: Option<[f64; 2]>,
    /// Ground: metres per output pixel.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m_per_px: Option<f64>,
    /// Ground: azimuth of the image's up direction (degrees; default 0 = forward).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_deg: Option<f64>,
    /// Ground in the mirror frame: height of the mirror's focus above the ground (metres). In the
    /// vehicle frame the ground is `z = 0` and the height comes from the mount.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
}

/// The frame a view is defined in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewFrame {
    /// The mirror frame (paper reproduction, tests).
    Mirror,
    /// The vehicle frame through the config's mount (deployment).
    Vehicle,
}

/// Projection-specific parameters of a validated view (radians, metres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// Paper eq. (10): `x = k(lon − lon0)`, `y = k·atanh(sin lat)`.
    Mercator {
        /// Azimuth range.
        lon: [f64; 2],
        /// Latitude range (open interval inside (−90°, 90°)).
        lat: [f64; 2],
        /// Centre longitude ψ0.
        lon0: f64,
    },
    /// Rows linear in latitude.
    Equirectangular {
        /// Azimuth range.
        lon: [f64; 2],
        /// Latitude range.
        lat: [f64; 2],
    },
    /// Central cylindrical: rows linear in `tan(lat)` (a vertical cylinder seen from its axis:
    /// vertical lines straight, as the mirror's upper section images them).
    Cylindrical {
        /// Azimuth range.
        lon: [f64; 2],
        /// Latitude range (open interval inside (−90°, 90°)).
        lat: [f64; 2],
    },
    /// A virtual pinhole at the focus.
    Perspective {
        /// Boresight azimuth.
        yaw: f64,
        /// Boresight elevation.
        pitch: f64,
        /// Roll about the boresight.
        roll: f64,
        /// Horizontal field of view.
        hfov: f64,
    },
    /// A bird's-eye rectangle of the ground plane.
    Ground {
        /// Ground point at the image centre `[forward, left]` (m).
        center_m: [f64; 2],
        /// Metres per pixel.
        m_per_px: f64,
        /// Azimuth of the image's up direction.
        heading: f64,
        /// Mirror frame only: focus height above the ground (m).
        height_m: Option<f64>,
    },
}

/// A validated view.
#[derive(Clone, Debug, PartialEq)]
pub struct View {
    /// Unique name.
    pub name: String,
    /// Frame the view is defined in.
    pub frame: ViewFrame,
    /// Output width (px).
    pub width: u32,
    /// Output height (px).
    pub height: u32,
    /// Columns increase with azimuth.
    pub mirror_image: bool,
    /// The projection.
    pub projection: Projection,
}

pub use mirrorview_optics::Target;

const KINDS: &str = "mercator, equirectangular, cylindrical, perspective, ground";

struct Checker<'a> {
    view: &'a str,
}

impl Checker<'_> {
    fn err(&self, field: &'static str, value: impl std::fmt::Display, allowed: impl Into<String>) -> Error {
        Error::BadViewField {
            view: self.view.to_owned(),
            index: None,
            field,
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
    fn need<T: Copy>(&self, field: &'static str, v: Option<T>, kind: &str) -> Result<T> {
        v.ok_or_else(|| self.err(field, "(missing)", format!("given for a {kind} view")))
    }
    fn absent<T>(&self, field: &'static str, v: &Option<T>, kind: &str) -> Result<()> {
        match v {
            None => Ok(()),
            Some(_) => Err(self.err(field, "(set)", format!("absent: it does not apply to a {kind} view"))),
        }
    }
    fn range(&self, field: &'static str, r: [f64; 2], lo: f64, hi: f64, open: bool) -> Result<[f64; 2]> {
        let ok_end = |v: f64| v.is_finite() && if open { v > lo && v < hi } else { v >= lo && v <= hi };
        let shown = format!("[{}, {}]", r[0], r[1]);
        let bounds = if open { format!("({lo}, {hi})") } else { format!("[{lo}, {hi}]") };
        if !(ok_end(r[0]) && ok_end(r[1])) {
            return Err(self.err(field, shown, format!("a range [min, max] inside {bounds} degrees")));
        }
        if !(r[0] < r[1]) {
            return Err(self.err(field, shown, "a non-empty range: min < max"));
        }
        Ok([r[0].to_radians(), r[1].to_radians()])
    }
    fn angle(&self, field: &'static str, v: f64, lo: f64, hi: f64) -> Result<f64> {
        if v.is_finite() && v > lo && v < hi {
            Ok(v.to_radians())
        } else {
            Err(self.err(field, v, format!("in ({lo}, {hi}) degrees")))
        }
    }
}

impl ViewConfig {
    /// Validates the entry: kind, frame, size, and the fields of its kind (and only those).
    pub fn build(&self) -> Result<View> {
        let ck = Checker { view: &self.name };
        if self.name.trim().is_empty() {
            return Err(ck.err("name", format!("{:?}", self.name), "a non-empty name"));
        }
        let frame = match self.frame.as_deref() {
            None | Some("mirror") => ViewFrame::Mirror,
            Some("vehicle") => ViewFrame::Vehicle,
            Some(other) => return Err(ck.err("frame", format!("{other:?}"), "\"mirror\" or \"vehicle\"")),
        };
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_VIEW_PX {
                return Err(ck.err(field, v, format!("an integer in [1, {MAX_VIEW_PX}]")));
            }
        }
        let kind = self.kind.as_str();
        let panorama_fields_absent = |ck: &Checker| -> Result<()> {
            ck.absent("lon_deg", &self.lon_deg, kind)?;
            ck.absent("lat_deg", &self.lat_deg, kind)?;
            ck.absent("lon0_deg", &self.lon0_deg, kind)
        };
        let perspective_fields_absent = |ck: &Checker| -> Result<()> {
            ck.absent("yaw_deg", &self.yaw_deg, kind)?;
            ck.absent("pitch_deg", &self.pitch_deg, kind)?;
            ck.absent("roll_deg", &self.roll_deg, kind)?;
            ck.absent("hfov_deg", &self.hfov_deg, kind)
        };
        let ground_fields_absent = |ck: &Checker| -> Result<()> {
            ck.absent("center_m", &self.center_m, kind)?;
            ck.absent("m_per_px", &self.m_per_px, kind)?;
            ck.absent("heading_deg", &self.heading_deg, kind)?;
            ck.absent("height_m", &self.height_m, kind)
        };
        let projection = match kind {
            "mercator" | "equirectangular" | "cylindrical" => {
                perspective_fields_absent(&ck)?;
                ground_fields_absent(&ck)?;
                let lon =
                    ck.range("lon_deg", ck.need("lon_deg", self.lon_deg, kind)?, -360.0, 360.0, false)?;
                if lon[1] - lon[0] > std::f64::consts::TAU + 1e-12 {
                    return Err(ck.err(
                        "lon_deg",
                        format!("{:?}", self.lon_deg),
                        "a span of at most 360 degrees",
                    ));
                }
                let lat_raw = ck.need("lat_deg", self.lat_deg, kind)?;
                let lat = if kind == "equirectangular" {
                    ck.range("lat_deg", lat_raw, -90.0, 90.0, false)?
                } else {
                    // Mercator's y and tan(lat) diverge at the poles: open interval.
                    ck.range("lat_deg", lat_raw, -90.0, 90.0, true)?
                };
                match kind {
                    "mercator" => {
                        let lon0 = match self.lon0_deg {
                            None => 0.5 * (lon[0] + lon[1]),
                            Some(v)
                                if v.is_finite() && v.to_radians() >= lon[0] && v.to_radians() <= lon[1] =>
                            {
                                v.to_radians()
                            }
                            Some(v) => return Err(ck.err("lon0_deg", v, "inside lon_deg")),
                        };
                        Projection::Mercator { lon, lat, lon0 }
                    }
                    "equirectangular" => {
                        ck.absent("lon0_deg", &self.lon0_deg, kind)?;
                        Projection::Equirectangular { lon, lat }
                    }
                    _ => {
                        ck.absent("lon0_deg", &self.lon0_deg, kind)?;
                        Projection::Cylindrical { lon, lat }
                    }
                }
            }
            "perspective" => {
                panorama_fields_absent(&ck)?;
                ground_fields_absent(&ck)?;
                Projection::Perspective {
                    yaw: ck.angle("yaw_deg", self.yaw_deg.unwrap_or(0.0), -360.0, 360.0)?,
                    pitch: ck.angle("pitch_deg", self.pitch_deg.unwrap_or(0.0), -90.0, 90.0)?,
                    roll: ck.angle("roll_deg", self.roll_deg.unwrap_or(0.0), -360.0, 360.0)?,
                    hfov: ck.angle("hfov_deg", ck.need("hfov_deg", self.hfov_deg, kind)?, 0.0, 180.0)?,
                }
            }
            "ground" => {
                panorama_fields_absent(&ck)?;
                perspective_fields_absent(&ck)?;
                let center_m = ck.need("center_m", self.center_m, kind)?;
                if !center_m.iter().all(|v| v.is_finite()) {
                    return Err(ck.err("center_m", format!("{center_m:?}"), "finite"));
                }
                let m_per_px = ck.need("m_per_px", self.m_per_px, kind)?;
                if !(m_per_px.is_finite() && m_per_px > 0.0 && m_per_px <= 1.0) {
                    return Err(ck.err("m_per_px", m_per_px, "in (0, 1] metres per pixel"));
                }
                let heading = ck.angle("heading_deg", self.heading_deg.unwrap_or(0.0), -360.0, 360.0)?;
                let height_m =
                    match (frame, self.height_m) {
                        (ViewFrame::Mirror, None) => return Err(ck.err(
                            "height_m",
                            "(missing)",
                            "given for a ground view in the mirror frame (focus height above the ground, m)",
                        )),
                        (ViewFrame::Mirror, Some(h)) if !(h.is_finite() && h > 0.0) => {
                            return Err(ck.err("height_m", h, "finite and > 0 metres"))
                        }
                        (ViewFrame::Vehicle, Some(_)) => return Err(ck.err(
                            "height_m",
                            "(set)",
                            "absent in the vehicle frame: the ground is z = 0 and the mount gives the height",
                        )),
                        (_, h) => h,
                    };
                Projection::Ground { center_m, m_per_px, heading, height_m }
            }
            other => return Err(ck.err("kind", format!("{other:?}"), format!("one of {KINDS}"))),
        };
        Ok(View {
            name: self.name.clone(),
            frame,
            width: self.width,
            height: self.height,
            mirror_image: self.mirror_image.unwrap_or(true),
            projection,
        })
    }
}

/// Validates a list of views: each one, and unique names.
pub fn build_views(configs: &[ViewConfig]) -> Result<Vec<View>> {
    let mut views: Vec<View> = Vec::with_capacity(configs.len());
    for (k, c) in configs.iter().enumerate() {
        let v = c.build().map_err(|e| match e {
            Error::BadViewField { view, field, value, allowed, .. } => {
                Error::BadViewField { view, index: Some(k), field, value, allowed }
            }
            e => e,
        })?;
        if views.iter().any(|w| w.name == v.name) {
            return Err(Error::DuplicateView { name: v.name, index: k });
        }
        views.push(v);
    }
    Ok(views)
}

/// A view prepared for evaluation: per-column and per-row tables, and the rotation from the
/// view's (forward, left, up) basis to the mirror frame. Built once per map.
#[derive(Clone, Debug)]
pub struct Prepared {
    width: u32,
    /// mirror ← (forward, left, up).
    mirror_from_view: Rot3,
    /// Mirror-frame origin of the ground plane's frame (mm), for ground views.
    origin_mm: Vec3,
    kind: PreparedKind,
}

#[derive(Clone, Debug)]
enum PreparedKind {
    /// `(sin az, cos az)` per column and `(sin lat, cos lat)` per row: caches of the axes'
    /// functions, which also serve indices past the edge (a subsampled map's last nodes).
    Panorama { cols: Vec<(f64, f64)>, rows: Vec<(f64, f64)>, axes: PanoramaAxes },
    /// Boresight and the image's right/up steps per pixel.
    Perspective { f: Vec3, r: Vec3, u: Vec3, half_w: f64, half_h: f64 },
    /// Ground point of pixel (0, 0)'s centre and the steps per column and row (metres, view frame).
    Ground { p00: Vec3, step_col: Vec3, step_row: Vec3, z_m: f64 },
}

/// A panorama's column → azimuth and row → latitude functions.
#[derive(Clone, Copy, Debug)]
struct PanoramaAxes {
    projection: Projection,
    width: u32,
    height: u32,
    mirror_image: bool,
}

impl PanoramaAxes {
    fn col_angle(&self, i: u32) -> f64 {
        let lon = match self.projection {
            Projection::Mercator { lon, .. }
            | Projection::Equirectangular { lon, .. }
            | Projection::Cylindrical { lon, .. } => lon,
            _ => [0.0, 0.0],
        };
        // Mirrored: column i ↦ W − 1 − i (signed, so indices past the edge keep going).
        let i = if self.mirror_image { f64::from(i) } else { f64::from(self.width) - 1.0 - f64::from(i) };
        lon[0] + (i + 0.5) * (lon[1] - lon[0]) / f64::from(self.width)
    }

    /// The (continuous) column and row of azimuth `az` and latitude `lat`: the inverses of
    /// [`Self::col_angle`] and [`Self::row_angle`].
    fn pixel_of(&self, az: f64, lat: f64) -> Option<[f64; 2]> {
        let (lon, coord, range) = match self.projection {
            Projection::Mercator { lon, lat: l, .. } => {
                (lon, mercator_y(lat), [mercator_y(l[0]), mercator_y(l[1])])
            }
            Projection::Cylindrical { lon, lat: l } => (lon, lat.tan(), [l[0].tan(), l[1].tan()]),
            Projection::Equirectangular { lon, lat: l } => (lon, lat, l),
            _ => return None,
        };
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        let ii = (az - lon[0]) * w / (lon[1] - lon[0]) - 0.5;
        let i = if self.mirror_image { ii } else { w - 1.0 - ii };
        let j = (range[1] - coord) * h / (range[1] - range[0]) - 0.5;
        (i.is_finite() && j.is_finite()).then_some([i, j])
    }

    fn row_angle(&self, j: u32) -> f64 {
        let h = self.height;
        match self.projection {
            Projection::Mercator { lat, .. } => {
                mercator_lat(row_coord([mercator_y(lat[0]), mercator_y(lat[1])], h, j))
            }
            Projection::Cylindrical { lat, .. } => row_coord([lat[0].tan(), lat[1].tan()], h, j).atan(),
            Projection::Equirectangular { lat, .. } => row_coord(lat, h, j),
            _ => 0.0,
        }
    }
}

/// Rows of a range `[min, max]` on `n` pixels, top (max) first: `max − (j + 0.5)(max − min)/n`.
fn row_coord(r: [f64; 2], n: u32, j: u32) -> f64 {
    r[1] - (f64::from(j) + 0.5) * (r[1] - r[0]) / f64::from(n)
}

impl View {
    /// Prepares the view for per-pixel evaluation. `mount` is required for vehicle-frame views
    /// (the config always has one: the default mount when `[mount]` is absent).
    pub fn prepare(&self, mount: &Mount) -> Prepared {
        // (forward, left, up) → frame axes.
        let mirror_from_view = match self.frame {
            // forward = −y, left = +x, up = +z.
            ViewFrame::Mirror => Rot3 { m: [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]] },
            ViewFrame::Vehicle => mount.mirror_from_vehicle,
        };
        let (w, h) = (self.width, self.height);
        let mut origin_mm = Vec3::ZERO;
        let kind = match self.projection {
            Projection::Mercator { .. }
            | Projection::Equirectangular { .. }
            | Projection::Cylindrical { .. } => {
                let axes = PanoramaAxes {
                    projection: self.projection,
                    width: w,
                    height: h,
                    mirror_image: self.mirror_image,
                };
                let cols = (0..w).map(|i| axes.col_angle(i).sin_cos()).collect();
                let rows = (0..h).map(|j| axes.row_angle(j).sin_cos()).collect();
                PreparedKind::Panorama { cols, rows, axes }
            }
            Projection::Perspective { yaw, pitch, roll, hfov } => {
                let (sy, cy) = yaw.sin_cos();
                let (sp, cp) = pitch.sin_cos();
                let f = Vec3::new(cp * cy, cp * sy, sp);
                // Screen right = direction of increasing azimuth (mirror image) or decreasing.
                let sign = if self.mirror_image { 1.0 } else { -1.0 };
                let r0 = Vec3::new(-sy, cy, 0.0) * sign;
                let u0 = if self.mirror_image { f.cross(r0) } else { r0.cross(f) };
                let (sr, cr) = roll.sin_cos();
                let r = r0 * cr + u0 * sr;
                let u = u0 * cr - r0 * sr;
                let fpx = 0.5 * f64::from(w) / (0.5 * hfov).tan();
                PreparedKind::Perspective {
                    f: f * fpx,
                    r,
                    u,
                    half_w: 0.5 * f64::from(w),
                    half_h: 0.5 * f64::from(h),
                }
            }
            Projection::Ground { center_m, m_per_px, heading, height_m } => {
                let (sh, ch) = heading.sin_cos();
                let up = Vec3::new(ch, sh, 0.0);
                // Screen right counterclockwise (seen from above) of up for the mirror image.
                let right = if self.mirror_image { Vec3::new(-sh, ch, 0.0) } else { Vec3::new(sh, -ch, 0.0) };
                let c = Vec3::new(center_m[0], center_m[1], 0.0);
                let step_col = right * m_per_px;
                let step_row = up * (-m_per_px);
                let p00 = c - step_col * (0.5 * f64::from(w) - 0.5) - step_row * (0.5 * f64::from(h) - 0.5);
                let z_m = match (self.frame, height_m) {
                    (ViewFrame::Mirror, Some(hm)) => -hm,
                    _ => 0.0,
                };
                if self.frame == ViewFrame::Vehicle {
                    // Vehicle-frame ground points are taken relative to the mirror's position.
                    origin_mm = mount.position_m * 1000.0;
                }
                PreparedKind::Ground { p00, step_col, step_row, z_m }
            }
        };
        Prepared { width: w, mirror_from_view, origin_mm, kind }
    }
}

impl Prepared {
    /// Output width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// The inverse of [`Self::target`]: the output pixel `[i, j]` (centres at integers, not
    /// clipped to the image) that looks at the mirror-frame point `p_mm` — seen from `focus_mm`
    /// (the mirror's focus F) for the direction views, straight down onto the view's plane for
    /// ground views. `None` behind a perspective view's camera or for a degenerate direction.
    ///
    /// Perspective: `s = |f|² / (d·f)`, `x = s·(d·r)`, `y = s·(d·u)` in the view's basis,
    /// `i = x + W/2 − ½`, `j = H/2 − y − ½`. Panoramas: azimuth `atan2(d_left, d_fwd)` and
    /// latitude `atan2(d_up, hypot)` through the column and row functions inverted. Ground: the
    /// 2 × 2 system `p00 + i·step_col + j·step_row = p` on the plane's two axes.
    pub fn pixel_of(&self, p_mm: Vec3, focus_mm: Vec3) -> Option<[f64; 2]> {
        let view_from_mirror = self.mirror_from_view.transpose();
        match &self.kind {
            PreparedKind::Perspective { f, r, u, half_w, half_h } => {
                let d = view_from_mirror.apply(p_mm - focus_mm);
                let df = d.dot(*f);
                if !(df > 0.0) {
                    return None;
                }
                let s = f.dot(*f) / df;
                Some([s * d.dot(*r) + half_w - 0.5, half_h - s * d.dot(*u) - 0.5])
            }
            PreparedKind::Panorama { axes, .. } => {
                let d = view_from_mirror.apply(p_mm - focus_mm);
                let rho = d.x.hypot(d.y);
                if !(rho > 0.0 || d.z != 0.0) {
                    return None;
                }
                let (az, lat) = (d.y.atan2(d.x), d.z.atan2(rho));
                axes.pixel_of(az, lat)
            }
            PreparedKind::Ground { p00, step_col, step_row, .. } => {
                // Undo `mirror_from_view · (in_view − origin)`: in_view = Mᵀ·p + origin (mm).
                let in_view = view_from_mirror.apply(p_mm) + self.origin_mm;
                let (px, py) = (in_view.x / 1000.0 - p00.x, in_view.y / 1000.0 - p00.y);
                let det = step_col.x * step_row.y - step_col.y * step_row.x;
                if det == 0.0 {
                    return None;
                }
                Some([(px * step_row.y - py * step_row.x) / det, (step_col.x * py - step_col.y * px) / det])
            }
        }
    }

    /// What output pixel `(i, j)` looks at, in the mirror frame.
    #[inline]
    pub fn target(&self, i: u32, j: u32) -> Target {
        match &self.kind {
            PreparedKind::Panorama { cols, rows, axes } => {
                let (sa, ca) = cols.get(i as usize).copied().unwrap_or_else(|| axes.col_angle(i).sin_cos());
                let (sl, cl) = rows.get(j as usize).copied().unwrap_or_else(|| axes.row_angle(j).sin_cos());
                Target::Direction(self.mirror_from_view.apply(Vec3::new(cl * ca, cl * sa, sl)))
            }
            PreparedKind::Perspective { f, r, u, half_w, half_h } => {
                let x = f64::from(i) + 0.5 - half_w;
                let y = half_h - f64::from(j) - 0.5;
                Target::Direction(self.mirror_from_view.apply(*f + *r * x + *u * y))
            }
            PreparedKind::Ground { p00, step_col, step_row, z_m } => {
                let p = *p00 + *step_col * f64::from(i) + *step_row * f64::from(j);
                let in_view = Vec3::new(p.x, p.y, *z_m) * 1000.0;
                // Vehicle: p_mirror = R^T (p_vehicle − t); mirror: the basis change only.
                Target::Point(self.mirror_from_view.apply(in_view - self.origin_mm))
            }
        }
    }
}

/// Mercator's vertical coordinate for unit `k`, `ln tan(π/4 + lat/2)`, evaluated as
/// `asinh(tan lat)` — the same function as docs/DESIGN.md's `atanh(sin lat)`, but well conditioned up to
/// the poles: `sin lat` rounds to 1 within ~1e-8 rad of a pole, where `atanh` then amplifies its
/// last-bit error without bound, while `tan lat` keeps full relative precision there.
pub fn mercator_y(lat: f64) -> f64 {
    lat.tan().asinh()
}

/// Inverse of [`mercator_y`]: `lat = atan(sinh y)`.
pub fn mercator_lat(y: f64) -> f64 {
    y.sinh().atan()
}
