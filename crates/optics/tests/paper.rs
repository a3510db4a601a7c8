//! Paper reproduction (Table 1 → Section V figures) and the validation of every config field.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_optics::{Camera, CameraConfig, Error, Mirror, MirrorConfig, OpticsConfig, Rig};

#[test]
fn table1_design_figures() {
    let d = Rig::paper_table1().design_figures();
    // 2α = 40.08° (paper), ±0.01.
    assert!((d.lens_fov_deg - 40.08).abs() <= 0.01, "2α = {}", d.lens_fov_deg);
    // 2β = 213.73° exactly from Table 1 (±0.02). The paper writes 213.8° because it rounds
    // β = 106.86° to 106.9° before doubling.
    assert!((d.horizontal_fov_deg - 213.73).abs() <= 0.02, "2β = {}", d.horizontal_fov_deg);
    // Vertical 126.9° (±0.05): up = α = 20.04° (lens-limited, γ = α in the paper), down = −β.
    // The paper's 126.94 is 20.04 + 106.9 with β rounded; the exact sum is 126.906.
    assert!((d.vertical_fov_deg - 126.9).abs() <= 0.05, "vertical = {}", d.vertical_fov_deg);
    assert!((d.vertical_up_deg - 20.04).abs() <= 0.01);
    assert!((d.vertical_down_deg + 106.86).abs() <= 0.02);
    // Image circle: 2·497·tan(20.04°) ≈ 362 px across (docs/DESIGN.md §2).
    assert!((2.0 * d.image_circle_radius_px - 362.6).abs() <= 0.5);
    assert!(d.lens_circle_on_sensor);
    // Each section is half the disc: the seam is the centre row.
    let (cyl, bowl) = (d.cylinder.bounds_px.expect("cyl"), d.bowl.bounds_px.expect("bowl"));
    assert_eq!(cyl[3], 239);
    assert_eq!(bowl[1], 240);
    let half_disc = std::f64::consts::PI * d.image_circle_radius_px.powi(2) / 2.0;
    for n in [d.cylinder.pixels, d.bowl.pixels] {
        assert!((n as f64 - half_disc).abs() / half_disc < 0.01, "{n} vs {half_disc}");
    }
}

#[test]
fn table1_constants_pass_validation() {
    let cfg = OpticsConfig::paper_table1();
    let m = cfg.mirror.build().expect("table 1 is valid");
    assert_eq!(m, Mirror::paper_table1());
    assert_eq!(cfg.camera.build().expect("camera"), Camera::paper_table1());
}

#[test]
fn shipped_config_is_table1() {
    // The file also holds views (restore's part); take the optics tables.
    let text = include_str!("../../../deploy/paper-table1.toml");
    let table: toml::Table = toml::from_str(text).expect("parses");
    let cfg = OpticsConfig {
        mirror: table["mirror"].clone().try_into().expect("mirror table"),
        camera: table["camera"].clone().try_into().expect("camera table"),
    };
    assert_eq!(cfg, OpticsConfig::paper_table1());
}

fn field_of(err: Error) -> String {
    match err {
        Error::OutOfRange { field, .. } => field.to_owned(),
        Error::RimBeyondAsymptote { .. } => "mirror.w_mm".to_owned(),
        Error::DistortionFolds { .. } => "camera.k1".to_owned(),
    }
}

#[test]
fn every_invalid_mirror_field_is_named() {
    let ok = OpticsConfig::paper_table1().mirror;
    let cases: Vec<(&str, MirrorConfig)> = vec![
        ("mirror.a_mm", MirrorConfig { a_mm: 0.0, ..ok }),
        ("mirror.a_mm", MirrorConfig { a_mm: f64::NAN, ..ok }),
        ("mirror.b_mm", MirrorConfig { b_mm: -1.0, ..ok }),
        ("mirror.b_mm", MirrorConfig { b_mm: f64::INFINITY, ..ok }),
        ("mirror.h1_mm", MirrorConfig { h1_mm: 0.0, ..ok }),
        ("mirror.h2_mm", MirrorConfig { h2_mm: -3.0, ..ok }),
        ("mirror.h2_mm", MirrorConfig { h2_mm: 30.000001, ..ok }),
        ("mirror.w_mm", MirrorConfig { w_mm: 0.0, h2_mm: 1.0, ..ok }),
        ("mirror.w_mm", MirrorConfig { w_mm: 1e300, ..ok }),
    ];
    for (field, cfg) in cases {
        let err = cfg.build().expect_err(field);
        let msg = err.to_string();
        assert_eq!(field_of(err), field, "{msg}");
        assert!(msg.starts_with(field), "message names the key: {msg}");
        assert!(msg.contains("must be"), "message gives the range: {msg}");
    }
}

#[test]
fn every_invalid_camera_field_is_named() {
    let ok = OpticsConfig::paper_table1().camera;
    let cases: Vec<(&str, CameraConfig)> = vec![
        ("camera.focal_px", CameraConfig { focal_px: 0.0, ..ok }),
        ("camera.focal_px", CameraConfig { focal_px: f64::NAN, ..ok }),
        ("camera.width", CameraConfig { width: 0, ..ok }),
        ("camera.height", CameraConfig { height: 20000, ..ok }),
        ("camera.cx", CameraConfig { cx: 640.0, ..ok }),
        ("camera.cy", CameraConfig { cy: -1.0, ..ok }),
        ("camera.cy", CameraConfig { cy: f64::INFINITY, ..ok }),
        ("camera.lens_half_fov_deg", CameraConfig { lens_half_fov_deg: Some(90.0), ..ok }),
        ("camera.lens_half_fov_deg", CameraConfig { lens_half_fov_deg: Some(0.0), ..ok }),
        ("camera.fy_px", CameraConfig { fy_px: Some(0.0), ..ok }),
        ("camera.fy_px", CameraConfig { fy_px: Some(497.0 * 2.01), ..ok }),
        ("camera.fy_px", CameraConfig { fy_px: Some(f64::NAN), ..ok }),
    ];
    for (field, cfg) in cases {
        let err = cfg.build().expect_err(field);
        let msg = err.to_string();
        assert_eq!(field_of(err), field, "{msg}");
        assert!(msg.starts_with(field) && msg.contains("must be"), "{msg}");
    }
}

/// `fy_px`: absent is square pixels (and stays absent when written back); given, a pixel's ray
/// divides v by it — `(u − cx)/fx, 1, −(v − cy)/fy` by hand — and the ray's pixel inverts that; a
/// distortion that does not fold over the square sensor may fold over the taller one's extent.
#[test]
fn fy_px_is_the_focal_length_along_v() {
    let ok = OpticsConfig::paper_table1().camera;
    assert_eq!(ok.build().unwrap().fy_px(), 497.0);
    assert!(!toml::to_string(&ok).unwrap().contains("fy_px"));
    let text = "focal_px = 497.0\nfy_px = 499.0\ncx = 319.5\ncy = 239.5\nwidth = 640\nheight = 480\n";
    let cfg: CameraConfig = toml::from_str(text).unwrap();
    let cam = cfg.build().unwrap();
    assert_eq!((cam.focal_px(), cam.fy_px(), cam.aspect()), (497.0, 499.0, 499.0 / 497.0));
    assert_eq!(toml::from_str::<CameraConfig>(&toml::to_string(&cfg).unwrap()).unwrap(), cfg);
    let (u, v) = (101.25, 402.5);
    let d = cam.ray_from_pixel(u, v);
    assert_eq!((d.x, d.y, d.z), ((u - 319.5) / 497.0, 1.0, -(v - 239.5) / 499.0));
    let [bu, bv] = cam.pixel_from_ray(d * 3.0).unwrap();
    assert!((bu - u).abs() < 1e-12 && (bv - v).abs() < 1e-12, "{bu} {bv}");
    // The same through a distorted lens.
    let dist = mirrorview_optics::Distortion::new(-0.1, 0.02, 5e-4, -3e-4).unwrap();
    let cam = cam.with_distortion(dist).unwrap();
    let d = cam.undistorted_ray(u, v).unwrap();
    let [bu, bv] = cam.pixel_from_ray(d).unwrap();
    assert!((bu - u).abs() < 1e-9 && (bv - v).abs() < 1e-9, "{bu} {bv}");
    // With k1 < 0 the distorted radius r(1 + k1 r²) peaks at (2/3)/√(−3 k1): for k1 = −0.15 at
    // 0.99 — beyond the square sensor's corner ((320² + 240²)^½ / 497 = 0.80), short of the
    // corner of one imaged with fy = fx / 2 ((0.644² + 0.966²)^½ = 1.16).
    let mild = mirrorview_optics::Distortion::new(-0.15, 0.0, 0.0, 0.0).unwrap();
    let square = OpticsConfig::paper_table1().camera.build().unwrap().with_distortion(mild).unwrap();
    let err = square.with_fy(497.0 / 2.0).unwrap_err().to_string();
    assert!(err.contains("fold"), "{err}");
}

#[test]
fn unknown_keys_are_rejected_by_name() {
    let text = include_str!("../../../deploy/paper-table1.toml").replace("w_mm", "width_mm");
    let err = toml::from_str::<OpticsConfig>(&text).expect_err("unknown key").to_string();
    assert!(err.contains("width_mm"), "{err}");
}
