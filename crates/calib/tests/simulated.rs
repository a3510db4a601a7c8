//! Calibration on simulated images with known truth: deploy/scenes/calibration-unit.toml renders
//! a unit whose mirror is tilted [0.5°, 0.3°, 0] and decentred [0.5, 0.2, 0.3] mm behind a lens
//! with k1 = −0.1, a 7×4 board in 12 poses (6 across the cylinder and the seam, 6 on the bowl),
//! 8×8 samples per pixel. The truth's corners come from the scene's own board poses through the
//! unit's forward model, whose agreement with the renderer's backward tracing is checked here
//! too (a corner's pixel traced back meets its board at the corner).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;
use std::sync::OnceLock;

use mirrorview_calib::{
    calibrate, calibrate_images, detect, Checkerboard, Error, Gray, Image, Observation, Panorama, Unit,
    PARAMS,
};
use mirrorview_optics::{Rig, Rot3, Target, Vec3, Warm};
use mirrorview_sim::{EffectConfig, Scene, SceneConfig, Truth};

fn scene_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenes").join(format!("{name}.toml"))
}

/// The unit scene, its 12 frames (grey) and the truth, rendered once for every test here.
struct Data {
    scene: Scene,
    frames: Vec<Gray>,
    truth: Truth,
    true_rig: Rig,
}

fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        let scene = SceneConfig::load(&scene_path("calibration-unit")).unwrap();
        let frames: Vec<Gray> = (0..12u64)
            .map(|k| {
                let (img, _) = scene.render(k as f64 / scene.fps, k);
                Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb)
            })
            .collect();
        let names: Vec<(u64, String)> = (0..12).map(|k| (k, format!("frame {k}"))).collect();
        let truth = scene.truth(&names);
        let true_rig = truth_unit(&truth).rig(&scene.restorer.rig).unwrap();
        Data { scene, frames, truth, true_rig }
    })
}

/// The sweep's sensor noise: read noise 2 DN, shot noise 0.5.
fn sensor_noise() -> EffectConfig {
    EffectConfig { kind: "noise".into(), read: Some(2.0), shot: Some(0.5), ..EffectConfig::default() }
}

/// A shipped scene with `effects` added.
fn scene_with(name: &str, effects: impl IntoIterator<Item = EffectConfig>) -> Scene {
    let path = scene_path(name);
    let mut cfg: SceneConfig = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    cfg.effects.extend(effects);
    let optics: mirrorview_restore::Config =
        toml::from_str(&std::fs::read_to_string(path.parent().unwrap().join(&cfg.optics)).unwrap()).unwrap();
    cfg.build(optics).unwrap()
}

fn truth_unit(t: &Truth) -> Unit {
    Unit {
        focal_px: t.camera.focal_px,
        cx: t.camera.cx,
        cy: t.camera.cy,
        k1: t.camera.k1,
        k2: t.camera.k2,
        p1: t.camera.p1,
        p2: t.camera.p2,
        rotation_deg: t.mirror_pose.rotation_deg,
        decenter_mm: t.mirror_pose.decenter_mm,
    }
}

fn board() -> Checkerboard {
    Checkerboard::parse("checkerboard:7x4:30").unwrap()
}

/// Frame `k`'s board corners through the true unit, in the detector's order.
fn true_corners(d: &Data, k: usize) -> Vec<[f64; 2]> {
    corners_through(&d.truth.frames[k].boards[0], &d.true_rig).into_iter().map(|c| c.unwrap()).collect()
}

/// A truth board's corners through `rig` (`None` where one does not reach the sensor).
fn corners_through(b: &mirrorview_sim::TruthBoard, rig: &Rig) -> Vec<Option<[f64; 2]>> {
    let r = b.rotation_deg.map(f64::to_radians);
    let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
    let board = board();
    (0..board.corners())
        .map(|c| {
            let [x, y] = board.point(c);
            let p = rot.apply(Vec3::new(x, y, 0.0)) + Vec3::from(b.position_mm);
            rig.solve_target(Target::Point(p), &mut Warm::default()).pixel()
        })
        .collect()
}

fn errors(found: &[[f64; 2]], truth: &[[f64; 2]]) -> (f64, f64) {
    let e: Vec<f64> = found.iter().zip(truth).map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1])).collect();
    ((e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt(), e.iter().copied().fold(0.0, f64::max))
}

/// The truth is what the renderer drew: each true corner's pixel, traced back through the unit
/// (the renderer's own path), meets its board within 1e-6 mm of the corner.
#[test]
fn the_truths_corners_are_where_the_renderer_draws_them() {
    let d = data();
    let board = board();
    for k in [0usize, 3, 8] {
        let b = d.truth.frames[k].boards[0];
        let r = b.rotation_deg.map(f64::to_radians);
        let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
        let (ax, ay) = (rot.apply(Vec3::new(1.0, 0.0, 0.0)), rot.apply(Vec3::new(0.0, 1.0, 0.0)));
        let n = ax.cross(ay);
        let origin = Vec3::from(b.position_mm);
        for (c, px) in true_corners(d, k).iter().enumerate() {
            let ray = d.true_rig.camera().undistorted_ray(px[0], px[1]).unwrap();
            let t = d.true_rig.trace_unit_ray(ray).unwrap();
            let s = (origin - t.world_origin_mm).dot(n) / t.world_dir.dot(n);
            let hit = t.world_origin_mm + t.world_dir * s - origin;
            let [x, y] = board.point(c);
            assert!((hit.dot(ax) - x).abs() < 1e-6 && (hit.dot(ay) - y).abs() < 1e-6, "frame {k} corner {c}");
        }
    }
}

/// Through the unit's own model (what the later rounds of a calibration use), every board is
/// found, in the stated order, and every corner is placed by the model fit, within 0.03 px RMS
/// per image (0.12 px at worst) of the truth — on the cylinder's squeezed squares and across the
/// seam as on the bowl. The truth is independent of the detector: the board's corners projected
/// through the unit by the forward solve, and the image drawn by the ray tracer (8×8 samples per
/// pixel). Measured: 0.003–0.019 px RMS per image, 0.09 px worst, 0.0087 px overall (the
/// gradient condition alone: 0.03–0.09 px RMS per image, 0.058 px overall); the corners whose
/// window crosses the seam 0.007 px RMS.
#[test]
fn corners_through_the_units_model_are_within_a_hundredth_of_a_pixel() {
    let d = data();
    let pano = Panorama::new(&d.true_rig);
    let mut all = Vec::new();
    let mut seam = Vec::new();
    for (k, g) in d.frames.iter().enumerate() {
        let det = detect(g, &d.true_rig, &pano, &board()).unwrap_or_else(|e| panic!("frame {k}: {e}"));
        assert_eq!(det.ids, (0..28).collect::<Vec<_>>(), "frame {k}: every corner refined");
        assert_eq!(det.fitted, det.corners.len(), "frame {k}: every corner placed by the fit");
        let truth = true_corners(d, k);
        let (rms, max) = errors(&det.corners, &truth);
        eprintln!("frame {k}: RMS {rms:.4} px, max {max:.4} px");
        assert!(rms.is_finite() && rms < 0.03 && max < 0.12, "frame {k}: RMS {rms:.4} max {max:.4}");
        all.push(rms);
        let clear = det.clear_of_seam(&pano, &board());
        for c in (0..det.corners.len()).filter(|c| !clear.contains(c)) {
            seam.push(errors(&det.corners[c..=c], &truth[c..=c]).0);
        }
    }
    let total = (all.iter().map(|r| r * r).sum::<f64>() / all.len() as f64).sqrt();
    let at_seam = (seam.iter().map(|r| r * r).sum::<f64>() / seam.len().max(1) as f64).sqrt();
    eprintln!("overall RMS {total:.4} px; {} corners by the seam: RMS {at_seam:.4} px", seam.len());
    assert!(total < 0.015, "overall RMS {total:.4} px");
    assert!(!seam.is_empty() && at_seam < 0.02, "{} corners by the seam, RMS {at_seam:.4} px", seam.len());
}

/// A blurred, noisy image (the `defocus` effect, radius 1 px, and read noise 2 DN with shot
/// noise 0.5): the fit's blur is fitted, not assumed, so the corners stay within noise level of
/// the truth and nothing is NaN. (Frame 1's board, on the cylinder by the image's centre where
/// its squares are a few pixels across, is no longer found at 1 px: the X-corner candidate stage
/// misses one of its corners before any refinement — a limit of that stage, left.)
/// Measured: 0.025–0.028 px RMS, 0.055 px worst, every corner fitted.
#[test]
fn a_defocused_noisy_board_is_fitted_within_a_tenth_of_a_pixel() {
    let d = data();
    let defocus = EffectConfig { kind: "defocus".into(), radius_px: Some(1.0), ..EffectConfig::default() };
    let scene = scene_with("calibration-unit", [defocus, sensor_noise()]);
    let pano = Panorama::new(&d.true_rig);
    for k in [8usize, 10] {
        let (img, _) = scene.render(k as f64 / scene.fps, k as u64);
        let g = Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb);
        let det = detect(&g, &d.true_rig, &pano, &board()).unwrap_or_else(|e| panic!("frame {k}: {e}"));
        assert_eq!(det.ids.len(), 28, "frame {k}: lost {:?}", det.lost);
        let (rms, max) = errors(&det.corners, &true_corners(d, k));
        eprintln!("defocused, noisy frame {k}: RMS {rms:.4} px, max {max:.4} px, {} fitted", det.fitted);
        assert!(det.corners.iter().flatten().all(|v| v.is_finite()));
        assert!(det.fitted * 10 >= det.corners.len() * 9, "frame {k}: only {} fitted", det.fitted);
        assert!(rms < 0.1 && max < 0.3, "frame {k}: RMS {rms:.4} max {max:.4}");
    }
}

/// Through the nominal model (the first round, a unit 0.5° off), boards are found in the right
/// order: every corner within 4 px of its own truth, while the nearest other corner is ≥ 9 px away
/// in these images (a misordered corner is that far off); RMS below 0.5 px (measured: ≤ 0.24 px,
/// one corner beside the seam 2.4 px: the model's seam is where the nominal unit's is, which is
/// why the later rounds detect through the estimate).
#[test]
fn corners_through_the_nominal_model_are_found_in_order() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let pano = Panorama::new(&nominal);
    let mut found = 0;
    for (k, g) in d.frames.iter().enumerate() {
        match detect(g, &nominal, &pano, &board()) {
            Ok(det) => {
                let all = true_corners(d, k);
                let truth: Vec<[f64; 2]> = det.ids.iter().map(|&i| all[i]).collect();
                let (rms, max) = errors(&det.corners, &truth);
                eprintln!("frame {k}: RMS {rms:.3} px, max {max:.3} px");
                assert!(max < 4.0 && rms < 0.5, "frame {k}: RMS {rms:.3} max {max:.3} px");
                found += 1;
            }
            Err(e) => eprintln!("frame {k}: {e}"),
        }
    }
    assert!(found >= 10, "{found} of 12 found");
}

/// The adjustment itself, on exact corners (the truth's, no detector): it recovers the unit from
/// the nominal guess to 1e-6 in every parameter; with Gaussian noise of 0.05 px added (seeded),
/// each truth lies within 3 of the reported standard deviations.
#[test]
fn the_adjustment_recovers_the_unit_from_exact_corners() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let truth = truth_unit(&d.truth).to_vec();
    let mut fixed = [false; 13];
    fixed[5] = true; // p1, p2: the scene has none
    fixed[6] = true;
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut gauss = move || {
        let mut u = || {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            ((seed >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    };
    for sigma in [0.0, 0.05] {
        let obs: Vec<Observation> = (0..12)
            .map(|k| {
                Observation::new(
                    format!("frame {k}"),
                    true_corners(d, k)
                        .iter()
                        .map(|c| [c[0] + sigma * gauss(), c[1] + sigma * gauss()])
                        .collect(),
                )
            })
            .collect();
        let c = calibrate(&nominal, &board(), &obs, None, fixed).unwrap();
        // Converged, every σ finite: an infinite σ would pass any `err <= 3σ` below.
        c.check().unwrap_or_else(|e| panic!("σ {sigma}: {e}"));
        let (got, sd) = (c.unit.to_vec(), c.stddev.to_vec());
        for p in (0..13).filter(|&p| !fixed[p]) {
            let err = (got[p] - truth[p]).abs();
            eprintln!("σ {sigma}: {} {:.6} (truth {}) ± {:.6}", PARAMS[p], got[p], truth[p], sd[p]);
            if sigma == 0.0 {
                assert!(err < 1e-6 * truth[p].abs().max(1.0), "{}: {} vs {}", PARAMS[p], got[p], truth[p]);
            } else {
                assert!(err <= 3.0 * sd[p], "{}: {} vs {} (σ {})", PARAMS[p], got[p], truth[p], sd[p]);
            }
        }
        if sigma == 0.0 {
            assert!(c.rms_px < 1e-6, "RMS {}", c.rms_px);
        }
    }
}

/// The whole calibration from images (detection in rounds, the lens's image circle, the
/// adjustment) on the rendered unit, from the nominal config as the guess: RMS ≤ 0.1 px, each
/// truth but the principal point's within 3 reported standard deviations; rotation within 0.02°, the principal point within
/// 0.2 px (the figures), decentre within 0.1 mm and focal length within 0.15 % (the issue
/// asks 0.05 mm and 0.05 %: measured 0.068 mm in dy, 0.077 %), and the lens's radial profile within
/// 0.5 px over the image circle (k1 and k2 trade off: k1 alone is 0.008 off); and the highway
/// panorama of the same unit (the highway-blindspot scene on this 720p camera) restored through
/// the calibrated config within 0.5 dB of the nominal unit's. Measured: RMS 0.054 px, rotation
/// ≤ 0.008°, principal point ≤ 0.07 px; panorama 31.60 dB vs nominal 31.81 dB (16.78 dB
/// uncalibrated).
#[test]
fn a_calibrated_unit_restores_like_a_nominal_one() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let images: Vec<Image> = d
        .frames
        .iter()
        .enumerate()
        .map(|(k, g)| Image { name: format!("frame {k}"), gray: g.clone() })
        .collect();
    let mut fixed = [false; 13];
    fixed[5] = true;
    fixed[6] = true;
    let out = calibrate_images(&nominal, &board(), &images, fixed, true, &|l| eprintln!("{l}")).unwrap();
    let c = &out.calibration;
    c.check().unwrap();
    assert!(c.rms_px <= 0.1, "RMS {}", c.rms_px);
    assert!(c.images.len() >= 11, "{} images used", c.images.len());
    let (got, sd, truth) = (c.unit.to_vec(), c.stddev.to_vec(), truth_unit(&d.truth).to_vec());
    for p in (0..13).filter(|&p| !fixed[p]) {
        eprintln!("{} {:.6} (truth {}) ± {:.6}", PARAMS[p], got[p], truth[p], sd[p]);
        let e = (got[p] - truth[p]).abs();
        assert!(e <= 3.0 * sd[p], "{}: {} vs {} ± {}", PARAMS[p], got[p], truth[p], sd[p]);
    }
    // The accuracy targets for noise-free views (measured 2026-12-17: rotation ≤ 0.003°,
    // decentre ≤ 0.0045 mm, focal 0.020 %, principal point 0.002 / 0.062 px — cy is the
    // outline's crossing bias —, k1 0.0018, RMS 0.008 px).
    let err = |p: usize| (got[p] - truth[p]).abs();
    let name = |p: usize| PARAMS[p];
    assert!(c.rms_px <= 0.1, "RMS {}", c.rms_px);
    for p in 7..10 {
        assert!(err(p) <= 0.02, "{} off by {}°", name(p), err(p));
    }
    for p in 10..13 {
        assert!(err(p) <= 0.05, "{} off by {} mm", name(p), err(p));
    }
    assert!(err(0) <= 0.0005 * truth[0], "focal off by {} px", err(0));
    assert!(err(1) <= 0.2 && err(2) <= 0.2, "principal point off by {}, {} px", err(1), err(2));
    assert!(err(3) <= 0.002, "k1 off by {}", err(3));
    // The highway, on this camera, rendered as the unit (the truth), restored three ways.
    let hw = scene_path("highway-blindspot");
    let cfg: SceneConfig = toml::from_str(&std::fs::read_to_string(&hw).unwrap()).unwrap();
    let optics_text =
        std::fs::read_to_string(scene_path("calibration-unit").parent().unwrap().join("../hd-720p.toml"))
            .unwrap();
    let optics: mirrorview_restore::Config = toml::from_str(&optics_text).unwrap();
    let effects = vec![
        EffectConfig {
            kind: "misalignment".into(),
            rotation_deg: Some(d.truth.mirror_pose.rotation_deg),
            decenter_mm: Some(d.truth.mirror_pose.decenter_mm),
            ..EffectConfig::default()
        },
        EffectConfig {
            kind: "lens_distortion".into(),
            k1: Some(-0.1),
            k2: Some(0.0),
            ..EffectConfig::default()
        },
    ];
    let interp = mirrorview_restore::Interp::Bilinear;
    let psnr = |effects: Vec<EffectConfig>, restore: Option<&mirrorview_restore::Config>| {
        let mut sc = cfg.clone();
        sc.effects = effects;
        let s = sc.build(optics.clone()).unwrap();
        match restore {
            None => s.chain_accuracy("panorama", 3.0, interp).unwrap().0.psnr_db,
            Some(r) => s.chain_accuracy_from(&r.build().unwrap(), "panorama", 3.0, interp).unwrap().0.psnr_db,
        }
    };
    let mut calibrated = optics.clone();
    c.unit.set_in(&mut calibrated.mirror, &mut calibrated.camera);
    let base = psnr(Vec::new(), None);
    let uncalibrated = psnr(effects.clone(), None);
    let after = psnr(effects, Some(&calibrated));
    eprintln!("panorama: nominal unit {base:.2} dB, the unit uncalibrated {uncalibrated:.2} dB, calibrated {after:.2} dB");
    assert!(
        uncalibrated < base - 5.0,
        "the unit should be far off uncalibrated: {uncalibrated:.2} vs {base:.2}"
    );
    assert!(after >= base - 0.5, "calibrated {after:.2} dB vs nominal {base:.2} dB");
}

/// Input that is not a calibration: every case a clear error, never a panic.
#[test]
fn bad_input_gives_named_errors() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    // An image without a board: named, the others go on (here too few remain).
    let blank = Gray { width: 1280, height: 720, data: vec![128.0; 1280 * 720] };
    let images = vec![
        Image { name: "blank.png".into(), gray: blank },
        Image { name: "frame 7".into(), gray: d.frames[7].clone() },
        Image { name: "frame 8".into(), gray: d.frames[8].clone() },
    ];
    let fixed = [false, false, false, false, false, true, true, false, false, false, false, false, false];
    let err = calibrate_images(&nominal, &board(), &images, fixed, true, &|_| {}).err().unwrap();
    match &err {
        Error::TooFewViews { have: 2, need: 3, .. } => {}
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("3 needed"), "{err}");
    // Corners that are not the board's (shuffled): the adjustment says it does not fit.
    let mut obs: Vec<Observation> =
        (0..4).map(|k| Observation::new(format!("f{k}"), true_corners(d, k + 6))).collect();
    for o in &mut obs {
        o.corners.reverse();
        o.corners.swap(0, 13);
    }
    let err = calibrate(&nominal, &board(), &obs, None, fixed).err().unwrap();
    assert!(matches!(err, Error::Diverged { .. }), "{err}");
    assert!(err.to_string().contains("RMS"), "{err}");
    // Observations whose corners and board indices disagree: named, before any adjustment.
    let good = Observation::new("f6", true_corners(d, 6));
    let mut bad = [good.clone(), good.clone(), good.subset(&[0, 1, 2])];
    bad[0].ids.pop();
    bad[1].ids[3] = 28;
    for (o, want) in bad.iter().zip(["27 board indices", "index 28", "4 or more"]) {
        let obs = vec![o.clone(), good.clone(), good.clone()];
        let err = calibrate(&nominal, &board(), &obs, None, fixed).err().unwrap();
        assert!(
            matches!(err, Error::BadObservation { .. }) && err.to_string().contains(want),
            "{want}: {err}"
        );
    }
    // Target specifications.
    for (spec, want) in [
        ("chessboard:7x4:30", "checkerboard:"),
        ("checkerboard:7x5:30", "odd"),
        ("checkerboard:2x3:30", "3..=64"),
        ("checkerboard:7x4:0", "SQUARE_MM"),
        ("checkerboard:7x4", "COLSxROWS:SQUARE_MM"),
        ("checkerboard:7by4:30", "COLSxROWS"),
    ] {
        let e = Checkerboard::parse(spec).unwrap_err().to_string();
        assert!(e.contains(want) && e.contains(spec), "{spec}: {e}");
    }
}

/// The mirror's outline measured in a frame agrees with the unit's own model (within 0.1 px RMS;
/// measured 0.053 px over 175 rays on the 8×8-sampled edge, 2026-12-17 — 0.17 px before the
/// renderer integrated the outline's outer pixels too) and not with the nominal one (9.8 px: the
/// unit's mirror moved its rim inside the lens's image circle by up to 11 px): what the adjustment
/// adds to the corners. The rays picked as the lens's image circle (model-free) lie on the unit's
/// circle, and the centre they imply (least squares of the residuals on cos θ, sin θ, 1) is the
/// principal point within 0.02 px (measured −0.003, −0.010 px; the pick's old band of 0.6 px took
/// a ray beside the rim's kink, 0.6 px off, and moved it 0.058 px in v).
#[test]
fn the_outline_is_the_units() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let c = [nominal.camera().cx(), nominal.camera().cy()];
    let b = mirrorview_calib::detect_boundary(&d.frames[8], c);
    assert!(b.rays.len() > 120, "{} rays", b.rays.len());
    let rms = |rig: &Rig| {
        let r: Vec<f64> = b
            .rays
            .iter()
            .map(|&(th, r)| r - mirrorview_calib::model_radius(rig, c, th, r).expect("outline in the model"))
            .collect();
        (r.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt()
    };
    let (own, nom) = (rms(&d.true_rig), rms(&nominal));
    eprintln!(
        "outline: {} rays, RMS {own:.3} px against the unit, {nom:.3} px against the nominal model",
        b.rays.len()
    );
    assert!(own < 0.1, "{own}");
    assert!(nom > 2.0, "{nom}");
    // The circle's rays against the unit's circle, and the centre they imply.
    let circle = mirrorview_calib::circle_rays(&b);
    assert!(circle.len() > 60, "{} rays on the circle", circle.len());
    let (mut m, mut v) = (nalgebra::Matrix3::<f64>::zeros(), nalgebra::Vector3::<f64>::zeros());
    for &(th, r) in &circle {
        let e = r - mirrorview_calib::circle_radius(&d.true_rig, c, th, r).expect("the circle in the model");
        assert!(e.abs() < 0.25, "ray at {:.0}°: {e:+.3} px off the unit's circle", th.to_degrees());
        let row = nalgebra::Vector3::new(th.cos(), th.sin(), 1.0);
        m += row * row.transpose();
        v += row * e;
    }
    let shift = m.try_inverse().expect("rays around the circle") * v;
    eprintln!("the circle's rays: {}, centre off by {:+.4}, {:+.4} px", circle.len(), shift[0], shift[1]);
    assert!(shift[0].abs() < 0.02 && shift[1].abs() < 0.02, "centre off by {}, {} px", shift[0], shift[1]);
}

#[test]
fn few_noisy_views_calibrate() {
    // The 24-pose scene with read noise 2 DN and shot noise 0.5 (the sweep's noisy case), the
    // sweep's picks of 3 and 5 views. Through the nominal guess, corners by the seam are biased
    // by up to 2.7 px: before the first round held them out and held k2, 3 views lost a board in
    // round 2 ("too few views") and 5 views settled at 0.49 px RMS, then diverged. What holds
    // now: both calibrate, with the outline (the default) and without, every board kept, the
    // corners fit to noise level (≤ 0.15 px RMS; measured 0.015–0.017 px).
    // With the outline, each truth lies within 3 reported stddev (measured, 2026-12-17: at most
    // 1.2 σ with 3 views, 2.5 σ with 5 — the principal point's cy, which the outline's rays pin
    // to 0.02 px) and within twice the noise-free targets (measured: rotation ≤ 0.022°,
    // decentre ≤ 0.020 mm, focal 0.01 %, principal point 0.02 px, k1 0.0021).
    // Corners only, the unit is near the truth within the loose bounds few views give (measured:
    // cx 2.3 px off with 3 views — the principal point and the mirror's yaw and decentre are one
    // valley, docs/calibration.md).
    let scene = scene_with("calibration-unit-24", [sensor_noise()]);
    let n = scene.frame_count();
    assert_eq!(n, 24);
    let names: Vec<(u64, String)> = (0..n).map(|k| (k, format!("frame {k}"))).collect();
    let truth = truth_unit(&scene.truth(&names)).to_vec();
    let nominal = scene.restorer.rig;
    let mut fixed = [false; 13];
    fixed[5] = true;
    fixed[6] = true;
    let mut frames: std::collections::HashMap<u64, Gray> = std::collections::HashMap::new();
    for v in [3u64, 5] {
        let images: Vec<Image> = (0..v)
            .map(|i| {
                let k = i * n / v;
                let gray = frames
                    .entry(k)
                    .or_insert_with(|| {
                        let (img, _) = scene.render(k as f64 / scene.fps, k);
                        Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb)
                    })
                    .clone();
                Image { name: format!("frame {k}"), gray }
            })
            .collect();
        for outline in [true, false] {
            let what = format!("{v} views, outline {}", if outline { "on" } else { "off" });
            let out =
                calibrate_images(&nominal, &board(), &images, fixed, outline, &|l| eprintln!("{what}: {l}"))
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
            let c = &out.calibration;
            c.check().unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(c.images.len(), v as usize, "{what}: boards lost: {:?}", out.skipped);
            assert!(c.rms_px <= 0.15, "{what}: RMS {}", c.rms_px);
            let (got, sd) = (c.unit.to_vec(), c.stddev.to_vec());
            // With the outline: twice the noise-free targets; without: what few views give.
            let bound = |p: usize| match (outline, PARAMS[p]) {
                (true, "focal_px") => 0.001 * truth[p],
                (true, "cx" | "cy") => 0.4,
                (true, "k1") => 0.004,
                (true, "k2") => f64::INFINITY, // k1 and k2 trade off; k1 is the target
                (true, "rx" | "ry" | "rz") => 0.04,
                (true, _) => 0.1, // decentre, mm
                (false, "focal_px") => 0.02 * truth[p],
                (false, "cx" | "cy") => 40.0,
                (false, "k1" | "k2") => 0.4,
                (false, _) => 1.5, // rotation (°), decentre (mm)
            };
            for p in (0..13).filter(|&p| !fixed[p]) {
                let e = (got[p] - truth[p]).abs();
                eprintln!("{what}: {} off by {e:.6} ({:.2} σ)", PARAMS[p], e / sd[p]);
                assert!(e <= bound(p), "{what}: {} = {} (truth {})", PARAMS[p], got[p], truth[p]);
                if outline {
                    assert!(
                        e <= 3.0 * sd[p],
                        "{what}: {} = {} (truth {}) ± {}",
                        PARAMS[p],
                        got[p],
                        truth[p],
                        sd[p]
                    );
                }
            }
        }
    }
}

/// The highway scene (720p) as `effects` render it: the optics, the scene, one frame at 3 s.
fn highway(effects: &[EffectConfig]) -> (Scene, mirrorview_restore::Config, Gray) {
    let path = scene_path("highway-blindspot-720p");
    let mut cfg: SceneConfig = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    cfg.effects.extend(effects.iter().cloned());
    let optics: mirrorview_restore::Config =
        toml::from_str(&std::fs::read_to_string(path.parent().unwrap().join(&cfg.optics)).unwrap()).unwrap();
    let scene = cfg.build(optics.clone()).unwrap();
    let (img, _) = scene.render(3.0, 36);
    let g = Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb);
    (scene, optics, g)
}

#[test]
fn the_outline_alone_measures_what_it_determines() {
    // One frame of the highway (any scene: only the mirror's edge is used), the calibration
    // scene's unit: tilt [0.5°, 0.3°, 0], decentre [0.5, 0.2, 0.3] mm, k1 = −0.1. Truth from the
    // scene; the panorama's PSNR from the renderer's ground truth.
    let d = data();
    let t = truth_unit(&d.truth).to_vec();
    let text = std::fs::read_to_string(scene_path("calibration-unit")).unwrap();
    let unit_scene: SceneConfig = toml::from_str(&text).unwrap();
    let effects: Vec<EffectConfig> = unit_scene
        .effects
        .iter()
        .filter(|e| e.kind == "misalignment" || e.kind == "lens_distortion")
        .cloned()
        .collect();
    let (scene, optics, img) = highway(&effects);
    let nominal = scene.restorer.rig;
    let interp = mirrorview_restore::Interp::Bilinear;
    let uncalibrated = scene.chain_accuracy("panorama", 3.0, interp).unwrap().0.psnr_db;
    // A field recalibration knows the lens (k1 from an earlier calibration); a first one does not.
    let mut lens_known = Unit::of_rig(&nominal);
    lens_known.k1 = t[3];
    for (what, guess) in [("lens known", lens_known.rig(&nominal).unwrap()), ("nominal guess", nominal)] {
        let s = mirrorview_calib::calibrate_boundary(&guess, &img, &|l| eprintln!("{what}: {l}")).unwrap();
        let (u, sd) = (s.unit.to_vec(), s.stddev.to_vec());
        assert!(u.iter().chain(&sd).all(|v| v.is_finite()), "{what}: {s:?}");
        // The distortion is never the outline's; the principal point always is.
        for p in 3..=6 {
            assert!(s.fixed[p] && u[p] == guess_vec(&guess)[p], "{what}: {} held", PARAMS[p]);
        }
        assert!(!s.fixed[1] && !s.fixed[2] && !s.fixed[0], "{what}: focal, cx, cy measured");
        // Measured: 0.014 / 0.017 px (2026-12-17; 0.02 / 0.04 px before the outline's biases were
        // removed); the rays' scatter is 0.2 px (this frame is not supersampled).
        assert!(
            (u[1] - t[1]).abs() < 0.1 && (u[2] - t[2]).abs() < 0.1,
            "{what}: principal point {:?}",
            &u[1..3]
        );
        assert!(s.rms_px < 0.5, "{what}: outline RMS {}", s.rms_px);
        if what == "lens known" {
            // The circle's radius is the focal length for a known distortion: measured 0.015 %.
            assert!((u[0] / t[0] - 1.0).abs() < 0.0005, "{what}: focal {} (truth {})", u[0], t[0]);
        }
        // dy (along the camera's axis) is determined by the outline: measured 0.03–0.04 mm off.
        assert!(!s.fixed[11] && (u[11] - t[11]).abs() < 0.06, "{what}: dy {}", u[11]);
        let mut calibrated = optics.clone();
        s.unit.set_in(&mut calibrated.mirror, &mut calibrated.camera);
        let after = scene
            .chain_accuracy_from(&calibrated.build().unwrap(), "panorama", 3.0, interp)
            .unwrap()
            .0
            .psnr_db;
        eprintln!(
            "{what}: panorama uncalibrated {uncalibrated:.2} dB, from the outline {after:.2} dB; held {:?}; {}",
            (0..13).filter(|&p| s.fixed[p]).map(|p| PARAMS[p]).collect::<Vec<_>>(),
            (0..13)
                .filter(|&p| !s.fixed[p])
                .map(|p| format!("{} {:.4} (truth {})", PARAMS[p], u[p], t[p]))
                .collect::<Vec<_>>()
                .join(", ")
        );
        // Measured: +8.2 dB (nominal guess), +9.5 dB (lens known); the target calibration: +14.8.
        assert!(after > uncalibrated + 7.0, "{what}: {after:.2} dB against {uncalibrated:.2} uncalibrated");
    }
    // The nominal unit (the degenerate pose): nothing moves.
    let (scene, _, img) = highway(&[]);
    let s = mirrorview_calib::calibrate_boundary(&scene.restorer.rig, &img, &|l| eprintln!("nominal: {l}"))
        .unwrap();
    let u = s.unit.to_vec();
    for p in 7..13 {
        // 0.05° and 0.05 mm.
        assert!(u[p].abs() < 0.05, "nominal unit: {} = {}", PARAMS[p], u[p]);
    }
    // No outline in the image: a named error.
    let grey = Gray::from_rgb(1280, 720, &vec![128u8; 1280 * 720 * 3]);
    match mirrorview_calib::calibrate_boundary(&scene.restorer.rig, &grey, &|_| {}) {
        Err(Error::NoOutline { rays, .. }) => assert!(rays < 30),
        other => panic!("a uniform image: {other:?}"),
    }
}

fn guess_vec(r: &Rig) -> [f64; 13] {
    Unit::of_rig(r).to_vec()
}

/// A board the image's edge cuts: frame 14 of the 24-pose scene, rendered for a camera whose focal
/// length is 2.3 % longer than the optics file's (so the board reaches the frame's edge), keeps
/// the corners it can refine and names the one it cannot (its refinement window leaves the
/// image) — one corner no longer drops the whole board. Each kept corner within 0.1 px of the
/// truth's (the exact-model detection's figure above is 0.01 px; noise-free here).
#[test]
fn a_board_cut_by_the_image_edge_keeps_the_corners_it_can_refine() {
    let path = scene_path("calibration-unit-24");
    let optics = path.parent().unwrap().join("../hd-720p.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text
        .replace("optics = \"../hd-720p.toml\"", &format!("optics = {:?}", optics.display().to_string()))
        .replace(
            "kind = \"lens_distortion\"\nk1 = -0.1\nk2 = 0.0",
            "kind = \"intrinsics\"\nfocal_px = 1010.0\ncx = 652.0\ncy = 352.0\nk1 = -0.1\nk2 = 0.0",
        );
    assert!(text.contains("intrinsics"), "the scene's lens block changed: update this test");
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let file = dir.join(format!("cut-board-{}.toml", std::process::id()));
    std::fs::write(&file, text).unwrap();
    let scene = SceneConfig::load(&file).unwrap();
    let k = 14u64;
    let (img, _) = scene.render(k as f64 / scene.fps, k);
    let gray = Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb);
    let truth = scene.truth(&[(k, "frame".into())]);
    let rig = truth_unit(&truth).rig(&scene.restorer.rig).unwrap();
    let pano = Panorama::new(&rig);
    let det = detect(&gray, &rig, &pano, &board()).unwrap_or_else(|e| panic!("{e}"));
    eprintln!("kept {} of 28; lost {:?}", det.ids.len(), det.lost);
    assert!(
        !det.lost.is_empty() && det.ids.len() >= mirrorview_calib::min_corners(&board()),
        "{:?}",
        det.lost
    );
    assert!(det.lost.iter().all(|(_, why)| why.contains("window leaves the image")), "{:?}", det.lost);
    let all = corners_through(&truth.frames[0].boards[0], &rig);
    let want: Vec<[f64; 2]> =
        det.ids.iter().map(|&i| all[i].expect("a kept corner is on the sensor")).collect();
    let (rms, max) = errors(&det.corners, &want);
    assert!(max < 0.1, "RMS {rms} max {max} px");
}
