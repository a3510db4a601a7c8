//! Maps against the exact model, validity, NaN-freedom, and the Mercator/seam edge cases.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_restore::{
    mercator_lat, mercator_y, Config, FixedMap, MapBuilder, Restorer, ViewConfig, INTERPOLATED, INVALID,
};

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

fn check_maps(r: &Restorer, view: &str, step: usize) {
    let b = r.builder(view).unwrap();
    let g = b.geometry();
    let fm = b.float_map();
    let xm = b.fixed_map();
    let mut valid = 0;
    for j in (0..g.height).step_by(step) {
        for i in (0..g.width).step_by(step) {
            let k = (j * g.width + i) as usize;
            let (x, y) = (fm.map_x[k], fm.map_y[k]);
            assert!(x.is_finite() && y.is_finite());
            match b.exact(i, j) {
                Some([u, v]) => {
                    valid += 1;
                    assert_eq!((x, y), (u as f32, v as f32), "{view} ({i}, {j})");
                    assert!((f64::from(x) - u).abs() <= F32_TOL_PX && (f64::from(y) - v).abs() <= F32_TOL_PX);
                    let c = xm.coord(k).expect("fixed cell valid");
                    assert!(
                        (c[0] - u).abs() <= FIXED_TOL_PX && (c[1] - v).abs() <= FIXED_TOL_PX,
                        "{view} ({i}, {j})"
                    );
                    // Valid coordinates are on the sensor.
                    assert!(
                        u >= -0.5
                            && v >= -0.5
                            && u <= f64::from(g.src_width) - 0.5
                            && v <= f64::from(g.src_height) - 0.5
                    );
                }
                None => {
                    assert_eq!((x, y), (-1.0, -1.0), "{view} ({i}, {j}) invalid must be -1");
                    assert_eq!(xm.frac[k] & INVALID, INVALID);
                }
            }
        }
    }
    assert!(valid > 0, "{view}: no valid pixel");
}

#[test]
fn maps_equal_the_exact_model() {
    let r = deploy("paper");
    for v in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
        check_maps(&r, v, 1);
    }
    for name in ["720p", "1080p"] {
        let r = deploy(name);
        for v in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
            check_maps(&r, v, 7);
        }
    }
}

#[test]
fn view_targets_match_optics_forward() {
    // The map builder's exact coordinate is the optics forward model of the view's direction.
    let r = deploy("paper");
    let b = r.builder("panorama").unwrap();
    let p = b.prepared();
    for (i, j) in [(0, 0), (320, 180), (639, 359), (100, 300), (500, 50)] {
        let want = match p.target(i, j) {
            mirrorview_restore::Target::Direction(d) => r.rig.pixel_for_direction(d),
            mirrorview_restore::Target::Point(_) => unreachable!("panorama targets are directions"),
        };
        assert_eq!(b.exact(i, j), want);
    }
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
        let mirrorview_restore::Target::Direction(d) = p.target(10, j) else { unreachable!() };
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
