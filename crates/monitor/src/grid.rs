//! The ground grid of one side: cells on the road (`z = 0`, vehicle frame) covering the side's
//! blind-spot and closing zones, each cell's sample points mapped to camera pixels once through
//! the unit's exact forward model (`Rig::solve_target`: the calibrated, posed, distorted unit),
//! then sampled from every frame (bilinear, luma).

use mirrorview_optics::{Target, Vec3, Warm};
use mirrorview_restore::Restorer;

use crate::frame::{Format, FrameRef};
use crate::zones::{Side, Zones};

/// Cell side along x and y (m). 0.1 m resolves a lane line (0.15 m) and keeps the grid of a
/// side (35 m × 2.5 m) at 8750 cells.
pub const CELL_M: f64 = 0.1;
/// Sample points per cell along each axis (2 × 2): a cell is the mean of four bilinear
/// samples, which keeps the road's 5 cm aggregate from aliasing into frame-to-frame residual.
pub const SUB: usize = 2;
/// How far the grid reaches ahead of the blind-spot zone (m): the road that slides back into
/// the zone between two compared frames comes from there (2.5 m is 0.1 s at 25 m/s).
pub const AHEAD_M: f64 = 2.5;

/// One side's grid.
#[derive(Clone, Debug)]
pub struct Grid {
    /// The side.
    pub side: Side,
    /// x of the first column's lower edge (m).
    pub x0_m: f64,
    /// y of the first row's lower edge (m).
    pub y0_m: f64,
    /// Columns (along x).
    pub nx: usize,
    /// Rows (along y).
    pub ny: usize,
    /// Per cell, `SUB²` camera pixels `[u, v]` (row-major cells: `j * nx + i`).
    samples: Vec<[f32; 2]>,
    /// The same as bilinear taps, split once as [`FrameRef::luma_bilinear`] splits them: the
    /// top-left pixel and the fractions (what every frame's sampling needs).
    taps: Vec<Tap>,
    /// Whether every sample of a cell lands on the sensor through the mirror.
    pub valid: Vec<bool>,
    /// Cells whose centre lies in the blind-spot zone.
    pub in_blind: Vec<bool>,
    /// Cells whose centre lies in the closing zone.
    pub in_closing: Vec<bool>,
    /// Per cell, how far (cells, ≥ 1) a road edge may appear misregistered between two frames:
    /// one camera pixel's footprint along x, where a pixel covers more than a cell (far away),
    /// else one cell.
    pub tolerance_cells: Vec<u8>,
}

/// Largest misregistration tolerance (cells).
pub const MAX_TOLERANCE_CELLS: u8 = 8;

/// A bilinear tap: pixels `(x, y)`, `(x + 1, y)`, `(x, y + 1)`, `(x + 1, y + 1)` weighted by
/// `fx`, `fy`.
#[derive(Clone, Copy, Debug, Default)]
struct Tap {
    x: u32,
    y: u32,
    fx: f32,
    fy: f32,
}

impl Grid {
    /// Maps the grid of `side` through the unit `unit` (rig and mount).
    pub fn new(unit: &Restorer, zones: &Zones, side: Side) -> Grid {
        let z = zones.side(side);
        let x0_m = z.closing.x_m[0];
        let x1_m = z.blind.x_m[1] + AHEAD_M;
        let (y0_m, y1_m) = (z.blind.y_m[0], z.blind.y_m[1]);
        let nx = ((x1_m - x0_m) / CELL_M).round().max(1.0) as usize;
        let ny = ((y1_m - y0_m) / CELL_M).round().max(1.0) as usize;
        let cam = unit.rig.camera();
        let (w, h) = (f64::from(cam.width()), f64::from(cam.height()));
        let mount = &unit.mount;
        let mut samples = vec![[0f32; 2]; nx * ny * SUB * SUB];
        let mut valid = vec![true; nx * ny];
        for j in 0..ny {
            for sj in 0..SUB {
                let mut warm = Warm::default();
                for i in 0..nx {
                    for si in 0..SUB {
                        let x = x0_m + (i as f64 + (si as f64 + 0.5) / SUB as f64) * CELL_M;
                        let y = y0_m + (j as f64 + (sj as f64 + 0.5) / SUB as f64) * CELL_M;
                        let p = Vec3::new(x, y, 0.0) - mount.position_m;
                        let p_mirror_mm = mount.mirror_from_vehicle.apply(p) * 1e3;
                        let px = unit.rig.solve_target(Target::Point(p_mirror_mm), &mut warm).pixel();
                        let cell = j * nx + i;
                        let k = cell * SUB * SUB + sj * SUB + si;
                        match px {
                            // Bilinear needs the pixel and its right/lower neighbours.
                            Some([u, v]) if u >= 0.0 && v >= 0.0 && u < w - 1.0 && v < h - 1.0 => {
                                samples[k] = [u as f32, v as f32];
                            }
                            _ => valid[cell] = false,
                        }
                    }
                }
            }
        }
        let centre =
            |c: usize| (x0_m + ((c % nx) as f64 + 0.5) * CELL_M, y0_m + ((c / nx) as f64 + 0.5) * CELL_M);
        // Footprint of a pixel along x: the two sub-samples along x of a cell are CELL_M / SUB
        // apart on the ground; their distance in pixels gives metres per pixel.
        let tolerance_cells = (0..nx * ny)
            .map(|c| {
                if !valid[c] {
                    return 1;
                }
                let s = &samples[c * SUB * SUB..c * SUB * SUB + 2];
                let d_px = f64::from((s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1]));
                let m_per_px = if d_px > 0.0 { CELL_M / SUB as f64 / d_px } else { f64::INFINITY };
                (m_per_px / CELL_M).ceil().clamp(1.0, f64::from(MAX_TOLERANCE_CELLS)) as u8
            })
            .collect();
        let in_blind = (0..nx * ny)
            .map(|c| {
                let (x, y) = centre(c);
                z.blind.contains(x, y)
            })
            .collect();
        let in_closing = (0..nx * ny)
            .map(|c| {
                let (x, y) = centre(c);
                z.closing.contains(x, y)
            })
            .collect();
        // Split exactly as `FrameRef::luma_bilinear` does (the same f32 operations), so sampling
        // through the taps gives its values bit for bit.
        let (wi, hi) = (cam.width() as usize, cam.height() as usize);
        let taps = samples
            .iter()
            .map(|&[u, v]| {
                let (x, y) = (u.floor().max(0.0) as usize, v.floor().max(0.0) as usize);
                let (x, y) = (x.min(wi - 2), y.min(hi - 2));
                Tap { x: x as u32, y: y as u32, fx: u - x as f32, fy: v - y as f32 }
            })
            .collect();
        Grid { side, x0_m, y0_m, nx, ny, samples, taps, valid, in_blind, in_closing, tolerance_cells }
    }

    /// The camera pixels `[u, v]` a cell is the mean of (`SUB²` of them; meaningless for an
    /// invalid cell).
    pub fn samples(&self, cell: usize) -> &[[f32; 2]] {
        &self.samples[cell * SUB * SUB..(cell + 1) * SUB * SUB]
    }

    /// Centre x of column `i` (m).
    pub fn x_m(&self, i: usize) -> f64 {
        self.x0_m + (i as f64 + 0.5) * CELL_M
    }

    /// Centre y of row `j` (m).
    pub fn y_m(&self, j: usize) -> f64 {
        self.y0_m + (j as f64 + 0.5) * CELL_M
    }

    /// Fraction of the blind-spot zone's cells the unit sees, in [0, 1].
    pub fn blind_coverage(&self) -> f64 {
        coverage(&self.valid, &self.in_blind)
    }

    /// Fraction of the closing zone's cells the unit sees, in [0, 1].
    pub fn closing_coverage(&self) -> f64 {
        coverage(&self.valid, &self.in_closing)
    }

    /// Samples `frame` into `out` (luma, one value per cell; invalid cells 0). The frame must
    /// have the camera's size (the caller checks).
    ///
    /// The same values as averaging [`FrameRef::luma_bilinear`] at [`Self::samples`] (tested),
    /// through the precomputed taps and a loop per pixel format.
    pub fn sample(&self, frame: &FrameRef<'_>, out: &mut Vec<f32>) {
        out.clear();
        out.resize(self.nx * self.ny, 0.0);
        let (d, stride) = (frame.data(), frame.stride());
        match frame.format() {
            Format::Rgb8 => self.sample_with(out, |x, y| {
                let i = y * stride + 3 * x;
                0.299 * f32::from(d[i]) + 0.587 * f32::from(d[i + 1]) + 0.114 * f32::from(d[i + 2])
            }),
            Format::Yuyv => self.sample_with(out, |x, y| f32::from(d[y * stride + 2 * x])),
            Format::Gray8 => self.sample_with(out, |x, y| f32::from(d[y * stride + x])),
        }
    }

    #[inline(always)]
    fn sample_with(&self, out: &mut [f32], luma: impl Fn(usize, usize) -> f32) {
        let n = (SUB * SUB) as f32;
        for (c, o) in out.iter_mut().enumerate() {
            if !self.valid[c] {
                continue;
            }
            let mut sum = -0.0f32; // what `Iterator::sum` starts from
            for t in &self.taps[c * SUB * SUB..(c + 1) * SUB * SUB] {
                let (x, y) = (t.x as usize, t.y as usize);
                let top = luma(x, y) * (1.0 - t.fx) + luma(x + 1, y) * t.fx;
                let bottom = luma(x, y + 1) * (1.0 - t.fx) + luma(x + 1, y + 1) * t.fx;
                sum += top * (1.0 - t.fy) + bottom * t.fy;
            }
            *o = sum / n;
        }
    }
}

fn coverage(valid: &[bool], zone: &[bool]) -> f64 {
    let total = zone.iter().filter(|&&z| z).count();
    if total == 0 {
        return 0.0;
    }
    let seen = valid.iter().zip(zone).filter(|(&v, &z)| v && z).count();
    seen as f64 / total as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::zones::{EgoConfig, ZonesConfig};
    use mirrorview_optics::PoseConfig;
    use mirrorview_restore::{Config, MountConfig};

    /// The left unit of the monitor scenes, nominal or as a real unit: posed 1.5° / 0.8 mm and
    /// distorted (k1 = −0.08, k2 = 0.01, p1 = 2e-4).
    fn unit(real: bool) -> Restorer {
        let mut c = Config::paper_table1();
        c.mount =
            Some(MountConfig { position_m: [2.0, 1.0, 1.0], yaw_deg: 180.0, pitch_deg: 0.0, roll_deg: 0.0 });
        if real {
            c.mirror.pose =
                Some(PoseConfig { rotation_deg: [1.5, -0.7, 0.9], decenter_mm: [0.8, -0.5, 0.3] });
            (c.camera.k1, c.camera.k2, c.camera.p1) = (-0.08, 0.01, 2e-4);
        }
        c.build().unwrap()
    }

    /// Each sample pixel, traced *backward* through the unit (`Rig::trace_pixel`: undistort,
    /// the posed mirror's reflection — not the forward solver that built the grid) and through
    /// the mount, points at the ground point it stands for: the angle between the world ray
    /// and the direction to the point is within 2e-5 rad (the forward solver stops at
    /// FORWARD_TOL_PX; the samples are stored as f32, 6e-5 px at u ≈ 640).
    #[test]
    fn every_sample_sees_its_ground_point_through_the_backward_model() {
        let zones = ZonesConfig::default().build(&EgoConfig::default()).unwrap();
        for real in [false, true] {
            let u = unit(real);
            let g = Grid::new(&u, &zones, Side::Left);
            let (mut worst, mut checked) = (0f64, 0usize);
            for c in (0..g.nx * g.ny).filter(|&c| g.valid[c]) {
                for (k, &[pu, pv]) in g.samples(c).iter().enumerate() {
                    assert!(pu.is_finite() && pv.is_finite());
                    let (si, sj) = (k % SUB, k / SUB);
                    let x = g.x0_m + ((c % g.nx) as f64 + (si as f64 + 0.5) / SUB as f64) * CELL_M;
                    let y = g.y0_m + ((c / g.nx) as f64 + (sj as f64 + 0.5) / SUB as f64) * CELL_M;
                    let t = u.rig.trace_pixel(f64::from(pu), f64::from(pv)).expect("a valid sample traces");
                    let origin =
                        u.mount.vehicle_from_mirror.apply(t.world_origin_mm * 1e-3) + u.mount.position_m;
                    let dir = u.mount.vehicle_from_mirror.apply(t.world_dir);
                    let to = (Vec3::new(x, y, 0.0) - origin).normalized().unwrap();
                    worst = worst.max(dir.normalized().unwrap().cross(to).length());
                    checked += 1;
                }
            }
            assert!(checked > 20_000, "{checked} samples");
            assert!(worst < 2e-5, "real = {real}: worst angle {worst} rad");
        }
    }

    /// Sampling through the precomputed taps gives exactly the mean of `luma_bilinear` at the
    /// cell's samples (the reference, written plainly), for every format and a padded stride.
    #[test]
    fn sampling_through_taps_equals_the_plain_bilinear_mean_bit_for_bit() {
        let zones = ZonesConfig::default().build(&EgoConfig::default()).unwrap();
        let g = Grid::new(&unit(true), &zones, Side::Left);
        let (w, h, pad) = (640usize, 480usize, 12usize);
        let mut seed = 0x2545_f491_4f6c_dd1du64;
        let mut byte = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 24) as u8
        };
        for (format, bpp) in [(Format::Rgb8, 3), (Format::Yuyv, 2), (Format::Gray8, 1)] {
            let stride = w * bpp + pad;
            let data: Vec<u8> = (0..stride * h).map(|_| byte()).collect();
            let f = FrameRef::with_stride(format, w as u32, h as u32, stride, &data).unwrap();
            let mut out = Vec::new();
            g.sample(&f, &mut out);
            let mut checked = 0;
            for (c, &got) in out.iter().enumerate() {
                if !g.valid[c] {
                    assert_eq!(got, 0.0);
                    continue;
                }
                let want = g.samples(c).iter().map(|&[u, v]| f.luma_bilinear(u, v)).sum::<f32>()
                    / (SUB * SUB) as f32;
                assert_eq!(got.to_bits(), want.to_bits(), "{format:?} cell {c}");
                checked += 1;
            }
            assert!(checked > 5000, "{checked}");
        }
    }

    /// The left unit sees its whole blind-spot zone and none of the right side's; far away, a
    /// pixel covers several cells.
    #[test]
    fn coverage_and_tolerance() {
        let zones = ZonesConfig::default().build(&EgoConfig::default()).unwrap();
        let u = unit(true);
        let left = Grid::new(&u, &zones, Side::Left);
        assert!(left.blind_coverage() > 0.99, "{}", left.blind_coverage());
        assert!(left.closing_coverage() > 0.9, "{}", left.closing_coverage());
        assert_eq!(Grid::new(&u, &zones, Side::Right).blind_coverage(), 0.0);
        let far = left.tolerance_cells[0];
        let near = left.tolerance_cells[(left.ny / 2) * left.nx + left.nx - 30];
        assert!(far > 1 && near == 1, "far {far}, near {near}");
    }

    /// Up to the image circle's edge (cells whose samples leave it are invalid), a frame of
    /// constant luma reads back exactly.
    #[test]
    fn sampling_a_flat_frame_is_exact_up_to_the_rim_and_the_road_is_all_bowl() {
        let zones = ZonesConfig::default().build(&EgoConfig::default()).unwrap();
        let u = unit(true);
        let g = Grid::new(&u, &zones, Side::Left);
        let data = vec![77u8; 640 * 480];
        let f = FrameRef::new(crate::frame::Format::Gray8, 640, 480, &data).unwrap();
        let mut out = Vec::new();
        g.sample(&f, &mut out);
        for (c, v) in out.iter().enumerate() {
            if g.valid[c] {
                assert!((v - 77.0).abs() < 1e-4, "cell {c}: {v}");
            } else {
                assert_eq!(*v, 0.0);
            }
        }
        // The road is below the focus' horizon: every sample reflects off the bowl, so the seam
        // (elevation 0, the horizon) never crosses the grid — a vehicle's body above the
        // camera's height does, and the ground mapping never sees it (it has no ground point).
        for c in (0..g.nx * g.ny).filter(|&c| g.valid[c]) {
            for p in g.samples(c) {
                let t = u.rig.trace_pixel(f64::from(p[0]), f64::from(p[1])).unwrap();
                assert_eq!(t.section, mirrorview_optics::Section::Bowl, "cell {c}");
            }
        }
    }
}
