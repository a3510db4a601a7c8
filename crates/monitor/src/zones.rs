//! The zones a blind-spot monitor watches, per side, in the vehicle frame (ISO 8855: x forward,
//! y left, z up, metres, ground at z = 0).
//!
//! Defaults follow ISO 17387 (lane change decision aid systems) as production systems cite it:
//! - **blind-spot zone**: laterally from 0.5 m to 3.0 m beyond the ego's side, longitudinally from
//!   the driver's eye point back to 3.0 m behind the rear bumper;
//! - **closing-vehicle zone**: the same lateral band behind the blind-spot zone, up to 30 m behind
//!   the rear bumper; a vehicle there counts when its time-to-contact is at most 3.5 s.
//!
//! Time-to-contact (TTC) is the time until a vehicle's front reaches the ego's rear bumper line
//! at its current closing speed: `ttc_s = (rear_bumper_x_m − front_x_m) / vx_mps` for
//! `vx_mps > 0` (faster than the ego), none otherwise; 0 once the front is past the line.

use crate::error::{bad, Result};

/// `[monitor.ego]`: the ego vehicle's outline in its own frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EgoConfig {
    /// Body width without mirrors (m), (0, 4]; its sides are at `y = ±width_m / 2`.
    pub width_m: f64,
    /// x of the rear bumper (m).
    pub rear_bumper_x_m: f64,
    /// x of the driver's eye point (m), ahead of the rear bumper.
    pub eye_point_x_m: f64,
}

impl Default for EgoConfig {
    /// A 1.8 m wide car whose vehicle-frame origin is 1 m ahead of its rear bumper, the driver's
    /// eye 2.5 m ahead of the bumper (the deploy/ scenes mount the left unit at x = 2.0 m).
    fn default() -> Self {
        EgoConfig { width_m: 1.8, rear_bumper_x_m: -1.0, eye_point_x_m: 1.5 }
    }
}

/// `[monitor.zones]`: the zones' extents relative to the ego (ISO 17387 defaults).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZonesConfig {
    /// Lateral band beyond the ego's side `[near, far]` (m), `0 ≤ near < far ≤ 10`.
    pub lateral_m: [f64; 2],
    /// How far the blind-spot zone reaches behind the rear bumper (m), [0, 20].
    pub behind_bumper_m: f64,
    /// How far the closing-vehicle zone reaches behind the rear bumper (m), beyond
    /// `behind_bumper_m`, at most 100.
    pub closing_length_m: f64,
    /// A vehicle in the closing zone counts at a time-to-contact at most this (s), (0, 10].
    pub closing_ttc_s: f64,
}

impl Default for ZonesConfig {
    fn default() -> Self {
        ZonesConfig {
            lateral_m: [0.5, 3.0],
            behind_bumper_m: 3.0,
            closing_length_m: 30.0,
            closing_ttc_s: 3.5,
        }
    }
}

/// One side of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// +y.
    Left,
    /// −y.
    Right,
}

impl Side {
    /// Both sides, left first.
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// `"left"` / `"right"`.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// +1 on the left, −1 on the right: `y = sign · distance out`.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

/// An axis-aligned rectangle on the ground (vehicle frame, m): `x ∈ [x_m[0], x_m[1]]`,
/// `y ∈ [y_m[0], y_m[1]]`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Rect {
    /// `[min, max]` along x (m).
    pub x_m: [f64; 2],
    /// `[min, max]` along y (m).
    pub y_m: [f64; 2],
}

impl Rect {
    /// Whether the ground point `(x, y)` lies inside (edges included).
    pub fn contains(&self, x: f64, y: f64) -> bool {
        (self.x_m[0]..=self.x_m[1]).contains(&x) && (self.y_m[0]..=self.y_m[1]).contains(&y)
    }

    /// Whether the convex polygon `corners` (ground, m) overlaps this rectangle with positive
    /// area (separating axes: the rectangle's two and the polygon's edge normals).
    pub fn overlaps(&self, corners: &[[f64; 2]]) -> bool {
        let rect = [
            [self.x_m[0], self.y_m[0]],
            [self.x_m[1], self.y_m[0]],
            [self.x_m[1], self.y_m[1]],
            [self.x_m[0], self.y_m[1]],
        ];
        let separated = |poly_a: &[[f64; 2]], poly_b: &[[f64; 2]]| {
            (0..poly_a.len()).any(|i| {
                let (p, q) = (poly_a[i], poly_a[(i + 1) % poly_a.len()]);
                let n = [q[1] - p[1], p[0] - q[0]];
                let proj = |poly: &[[f64; 2]]| {
                    poly.iter()
                        .map(|c| c[0] * n[0] + c[1] * n[1])
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
                };
                let ((a0, a1), (b0, b1)) = (proj(poly_a), proj(poly_b));
                a1 <= b0 || b1 <= a0
            })
        };
        !corners.is_empty() && !separated(&rect, corners) && !separated(corners, &rect)
    }
}

/// One side's zones.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SideZones {
    /// The blind-spot zone.
    pub blind: Rect,
    /// The closing-vehicle zone behind it.
    pub closing: Rect,
}

/// Validated zones for both sides, and the ego outline they derive from.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Zones {
    /// The ego vehicle.
    pub ego: EgoConfig,
    /// The extents as configured.
    pub config: ZonesConfig,
    /// Left (+y).
    pub left: SideZones,
    /// Right (−y).
    pub right: SideZones,
}

/// A vehicle's footprint and motion in the vehicle frame, as the truth or a tracker states it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Footprint {
    /// Centre on the ground (m).
    pub center_m: [f64; 2],
    /// Length along its own x and width (m).
    pub size_m: [f64; 2],
    /// Heading (rad, about z).
    pub yaw_rad: f64,
    /// Velocity relative to the ego (m/s).
    pub velocity_mps: [f64; 2],
}

impl Footprint {
    /// The four corners on the ground (m), counter-clockwise.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw_rad.sin_cos();
        let (hl, hw) = (self.size_m[0] / 2.0, self.size_m[1] / 2.0);
        [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)].map(|(a, b)| {
            [self.center_m[0] + c * a * hl - s * b * hw, self.center_m[1] + s * a * hl + c * b * hw]
        })
    }

    /// The largest x of the footprint: its front for a vehicle heading along +x.
    pub fn front_x_m(&self) -> f64 {
        self.corners().iter().map(|c| c[0]).fold(f64::NEG_INFINITY, f64::max)
    }
}

/// What the zones say about one footprint on one side.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Occupancy {
    /// The footprint overlaps the blind-spot zone.
    pub in_blind: bool,
    /// It overlaps the closing zone, closes on the ego, and its TTC is within the limit.
    pub closing: bool,
    /// Its time-to-contact (s), when it closes on the ego.
    pub ttc_s: Option<f64>,
}

impl ZonesConfig {
    /// Validates against the ego outline and builds both sides' zones.
    pub fn build(&self, ego: &EgoConfig) -> Result<Zones> {
        if !(ego.width_m.is_finite() && ego.width_m > 0.0 && ego.width_m <= 4.0) {
            return Err(bad("monitor.ego.width_m", ego.width_m, "in (0, 4]"));
        }
        if !ego.rear_bumper_x_m.is_finite() || ego.rear_bumper_x_m.abs() > 50.0 {
            return Err(bad("monitor.ego.rear_bumper_x_m", ego.rear_bumper_x_m, "finite, in [-50, 50]"));
        }
        if !(ego.eye_point_x_m.is_finite()
            && ego.eye_point_x_m > ego.rear_bumper_x_m
            && ego.eye_point_x_m < ego.rear_bumper_x_m + 30.0)
        {
            return Err(bad(
                "monitor.ego.eye_point_x_m",
                ego.eye_point_x_m,
                format!("ahead of rear_bumper_x_m ({}) by less than 30 m", ego.rear_bumper_x_m),
            ));
        }
        let [near, far] = self.lateral_m;
        if !(near.is_finite() && far.is_finite() && near >= 0.0 && near < far && far <= 10.0) {
            return Err(bad(
                "monitor.zones.lateral_m",
                self.lateral_m,
                "[near, far] with 0 <= near < far <= 10",
            ));
        }
        if !(self.behind_bumper_m.is_finite() && (0.0..=20.0).contains(&self.behind_bumper_m)) {
            return Err(bad("monitor.zones.behind_bumper_m", self.behind_bumper_m, "in [0, 20]"));
        }
        if !(self.closing_length_m.is_finite()
            && self.closing_length_m > self.behind_bumper_m
            && self.closing_length_m <= 100.0)
        {
            return Err(bad(
                "monitor.zones.closing_length_m",
                self.closing_length_m,
                format!("greater than behind_bumper_m ({}) and at most 100", self.behind_bumper_m),
            ));
        }
        if !(self.closing_ttc_s.is_finite() && self.closing_ttc_s > 0.0 && self.closing_ttc_s <= 10.0) {
            return Err(bad("monitor.zones.closing_ttc_s", self.closing_ttc_s, "in (0, 10]"));
        }
        let half = ego.width_m / 2.0;
        let rear = ego.rear_bumper_x_m - self.behind_bumper_m;
        let side = |s: Side| {
            let (a, b) = (s.sign() * (half + near), s.sign() * (half + far));
            let y_m = [a.min(b), a.max(b)];
            SideZones {
                blind: Rect { x_m: [rear, ego.eye_point_x_m], y_m },
                closing: Rect { x_m: [ego.rear_bumper_x_m - self.closing_length_m, rear], y_m },
            }
        };
        Ok(Zones { ego: *ego, config: *self, left: side(Side::Left), right: side(Side::Right) })
    }
}

impl Zones {
    /// One side's zones.
    pub fn side(&self, side: Side) -> &SideZones {
        match side {
            Side::Left => &self.left,
            Side::Right => &self.right,
        }
    }

    /// Time-to-contact (s) of a vehicle whose front is at `front_x_m`, closing at `vx_mps`
    /// (relative, + forward): `None` unless `vx_mps > 0`; 0 once the front is past the bumper.
    pub fn ttc_s(&self, front_x_m: f64, vx_mps: f64) -> Option<f64> {
        (vx_mps > 0.0).then(|| ((self.ego.rear_bumper_x_m - front_x_m) / vx_mps).max(0.0))
    }

    /// The truth's occupancy of `side` by a footprint.
    pub fn occupancy(&self, side: Side, fp: &Footprint) -> Occupancy {
        let z = self.side(side);
        let corners = fp.corners();
        let in_blind = z.blind.overlaps(&corners);
        let ttc_s = self.ttc_s(fp.front_x_m(), fp.velocity_mps[0]);
        let closing = z.closing.overlaps(&corners) && ttc_s.is_some_and(|t| t <= self.config.closing_ttc_s);
        Occupancy { in_blind, closing, ttc_s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zones() -> Zones {
        ZonesConfig::default().build(&EgoConfig::default()).unwrap()
    }

    #[test]
    fn defaults_follow_iso_17387() {
        let z = zones();
        // 0.9 m half width + 0.5 .. + 3.0; eye point 1.5 back to bumper −1.0 − 3.0.
        assert_eq!(z.left.blind, Rect { x_m: [-4.0, 1.5], y_m: [1.4, 3.9] });
        assert_eq!(z.right.blind, Rect { x_m: [-4.0, 1.5], y_m: [-3.9, -1.4] });
        assert_eq!(z.left.closing.x_m, [-31.0, -4.0]);
    }

    #[test]
    fn bad_values_name_their_field() {
        let ego = EgoConfig::default();
        let cases = [
            (ZonesConfig { lateral_m: [3.0, 0.5], ..Default::default() }, "lateral_m"),
            (ZonesConfig { lateral_m: [f64::NAN, 0.5], ..Default::default() }, "lateral_m"),
            (ZonesConfig { behind_bumper_m: -1.0, ..Default::default() }, "behind_bumper_m"),
            (ZonesConfig { closing_length_m: 2.0, ..Default::default() }, "closing_length_m"),
            (ZonesConfig { closing_ttc_s: 0.0, ..Default::default() }, "closing_ttc_s"),
        ];
        for (cfg, field) in cases {
            let e = cfg.build(&ego).unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
        let e =
            ZonesConfig::default().build(&EgoConfig { eye_point_x_m: -2.0, ..ego }).unwrap_err().to_string();
        assert!(e.contains("eye_point_x_m"), "{e}");
    }

    #[test]
    fn occupancy_of_boxes() {
        let z = zones();
        let car = |x: f64, y: f64, vx: f64| Footprint {
            center_m: [x, y],
            size_m: [4.5, 1.8],
            yaw_rad: 0.0,
            velocity_mps: [vx, 0.0],
        };
        // Adjacent lane (centre 3.5 m): in the zone when its front passes −4.0.
        assert!(!z.occupancy(Side::Left, &car(-6.3, 3.5, 0.0)).in_blind);
        assert!(z.occupancy(Side::Left, &car(-6.2, 3.5, 0.0)).in_blind);
        assert!(!z.occupancy(Side::Right, &car(-3.0, 3.5, 0.0)).in_blind);
        // Two lanes away (centre 7.0, near side 6.1 > 3.9): never.
        assert!(!z.occupancy(Side::Left, &car(-1.0, 7.0, 0.0)).in_blind);
        // Closing: front at −20.75, 10 m/s faster: TTC 1.975 s ≤ 3.5.
        let o = z.occupancy(Side::Left, &car(-23.0, 3.5, 10.0));
        assert!(o.closing && !o.in_blind);
        assert!((o.ttc_s.unwrap() - 1.975).abs() < 1e-12);
        // Same place, 3 m/s: TTC 6.6 s: not closing.
        assert!(!z.occupancy(Side::Left, &car(-23.0, 3.5, 3.0)).closing);
        // Receding: no TTC.
        assert_eq!(z.occupancy(Side::Left, &car(-23.0, 3.5, -3.0)).ttc_s, None);
        // A rotated footprint touching the zone only with a corner.
        let turned = Footprint { yaw_rad: 0.5, ..car(-6.3, 3.5, 0.0) };
        assert!(z.occupancy(Side::Left, &turned).in_blind);
    }
}
