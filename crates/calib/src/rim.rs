//! The mirror's rim, projected: where a unit whose lens shows no image circle ends its image.
//!
//! The rim is the edge of the mirror's surface, a closed curve in the mirror's frame (mm):
//! the cylinder's two straight sides (`x = ±w/2`, `0 ≤ z ≤ h1`, at `y = y_rim`), its top edge
//! (`z = h1`, `y = b·sqrt(1 + x²/a²)`), and the bowl's edge (`x² + z² = (w/2)²`, `z < 0`, at
//! `y = y_rim`; where the bowl is shallower than `w/2`, its flat bottom `z = −h2` too). The camera
//! sees that edge directly, not in the mirror: a rim point `p` images at the pixel of the camera
//! ray `R·p + d − F'` (the mirror's pose, then the pinhole), through the lens and its distortion.
//! That is a closed form, smooth in every parameter of the unit — unlike the outline's radius
//! found by bisection on the backward trace ([`crate::boundary::model_radius`]), which the tests
//! use as the independent computation.
//!
//! Along a ray from a centre inside the image the projected rim is crossed once; its radius there
//! is found on the curve (sign change of the ray's cross product over a dense sampling of each
//! piece, then bisection on the piece's parameter), so it moves smoothly with the unit. The
//! pieces join smoothly where the sides meet the bowl (same tangent, along z) and with a kink at
//! the top corners (and at a shallow bowl's bottom corners): a ray whose crossing lies within
//! [`CORNER_MARGIN_PX`] of a kink, or whose rim point is not inside the lens cone by
//! [`LENS_MARGIN`], is not a rim ray.

use mirrorview_optics::{Rig, Vec3};

/// A crossing this close to one of the rim's kinks (px) is left out: a difference step of the
/// unit may move the kink across it.
pub const CORNER_MARGIN_PX: f64 = 6.0;
/// A rim point must lie inside the lens cone by this fraction of its tangent (≈ 2 px at the
/// rim's 360 px on the 720p unit), else the lens's field stop, not the rim, may end the image there.
pub const LENS_MARGIN: f64 = 0.006;
/// Samples per piece for the sign-change search.
const SAMPLES: usize = 200;

/// One smooth piece of the rim: a point of the mirror's frame for `t` in `[0, 1]`.
#[derive(Clone, Copy, Debug)]
enum Piece {
    /// `x = x0`, `z` from `z0` to `z1`, `y = y_rim`.
    Side { x: f64, z0: f64, z1: f64 },
    /// The bowl's edge `(−(w/2)·cos ψ, y_rim, −(w/2)·sin ψ)`, `ψ` from `psi0` to `psi1`.
    Arc { psi0: f64, psi1: f64 },
    /// A straight edge at height `z` across `x` from `x0` to `x1`, on the surface through it
    /// (`y = b·sqrt(1 + (x² + zb²)/a²)`; `zb` 0 for the cylinder's top, `z` for the bowl's bottom).
    Across { z: f64, zb: f64, x0: f64, x1: f64 },
}

/// The rim of `rig`'s mirror as its pieces in order around the loop, each with whether it ends
/// in a kink (where it meets the next piece).
fn pieces(rig: &Rig) -> Vec<(Piece, bool)> {
    let m = rig.mirror();
    let (hw, h1, h2) = (0.5 * m.w_mm(), m.h1_mm(), m.h2_mm());
    let mut p = vec![(Piece::Side { x: -hw, z0: h1, z1: 0.0 }, false)];
    if h2 >= hw {
        p.push((Piece::Arc { psi0: 0.0, psi1: std::f64::consts::PI }, false));
    } else {
        let psi = (h2 / hw).asin();
        let xb = hw * psi.cos();
        p.push((Piece::Arc { psi0: 0.0, psi1: psi }, true));
        p.push((Piece::Across { z: -h2, zb: -h2, x0: -xb, x1: xb }, true));
        p.push((Piece::Arc { psi0: std::f64::consts::PI - psi, psi1: std::f64::consts::PI }, false));
    }
    p.push((Piece::Side { x: hw, z0: 0.0, z1: h1 }, true));
    p.push((Piece::Across { z: h1, zb: 0.0, x0: hw, x1: -hw }, true));
    p
}

/// The point of `piece` at `t` (mirror frame, mm).
fn point(rig: &Rig, piece: Piece, t: f64) -> Vec3 {
    let m = rig.mirror();
    let lerp = |a: f64, b: f64| a + (b - a) * t;
    match piece {
        Piece::Side { x, z0, z1 } => Vec3::new(x, m.y_rim_mm(), lerp(z0, z1)),
        Piece::Arc { psi0, psi1 } => {
            let (s, c) = lerp(psi0, psi1).sin_cos();
            Vec3::new(-0.5 * m.w_mm() * c, m.y_rim_mm(), -0.5 * m.w_mm() * s)
        }
        Piece::Across { z, zb, x0, x1 } => {
            let x = lerp(x0, x1);
            let r2 = (x * x + zb * zb) / (m.a_mm() * m.a_mm());
            Vec3::new(x, m.b_mm() * (1.0 + r2).sqrt(), z)
        }
    }
}

/// The camera ray (from the pinhole, the camera's frame) of the mirror-frame point `p`.
fn camera_ray(rig: &Rig, p: Vec3) -> Vec3 {
    let q = rig.pose().point_to_nominal(p);
    Vec3::new(q.x, q.y + rig.mirror().c_mm(), q.z)
}

/// A ray's crossing of the projected rim.
struct Crossing {
    /// Its radius from the ray's centre (px).
    r: f64,
    /// The distance to the nearest kink (px).
    kink_px: f64,
    /// Whether the rim point is inside the lens cone by [`LENS_MARGIN`].
    in_lens: bool,
}

/// The rim of a unit projected into its image: the pieces, and each piece's pixels at the
/// `SAMPLES + 1` sample points of the sign-change search, computed once for all the rays of one
/// evaluation (`None` when a sample has no pixel: then no ray crosses the rim).
struct Projected<'a> {
    rig: &'a Rig,
    pieces: Vec<(Piece, bool)>,
    pixels: Option<Vec<Vec<[f64; 2]>>>,
}

impl<'a> Projected<'a> {
    fn new(rig: &'a Rig) -> Self {
        let pieces = pieces(rig);
        let pixels = pieces
            .iter()
            .map(|&(piece, _)| (0..=SAMPLES).map(|i| pixel(rig, piece, i as f64 / SAMPLES as f64)).collect())
            .collect();
        Projected { rig, pieces, pixels }
    }

    /// Where a ray from `centre` at angle `th` (image axes) crosses the projected rim (the
    /// outermost crossing, should the rim fold under a strong distortion).
    fn crossing(&self, centre: [f64; 2], th: f64) -> Option<Crossing> {
        let rig = self.rig;
        let (c, s) = (th.cos(), th.sin());
        // The ray's side of the point, cross(q − centre, e), and its distance along the ray.
        let side = |q: [f64; 2]| (q[0] - centre[0]) * s - (q[1] - centre[1]) * c;
        let along = |q: [f64; 2]| (q[0] - centre[0]) * c + (q[1] - centre[1]) * s;
        let pixels = self.pixels.as_ref()?;
        let mut best: Option<(f64, Piece, f64)> = None;
        for (&(piece, _), samples) in self.pieces.iter().zip(pixels) {
            let mut prev: Option<(f64, f64)> = None;
            for (i, &q) in samples.iter().enumerate() {
                let t = i as f64 / SAMPLES as f64;
                let f = side(q);
                if let Some((t0, f0)) = prev {
                    if (f0 <= 0.0) != (f <= 0.0) {
                        let (mut lo, mut hi) = (t0, t);
                        for _ in 0..60 {
                            let mid = 0.5 * (lo + hi);
                            if (side(pixel(rig, piece, mid)?) <= 0.0) == (f0 <= 0.0) {
                                lo = mid;
                            } else {
                                hi = mid;
                            }
                        }
                        let tm = 0.5 * (lo + hi);
                        let r = along(pixel(rig, piece, tm)?);
                        if r > 0.0 && best.is_none_or(|(b, ..)| r > b) {
                            best = Some((r, piece, tm));
                        }
                    }
                }
                prev = Some((t, f));
            }
        }
        let (r, piece, t) = best?;
        let q = [centre[0] + r * c, centre[1] + r * s];
        // A kink is where a piece that ends in one ends: its last sample (t = 1).
        let kink_px = self
            .pieces
            .iter()
            .zip(pixels)
            .filter(|((_, k), _)| *k)
            .filter_map(|(_, samples)| samples.last())
            .map(|k| (k[0] - q[0]).hypot(k[1] - q[1]))
            .fold(f64::INFINITY, f64::min);
        let d = camera_ray(rig, point(rig, piece, t));
        let in_lens = d.y > 0.0 && d.x.hypot(d.z) <= rig.tan_lens() * (1.0 - LENS_MARGIN) * d.y;
        Some(Crossing { r, kink_px, in_lens })
    }
}

/// The pixel of the rim's point of `piece` at `t`.
fn pixel(rig: &Rig, piece: Piece, t: f64) -> Option<[f64; 2]> {
    rig.camera().pixel_from_ray(camera_ray(rig, point(rig, piece, t)))
}

/// The radius (px) at which a ray from `centre` at angle `th` (image axes) crosses the projected
/// rim, when that crossing is a rim ray: `None` when it crosses no piece, within
/// [`CORNER_MARGIN_PX`] of a kink, or where the rim point is not clearly inside the lens cone.
pub fn rim_radius(rig: &Rig, centre: [f64; 2], th: f64) -> Option<f64> {
    rim_radius_on(&Projected::new(rig), centre, th)
}

fn rim_radius_on(rim: &Projected, centre: [f64; 2], th: f64) -> Option<f64> {
    rim.crossing(centre, th).filter(|x| x.in_lens && x.kink_px >= CORNER_MARGIN_PX).map(|x| x.r)
}

/// Residuals `measured − model` (px) of rim rays (chosen by [`rim_rays`]): the crossing of
/// each ray with the projected rim, wherever it now lies (a ray chosen away from a kink is not
/// dropped when a difference step moves the rim); `None` when a ray crosses no piece.
pub fn rim_residuals(rig: &Rig, centre: [f64; 2], rays: &[(f64, f64)]) -> Option<Vec<f64>> {
    let rim = Projected::new(rig);
    rays.iter().map(|&(th, r)| rim.crossing(centre, th).map(|x| r - x.r)).collect()
}

/// The rays of a measured outline that are the rim's by `guess`: a rim ray there
/// ([`rim_radius`]) whose measured radius lies within `tol_px` of the guess's.
pub fn rim_rays(guess: &Rig, centre: [f64; 2], rays: &[(f64, f64)], tol_px: f64) -> Vec<(f64, f64)> {
    let rim = Projected::new(guess);
    rays.iter()
        .copied()
        .filter(|&(th, r)| rim_radius_on(&rim, centre, th).is_some_and(|m| (r - m).abs() <= tol_px))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mirrorview_optics::{Camera, Distortion, Mirror, MirrorPose};

    /// A 720p unit whose lens is wider than the mirror (no image circle inside the frame),
    /// posed and distorted.
    fn wide_unit(rot: [f64; 3], dec: [f64; 3]) -> Rig {
        let cam = Camera::new(1010.0, 652.0, 352.0, 1280, 720, Some(26.0))
            .unwrap()
            .with_distortion(Distortion::new(-0.1, 0.02, 3e-4, -2e-4).unwrap())
            .unwrap();
        Rig::new(Mirror::paper_table1(), cam).with_pose(MirrorPose::new(rot, dec).unwrap())
    }

    /// The projected rim's crossing agrees with the outline found by bisection on the backward
    /// trace (whether each pixel's ray meets the bounded mirror inside the lens: an independent
    /// computation) on every ray both see, for the nominal pose and poses at the ±1°/±1 mm a
    /// real unit reaches, and at the ±5° / ±5 mm limit.
    #[test]
    fn the_projected_rim_is_where_the_traced_mirror_ends() {
        for (rot, dec) in [
            ([0.0; 3], [0.0; 3]),
            ([0.5, 0.3, 0.0], [0.5, 0.2, 0.3]),
            ([-1.0, 1.0, -1.0], [1.0, -1.0, 1.0]),
            ([5.0, -5.0, 5.0], [-5.0, 5.0, -5.0]),
        ] {
            let rig = wide_unit(rot, dec);
            let centre = [640.0, 360.0];
            let (mut both, mut worst) = (0, 0.0f64);
            for k in 0..360 {
                let th = k as f64 * std::f64::consts::TAU / 360.0;
                let Some(r) = rim_radius(&rig, centre, th) else { continue };
                assert!(r.is_finite() && r > 100.0, "{rot:?} {dec:?} ray {k}: {r}");
                let q = [centre[0] + r * th.cos(), centre[1] + r * th.sin()];
                if !rig.camera().on_sensor(q[0], q[1]) {
                    continue;
                }
                let traced = crate::boundary::model_radius(&rig, centre, th, r)
                    .unwrap_or_else(|| panic!("{rot:?} {dec:?} ray {k}: no traced outline near {r}"));
                worst = worst.max((traced - r).abs());
                both += 1;
            }
            eprintln!("pose {rot:?}° {dec:?} mm: {both} rays on the sensor, worst {worst:.2e} px");
            // The bisection stops at 1e-9 px; the rim's, on the curve, at 1e-15 of a piece.
            assert!(both >= 100 && worst < 1e-6, "{rot:?} {dec:?}: {both} rays, worst {worst} px");
        }
    }

    /// Near a kink (the cylinder's top corners) and outside the lens there is no rim ray; a
    /// shallow bowl has its bottom edge and its two kinks; nothing is NaN.
    #[test]
    fn kinks_and_the_lens_edge_leave_rays_out() {
        // The top corners of the 720p unit's cylinder are off the sensor, above it, and outside
        // a 26° lens: a lens of 40° sees them.
        let cam = Camera::new(1010.0, 652.0, 352.0, 1280, 720, Some(40.0)).unwrap();
        let rig =
            Rig::new(Mirror::paper_table1(), cam).with_pose(MirrorPose::new([0.5; 3], [0.5; 3]).unwrap());
        let m = rig.mirror();
        let corner =
            rig.camera().pixel_from_ray(camera_ray(&rig, Vec3::new(0.5 * m.w_mm(), m.y_rim_mm(), m.h1_mm())));
        let corner = corner.unwrap();
        let centre = [640.0, 360.0];
        let th = (corner[1] - centre[1]).atan2(corner[0] - centre[0]);
        assert_eq!(rim_radius(&rig, centre, th), None, "at the kink");
        for dth in [-0.05, 0.05] {
            let r = rim_radius(&rig, centre, th + dth).expect("away from the kink");
            let traced = crate::boundary::model_radius(&rig, centre, th + dth, r).unwrap();
            assert!((r - traced).abs() < 1e-6, "{r} vs {traced}");
        }
        assert!(
            rim_radius(&wide_unit([0.0; 3], [0.0; 3]), centre, th + 0.05).is_none(),
            "outside a 26° lens"
        );
        // A lens narrower than the rim: the lens, not the rim, ends the image.
        let narrow = Rig::new(
            Mirror::paper_table1(),
            Camera::new(1010.0, 652.0, 352.0, 1280, 720, Some(15.0)).unwrap(),
        );
        assert!((0..36).all(|k| rim_radius(&narrow, centre, k as f64 * 10f64.to_radians()).is_none()));
        // A bowl shallower than w/2: its flat bottom, between two kinks.
        let shallow = Mirror::new(23.4125, 28.095, 50.0, 20.0, 60.0).unwrap();
        let cam = Camera::new(1010.0, 652.0, 352.0, 1280, 1280, Some(26.0)).unwrap();
        let rig = Rig::new(shallow, cam);
        let down = rim_radius(&rig, [640.0, 360.0], std::f64::consts::FRAC_PI_2).unwrap();
        let traced =
            crate::boundary::model_radius(&rig, [640.0, 360.0], std::f64::consts::FRAC_PI_2, down).unwrap();
        assert!((down - traced).abs() < 1e-6, "{down} vs {traced}");
    }
}
