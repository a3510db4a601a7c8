//! Maps against the exact model, validity, NaN-freedom, and the Mercator/seam edge cases.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_optics::Target;
use mirrorview_optics::Vec3;
use mirrorview_restore::fixed::{INTERPOLATED, INVALID};
use mirrorview_restore::projection::{mercator_lat, mercator_y};
use mirrorview_restore::{Config, FixedMap, MapBuilder, Restorer, ViewConfig};

fn deploy(name: &str) -> Restorer {
    let text = match name {
        "paper" => include_str!("../../../deploy/paper-table1.toml"),
        "720p" => include_str!("../../../deploy/hd-720p.toml"),
        _ => include_str!("../../../deploy/hd-1080p.toml"),
    };
    toml::from_str::<Config>(text).unwrap().build().unwrap()
}

/// Half an f32 ulp at 2048 px: `2^-13`. The f32 map is the f64 coordinate correctly rounded, so
/// its error is at most this; the 1e-6 px is below f32's resolution above 16 px, and is met
/// by the f64 coordinates the maps are built from (checked against optics in `view_targets`).
const F32_TOL_PX: f64 = 1.0 / 8192.0;
/// Fixed point stores round(32·x)/32: at most 1/64 px off (plus f64 rounding).
const FIXED_TOL_PX: f64 = 1.0 / 64.0 + 1e-9;

/// The angle (rad) between the world ray the backward model traces from source pixel `(u, v)`
/// and the view's target for that output pixel; `None` when the backward model sees nothing
/// there. A direction target is compared with the world ray's direction; a point target (ground
/// views) with the direction from the world ray's origin (F for the bowl, the hit point for the
/// cylinder, whose rays share no viewpoint) to the point.
fn backward_angle(r: &Restorer, target: &Target, u: f64, v: f64) -> Option<f64> {
    let t = r.rig.trace_pixel(u, v)?;
    let want = match *target {
        Target::Direction(d) => d,
        Target::Point(p) => p - t.world_origin_mm,
    }
    .normalized()?;
    // atan2(|a × b|, a · b): accurate for small angles, unlike acos.
    Some(t.world_dir.cross(want).length().atan2(t.world_dir.dot(want)))
}

/// How fast the backward model's world ray turns per source pixel at `(u, v)` (rad/px), from
/// steps of `H` px in u and v (the side that stays on the mirror).
fn angle_per_px(r: &Restorer, u: f64, v: f64) -> f64 {
    const H: f64 = 1e-3;
    let dir = |u: f64, v: f64| r.rig.trace_pixel(u, v).map(|t| t.world_dir);
    let Some(here) = dir(u, v) else { return 0.0 };
    let turn = |d: Option<Vec3>| d.map(|d| here.cross(d).length().atan2(here.dot(d)) / H);
    let du = turn(dir(u + H, v)).or_else(|| turn(dir(u - H, v))).unwrap_or(0.0);
    let dv = turn(dir(u, v + H)).or_else(|| turn(dir(u, v - H))).unwrap_or(0.0);
    du.max(dv)
}

/// Checks a view's maps through the *other* model: every valid entry's stored source pixel,
/// traced backward (pixel → camera ray → mirror → world), must see the view's target for that
/// output pixel — the maps are built with the forward model (world → pixel), so this is an
/// independent check, not the map compared with how it was made. Tolerance per pixel: the
/// storage's rounding (f32: `F32_TOL_PX`; fixed point: `FIXED_TOL_PX`) times how fast the world
/// ray turns per pixel there, ×2 for the two coordinates, plus `ANGLE_FLOOR_RAD` for the f64
/// solves.
fn check_maps(r: &Restorer, view: &str, step: usize) -> (usize, f64) {
    /// The backward and forward f64 solves agree to ~1e-13 rad (crates/optics tests); this
    /// leaves room for the pixel ↔ ray conversions.
    const ANGLE_FLOOR_RAD: f64 = 1e-10;
    let b = r.builder(view).unwrap();
    let g = b.geometry();
    let p = b.prepared();
    let fm = b.float_map();
    let xm = b.fixed_map();
    let mut valid = 0;
    let mut worst_ratio = 0f64;
    for j in (0..g.height).step_by(step) {
        for i in (0..g.width).step_by(step) {
            let k = (j * g.width + i) as usize;
            let (x, y) = (fm.map_x[k], fm.map_y[k]);
            assert!(x.is_finite() && y.is_finite(), "{view} ({i}, {j}): NaN or infinite");
            if (x, y) == (-1.0, -1.0) {
                assert_eq!(xm.frac[k] & INVALID, INVALID, "{view} ({i}, {j}): fixed valid, float invalid");
                assert!(b.exact(i, j).is_none(), "{view} ({i}, {j}): stored invalid, yet seen");
                continue;
            }
            valid += 1;
            let (u, v) = (f64::from(x), f64::from(y));
            // Valid coordinates are on the sensor.
            assert!(
                u >= -0.5
                    && v >= -0.5
                    && u <= f64::from(g.src_width) - 0.5
                    && v <= f64::from(g.src_height) - 0.5,
                "{view} ({i}, {j}): ({u}, {v}) off the sensor"
            );
            let target = p.target(i, j);
            let sens = angle_per_px(r, u, v);
            let angle = backward_angle(r, &target, u, v)
                .unwrap_or_else(|| panic!("{view} ({i}, {j}): the map's pixel ({u}, {v}) sees nothing"));
            let tol = 2.0 * F32_TOL_PX * sens + ANGLE_FLOOR_RAD;
            assert!(
                angle <= tol,
                "{view} ({i}, {j}): f32 map pixel ({u}, {v}) sees {angle:e} rad off (tol {tol:e})"
            );
            worst_ratio = worst_ratio.max(angle / tol);
            let c = xm.coord(k).expect("fixed cell valid");
            if let Some(angle) = backward_angle(r, &target, c[0], c[1]) {
                let tol = 2.0 * FIXED_TOL_PX * angle_per_px(r, c[0], c[1]).max(sens) + ANGLE_FLOOR_RAD;
                assert!(
                    angle <= tol,
                    "{view} ({i}, {j}): fixed map pixel {c:?} sees {angle:e} rad off (tol {tol:e})"
                );
            } else {
                // Rounded to 1/32 px, a pixel at the very rim may step off the mirror: within
                // the rounding of the f32 one, which does see it.
                assert!(
                    (c[0] - u).abs() <= FIXED_TOL_PX + F32_TOL_PX
                        && (c[1] - v).abs() <= FIXED_TOL_PX + F32_TOL_PX
                );
            }
        }
    }
    assert!(valid > 0, "{view}: no valid pixel");
    (valid, worst_ratio)
}

#[test]
fn maps_agree_with_the_backward_model() {
    let r = deploy("paper");
    for v in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
        let (n, worst) = check_maps(&r, v, 1);
        eprintln!("paper {v}: {n} valid pixels, worst error {worst:.3} of its tolerance");
    }
    for name in ["720p", "1080p"] {
        let r = deploy(name);
        for v in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
            check_maps(&r, v, 7);
        }
    }
}

#[test]
fn a_wrong_map_fails_the_backward_check() {
    // The check can fail: a map pixel moved by 0.05 px (far less than the fixed-point map's
    // 1/64 px would hide in a bigger tolerance, far more than f32 rounding) is caught.
    let r = deploy("paper");
    let b = r.builder("panorama").unwrap();
    let fm = b.float_map();
    let (i, j) = (320u32, 180u32);
    let k = (j * b.geometry().width + i) as usize;
    let (u, v) = (f64::from(fm.map_x[k]) + 0.05, f64::from(fm.map_y[k]));
    let angle = backward_angle(&r, &b.prepared().target(i, j), u, v).unwrap();
    let tol = 2.0 * F32_TOL_PX * angle_per_px(&r, u, v) + 1e-10;
    assert!(angle > 10.0 * tol, "a 0.05 px error gives {angle:e} rad against a tolerance of {tol:e}");
}

#[test]
fn fixed_from_float_matches_convert_maps_rule() {
    let r = deploy("paper");
    let b = r.builder("blindspot-right").unwrap();
    let f = b.float_map();
    let x: FixedMap = f.to_fixed();
    for k in (0..f.map_x.len()).step_by(13) {
        if f.map_x[k] == -1.0 {
            assert_eq!(x.frac[k] & INVALID, INVALID);
            continue;
        }
        let xs = (f.map_x[k] * 32.0).round_ties_even() as i32;
        let ys = (f.map_y[k] * 32.0).round_ties_even() as i32;
        assert_eq!(x.xy[k], [(xs >> 5) as i16, (ys >> 5) as i16]);
        assert_eq!(x.frac[k], (((ys & 31) << 5) | (xs & 31)) as u16);
    }
}

#[test]
fn sub_maps_interpolate_within_bounds_and_keep_validity_exact() {
    let r = deploy("paper");
    for view in ["panorama", "blindspot-left", "reverse"] {
        let b = r.builder(view).unwrap();
        let g = b.geometry();
        for step in [4, 8, 16] {
            let s = b.sub_map(step);
            assert!(s.nodes.iter().all(|n| n[0].is_finite() && n[1].is_finite()));
            assert!(s.cells.contains(&INTERPOLATED), "{view} sub{step}: nothing interpolated");
            let mut worst = 0f64;
            for j in 0..g.height {
                for i in 0..g.width {
                    let (e, c) = (b.exact(i, j), s.coord(i, j));
                    // Cells at the edge of what the mirror sees are stored exactly: validity agrees
                    // everywhere except inside a cell whose four nodes are valid yet a pixel is not.
                    assert_eq!(e.is_some(), c.is_some(), "{view} sub{step} ({i}, {j})");
                    if let (Some(e), Some(c)) = (e, c) {
                        worst = worst.max((e[0] - c[0]).abs().max((e[1] - c[1]).abs()));
                    }
                }
            }
            // Interpolation error grows with the step squared and the view's curvature (measured:
            // docs/accuracy-vs-time.md; the ground view near the nadir curves most, 0.56 px at 16).
            // Bound: under 0.1 px at step 4, under 1 px at 16.
            let bound = if step == 4 { 0.1 } else { 1.0 };
            assert!(worst < bound, "{view} sub{step}: worst {worst} px");
        }
    }
}

fn view_on(r: &Restorer, cfg: ViewConfig) -> MapBuilder<'_> {
    let v = cfg.build().unwrap();
    // Leak: a test-local view that outlives the builder borrowing it.
    let v: &'static mirrorview_restore::View = Box::leak(Box::new(v));
    MapBuilder::new(&r.rig, v, &r.mount)
}

fn mercator(lat: [f64; 2], w: u32, h: u32) -> ViewConfig {
    ViewConfig {
        name: "m".into(),
        kind: "mercator".into(),
        lon_deg: Some([-100.0, 100.0]),
        lat_deg: Some(lat),
        width: w,
        height: h,
        ..ViewConfig::default()
    }
}

#[test]
fn mercator_near_the_poles_is_finite_and_exact() {
    let r = deploy("paper");
    let (lo, hi) = (-89.999_999, 89.999_999);
    let b = view_on(&r, mercator([lo, hi], 64, 4096));
    let f = b.float_map();
    assert!(f.map_x.iter().chain(&f.map_y).all(|v| v.is_finite()));
    // The rows span exactly [y(lat_min), y(lat_max)]: the first and last row centres sit half a
    // row inside the edges, and the edges' latitudes are the configured ones.
    let (y0, y1) = (mercator_y(lo.to_radians()), mercator_y(hi.to_radians()));
    assert!(y0.is_finite() && y1.is_finite());
    assert!((mercator_lat(y1).to_degrees() - hi).abs() < 1e-9);
    assert!((mercator_lat(y0).to_degrees() - lo).abs() < 1e-9);
    // Latitude of row 0's centre, from the prepared view's direction.
    let p = b.prepared();
    let dy = (y1 - y0) / 4096.0;
    for (j, want_y) in [(0u32, y1 - 0.5 * dy), (4095, y0 + 0.5 * dy), (2048, y1 - 2048.5 * dy)] {
        let Target::Direction(d) = p.target(10, j) else { unreachable!() };
        let lat = d.z.atan2(d.x.hypot(d.y));
        assert!((lat - mercator_lat(want_y)).abs() < 1e-12, "row {j}");
    }
    // atanh(sin lat) is the same as ln tan(π/4 + lat/2), without the cancellation near the pole.
    for lat in [-1.5, -0.5, 0.0, 0.7, 1.2] {
        let classic = (std::f64::consts::FRAC_PI_4 + 0.5 * lat).tan().ln();
        assert!((mercator_y(lat) - classic).abs() < 1e-12);
    }
}

#[test]
fn panorama_is_continuous_across_the_seam_row() {
    // Two rows straddling latitude 0 by ±1e-9°: the cylinder above, the bowl below, the same
    // source point to within the derivative times the step.
    let r = deploy("paper");
    let b = view_on(&r, mercator([-1e-9, 1e-9], 200, 2));
    for i in 0..200 {
        match (b.exact(i, 0), b.exact(i, 1)) {
            (Some(a), Some(c)) => {
                assert!((a[0] - c[0]).abs() < 1e-6 && (a[1] - c[1]).abs() < 1e-6, "col {i}: {a:?} {c:?}")
            }
            (None, None) => {}
            (a, c) => panic!("col {i}: seam validity differs {a:?} {c:?}"),
        }
    }
}

/// A real unit's config: the deploy file with `[mirror.pose]` and `[camera] k1` set.
fn unit(name: &str, rotation_deg: [f64; 3], decenter_mm: [f64; 3], k1: f64) -> Restorer {
    let text = match name {
        "paper" => include_str!("../../../deploy/paper-table1.toml"),
        _ => include_str!("../../../deploy/hd-720p.toml"),
    };
    let mut cfg = toml::from_str::<Config>(text).unwrap();
    cfg.mirror.pose = Some(mirrorview_optics::PoseConfig { rotation_deg, decenter_mm });
    cfg.camera.k1 = k1;
    cfg.build().unwrap()
}

#[test]
fn a_real_units_maps_agree_with_its_backward_model() {
    // The backward check above runs through `Rig::trace_pixel`, which undoes the lens and traces
    // the posed mirror's generic ray–quadric path: independent of the forward Newton solve the
    // maps are built with.
    let r = unit("paper", [0.5, 0.3, -0.2], [0.5, 0.2, 0.3], -0.1);
    for v in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
        let (n, worst) = check_maps(&r, v, 3);
        assert!(n > 10_000, "{v}: {n} valid");
        eprintln!("unit {v}: {n} valid, worst {worst:.3} of the tolerance");
        assert_eq!(r.builder(v).unwrap().not_converged(), 0, "{v}");
    }
    // The limits of the validated range.
    let r = unit("paper", [5.0, -5.0, 5.0], [5.0, -5.0, 5.0], 0.0);
    let (n, _) = check_maps(&r, "panorama", 5);
    assert!(n > 1000, "{n}");
}

#[test]
fn a_zero_pose_and_no_distortion_build_the_nominal_maps_bit_for_bit() {
    let nominal = deploy("paper");
    let zero = unit("paper", [0.0; 3], [0.0; 3], 0.0);
    for v in ["panorama", "reverse"] {
        let (a, b) = (nominal.builder(v).unwrap().fixed_map(), zero.builder(v).unwrap().fixed_map());
        assert!(a == b, "{v}: the zero pose changed the fixed map");
        let (a, b) = (nominal.builder(v).unwrap().float_map(), zero.builder(v).unwrap().float_map());
        assert!(
            a.map_x.iter().zip(&b.map_x).all(|(x, y)| x.to_bits() == y.to_bits())
                && a.map_y.iter().zip(&b.map_y).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{v}: the zero pose changed the f32 map"
        );
    }
}

#[test]
fn a_folding_lens_in_the_config_is_a_named_error() {
    let mut cfg = toml::from_str::<Config>(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    cfg.camera.k1 = -1.0;
    let e = cfg.build().unwrap_err().to_string();
    assert!(e.contains("folds the image"), "{e}");
    cfg.camera.k1 = 0.0;
    cfg.mirror.pose =
        Some(mirrorview_optics::PoseConfig { rotation_deg: [0.0, 6.0, 0.0], decenter_mm: [0.0; 3] });
    let e = cfg.build().unwrap_err().to_string();
    assert!(e.contains("mirror.pose.rotation_deg[1] = 6: must be in [-5, 5] degrees"), "{e}");
}
