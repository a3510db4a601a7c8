//! The closed forms against an independent reference: a generic 3-D ray–quadric intersection plus
//! `r = d − 2(d·n)n` (tests/common), over ≥ 10⁵ random rays across the lens cone, on the paper's
//! design and on extreme ones; and the hard cases (centre column and row, rim, lens circle, seam,
//! asymptote), with double-double truth values where f64 references would themselves lose digits.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use common::{design, ray_quadric_dd, ref_trace, rel_err, Rng};
use mirrorview_optics::{Camera, Mirror, Rig, Section, Vec3};

/// Agreement required between closed forms and the generic reference, in mm for points (scaled
/// with the design's size) and absolute for unit-vector components. Both are f64 evaluations of
/// well-conditioned problems inside the lens cone, so they agree to ~1e-13; the issue asks ≤ 1e-9.
const TOL: f64 = 1e-9;

fn rig_with_lens(m: Mirror, lens_half_fov_deg: Option<f64>) -> Rig {
    let cam = Camera::new(1000.0, 999.5, 999.5, 2000, 2000, lens_half_fov_deg).expect("camera");
    Rig::new(m, cam)
}

/// Random camera rays uniform over the image disc of half-angle `half` (the whole lens cone).
fn cone_ray(rng: &mut Rng, tan_half: f64) -> Vec3 {
    loop {
        let (x, z) = (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
        if x * x + z * z <= 1.0 {
            return Vec3::new(x * tan_half, 1.0, z * tan_half);
        }
    }
}

fn check_against_reference(m: Mirror, scale: f64, n: usize, seed: u64) -> usize {
    let rig = rig_with_lens(m, None);
    let mut rng = Rng(seed);
    let mut hits = 0;
    for _ in 0..n {
        let d = cone_ray(&mut rng, rig.tan_lens());
        let ours = rig.trace_camera_ray(d);
        let reference = ref_trace(&m, d);
        match (ours, reference) {
            (Some(t), Some((section, hit, dir))) => {
                hits += 1;
                assert_eq!(t.section, section, "ray {d:?}");
                let e_hit = t.hit_mm.max_abs_diff(hit);
                let e_dir = t.world_dir.max_abs_diff(dir);
                assert!(e_hit <= TOL * scale, "hit differs by {e_hit:e} mm for {d:?}");
                assert!(e_dir <= TOL, "world dir differs by {e_dir:e} for {d:?}");
                assert!((t.world_dir.length() - 1.0).abs() <= 4.0 * f64::EPSILON);
                // The reflection keeps the angle: d·n = −r·n for the unit camera ray.
                let n = m.normal_at(t.section, t.hit_mm).expect("normal");
                let dn = d.normalized().expect("unit");
                assert!((dn.dot(n) + t.world_dir.dot(n)).abs() <= 1e-12, "angle not kept for {d:?}");
            }
            (None, None) => {}
            (ours, reference) => {
                // Only rays within rounding of a bound may disagree; none of ours are.
                panic!("hit/miss disagree for {d:?}: ours {ours:?}, reference {reference:?}")
            }
        }
    }
    hits
}

#[test]
fn closed_forms_match_generic_reference_over_1e5_rays() {
    let hits = check_against_reference(Mirror::paper_table1(), 1.0, 100_000, 1);
    // The default lens is exactly the rim's cone, so every ray inside it meets the mirror.
    assert_eq!(hits, 100_000);
}

#[test]
fn extreme_designs_match_reference() {
    // a/b from 0.05 to 20, and all lengths scaled by 1e-3 and 1e3 (tolerance scaled alike).
    for ratio in [0.05, 0.2, 1.0, 5.0, 20.0] {
        for scale in [1e-3, 1.0, 1e3] {
            let hits = check_against_reference(design(ratio, scale), scale, 20_000, 7);
            assert!(hits > 19_000, "ratio {ratio} scale {scale}: {hits} hits");
        }
    }
}

#[test]
fn centre_column_and_row_are_finite_and_exact() {
    // u = cx (the paper's cot ψ = ∞) and v = cy (the seam) on the paper's sensor.
    let rig = Rig::paper_table1();
    let m = *rig.mirror();
    let cam = *rig.camera();
    for i in 0..=480 {
        for (u, v) in [(cam.cx(), f64::from(i) - 0.5), (f64::from(i) * 640.0 / 480.0 - 0.5, cam.cy())] {
            let d = cam.ray_from_pixel(u, v);
            let reference = ref_trace(&m, d).filter(|_| rig.in_lens(d));
            match (rig.trace_pixel(u, v), reference) {
                (Some(t), Some((_, hit, dir))) => {
                    assert!(t.hit_mm.is_finite() && t.world_dir.is_finite());
                    assert!(t.hit_mm.max_abs_diff(hit) <= 1e-12, "({u}, {v})");
                    assert!(t.world_dir.max_abs_diff(dir) <= 1e-13, "({u}, {v})");
                }
                (None, None) => {}
                // Pixels on the lens boundary: accept a miss in the reference only outside the lens.
                (ours, r) => panic!("({u}, {v}): ours {ours:?} ref {r:?}"),
            }
        }
    }
    // The exact centre pixel: the vertex, looking straight back at the camera.
    let t = rig.trace_camera_ray(Vec3::new(0.0, 1.0, 0.0)).expect("centre");
    assert_eq!(t.hit_mm, Vec3::new(0.0, m.b_mm(), 0.0));
    assert_eq!(t.world_dir, Vec3::new(0.0, -1.0, 0.0));
}

#[test]
fn seam_is_continuous() {
    // d_z = 0 and ±1e-15: the same point, and world directions continuous across the seam.
    let rig = Rig::paper_table1();
    let mut rng = Rng(3);
    for _ in 0..10_000 {
        let dx = rng.range(-0.36, 0.36);
        let at = |dz: f64| rig.trace_camera_ray(Vec3::new(dx, 1.0, dz));
        let (up, zero, down) = (at(1e-15).expect("up"), at(0.0).expect("0"), at(-1e-15).expect("down"));
        assert_eq!(zero.section, Section::Cylinder);
        assert_eq!(down.section, Section::Bowl);
        for (a, b) in [(up, zero), (zero, down), (up, down)] {
            assert!(a.hit_mm.max_abs_diff(b.hit_mm) <= 1e-12, "dx {dx}");
            assert!(a.world_dir.max_abs_diff(b.world_dir) <= 1e-14, "dx {dx}");
        }
    }
}

/// Rotates `d` about the unit axis `k` by `angle` (Rodrigues).
fn rotate(d: Vec3, k: Vec3, angle: f64) -> Vec3 {
    let (s, c) = angle.sin_cos();
    d * c + k.cross(d) * s + k * (k.dot(d) * (1.0 - c))
}

#[test]
fn rays_within_1e12_rad_of_rim_and_edges() {
    // A lens wide enough to see past every edge, so the mirror's own bounds decide.
    let m = Mirror::paper_table1();
    let rig = rig_with_lens(m, Some(45.0));
    let fp = m.pinhole();
    let c = m.c_mm();
    let eps = 1e-12;
    let mut checked = 0;
    // Cylinder side edges x = ±w/2 at several heights, rotated across them about the vertical.
    for side in [-1.0, 1.0] {
        for z in [0.0, 1.0, 10.0, 25.0, 40.0, 49.0] {
            let edge = Vec3::new(side * m.w_mm() / 2.0, m.y_rim_mm(), z);
            let d = edge - fp;
            let k = Vec3::new(0.0, 0.0, 1.0);
            let inward = rotate(d, k, side * eps);
            let outward = rotate(d, k, -side * eps);
            let t = rig.trace_camera_ray(inward).expect("inside the side edge");
            assert!(t.hit_mm.x.abs() <= m.w_mm() / 2.0 && t.hit_mm.is_finite());
            let (_, hit, dir) = ref_trace(&m, inward).expect("reference inside");
            assert!(t.hit_mm.max_abs_diff(hit) <= TOL && t.world_dir.max_abs_diff(dir) <= TOL);
            assert!(rig.trace_camera_ray(outward).is_none(), "outside the side edge at z={z}");
            checked += 1;
        }
    }
    // Top edge z = h1 at several x, rotated across it about the horizontal through F'.
    for x in [-25.0, -10.0, 0.0, 10.0, 25.0] {
        let y = m.b_mm() * (1.0 + (x / m.a_mm()).powi(2)).sqrt();
        let d = Vec3::new(x, y + c, m.h1_mm());
        let k = d.cross(Vec3::new(0.0, 0.0, 1.0)).normalized().expect("axis");
        let (r1, r2) = (rotate(d, k, eps), rotate(d, k, -eps));
        let elev = |r: Vec3| r.z / r.length();
        let (below, above) = if elev(r1) < elev(r2) { (r1, r2) } else { (r2, r1) };
        assert!(elev(below) < elev(d) && elev(above) > elev(d));
        assert!(rig.trace_camera_ray(below).is_some(), "below the top edge at x={x}");
        assert!(rig.trace_camera_ray(above).is_none(), "above the top edge at x={x}");
        checked += 1;
    }
    // Bowl rim r = w/2, scaled radially by 1 ∓ 1e-12 (within 1e-12 rad of the rim's cone).
    for i in 0..64 {
        let phi = std::f64::consts::PI * (f64::from(i) + 0.5) / 64.0;
        let (s, co) = phi.sin_cos();
        let hw = m.w_mm() / 2.0;
        let d = Vec3::new(hw * co, m.y_rim_mm() + c, -hw * s);
        let tilt = |f: f64| Vec3::new(d.x * f, d.y, d.z * f);
        let t = rig.trace_camera_ray(tilt(1.0 - eps)).expect("inside the bowl rim");
        let (_, hit, dir) = ref_trace(&m, tilt(1.0 - eps)).expect("reference inside");
        assert!(t.hit_mm.max_abs_diff(hit) <= TOL && t.world_dir.max_abs_diff(dir) <= TOL);
        assert!(rig.trace_camera_ray(tilt(1.0 + eps)).is_none(), "outside the bowl rim, phi {phi}");
        checked += 1;
    }
    assert_eq!(checked, 12 + 5 + 64);
}

#[test]
fn rays_within_1e12_rad_of_the_lens_circle() {
    let m = Mirror::paper_table1();
    let half = 15.0_f64;
    let rig = rig_with_lens(m, Some(half));
    let eps = 1e-12;
    for i in 0..360 {
        let phi = f64::from(i).to_radians();
        let ray = |theta: f64| Vec3::new(theta.tan() * phi.cos(), 1.0, theta.tan() * phi.sin());
        let inside = ray(half.to_radians() - eps);
        let outside = ray(half.to_radians() + eps);
        let t = rig.trace_camera_ray(inside).expect("inside the lens");
        let (_, hit, dir) = ref_trace(&m, inside).expect("reference");
        assert!(t.hit_mm.max_abs_diff(hit) <= TOL && t.world_dir.max_abs_diff(dir) <= TOL);
        assert!(rig.trace_camera_ray(outside).is_none(), "outside the lens at {i}°");
    }
}

#[test]
fn rays_approaching_an_asymptote_keep_their_digits() {
    // A mirror 10¹¹ times wider than a: its rim lies far out along the asymptote, so camera rays
    // from F' come within δ of the asymptote's direction atan(a/b) and still hit it.
    let (a, b) = (23.4125, 28.095);
    let w = 2.0 * a * 1e11;
    let m = Mirror::new(a, b, 1e15, w / 2.0, w).expect("wide mirror");
    let theta_asym = a.atan2(b);
    let c = m.c_mm();
    for k in 2..=9 {
        let delta = 10f64.powi(-k);
        let theta = theta_asym - delta;
        for (section, d) in [
            (Section::Cylinder, Vec3::new(theta.sin(), theta.cos(), 0.0)),
            (Section::Bowl, Vec3::new(theta.sin() * 0.6, theta.cos(), -theta.sin() * 0.8)),
        ] {
            let (sec, hit) = m.hit_from_pinhole(d).expect("hits the wide mirror");
            assert_eq!(sec, section);
            let truth = ray_quadric_dd(&m, section, -1.0, d).expect("truth");
            let ours = rel_err(hit.to_array(), truth);
            // A few ulp of the hit point, whatever δ: no lost digits.
            assert!(ours <= 1e-14, "δ = {delta:e} {section:?}: relative error {ours:e}");
            // The textbook form t = a²/(c·d_y − b·ρ) loses ~log10(1/δ) digits here.
            let rho = match section {
                Section::Cylinder => d.x.hypot(d.y),
                Section::Bowl => d.length(),
            };
            let t_naive = a * a / (c * d.y - b * rho);
            let naive = [t_naive * d.x, t_naive * d.y - c, t_naive * d.z];
            let lost = rel_err(naive, truth);
            if k >= 8 {
                assert!(lost > 1e3 * ours.max(f64::EPSILON), "δ = {delta:e}: naive {lost:e}");
            }
        }
        // And just past the asymptote: no hit, no NaN.
        let past = Vec3::new((theta_asym + delta).sin(), (theta_asym + delta).cos(), 0.0);
        assert!(m.hit_from_pinhole(past).is_none());
    }
}

/// The paper's eq. (3)–(4) (test-only reference): the reflection point of the horizontal line
/// through F with slope `cot ψ`, both roots.
fn paper_eq3(a: f64, b: f64, psi: f64) -> [(f64, f64); 2] {
    let yf = a.hypot(b);
    let cot = 1.0 / psi.tan();
    let root = (yf * yf + a * a * cot * cot - b * b).sqrt();
    let den = b * b - a * a * cot * cot;
    [1.0, -1.0].map(|sgn| {
        let xc = (a * a * yf * cot + sgn * a * b * root) / den;
        (xc, cot * xc + yf)
    })
}

#[test]
fn paper_eq3_loses_digits_where_ours_does_not() {
    let m = Mirror::paper_table1();
    let (a, b) = (m.a_mm(), m.b_mm());
    // The paper's ψ is measured from −y toward −x for objects in front: ψ = −lon. Sweep the seam
    // from the centre column (ψ = 0: cot ψ = ∞) through the asymptote's direction ψ = atan(a/b)
    // (39.8°, an ordinary direction mid-image where eq. 3's finite root is 0/0).
    let psi_asym = a.atan2(b);
    let mut worst_ours = 0.0_f64;
    let mut paper_at = Vec::new();
    let cases: Vec<f64> = [0.0, 1e-12, 1e-6, 0.3, -0.5]
        .into_iter()
        .chain((4..=10).flat_map(|k| [psi_asym - 10f64.powi(-k), psi_asym + 10f64.powi(-k)]))
        .collect();
    for psi in cases {
        let lon = -psi;
        let e = Vec3::new(lon.sin(), -lon.cos(), 0.0);
        let truth = ray_quadric_dd(&m, Section::Cylinder, 1.0, e).expect("truth");
        let (x, y) = m.cylinder_xy_toward(e.x, e.y).expect("visible");
        let ours = rel_err([x, y, 0.0], truth);
        worst_ours = worst_ours.max(ours);
        let paper = paper_eq3(a, b, psi)
            .iter()
            .map(|&(xc, yc)| {
                let err = rel_err([xc, yc, 0.0], truth);
                if err.is_nan() {
                    f64::INFINITY
                } else {
                    err
                }
            })
            .fold(f64::INFINITY, f64::min);
        // Eq. (4): the pixel column, x_p = −λ x_c/(y_c + y_f), inherits the same error.
        paper_at.push((psi, paper, ours));
    }
    for (psi, paper, ours) in &paper_at {
        println!("ψ = {psi:+.12}  paper eq.3 rel err {paper:9.2e}   ours {ours:9.2e}");
    }
    assert!(worst_ours <= 4.0 * f64::EPSILON, "ours: {worst_ours:e}");
    // Centre column: eq. 3 is ∞/∞.
    assert!(paper_at[0].1.is_infinite(), "eq. 3 at ψ = 0 should be NaN");
    // Within 1e-10 rad of the asymptote's direction eq. 3 has lost at least 5 digits.
    let near = paper_at.iter().filter(|(p, _, _)| (p - psi_asym).abs() < 2e-10);
    for (psi, paper, _) in near {
        assert!(*paper > 1e-11, "ψ = {psi}: eq. 3 error only {paper:e}");
    }
}

#[test]
fn generic_trace_from_the_pinhole_matches_the_closed_forms() {
    // trace_ray_from (generic, any origin) against trace_camera_ray (closed forms) from F'.
    let rig = Rig::paper_table1();
    let fp = rig.mirror().pinhole();
    let mut rng = Rng(11);
    for _ in 0..20_000 {
        let d = cone_ray(&mut rng, rig.tan_lens() * 0.999);
        let (a, b) = (rig.trace_camera_ray(d).expect("closed"), rig.trace_ray_from(fp, d).expect("generic"));
        assert_eq!(a.section, b.section);
        assert!(a.hit_mm.max_abs_diff(b.hit_mm) <= 1e-9 && a.world_dir.max_abs_diff(b.world_dir) <= 1e-9);
    }
}
