//! A real unit: the mirror posed relative to the camera and a distorting lens. The forward model
//! (Newton's method, `Rig::solve_target`) against an independent computation written here: the
//! posed quadric's implicit equation in the camera's frame, its intersection with the pixel's
//! camera ray found by bisection, the normal by finite differences of that equation, and the law
//! of reflection. Hard cases: a pose of 1e-9°, the ±5° / ±5 mm limits, the seam, the rim, the lens
//! edge, degenerate directions; never a NaN, never an unverified pixel.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

#[allow(dead_code)] // the shared references; this file uses the RNG
mod common;

use common::Rng;
use mirrorview_optics::{
    dir_from_lon_lat, Distortion, Mirror, MirrorPose, OpticsConfig, Rig, Rot3, Section, Solved, Target, Vec3,
    Warm,
};

fn rig(rot_deg: [f64; 3], dec_mm: [f64; 3], dist: Distortion) -> Rig {
    rig_with_aspect(rot_deg, dec_mm, dist, 1.0)
}

/// [`rig`] with pixels `aspect` times as tall as wide (`fy_px = aspect · focal_px`).
fn rig_with_aspect(rot_deg: [f64; 3], dec_mm: [f64; 3], dist: Distortion, aspect: f64) -> Rig {
    let base = Rig::paper_table1();
    let c = base.camera();
    let cam = c.with_fy(c.focal_px() * aspect).unwrap().with_distortion(dist).unwrap();
    Rig::new(*base.mirror(), cam).with_pose(MirrorPose::new(rot_deg, dec_mm).unwrap())
}

/// The posed mirror's section quadric in the camera's (nominal) frame, written out here:
/// `q = Rᵀ(p − d)`, `F(p) = q_x²/a² − q_y²/b² (+ q_z²/a² on the bowl) + 1`, and its bounds.
struct PosedMirror {
    m: Mirror,
    rt: Rot3,
    d: Vec3,
}

impl PosedMirror {
    fn new(rot_deg: [f64; 3], dec_mm: [f64; 3]) -> Self {
        let r = rot_deg.map(f64::to_radians);
        let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
        PosedMirror { m: Mirror::paper_table1(), rt: rot.transpose(), d: Vec3::from(dec_mm) }
    }
    fn local(&self, p: Vec3) -> Vec3 {
        self.rt.apply(p - self.d)
    }
    fn f(&self, section: Section, p: Vec3) -> f64 {
        let q = self.local(p);
        let (a2, b2) = (self.m.a_mm().powi(2), self.m.b_mm().powi(2));
        let z = if section == Section::Bowl { q.z * q.z / a2 } else { 0.0 };
        q.x * q.x / a2 - q.y * q.y / b2 + z + 1.0
    }
    fn inside(&self, section: Section, p: Vec3) -> bool {
        let q = self.local(p);
        let hw = self.m.w_mm() / 2.0;
        self.on_side(section, p)
            && match section {
                Section::Cylinder => q.x.abs() <= hw && q.z <= self.m.h1_mm(),
                Section::Bowl => q.x.hypot(q.z) <= hw && -q.z <= self.m.h2_mm(),
            }
    }
    /// On the upper branch's half and the section's side of the seam, the rim and top edge aside.
    fn on_side(&self, section: Section, p: Vec3) -> bool {
        let q = self.local(p);
        q.y > 0.0
            && match section {
                Section::Cylinder => q.z >= 0.0,
                Section::Bowl => q.z < 0.0,
            }
    }
    /// The first crossing of the upper branch along `o + t·dir`, by stepping then bisection,
    /// within the section's bounds.
    fn hit(&self, section: Section, o: Vec3, dir: Vec3) -> Option<Vec3> {
        self.crossing(section, o, dir).filter(|&p| self.inside(section, p))
    }
    /// ... anywhere on the quadric.
    fn crossing(&self, section: Section, o: Vec3, dir: Vec3) -> Option<Vec3> {
        let dir = dir.normalized()?;
        // From the pinhole (inside the lower branch, F < 0) the ray enters the region between
        // the branches (F > 0), then crosses the upper branch (F < 0 beyond it): step to the
        // first F > 0, then to the next F < 0, 0.05 mm at a time, and bisect.
        let mut t = 0.0;
        while self.f(section, o + dir * t) <= 0.0 {
            t += 0.05;
            if t > 400.0 {
                return None;
            }
        }
        let (mut lo, mut hi) = (t, t);
        while self.f(section, o + dir * hi) > 0.0 {
            lo = hi;
            hi += 0.05;
            if hi > 400.0 {
                return None;
            }
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if self.f(section, o + dir * mid) > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(o + dir * (0.5 * (lo + hi)))
    }
    /// The world ray of camera ray `dir` from the pinhole: reflection about the gradient of F
    /// (central differences, h = 1e-5 mm: F is quadratic, so they are exact up to rounding).
    fn reflect(&self, section: Section, dir: Vec3) -> Option<(Vec3, Vec3)> {
        let o = Vec3::new(0.0, -self.m.c_mm(), 0.0);
        let p = self.hit(section, o, dir)?;
        self.reflect_at(section, p, dir)
    }
    /// [`Self::reflect`] on the quadric beyond the section's bounds too (its side of the seam).
    fn reflect_unbounded(&self, section: Section, dir: Vec3) -> Option<(Vec3, Vec3)> {
        let o = Vec3::new(0.0, -self.m.c_mm(), 0.0);
        let p = self.crossing(section, o, dir).filter(|&p| self.on_side(section, p))?;
        self.reflect_at(section, p, dir)
    }
    fn reflect_at(&self, section: Section, p: Vec3, dir: Vec3) -> Option<(Vec3, Vec3)> {
        let h = 1e-5;
        let g = Vec3::new(
            self.f(section, p + Vec3::new(h, 0.0, 0.0)) - self.f(section, p - Vec3::new(h, 0.0, 0.0)),
            self.f(section, p + Vec3::new(0.0, h, 0.0)) - self.f(section, p - Vec3::new(0.0, h, 0.0)),
            self.f(section, p + Vec3::new(0.0, 0.0, h)) - self.f(section, p - Vec3::new(0.0, 0.0, h)),
        )
        .normalized()?;
        let d = dir.normalized()?;
        Some((p, d - g * (2.0 * d.dot(g))))
    }
}

fn angle(a: Vec3, b: Vec3) -> f64 {
    let (a, b) = (a.normalized().unwrap(), b.normalized().unwrap());
    a.cross(b).length().atan2(a.dot(b))
}

/// The camera ray of a solved pixel, undistorted independently: fixed-point iteration of the
/// distortion formula (not the crate's Newton).
fn ray_of_pixel(r: &Rig, px: [f64; 2]) -> Vec3 {
    let c = r.camera();
    let d = c.distortion();
    let (xd, yd) = ((px[0] - c.cx()) / c.focal_px(), (px[1] - c.cy()) / c.fy_px());
    let (mut x, mut y) = (xd, yd);
    for _ in 0..200 {
        let r2 = x * x + y * y;
        let s = 1.0 + d.k1 * r2 + d.k2 * r2 * r2;
        let tx = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
        let ty = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
        (x, y) = ((xd - tx) / s, (yd - ty) / s);
    }
    Vec3::new(x, 1.0, -y)
}

/// Directions the nominal mirror sees, spread over both sections.
fn directions(n: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = Rng(seed);
    (0..n).map(|_| dir_from_lon_lat(rng.range(-1.7, 1.7), rng.range(-1.1, 0.3))).collect()
}

/// Angular agreement between the solved pixel's world ray (computed independently here) and the
/// target: the solver stops at steps below 1e-7 px, and one pixel is ~2e-3 rad at most here, so
/// 1e-8 rad leaves a margin of 50.
const AGREE_RAD: f64 = 1e-8;

fn check_unit(rot: [f64; 3], dec: [f64; 3], dist: Distortion, n: usize) -> (usize, usize) {
    check_rig(&rig(rot, dec, dist), rot, dec, dist, n)
}

fn check_rig(r: &Rig, rot: [f64; 3], dec: [f64; 3], dist: Distortion, n: usize) -> (usize, usize) {
    let posed = PosedMirror::new(rot, dec);
    let (mut solved, mut not_converged) = (0, 0);
    for e in directions(n, 7) {
        match r.solve_target(Target::Direction(e), &mut Warm::default()) {
            Solved::Pixel(section, px) => {
                assert!(px[0].is_finite() && px[1].is_finite());
                let (_, w) = posed
                    .reflect(section, ray_of_pixel(r, px))
                    .unwrap_or_else(|| panic!("{rot:?} {dec:?}: pixel {px:?} for {e:?} sees no mirror"));
                let a = angle(w, e);
                assert!(a <= AGREE_RAD, "{rot:?} {dec:?} {dist:?}: {e:?} → {px:?} is {a:e} rad off");
                solved += 1;
            }
            Solved::Unseen => {}
            Solved::NotConverged => not_converged += 1,
        }
    }
    (solved, not_converged)
}

#[test]
fn posed_units_agree_with_the_independent_reflection() {
    let d = Distortion::new(-0.1, 0.02, 0.0005, -0.0003).unwrap();
    for (rot, dec, dist) in [
        ([0.5, 0.0, 0.0], [0.0; 3], Distortion::NONE),
        ([0.0; 3], [0.5, 0.0, 0.0], Distortion::NONE),
        ([0.5, 0.3, 0.2], [0.5, 0.2, 0.3], d),
        ([1.0, 0.0, 1.0], [1.0, 0.5, 0.0], d),
        // The validation limits.
        ([5.0, 5.0, 5.0], [5.0, 5.0, 5.0], d),
        ([-5.0, -5.0, -5.0], [-5.0, -5.0, -5.0], Distortion::NONE),
    ] {
        let (solved, nc) = check_unit(rot, dec, dist, 2000);
        assert_eq!(nc, 0, "{rot:?} {dec:?}: {nc} targets did not converge");
        assert!(solved > 1000, "{rot:?} {dec:?}: only {solved} of 2000 seen");
    }
}

/// Non-square pixels (`fy_px ≠ focal_px`): the forward solve against the independent reflection
/// (whose pixel → ray divides v by `fy_px` itself), a realistic aspect and the accepted range's
/// two ends (`Camera::ASPECT_RANGE`) — every pixel verified, none a NaN; a pixel's row moves by
/// the aspect about the principal point where the lens has no distortion.
#[test]
fn a_camera_with_non_square_pixels_agrees_with_the_independent_reflection() {
    let d = Distortion::new(-0.1, 0.02, 0.0005, -0.0003).unwrap();
    let (rot, dec) = ([0.5, 0.3, 0.2], [0.5, 0.2, 0.3]);
    for aspect in [1.004, 0.5, 2.0] {
        let r = rig_with_aspect(rot, dec, d, aspect);
        let (solved, nc) = check_rig(&r, rot, dec, d, 2000);
        assert_eq!(nc, 0, "aspect {aspect}: {nc} targets did not converge");
        // Pixels twice as tall put part of the view off the sensor; half as tall, a smaller image.
        assert!(solved > 400, "aspect {aspect}: only {solved} of 2000 seen");
    }
    let square = rig(rot, dec, Distortion::NONE);
    let tall = rig_with_aspect(rot, dec, Distortion::NONE, 1.004);
    let cy = square.camera().cy();
    let mut compared = 0;
    for e in directions(300, 11) {
        let (Solved::Pixel(_, a), Solved::Pixel(_, b)) = (
            square.solve_target(Target::Direction(e), &mut Warm::default()),
            tall.solve_target(Target::Direction(e), &mut Warm::default()),
        ) else {
            continue;
        };
        // The forward tolerance is 1e-6 px on each side.
        assert!((b[0] - a[0]).abs() < 4e-6, "{e:?}: u {} vs {}", b[0], a[0]);
        assert!((b[1] - (cy + (a[1] - cy) * 1.004)).abs() < 4e-6, "{e:?}: v {} vs {}", b[1], a[1]);
        compared += 1;
    }
    assert!(compared > 100, "{compared}");
}

#[test]
fn a_pose_of_a_billionth_of_a_degree_is_the_nominal_model() {
    let nominal = Rig::paper_table1();
    let tiny = rig([1e-9, 1e-9, 1e-9], [1e-9, 1e-9, 1e-9], Distortion::NONE);
    assert!(!tiny.pose().is_identity(), "a tiny pose still takes the general path");
    let mut worst = 0f64;
    for e in directions(3000, 11) {
        match (nominal.pixel_from_direction(e), tiny.solve_target(Target::Direction(e), &mut Warm::default()))
        {
            (Some(a), Solved::Pixel(_, b)) => worst = worst.max((a[0] - b[0]).hypot(a[1] - b[1])),
            (None, Solved::Unseen) => {}
            // At the rim and the lens edge a 1e-9 shift may move a pixel across the bound.
            (a, b) => assert!(
                a.is_some_and(|p| p[0] < 1.0 || p[1] < 1.0 || p[0] > 638.0 || p[1] > 478.0)
                    || matches!(b, Solved::Unseen),
                "{e:?}: nominal {a:?}, tiny pose {b:?}"
            ),
        }
    }
    // 1e-9° ≈ 1.7e-11 rad and 1e-9 mm move the image by ~1e-8 px; the solver's 1e-7 px
    // tolerance dominates.
    assert!(worst < 1e-6, "a 1e-9° pose moved a pixel by {worst:e} px");
}

#[test]
fn the_zero_pose_and_no_distortion_give_the_closed_forms_bit_for_bit() {
    let cfg: OpticsConfig = toml::from_str(
        "[mirror]\na_mm = 23.4125\nb_mm = 28.0950\nh1_mm = 50.0\nh2_mm = 30.0\nw_mm = 60.0\n\
         [mirror.pose]\nrotation_deg = [0.0, 0.0, 0.0]\ndecenter_mm = [0.0, 0.0, 0.0]\n\
         [camera]\nfocal_px = 497.0\ncx = 319.5\ncy = 239.5\nwidth = 640\nheight = 480\nk1 = 0.0\n",
    )
    .unwrap();
    let zero = cfg.build().unwrap();
    assert!(zero.is_nominal());
    let nominal = Rig::paper_table1();
    for e in directions(2000, 3) {
        let a = nominal.pixel_from_direction(e);
        let b = zero.solve_target(Target::Direction(e), &mut Warm::default()).pixel();
        assert_eq!(a.map(|p| p.map(f64::to_bits)), b.map(|p| p.map(f64::to_bits)), "{e:?}");
    }
}

#[test]
fn the_seam_is_continuous_for_a_posed_unit() {
    // Down a meridian through the seam, 0.001° apart: the image moves smoothly, no jump where
    // the solver passes from the cylinder to the bowl.
    let r = rig([0.7, -0.4, 0.3], [0.4, -0.3, 0.2], Distortion::new(-0.08, 0.0, 0.0, 0.0).unwrap());
    for lon_deg in [-80.0, -20.0, 0.0, 35.0, 90.0] {
        let mut pixels = Vec::new();
        let mut sections = Vec::new();
        let mut warm = Warm::default();
        for k in -2000..=2000 {
            let lat = (k as f64 * 0.001f64).to_radians();
            match r
                .solve_target(Target::Direction(dir_from_lon_lat(f64::to_radians(lon_deg), lat)), &mut warm)
            {
                Solved::Pixel(s, px) => {
                    pixels.push(px);
                    sections.push(s);
                }
                other => panic!("lon {lon_deg}, lat {lat}: {other:?}"),
            }
        }
        assert!(sections.contains(&Section::Cylinder) && sections.contains(&Section::Bowl), "lon {lon_deg}");
        // The nominal unit along the same meridian: the two sections image the seam at
        // different scales (a kink, not a jump). The posed unit's steps follow the nominal ones
        // within a factor of 2 everywhere, and never leap (a jump would be ≫ 0.05 px).
        let nominal = Rig::paper_table1();
        let step = |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]).hypot(b[1] - a[1]);
        let nom: Vec<[f64; 2]> = (-2000..=2000)
            .map(|k| {
                let lat = (k as f64 * 0.001f64).to_radians();
                nominal.pixel_from_direction(dir_from_lon_lat(f64::to_radians(lon_deg), lat)).unwrap()
            })
            .collect();
        let nom_steps: Vec<f64> = nom.windows(2).map(|w| step(w[0], w[1])).collect();
        let (lo, hi) = (
            nom_steps.iter().copied().fold(f64::INFINITY, f64::min),
            nom_steps.iter().copied().fold(0.0, f64::max),
        );
        for k in 1..pixels.len() {
            let s = step(pixels[k - 1], pixels[k]);
            assert!(
                s < 0.05 && s < 2.0 * hi && s > 0.5 * lo,
                "lon {lon_deg}, step {k}: {s:e} px, nominal {lo:e}..{hi:e}"
            );
        }
    }
}

#[test]
fn the_rim_and_the_lens_edge_end_in_unseen_never_a_nan() {
    let r = rig([2.0, -1.0, 1.5], [1.0, -1.0, 0.5], Distortion::new(-0.1, 0.01, 0.0, 0.0).unwrap());
    let posed = PosedMirror::new([2.0, -1.0, 1.5], [1.0, -1.0, 0.5]);
    let (mut seen, mut unseen) = (0, 0);
    // Longitude out past the rim (the nominal field ends at ±106.9°) and latitude up past the
    // lens (+20°) and down past the bowl's rim.
    for lon10 in (950..=1150).step_by(5) {
        for lat_deg in [-80.0, -40.0, -5.0, 0.0, 5.0, 15.0, 19.5, 20.5, 25.0] {
            for sign in [-1.0, 1.0] {
                let e = dir_from_lon_lat(sign * f64::from(lon10 / 10).to_radians(), f64::to_radians(lat_deg));
                match r.solve_target(Target::Direction(e), &mut Warm::default()) {
                    Solved::Pixel(s, px) => {
                        let (_, w) =
                            posed.reflect(s, ray_of_pixel(&r, px)).expect("a verified pixel sees the mirror");
                        assert!(angle(w, e) <= AGREE_RAD);
                        seen += 1;
                    }
                    Solved::Unseen => unseen += 1,
                    Solved::NotConverged => panic!("{e:?} did not converge"),
                }
            }
        }
    }
    assert!(seen > 0 && unseen > 0, "{seen} seen, {unseen} unseen: the sweep must cross the rim");
    // Degenerate and invalid targets.
    for e in [
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(0.0, 0.0, -1.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 0.0, 0.0),
        Vec3::new(f64::NAN, 0.0, -1.0),
        Vec3::new(f64::INFINITY, 1.0, 0.0),
    ] {
        let s = r.solve_target(Target::Direction(e), &mut Warm::default());
        assert!(!matches!(s, Solved::Pixel(_, p) if !(p[0].is_finite() && p[1].is_finite())), "{e:?}: {s:?}");
    }
}

#[test]
fn backward_and_forward_through_a_posed_unit_round_trip_over_the_sensor() {
    let r = rig([0.5, 0.3, -0.2], [0.5, 0.2, 0.3], Distortion::new(-0.1, 0.0, 0.0, 0.0).unwrap());
    let mut n = 0;
    for v in (0..480).step_by(7) {
        let mut warm = Warm::default();
        for u in (0..640).step_by(7) {
            let (u, v) = (f64::from(u), f64::from(v));
            let Some(t) = r.trace_pixel(u, v) else { continue };
            assert!(t.world_dir.is_finite() && t.hit_mm.is_finite());
            match r.solve_target(Target::Direction(t.world_dir), &mut warm) {
                Solved::Pixel(_, px) => {
                    // The cylinder is not central: the direction alone fixes the pixel there too
                    // (objects at infinity), so the round trip is exact up to the tolerance.
                    // The solver stops at steps below FORWARD_TOL_PX = 1e-6 px; what is left
                    // after the step is smaller, so 1e-5 px bounds it with a margin.
                    assert!((px[0] - u).hypot(px[1] - v) < 1e-5, "({u}, {v}) → {:?} → {px:?}", t.world_dir);
                    n += 1;
                }
                other => panic!("({u}, {v}): traced to {:?}, solved {other:?}", t.world_dir),
            }
        }
    }
    assert!(n > 2000, "{n} pixels");
}

#[test]
fn points_at_a_finite_distance_solve_through_the_unit_too() {
    // The ground view's targets: points, where the cylinder's parallax matters.
    let r = rig([0.5, 0.0, 0.3], [0.5, 0.2, 0.0], Distortion::NONE);
    let posed = PosedMirror::new([0.5, 0.0, 0.3], [0.5, 0.2, 0.0]);
    let mut rng = Rng(5);
    let mut n = 0;
    for _ in 0..2000 {
        let p = Vec3::new(rng.range(-3000.0, 3000.0), rng.range(-3000.0, 500.0), rng.range(-1500.0, 300.0));
        if let Solved::Pixel(s, px) = r.solve_target(Target::Point(p), &mut Warm::default()) {
            let (hit, w) = posed.reflect(s, ray_of_pixel(&r, px)).unwrap();
            // The world ray from the hit point passes through p.
            assert!(angle(w, p - hit) <= AGREE_RAD, "{p:?} → {px:?}");
            n += 1;
        }
    }
    assert!(n > 500, "{n}");
}

/// `solve_target_precise` (the calibration's forward model): the same pixel as `solve_target`
/// within the latter's tolerance, converging wherever it does (the posed limits included), the
/// world ray on the target as closely as the independent reflection here resolves (both sit at its
/// ~2e-9 rad floor); the nominal rig gives the closed form unchanged. What the calibration relies
/// on: a pixel differentiated by central differences in the pose is smooth — the derivative agrees
/// across steps of 1e-3, 1e-4 and 1e-5 degrees to 1e-4 (relative). (In the adjustment, the
/// warm-started `solve_target` left it stuck at 0.136 px RMS where this reaches 0.099 px.)
#[test]
fn the_precise_solve_is_the_same_pixel_solved_further() {
    let nominal = rig([0.0; 3], [0.0; 3], Distortion::NONE);
    for e in directions(200, 11) {
        let t = Target::Direction(e);
        assert_eq!(nominal.solve_target_precise(t), nominal.solve_target(t, &mut Warm::default()));
    }
    let dist = Distortion::new(-0.1, 0.02, 0.0, 0.0).unwrap();
    for (rot, dec) in [
        ([0.5, 0.3, 0.0], [0.5, 0.2, 0.3]),
        ([5.0, -5.0, 5.0], [5.0, -5.0, 5.0]),
        ([1e-9, 0.0, 0.0], [0.0; 3]),
    ] {
        let r = rig(rot, dec, dist);
        let posed = PosedMirror::new(rot, dec);
        let mut rng = Rng(3);
        let mut n = 0;
        for k in 0..1500 {
            let t = if k % 2 == 0 {
                Target::Direction(directions(1, k as u64 + 100)[0])
            } else {
                Target::Point(Vec3::new(
                    rng.range(-600.0, 600.0),
                    rng.range(-600.0, 200.0),
                    rng.range(-400.0, 100.0),
                ))
            };
            match (r.solve_target(t, &mut Warm::default()), r.solve_target_precise(t)) {
                (Solved::Pixel(sa, pa), Solved::Pixel(sb, pb)) => {
                    assert_eq!(sa, sb);
                    assert!(
                        (pa[0] - pb[0]).abs() < 1e-5 && (pa[1] - pb[1]).abs() < 1e-5,
                        "{t:?}: {pa:?} vs {pb:?}"
                    );
                    let (hit, w) = posed.reflect(sb, ray_of_pixel(&r, pb)).unwrap();
                    let want = match t {
                        Target::Direction(d) => d,
                        Target::Point(p) => p - hit,
                    };
                    assert!(angle(w, want) <= AGREE_RAD, "{rot:?} {t:?}: {:e} rad", angle(w, want));
                    n += 1;
                }
                (Solved::Pixel(..), b) => {
                    panic!("{rot:?} {t:?}: solve_target converges, precise gives {b:?}")
                }
                (a, b) => assert!(
                    matches!(b, Solved::Unseen | Solved::NotConverged) && a != Solved::Unseen || a == b,
                    "{t:?}: {a:?} / {b:?}"
                ),
            }
        }
        assert!(n > 300, "{rot:?}: {n} solved");
    }
    // Smooth in the pose: d(pixel)/d(rx) by central differences at three steps, for the last of
    // a row of points (a board's corners) — solved one after another, a warm start would carry the
    // previous points' stopping error into it.
    let row: Vec<Target> =
        (0..7).map(|i| Target::Point(Vec3::new(300.0 - 30.0 * f64::from(i), -250.0, -120.0))).collect();
    let px = |rx: f64| {
        let r = rig([0.5 + rx, 0.3, 0.0], [0.5, 0.2, 0.3], dist);
        let mut last = None;
        for &t in &row {
            last = r.solve_target_precise(t).pixel();
        }
        last.unwrap()
    };
    let deriv = |h: f64| {
        let (a, b) = (px(h), px(-h));
        [(a[0] - b[0]) / (2.0 * h), (a[1] - b[1]) / (2.0 * h)]
    };
    let (d3, d4, d5) = (deriv(1e-3), deriv(1e-4), deriv(1e-5));
    let scale = d3[0].hypot(d3[1]);
    assert!(scale > 1.0, "the pixel moves with the pose: {d3:?} px/°");
    for d in [d4, d5] {
        assert!((d[0] - d3[0]).hypot(d[1] - d3[1]) <= 1e-4 * scale, "{d3:?} vs {d:?}");
    }
}

/// `solve_target_unbounded` (what a calibration compares seen corners with): where the unit sees
/// the target, the same pixel as `solve_target_precise` (within 1e-6 px: both stop below
/// `PRECISE_TOL_PX`, the nominal rig's closed form against Newton's); beyond the rim, the top
/// edge, the lens cone and the sensor — targets out to ±125° of azimuth and −80…+35° of
/// elevation — a pixel whose world ray, reflected independently off the unbounded quadric on
/// its side of the seam, meets the target (within `AGREE_RAD`), never a NaN; and a row of
/// targets crossing the cylinder's side edge (0.5° apart, ~1.3 px) gives pixels without a step
/// there: the row's third differences stay below 5e-3 px (measured ≤ 1.1e-3 px: the curve's own
/// bending; a jump of J px at the edge would show as ~J).
#[test]
fn the_unbounded_solve_continues_past_the_units_limits() {
    let dist = Distortion::new(-0.1, 0.02, 3e-4, -2e-4).unwrap();
    for (rot, dec) in
        [([0.0; 3], [0.0; 3]), ([0.8, -0.6, 0.4], [0.7, -0.5, 0.3]), ([5.0, -5.0, 5.0], [5.0, -5.0, 5.0])]
    {
        let r = rig(rot, dec, dist);
        let posed = PosedMirror::new(rot, dec);
        let mut rng = Rng(17);
        let (mut same, mut beyond) = (0, 0);
        for k in 0..1500 {
            let e = dir_from_lon_lat(rng.range(-2.18, 2.18), rng.range(-1.4, 0.61));
            let t =
                if k % 2 == 0 { Target::Direction(e) } else { Target::Point(e * rng.range(200.0, 2000.0)) };
            let free = r.solve_target_unbounded(t);
            if let Solved::Pixel(_, p) = free {
                assert!(p[0].is_finite() && p[1].is_finite(), "{t:?}: {p:?}");
            }
            match (r.solve_target_precise(t), free) {
                (Solved::Pixel(sa, pa), Solved::Pixel(sb, pb)) => {
                    assert_eq!(sa, sb, "{rot:?} {t:?}");
                    assert!(
                        (pa[0] - pb[0]).abs() < 1e-6 && (pa[1] - pb[1]).abs() < 1e-6,
                        "{t:?}: {pa:?} vs {pb:?}"
                    );
                    same += 1;
                }
                (Solved::Pixel(..), b) => panic!("{rot:?} {t:?}: seen, but unbounded gives {b:?}"),
                (_, Solved::Pixel(s, p)) => {
                    let (hit, w) = posed
                        .reflect_unbounded(s, ray_of_pixel(&r, p))
                        .unwrap_or_else(|| panic!("{rot:?} {t:?}: {p:?} meets no quadric on its side"));
                    let want = match t {
                        Target::Direction(d) => d,
                        Target::Point(q) => q - hit,
                    };
                    assert!(angle(w, want) <= AGREE_RAD, "{rot:?} {t:?}: {:e} rad", angle(w, want));
                    beyond += 1;
                }
                _ => {}
            }
        }
        eprintln!("{rot:?}: {same} seen (the same pixel), {beyond} past the limits");
        assert!(same > 300 && beyond > 100, "{rot:?}: {same} seen, {beyond} beyond");
        // A row across the cylinder's side edge (azimuth 95°…120°, the edge at ~107°).
        let px: Vec<[f64; 2]> = (0..=50)
            .map(|i| {
                let lon = (95.0 + 0.5 * f64::from(i)).to_radians();
                r.solve_target_unbounded(Target::Direction(dir_from_lon_lat(lon, 0.2))).pixel().unwrap()
            })
            .collect();
        let d2: Vec<f64> = px
            .windows(3)
            .map(|w| (w[0][0] - 2.0 * w[1][0] + w[2][0]).hypot(w[0][1] - 2.0 * w[1][1] + w[2][1]))
            .collect();
        let d3: Vec<f64> = d2.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
        let worst = d3.iter().copied().fold(0.0, f64::max);
        eprintln!("{rot:?}: the row's third differences ≤ {worst:.2e} px");
        assert!(worst < 5e-3, "{rot:?}: a step of {worst} px along the row");
    }
}
