//! Property tests of the model's invariants: backward∘forward = identity in pixels and in
//! directions, finite-distance → infinity convergence, the bowl's single viewpoint, no NaN.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_optics::{dir_from_lon_lat, lon_lat, Rig, Section, Vec3};
use proptest::prelude::*;

/// Round-trip tolerance: 1e-9 px (issue 2). The maps are f64 in, f32 out, so any sub-nanopixel
/// rounding of the model itself is far below what a map stores.
const PX_TOL: f64 = 1e-9;
/// Direction round trip, unit-vector components.
const DIR_TOL: f64 = 1e-9;

fn rig() -> Rig {
    Rig::paper_table1()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20_000, ..ProptestConfig::default() })]

    #[test]
    fn pixel_direction_pixel(u in -0.5f64..639.5, v in -0.5f64..479.5) {
        let rig = rig();
        if let Some(t) = rig.trace_pixel(u, v) {
            let px = rig.pixel_from_direction(t.world_dir);
            prop_assert!(px.is_some(), "({u}, {v}) → {:?} → none", t.world_dir);
            let [pu, pv] = px.unwrap_or_default();
            prop_assert!((pu - u).abs() <= PX_TOL && (pv - v).abs() <= PX_TOL,
                "({u}, {v}) → ({pu}, {pv})");
        }
    }

    #[test]
    fn direction_pixel_direction(lon in -3.2f64..3.2, lat in -1.58f64..1.58) {
        let rig = rig();
        let e = dir_from_lon_lat(lon, lat);
        if let Some([u, v]) = rig.pixel_from_direction(e) {
            prop_assert!(u.is_finite() && v.is_finite());
            let t = rig.trace_pixel(u, v);
            prop_assert!(t.is_some(), "lon {lon} lat {lat} → ({u}, {v}) → none");
            let w = t.map(|t| t.world_dir).unwrap_or(Vec3::ZERO);
            prop_assert!(w.max_abs_diff(e) <= DIR_TOL, "{e:?} → {w:?}");
        }
    }

    #[test]
    fn bowl_rays_pass_through_the_focus(u in 139.0f64..501.0, v in 240.0f64..421.0) {
        let rig = rig();
        if let Some(t) = rig.trace_pixel(u, v) {
            if t.section == Section::Bowl {
                // Distance from F to the line through C along the world direction.
                let f = rig.mirror().focus();
                let dist = (f - t.hit_mm).cross(t.world_dir).length();
                prop_assert!(dist <= 1e-9, "{dist:e} mm");
            }
        }
    }

    #[test]
    fn finite_distance_converges_to_direction(lon in -1.8f64..1.8, lat in -1.5f64..0.3) {
        let rig = rig();
        let e = dir_from_lon_lat(lon, lat);
        if let Some([u, v]) = rig.pixel_from_direction(e) {
            let f = rig.mirror().focus();
            let mut last = f64::INFINITY;
            for k in 3..=12 {
                let r = 10f64.powi(k);
                let Some(p) = rig.project_point(f + e * r).and_then(|t| t.pixel) else {
                    // Near a bound the finite point may fall just outside; only far away counts.
                    prop_assert!(k < 6, "lon {lon} lat {lat}: no pixel at {r:e} mm");
                    continue;
                };
                let err = (p[0] - u).abs().max((p[1] - v).abs());
                // Parallax of a non-central cylinder ray shrinks like 1/r; the bowl is exact.
                prop_assert!(err <= last * 1.0001 + 1e-9, "not converging at r = {r:e}: {err:e}");
                if e.z < 0.0 {
                    prop_assert!(err <= 1e-9, "bowl single viewpoint: {err:e} px at {r:e} mm");
                }
                last = err;
            }
            prop_assert!(last <= 1e-6, "lon {lon} lat {lat}: {last:e} px at 1e12 mm");
        }
    }

    #[test]
    fn nothing_is_ever_nan(x in -10.0f64..10.0, y in -10.0f64..10.0, z in -10.0f64..10.0) {
        let rig = rig();
        let d = Vec3::new(x, y, z);
        if let Some(t) = rig.trace_camera_ray(d) {
            prop_assert!(t.hit_mm.is_finite() && t.world_dir.is_finite());
        }
        if let Some(t) = rig.project_direction(d) {
            prop_assert!(t.hit_mm.is_finite() && t.camera_ray.is_finite());
            if let Some(p) = t.pixel { prop_assert!(p[0].is_finite() && p[1].is_finite()); }
        }
        if let Some(t) = rig.project_point(d * 100.0) {
            prop_assert!(t.hit_mm.is_finite());
        }
    }
}

#[test]
fn degenerate_inputs_are_none_not_nan() {
    let rig = rig();
    for d in [
        Vec3::ZERO,
        Vec3::new(0.0, -1.0, 0.0),
        Vec3::new(f64::NAN, 1.0, 0.0),
        Vec3::new(0.0, f64::INFINITY, 0.0),
        Vec3::new(1.0, 0.0, 0.0),
    ] {
        assert!(rig.trace_camera_ray(d).is_none(), "{d:?}");
    }
    // Straight up is parallel to the cylinder's rulings; straight down is the bowl's axis point.
    assert!(rig.project_direction(Vec3::new(0.0, 0.0, 1.0)).is_none());
    let down = rig.project_direction(Vec3::new(0.0, 0.0, -1.0)).expect("nadir is seen");
    assert_eq!(down.section, Section::Bowl);
    assert!(rig.project_point(rig.mirror().focus()).is_none());
    assert!(rig.pixel_from_direction(Vec3::new(f64::NAN, 0.0, 0.0)).is_none());
}

#[test]
fn cylinder_finite_point_matches_effective_viewpoint_form() {
    // Paper eq. 6 written with the effective viewpoint E: z_C = O_z·|C−E|/|O−E| in plan.
    let rig = rig();
    for (x, y, z) in [(300.0, -800.0, 400.0), (-1500.0, 200.0, 100.0), (50.0, -300.0, 10.0)] {
        let o = Vec3::new(x, y, z);
        let t = rig.project_point(o).expect("seen");
        assert_eq!(t.section, Section::Cylinder);
        let e = rig.effective_viewpoint(t.hit_mm).expect("E");
        let plan = |p: Vec3| Vec3::new(p.x, p.y, 0.0);
        let ce = (plan(t.hit_mm) - plan(e)).length();
        let oe = (plan(o) - plan(e)).length();
        assert!((t.hit_mm.z - o.z * ce / oe).abs() <= 1e-12, "{o:?}");
        // E, C and O are collinear in plan.
        let cross = (plan(t.hit_mm) - plan(e)).cross(plan(o) - plan(e)).length();
        assert!(cross <= 1e-9 * oe * ce, "{o:?}");
        // And E lies at F'’s distance from C.
        let fp = rig.mirror().pinhole();
        assert!(((t.hit_mm - e).length() - (t.hit_mm - fp).length()).abs() <= 1e-12);
    }
}

#[test]
fn lon_lat_conventions() {
    // lon 0 looks back toward the camera (−y), +90° is +x.
    let (lon, lat) = lon_lat(Vec3::new(0.0, -1.0, 0.0));
    assert_eq!((lon, lat), (0.0, 0.0));
    let (lon, _) = lon_lat(Vec3::new(1.0, 0.0, 0.0));
    assert!((lon - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    let e = dir_from_lon_lat(0.7, -0.3);
    let (lon, lat) = lon_lat(e);
    assert!((lon - 0.7).abs() < 1e-15 && (lat + 0.3).abs() < 1e-15);
}
