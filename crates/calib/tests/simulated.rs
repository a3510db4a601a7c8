//! Calibration on simulated images with known truth: deploy/scenes/calibration-unit.toml renders
//! a unit whose mirror is tilted [0.5°, 0.3°, 0] and decentred [0.5, 0.2, 0.3] mm behind a lens
//! that is not the optics file's (focal length 2.35 % longer, principal point 12.5 / 7.5 px off,
//! k1 = −0.1, k2 = 0.02, p1/p2 a few 1e-4: every calibration here starts from the nominal config,
//! as a real one does), a 7×4 board in 12 poses (6 across the cylinder and the seam, 6 on the bowl),
//! 8×8 samples per pixel. The truth's corners come from the scene's own board poses through the
//! unit's forward model, whose agreement with the renderer's backward tracing is checked here
//! too (a corner's pixel traced back meets its board at the corner).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;
use std::sync::OnceLock;

// A small seeded generator for the random units and noise here (SplitMix64).
use mirrorview_calib::bench_support::SeededRng as Rng;
use mirrorview_calib::{
    calibrate, calibrate_images, detect, Checkerboard, Error, Gray, Image, Observation, Panorama, Param,
    Unit, DEFAULT_FIXED, NPARAMS,
};
use mirrorview_optics::{Rig, Rot3, Target, Vec3, Warm};
use mirrorview_sim::{EffectConfig, Scene, SceneConfig, Truth};

fn scene_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenes").join(format!("{name}.toml"))
}

/// The unit scene and its truth, built once for every test here; its 12 frames (grey) rendered
/// on first use ([`Data::frames`]: the tests of the adjustment alone need only the truth).
struct Data {
    scene: Scene,
    frames: OnceLock<Vec<Gray>>,
    truth: Truth,
    true_rig: Rig,
}

impl Data {
    fn frames(&self) -> &[Gray] {
        self.frames.get_or_init(|| rendered(&self.scene, 12))
    }
}

/// The first `n` frames of `scene`, grey.
fn rendered(scene: &Scene, n: u64) -> Vec<Gray> {
    (0..n)
        .map(|k| {
            let (img, _) = scene.render(k as f64 / scene.fps, k);
            Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb)
        })
        .collect()
}

fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        let scene = SceneConfig::load(&scene_path("calibration-unit")).unwrap();
        let names: Vec<(u64, String)> = (0..12).map(|k| (k, format!("frame {k}"))).collect();
        let truth = scene.truth(&names);
        let true_rig = truth_unit(&truth).rig(&scene.restorer.rig).unwrap();
        Data { scene, frames: OnceLock::new(), truth, true_rig }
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
        aspect: t.camera.fy_px / t.camera.focal_px,
    }
}

/// One machine-readable line of a measurement for scripts/calibration-report (which runs these
/// tests with `--nocapture` and reads the lines that start with `REPORT`).
fn report(what: &str, v: serde_json::Value) {
    eprintln!("REPORT {what} {v}");
}

fn held_names(fixed: &[bool; NPARAMS]) -> Vec<&'static str> {
    Param::ALL.into_iter().filter(|&p| fixed[p]).map(Param::name).collect()
}

/// The 12 boards of the unit scene seen by `rig`: every corner it images, through its model,
/// with Gaussian noise of `noise` px per coordinate; views named `"{name} {k}"`.
fn noisy_views(d: &Data, rig: &Rig, noise: f64, rng: &mut Rng, name: &str) -> Vec<Observation> {
    (0..12)
        .map(|k| {
            let all = corners_through(&d.truth.frames[k].boards[0], rig);
            let ids: Vec<usize> = (0..all.len()).filter(|&i| all[i].is_some()).collect();
            let corners = ids
                .iter()
                .map(|&i| {
                    let c = all[i].unwrap();
                    [c[0] + noise * rng.gauss(), c[1] + noise * rng.gauss()]
                })
                .collect();
            Observation { name: format!("{name} {k}"), corners, ids }
        })
        .collect()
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
    for (k, g) in d.frames().iter().enumerate() {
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
/// the truth and nothing is NaN; within 3× the figures measured 2026-12-24 (0.019–0.033 px RMS,
/// 0.073 px worst, every corner fitted), on the bowl's frames 8–11. Frames 8 and 9 lose one
/// corner each at the X-corner candidate stage; the grid stage predicts it from its neighbours
/// (up to `max_holes`, 2 of 28) and the refinement finds it (before, those boards were not found).
#[test]
fn a_defocused_noisy_board_is_fitted_within_a_tenth_of_a_pixel() {
    let d = data();
    let defocus = EffectConfig { kind: "defocus".into(), radius_px: Some(1.0), ..EffectConfig::default() };
    let scene = scene_with("calibration-unit", [defocus, sensor_noise()]);
    let pano = Panorama::new(&d.true_rig);
    for k in [8usize, 9, 10, 11] {
        let (img, _) = scene.render(k as f64 / scene.fps, k as u64);
        let g = Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb);
        let det = detect(&g, &d.true_rig, &pano, &board()).unwrap_or_else(|e| panic!("frame {k}: {e}"));
        let all = true_corners(d, k);
        let truth: Vec<[f64; 2]> = det.ids.iter().map(|&i| all[i]).collect();
        let (rms, max) = errors(&det.corners, &truth);
        eprintln!(
            "defocused, noisy frame {k}: RMS {rms:.4} px, max {max:.4} px, {} fitted, predicted {:?}",
            det.fitted, det.predicted
        );
        assert_eq!(det.ids.len(), 28, "frame {k}: lost {:?}", det.lost);
        // Frames 8 and 9 lose one corner each at the candidate stage: predicted by the grid
        // stage from its neighbours, then refined like the rest (within the same bounds).
        let lost_early = usize::from(k == 8 || k == 9);
        assert_eq!(det.predicted.len(), lost_early, "frame {k}: predicted {:?}", det.predicted);
        assert!(det.corners.iter().flatten().all(|v| v.is_finite()));
        assert!(det.fitted * 10 >= det.corners.len() * 9, "frame {k}: only {} fitted", det.fitted);
        assert!(rms < 0.075 && max < 0.16, "frame {k}: RMS {rms:.4} max {max:.4}");
    }
}

/// Through the nominal model (the first round: the unit's lens 2.35 % longer, its principal
/// point 12.5 / 7.5 px off, the mirror 0.5° off), boards are found in the right order: every
/// corner within 4 px of its own truth, while the nearest other corner is ≥ 9 px away in these
/// images (a misordered corner is that far off); RMS below 1.2 px (measured 2026-12-24: ≤ 0.62
/// px, the worst corner 3.3 px, beside the seam: the model's seam is where the nominal unit's
/// is, which is why the later rounds detect through the estimate). Frames 1 and 2 (on the
/// cylinder by the image's centre, squares a few pixels across) are not found through this
/// model; the later rounds find them.
#[test]
fn corners_through_the_nominal_model_are_found_in_order() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let pano = Panorama::new(&nominal);
    let mut found = 0;
    for (k, g) in d.frames().iter().enumerate() {
        match detect(g, &nominal, &pano, &board()) {
            Ok(det) => {
                let all = true_corners(d, k);
                let truth: Vec<[f64; 2]> = det.ids.iter().map(|&i| all[i]).collect();
                let (rms, max) = errors(&det.corners, &truth);
                eprintln!("frame {k}: RMS {rms:.3} px, max {max:.3} px");
                assert!(max < 4.0 && rms < 1.2, "frame {k}: RMS {rms:.3} max {max:.3} px");
                found += 1;
            }
            Err(e) => eprintln!("frame {k}: {e}"),
        }
    }
    assert!(found >= 10, "{found} of 12 found");
    // The same image gives the same detection every time (the grid once grew in a hash map's
    // order, different for every map: one run in four of a 9-view calibration found another
    // grid and diverged). Each call here builds its maps anew.
    for k in [0, 6] {
        let runs: Vec<_> = (0..3).map(|_| detect(&d.frames()[k], &nominal, &pano, &board()).ok()).collect();
        let first = runs[0].as_ref().map(|r| (&r.ids, &r.corners));
        assert!(runs.iter().all(|r| r.as_ref().map(|r| (&r.ids, &r.corners)) == first), "frame {k}");
    }
}

/// The adjustment itself, on exact corners (the truth's, no detector): from the nominal config —
/// the unit's focal length 2.35 % longer, its principal point 12.5 / 7.5 px off, k1 = −0.1,
/// k2 = 0.02, p1/p2 a few 1e-4, the mirror 0.5° / 0.5 mm off — it recovers every parameter to
/// 1e-6 (relative for the focal length), the corners to 1e-6 px RMS, converged. (With noise, the
/// reported σ are tested over many units in `the_reported_uncertainties_cover_the_errors`.)
#[test]
fn the_adjustment_recovers_the_unit_from_exact_corners() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let truth = truth_unit(&d.truth).to_vec();
    let start = Unit::of_rig(&nominal).to_vec();
    assert!(
        (truth[Param::Focal] / start[Param::Focal] - 1.0).abs() > 0.02
            && (truth[Param::Cx] - start[Param::Cx]).abs() > 10.0,
        "a realistic start"
    );
    let fixed = DEFAULT_FIXED;
    let obs: Vec<Observation> =
        (0..12).map(|k| Observation::new(format!("frame {k}"), true_corners(d, k))).collect();
    let c = calibrate(&nominal, &board(), &obs, None, fixed).unwrap();
    c.check().unwrap();
    let got = c.unit.to_vec();
    for p in Param::ALL {
        eprintln!("{} {:.9} (truth {}, start {})", p.name(), got[p], truth[p], start[p]);
        assert!(
            (got[p] - truth[p]).abs() < 1e-6 * truth[p].abs().max(1.0),
            "{}: {} vs {}",
            p.name(),
            got[p],
            truth[p]
        );
    }
    assert!(c.rms_px < 1e-6, "RMS {}", c.rms_px);
}

/// Non-square pixels: the scene's unit with pixels 0.3 % taller than wide (fy = 1.003 fx), its
/// 12 boards' corners through that unit's model with 0.03 px of Gaussian noise, calibrated from
/// the nominal config. With the aspect freed (`--free aspect`) it is measured within 3 reported σ
/// and every other parameter too, with the noise estimated as put in (measured: aspect 1.00322
/// ± 0.00022, z +1.0; corner σ 0.0306 px). Held at 1 (the default, square pixels) the fit
/// cannot reach the noise and the lens absorbs the rest wrongly (measured: corner σ 0.036 px,
/// focal 4.6 σ and p1 5.4 σ from the truth): the aspect is a parameter the corners see.
#[test]
fn non_square_pixels_are_measured_when_the_aspect_is_freed() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let mut truth = truth_unit(&d.truth);
    truth.aspect = 1.003;
    let rig = truth.rig(&nominal).unwrap();
    assert_eq!(rig.camera().fy_px(), 1.003 * truth.focal_px);
    let mut rng = Rng(31);
    let noise = 0.03;
    let obs = noisy_views(d, &rig, noise, &mut rng, "frame");
    let mut free = DEFAULT_FIXED;
    free[Param::Aspect] = false;
    let c = calibrate(&nominal, &board(), &obs, None, free).unwrap();
    c.check().unwrap();
    let (got, sd, want) = (c.unit.to_vec(), c.stddev.to_vec(), truth.to_vec());
    for p in Param::ALL {
        let z = (got[p] - want[p]) / sd[p];
        eprintln!(
            "aspect free: {} {:.7} (truth {:.7}, σ {:.2e}, z {z:+.2})",
            p.name(),
            got[p],
            want[p],
            sd[p]
        );
        assert!(z.abs() <= 3.0, "{}: {} vs {} (σ {})", p.name(), got[p], want[p], sd[p]);
    }
    // The corners' noise as the fit estimates it (per coordinate): with ~1200 residuals its
    // relative standard error is ~2 %, so within 10 % of what was put in.
    let sigma = c.groups[0].sigma_px;
    eprintln!("aspect free: RMS {:.4} px, corner σ {sigma:.4} px", c.rms_px);
    assert!((sigma / noise - 1.0).abs() < 0.1, "corner σ {sigma} px, {noise} put in");
    let held = calibrate(&nominal, &board(), &obs, None, DEFAULT_FIXED).unwrap();
    let sigma = held.groups[0].sigma_px;
    let (got, sd) = (held.unit.to_vec(), held.stddev.to_vec());
    let z: Vec<f64> = Param::free(&held.fixed).into_iter().map(|p| (got[p] - want[p]) / sd[p]).collect();
    let worst = z.iter().fold(0f64, |m, v| m.max(v.abs()));
    eprintln!(
        "aspect held at 1: RMS {:.4} px, corner σ {sigma:.4} px, z {}",
        held.rms_px,
        z.iter().map(|v| format!("{v:+.1}")).collect::<Vec<_>>().join(" ")
    );
    // Measured: σ 18 % above the noise (its standard error ~2 %), focal 4.6 σ and p1 5.4 σ off.
    assert!(sigma > 1.1 * noise && worst > 3.0, "held: corner σ {sigma} px, worst z {worst}");
}

/// The whole calibration from images (detection in rounds, the lens's image circle, the
/// adjustment) on the rendered unit, from the nominal config as the guess (the unit's focal length
/// 2.35 % longer, its principal point 12.5 / 7.5 px off, k1 −0.1, k2 0.02, p1/p2 a few 1e-4, the
/// mirror 0.5° / 0.5 mm off; every parameter free): converged, every board used, each truth within
/// 3 reported σ, and within 3× the errors measured 2026-12-24 (a 3× degradation fails; all inside
/// the targets — rotation 0.02°, decentre 0.05 mm, focal 0.05 %, principal point 0.2 px,
/// k1 0.002, RMS 0.1 px): measured RMS 0.0065 px, rotation ≤ 0.0008°, decentre ≤ 0.0092 mm (dy),
/// focal 0.011 % (2.8 σ), principal point 0.0013 / 0.0057 px, k1 0.00036; and the highway panorama
/// of the same unit (the highway-blindspot scene on this 720p camera) restored through the
/// calibrated config within 0.3 dB of the nominal unit's (measured 31.71 dB vs 31.81 dB; 16.01 dB
/// uncalibrated; the target 0.5 dB).
#[test]
fn a_calibrated_unit_restores_like_a_nominal_one() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let images: Vec<Image> = d
        .frames()
        .iter()
        .enumerate()
        .map(|(k, g)| Image { name: format!("frame {k}"), gray: g.clone() })
        .collect();
    let fixed = DEFAULT_FIXED;
    let out =
        calibrate_images(&nominal, &board(), &images, fixed, true, None, &|l| eprintln!("{l}")).unwrap();
    let c = &out.calibration;
    c.check().unwrap();
    assert_eq!(c.images.len(), 12, "images used: {:?}", out.skipped);
    let (got, sd, truth) = (c.unit.to_vec(), c.stddev.to_vec(), truth_unit(&d.truth).to_vec());
    for p in Param::free(&fixed) {
        eprintln!("{} {:.6} (truth {}) ± {:.6}", p.name(), got[p], truth[p], sd[p]);
        let e = (got[p] - truth[p]).abs();
        assert!(e <= 3.0 * sd[p], "{}: {} vs {} ± {}", p.name(), got[p], truth[p], sd[p]);
    }
    // The accuracy targets for noise-free views (measured 2026-12-17: rotation ≤ 0.003°,
    // decentre ≤ 0.0045 mm, focal 0.020 %, principal point 0.002 / 0.062 px — cy is the
    // outline's crossing bias —, k1 0.0018, RMS 0.008 px).
    let err = |p: Param| (got[p] - truth[p]).abs();
    assert!(c.rms_px <= 0.02, "RMS {}", c.rms_px);
    for p in Param::ROTATION {
        assert!(err(p) <= 0.0025, "{} off by {}°", p.name(), err(p));
    }
    for p in Param::DECENTER {
        assert!(err(p) <= 0.028, "{} off by {} mm", p.name(), err(p));
    }
    assert!(err(Param::Focal) <= 0.00033 * truth[Param::Focal], "focal off by {} px", err(Param::Focal));
    assert!(
        err(Param::Cx) <= 0.017 && err(Param::Cy) <= 0.017,
        "principal point off by {}, {} px",
        err(Param::Cx),
        err(Param::Cy)
    );
    assert!(err(Param::K1) <= 0.0011, "k1 off by {}", err(Param::K1));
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
            kind: "intrinsics".into(),
            focal_px: Some(d.truth.camera.focal_px),
            cx: Some(d.truth.camera.cx),
            cy: Some(d.truth.camera.cy),
            k1: Some(d.truth.camera.k1),
            k2: Some(d.truth.camera.k2),
            p1: Some(d.truth.camera.p1),
            p2: Some(d.truth.camera.p2),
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
    assert!(after >= base - 0.3, "calibrated {after:.2} dB vs nominal {base:.2} dB");
}

/// Boards all parallel (one board moved parallel to itself) leave the intrinsics undetermined
/// however many views there are: named, with what to add, before any adjustment; with one of
/// the views turned by the scene's own pose (a different orientation) among them, still named
/// (two orientations); held intrinsics need no orientations.
#[test]
fn parallel_boards_are_named_as_degenerate() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let truth = &d.truth.frames[7].boards[0];
    let r = truth.rotation_deg.map(f64::to_radians);
    let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
    // In the board's plane (its x and y axes) and along its normal, mm.
    let moved = |dx: f64, dy: f64, dz: f64| {
        let p = Vec3::from(truth.position_mm) + rot.apply(Vec3::new(dx, dy, dz));
        mirrorview_sim::TruthBoard { position_mm: [p.x, p.y, p.z], ..*truth }
    };
    let observe = |b: &mirrorview_sim::TruthBoard, name: String| {
        let all = corners_through(b, &d.true_rig);
        let ids: Vec<usize> = (0..all.len()).filter(|&i| all[i].is_some()).collect();
        assert!(ids.len() >= 20, "{name}: {} corners seen", ids.len());
        Observation { name, corners: ids.iter().map(|&i| all[i].unwrap()).collect(), ids }
    };
    let parallel: Vec<Observation> = [(0.0, 0.0, 0.0), (15.0, 0.0, 0.0), (0.0, 10.0, 0.0), (0.0, 0.0, 20.0)]
        .iter()
        .enumerate()
        .map(|(k, &(x, y, z))| observe(&moved(x, y, z), format!("parallel {k}")))
        .collect();
    let err = calibrate(&nominal, &board(), &parallel, None, DEFAULT_FIXED).err().unwrap();
    let msg = err.to_string();
    assert!(
        matches!(err, Error::Degenerate { .. })
            && msg.contains("1 orientation(s) [parallel 0, parallel 1, parallel 2, parallel 3]")
            && msg.contains("add views with the board tilted or turned"),
        "{msg}"
    );
    let mut two = parallel.clone();
    two.push(observe(&d.truth.frames[8].boards[0], "frame 8".into()));
    let msg = calibrate(&nominal, &board(), &two, None, DEFAULT_FIXED).err().unwrap().to_string();
    assert!(msg.contains("2 orientation(s)") && msg.contains("[frame 8]"), "{msg}");
    // With the intrinsics (and the distortion) held, parallel boards place the mirror (frame
    // 7's board is seen through the bowl only, which leaves ry undetermined: held too, see
    // boards_through_one_section_are_named_as_degenerate).
    let mut held = DEFAULT_FIXED;
    held[..7].iter_mut().for_each(|h| *h = true);
    held[Param::Ry] = true;
    let c = calibrate(&d.true_rig, &board(), &parallel, None, held);
    assert!(!matches!(c, Err(Error::Degenerate { .. })), "{:?}", c.err());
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
        Image { name: "frame 7".into(), gray: d.frames()[7].clone() },
        Image { name: "frame 8".into(), gray: d.frames()[8].clone() },
    ];
    let mut fixed = DEFAULT_FIXED;
    fixed[Param::P1] = true;
    fixed[Param::P2] = true;
    let err = calibrate_images(&nominal, &board(), &images, fixed, true, None, &|_| {}).err().unwrap();
    match &err {
        Error::TooFewViews { have: 2, need: 3, .. } => {}
        other => panic!("{other}"),
    }
    assert!(err.to_string().contains("3 needed"), "{err}");
    // The same image twice: refused by name, before any detection.
    let twice = vec![
        Image { name: "frame 7".into(), gray: d.frames()[7].clone() },
        Image { name: "frame 8".into(), gray: d.frames()[8].clone() },
        Image { name: "copy of frame 7".into(), gray: d.frames()[7].clone() },
    ];
    let err = calibrate_images(&nominal, &board(), &twice, fixed, true, None, &|_| {}).err().unwrap();
    assert!(
        matches!(&err, Error::BadObservation { name, .. } if name == "copy of frame 7")
            && err.to_string().contains("the same image as frame 7"),
        "{err}"
    );
    // Corners that are not the board's (shuffled): the adjustment says it does not fit.
    let mut obs: Vec<Observation> =
        (0..4).map(|k| Observation::new(format!("f{k}"), true_corners(d, k + 6))).collect();
    for o in &mut obs {
        o.corners.reverse();
        o.corners.swap(0, 13);
    }
    // (Frames 6–9 are seen through the bowl only: ry held, else that is named first.)
    let mut ry_held = fixed;
    ry_held[Param::Ry] = true;
    let err = calibrate(&nominal, &board(), &obs, None, ry_held).err().unwrap();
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

/// A frame exposed 12 times darker with a black level of 12 (grey `0.08·v + 12`: it spreads over
/// 19 grey levels, below the fixed thresholds of 30 and 25 the detectors had — measured with them:
/// 0 corners and 0 outline rays in frame 2) is the same frame to both detectors, whose contrast
/// thresholds are fractions of the image's own range: the same corners in the same order, and
/// the same outline rays, each within 1e-6 px (measured ≤ 5e-8 and ≤ 3e-7 px: the grey values
/// round in f32). A frame spreading over 5 grey levels is refused by name.
#[test]
fn a_dim_frame_is_detected_as_the_bright_one() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let pano = Panorama::new(&d.true_rig);
    for k in [2, 8] {
        let bright = &d.frames()[k];
        let dim = Gray { data: bright.data.iter().map(|v| 0.08 * v + 12.0).collect(), ..bright.clone() };
        assert!(dim.spread() < 25.0, "frame {k}: spreads over {}", dim.spread());
        let a = detect(bright, &d.true_rig, &pano, &board()).unwrap();
        let b = detect(&dim, &d.true_rig, &pano, &board()).unwrap_or_else(|e| panic!("frame {k}, dim: {e}"));
        assert_eq!(a.ids, b.ids, "frame {k}");
        let worst = a
            .corners
            .iter()
            .zip(&b.corners)
            .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
            .fold(0.0, f64::max);
        let c = [nominal.camera().cx(), nominal.camera().cy()];
        let (oa, ob) =
            (mirrorview_calib::detect_boundary(bright, c), mirrorview_calib::detect_boundary(&dim, c));
        assert_eq!(oa.rays.len(), ob.rays.len(), "frame {k}: outline rays");
        let worst_ray = oa
            .rays
            .iter()
            .zip(&ob.rays)
            .map(|(p, q)| {
                assert_eq!(p.0, q.0);
                (p.1 - q.1).abs()
            })
            .fold(0.0, f64::max);
        eprintln!(
            "frame {k}: {} corners, worst {worst:.1e} px; {} outline rays, worst {worst_ray:.1e} px",
            a.ids.len(),
            oa.rays.len()
        );
        assert!(worst < 1e-6 && worst_ray < 1e-6, "frame {k}: corners {worst} px, outline {worst_ray} px");
    }
    // Darker still (5 grey levels): below MIN_SPREAD, named rather than searched for corners in
    // the noise.
    let flat =
        Gray { data: d.frames()[2].data.iter().map(|v| 0.02 * v + 12.0).collect(), ..d.frames()[2].clone() };
    let msg = detect(&flat, &d.true_rig, &pano, &board()).err().unwrap().to_string();
    assert!(msg.contains("grey levels") && msg.contains("8 or more needed"), "{msg}");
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
    let b = mirrorview_calib::detect_boundary(&d.frames()[8], c);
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
    // sweep's picks of 3 and 5 views, from the nominal config (the unit's focal length 2.35 %
    // longer, its principal point 12.5 / 7.5 px off, every parameter free). Through the nominal
    // guess, corners by the seam are biased by pixels: the first round holds them out and holds
    // k2. What holds: both calibrate, with the outline (the default) and without, every board
    // kept, the corners fit to noise level (≤ 0.15 px RMS; measured 0.011–0.012 px), each
    // truth within 3 reported σ — with the outline and without (measured 2026-12-24: at most
    // 1.8 σ), and within 3× the largest error measured then, per parameter (the table below; a
    // 3× degradation fails). Corners only, the principal point is poorly determined (cx 3.3 px
    // off, σ 2.5 px with 5 views: the principal point and the mirror's yaw and decentre are one
    // valley, docs/calibration.md) — and the σ says so.
    let scene = scene_with("calibration-unit-24", [sensor_noise()]);
    let n = scene.frame_count();
    assert_eq!(n, 24);
    let names: Vec<(u64, String)> = (0..n).map(|k| (k, format!("frame {k}"))).collect();
    let truth = truth_unit(&scene.truth(&names)).to_vec();
    let nominal = scene.restorer.rig;
    let fixed = DEFAULT_FIXED;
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
            let out = calibrate_images(&nominal, &board(), &images, fixed, outline, None, &|l| {
                eprintln!("{what}: {l}")
            })
            .unwrap_or_else(|e| panic!("{what}: {e}"));
            let c = &out.calibration;
            c.check().unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(c.images.len(), v as usize, "{what}: boards lost: {:?}", out.skipped);
            assert!(c.rms_px <= 0.15, "{what}: RMS {}", c.rms_px);
            eprintln!("{what}: stop test {:?}", c.stop_test);
            let (got, sd) = (c.unit.to_vec(), c.stddev.to_vec());
            // 3× the largest error of 3 and 5 views measured 2026-12-24 (in brackets).
            let bound = |p: Param| match (outline, p.name()) {
                (true, "focal_px") => 1.2,           // (0.41 px)
                (true, "cx" | "cy") => 0.4,          // (0.126 px)
                (true, "k1") => 0.015,               // (0.0050)
                (true, "k2") => 0.18,                // (0.060)
                (true, "p1" | "p2") => 0.001,        // (0.00034)
                (true, "rx" | "ry" | "rz") => 0.07,  // (0.024°)
                (true, _) => 0.13,                   // decentre (0.044 mm)
                (false, "focal_px") => 1.5,          // (0.50 px)
                (false, "cx" | "cy") => 10.0,        // (3.34 px)
                (false, "k1") => 0.014,              // (0.0046)
                (false, "k2") => 0.17,               // (0.056)
                (false, "p1" | "p2") => 0.0013,      // (0.00043)
                (false, "rx" | "ry" | "rz") => 0.57, // (0.19°)
                (false, _) => 0.38,                  // decentre (0.126 mm)
            };
            let mut bad = Vec::new();
            for p in Param::free(&fixed) {
                let e = (got[p] - truth[p]).abs();
                eprintln!("{what}: {} off by {e:.6} ({:.2} σ)", p.name(), e / sd[p]);
                if e > bound(p) || e > 3.0 * sd[p] {
                    bad.push(format!("{} = {} (truth {}) ± {}", p.name(), got[p], truth[p], sd[p]));
                }
            }
            for g in &c.groups {
                eprintln!(
                    "{what}: {} σ {:.4} px, RMS {:.4} px, {} residuals",
                    g.name, g.sigma_px, g.rms_px, g.residuals
                );
            }
            assert!(bad.is_empty(), "{what}: {}", bad.join("; "));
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
    // scene's unit: tilt [0.5°, 0.3°, 0], decentre [0.5, 0.2, 0.3] mm, its lens (focal 2.35 %
    // longer, principal point 12.5 / 7.5 px off, k1 = −0.1, k2, p1, p2). Truth from the scene;
    // the panorama's PSNR from the renderer's ground truth.
    let d = data();
    let t = truth_unit(&d.truth).to_vec();
    let text = std::fs::read_to_string(scene_path("calibration-unit")).unwrap();
    let unit_scene: SceneConfig = toml::from_str(&text).unwrap();
    let effects: Vec<EffectConfig> = unit_scene
        .effects
        .iter()
        .filter(|e| e.kind == "misalignment" || e.kind == "intrinsics")
        .cloned()
        .collect();
    let (scene, optics, img) = highway(&effects);
    let nominal = scene.restorer.rig;
    let interp = mirrorview_restore::Interp::Bilinear;
    let uncalibrated = scene.chain_accuracy("panorama", 3.0, interp).unwrap().0.psnr_db;
    // A field recalibration knows the lens (k1 from an earlier calibration); a first one does not.
    let mut lens_known = Unit::of_rig(&nominal);
    (lens_known.k1, lens_known.k2, lens_known.p1, lens_known.p2) =
        (t[Param::K1], t[Param::K2], t[Param::P1], t[Param::P2]);
    for (what, guess) in [("lens known", lens_known.rig(&nominal).unwrap()), ("nominal guess", nominal)] {
        let s = mirrorview_calib::calibrate_boundary(&guess, &img, &|l| eprintln!("{what}: {l}")).unwrap();
        assert!(s.converged, "{what}: {s:?}");
        s.check().unwrap_or_else(|e| panic!("{what}: {e}"));
        let (u, sd) = (s.unit.to_vec(), s.stddev.to_vec());
        assert!(u.iter().chain(&sd).all(|v| v.is_finite()), "{what}: {s:?}");
        // The distortion is never the outline's; the principal point always is.
        for p in Param::DISTORTION {
            assert!(s.fixed[p] && u[p] == guess_vec(&guess)[p], "{what}: {} held", p.name());
        }
        assert!(
            !s.fixed[Param::Cx] && !s.fixed[Param::Cy] && !s.fixed[Param::Focal],
            "{what}: focal, cx, cy measured"
        );
        // Measured 2026-12-24: 0.018 / 0.020 px with the lens known; 0.099 / 0.10 px from the
        // nominal guess, whose lens (no distortion) is not the unit's — its tangential terms
        // (p1 3e-4, p2 −2e-4) alone move the image circle by ~0.1 px, and the outline holds the
        // distortion at the guess. The rays' scatter is 0.2 px (this frame is not supersampled).
        let pp_bound = if what == "lens known" { 0.06 } else { 0.3 };
        assert!(
            (u[Param::Cx] - t[Param::Cx]).abs() < pp_bound && (u[Param::Cy] - t[Param::Cy]).abs() < pp_bound,
            "{what}: principal point {:?}",
            [u[Param::Cx], u[Param::Cy]]
        );
        assert!(s.rms_px < 0.5, "{what}: outline RMS {}", s.rms_px);
        if what == "lens known" {
            // The circle's radius is the focal length for a known distortion: measured 0.015 %.
            assert!(
                (u[Param::Focal] / t[Param::Focal] - 1.0).abs() < 0.0005,
                "{what}: focal {} (truth {})",
                u[Param::Focal],
                t[Param::Focal]
            );
        }
        // dy (along the camera's axis) is determined by the outline: measured 0.03–0.04 mm off.
        assert!(
            !s.fixed[Param::Dy] && (u[Param::Dy] - t[Param::Dy]).abs() < 0.06,
            "{what}: dy {}",
            u[Param::Dy]
        );
        let mut calibrated = optics.clone();
        s.unit.set_in(&mut calibrated.mirror, &mut calibrated.camera);
        let after = scene
            .chain_accuracy_from(&calibrated.build().unwrap(), "panorama", 3.0, interp)
            .unwrap()
            .0
            .psnr_db;
        eprintln!(
            "{what}: panorama uncalibrated {uncalibrated:.2} dB, from the outline {after:.2} dB; held {:?}; {}",
            held_names(&s.fixed),
            Param::free(&s.fixed)
                .into_iter()
                .map(|p| format!("{} {:.4} (truth {})", p.name(), u[p], t[p]))
                .collect::<Vec<_>>()
                .join(", ")
        );
        report(
            "boundary",
            serde_json::json!({
                "guess": what, "pp_err_px": [u[Param::Cx] - t[Param::Cx], u[Param::Cy] - t[Param::Cy]], "focal_err": u[Param::Focal] / t[Param::Focal] - 1.0,
                "held": held_names(&s.fixed),
                "determined": Param::POSE.into_iter().filter(|&p| !s.fixed[p])
                    .map(|p| serde_json::json!({"param": p.name(), "value": u[p], "truth": t[p]}))
                    .collect::<Vec<_>>(),
                "panorama_db": after, "uncalibrated_db": uncalibrated,
            }),
        );
        // Measured 2026-12-24: +9.3 dB (nominal guess), +10.2 dB (lens known).
        assert!(after > uncalibrated + 7.0, "{what}: {after:.2} dB against {uncalibrated:.2} uncalibrated");
    }
    // The nominal unit (the degenerate pose): nothing moves.
    let (scene, _, img) = highway(&[]);
    let s = mirrorview_calib::calibrate_boundary(&scene.restorer.rig, &img, &|l| eprintln!("nominal: {l}"))
        .unwrap();
    s.check().unwrap_or_else(|e| panic!("nominal unit: {e}"));
    let u = s.unit.to_vec();
    let c = scene.restorer.rig.camera();
    report(
        "boundary",
        serde_json::json!({
            "guess": "the nominal unit", "pp_err_px": [u[Param::Cx] - c.cx(), u[Param::Cy] - c.cy()],
            "focal_err": u[Param::Focal] / c.focal_px() - 1.0, "held": held_names(&s.fixed),
            "determined": Param::POSE.into_iter().filter(|&p| !s.fixed[p])
                .map(|p| serde_json::json!({"param": p.name(), "value": u[p], "truth": 0.0}))
                .collect::<Vec<_>>(),
        }),
    );
    for p in Param::POSE {
        // 0.05° and 0.05 mm.
        assert!(u[p].abs() < 0.05, "nominal unit: {} = {}", p.name(), u[p]);
    }
    // No outline in the image: a named error.
    let grey = Gray::from_rgb(1280, 720, &vec![128u8; 1280 * 720 * 3]);
    match mirrorview_calib::calibrate_boundary(&scene.restorer.rig, &grey, &|_| {}) {
        Err(Error::NoOutline { rays, .. }) => assert!(rays < 30),
        other => panic!("a uniform image: {other:?}"),
    }
}

fn guess_vec(r: &Rig) -> [f64; NPARAMS] {
    Unit::of_rig(r).to_vec()
}

/// A board the image's edge cuts: frame 14 of the 24-pose scene (its lens's focal length 2.35 %
/// longer than the optics file's puts the board against the frame's edge) keeps
/// the corners it can refine and names the one it cannot (its refinement window leaves the
/// image) — one corner no longer drops the whole board. Each kept corner within 0.1 px of the
/// truth's (the exact-model detection's figure above is 0.01 px; noise-free here).
#[test]
fn a_board_cut_by_the_image_edge_keeps_the_corners_it_can_refine() {
    let scene = SceneConfig::load(&scene_path("calibration-unit-24")).unwrap();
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

/// A unit as far from the config as real ones are: focal ±3 %, principal point ±15 px, k1 in
/// −0.15…−0.05, k2 ±0.03, p1/p2 ±5e-4, the mirror's pose ±1° / ±1 mm in each axis.
fn random_unit(nominal: &Rig, rng: &mut Rng) -> Unit {
    let c = nominal.camera();
    Unit {
        focal_px: c.focal_px() * (1.0 + 0.03 * rng.sym()),
        cx: c.cx() + 15.0 * rng.sym(),
        cy: c.cy() + 15.0 * rng.sym(),
        k1: -0.1 + 0.05 * rng.sym(),
        k2: 0.03 * rng.sym(),
        p1: 5e-4 * rng.sym(),
        p2: 5e-4 * rng.sym(),
        rotation_deg: [rng.sym(), rng.sym(), rng.sym()],
        decenter_mm: [rng.sym(), rng.sym(), rng.sym()],
        aspect: 1.0,
    }
}

/// The corners noise and the outline's, in the coverage test (px): the detector's measured
/// figures are ~0.01 px (corners) and ~0.05 px (outline rays); these are larger so that the
/// errors are well above the forward model's own precision, and 5× apart, so that one pooled
/// variance would fail the test.
const COVERAGE_CORNER_PX: f64 = 0.03;
const COVERAGE_OUTLINE_PX: f64 = 0.15;

/// Honest uncertainties: 30 random units (seeded; [`random_unit`]), each seen by the 12 boards
/// of the calibration scene, its corners through its own model with Gaussian noise of
/// [`COVERAGE_CORNER_PX`] and the lens's image circle measured along the rays that reach the
/// sensor with [`COVERAGE_OUTLINE_PX`] — every calibration from the nominal config, every
/// parameter free. The fraction of the 390 parameter errors within 2 reported σ lies in
/// [0.88, 0.99] (the normal distribution's 0.954; with 390 draws its standard error is 0.011,
/// so the band is ±6 of them: an estimate 30 % over- or under-confident falls out of it — 2σ
/// then covers 0.99 / 0.87), each group's estimated noise is within 20 % of the noise put in
/// (a pooled variance would read the corners ~2× high, the outline ~2.5× low), and every
/// calibration converges with finite σ. Measured (2026-12-24): see the test's output.
#[test]
fn the_reported_uncertainties_cover_the_errors() {
    let d = data();
    let nominal = d.scene.restorer.rig;
    let board = board();
    let centre = [nominal.camera().cx(), nominal.camera().cy()];
    let (w, h) = (nominal.camera().width() as f64, nominal.camera().height() as f64);
    let mut rng = Rng(20_261_224);
    let (mut within, mut total) = (0usize, 0usize);
    let mut z2: Vec<f64> = Vec::new();
    let mut sigmas: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    let mut stops_found = 0;
    let mut statistics = Vec::new();
    for unit_k in 0..30 {
        let truth = random_unit(&nominal, &mut rng);
        let rig = truth.rig(&nominal).unwrap();
        let obs = noisy_views(d, &rig, COVERAGE_CORNER_PX, &mut rng, &format!("unit {unit_k} frame"));
        let rays: Vec<(f64, f64)> = (0..mirrorview_calib::BOUNDARY_RAYS)
            .filter_map(|i| {
                let th = std::f64::consts::TAU * i as f64 / mirrorview_calib::BOUNDARY_RAYS as f64;
                let r = mirrorview_calib::circle_radius(&rig, centre, th, 360.0)?;
                let (u, v) = (centre[0] + r * th.cos(), centre[1] + r * th.sin());
                ((0.0..w - 1.0).contains(&u) && (0.0..h - 1.0).contains(&v))
                    .then(|| (th, r + COVERAGE_OUTLINE_PX * rng.gauss()))
            })
            .collect();
        let outline = mirrorview_calib::Boundary { centre, rays, stop: None };
        let c = calibrate(&nominal, &board, &obs, Some(&outline), DEFAULT_FIXED)
            .unwrap_or_else(|e| panic!("unit {unit_k}: {e}"));
        c.check().unwrap_or_else(|e| panic!("unit {unit_k}: {e}"));
        let (got, sd, want) = (c.unit.to_vec(), c.stddev.to_vec(), truth.to_vec());
        let z: Vec<f64> = Param::free(&c.fixed).into_iter().map(|p| (got[p] - want[p]) / sd[p]).collect();
        let g: Vec<String> = c
            .groups
            .iter()
            .map(|g| format!("{} σ {:.4} px ({} residuals)", g.name, g.sigma_px, g.residuals))
            .collect();
        eprintln!(
            "unit {unit_k}: {}; z {}",
            g.join(", "),
            z.iter().map(|v| format!("{v:+.2}")).collect::<Vec<_>>().join(" ")
        );
        assert_eq!(c.groups.len(), 2, "unit {unit_k}: the outline took part");
        // The circle is the model's own: the stop test's statistic is χ² with 3 degrees of
        // freedom, found (wrongly) at 1 % each.
        let t = c.stop_test.unwrap_or_else(|| panic!("unit {unit_k}: the stop not tested"));
        let x = t.statistic.unwrap_or_else(|| panic!("unit {unit_k}: the test not made: {t:?}"));
        statistics.push(x);
        stops_found += usize::from(t.found);
        for (k, grp) in c.groups.iter().enumerate() {
            sigmas[k].push(grp.sigma_px);
        }
        for (grp, put) in c.groups.iter().zip([COVERAGE_CORNER_PX, COVERAGE_OUTLINE_PX]) {
            assert!(
                (grp.sigma_px / put - 1.0).abs() < 0.2,
                "unit {unit_k}: {} σ {} px estimated, {put} px put in",
                grp.name,
                grp.sigma_px
            );
        }
        within += z.iter().filter(|v| v.abs() <= 2.0).count();
        total += z.len();
        z2.extend(z.iter().map(|v| v * v));
    }
    let frac = within as f64 / total as f64;
    let mean_z2 = z2.iter().sum::<f64>() / z2.len() as f64;
    eprintln!("{within} of {total} errors within 2σ ({frac:.3}); mean z² {mean_z2:.3} (1 when honest)");
    let mean_t = statistics.iter().sum::<f64>() / statistics.len() as f64;
    eprintln!("stop test: found in {stops_found} of 30 units; mean statistic {mean_t:.3} (3 for χ²₃)");
    let range =
        |v: &[f64]| [v.iter().copied().fold(f64::INFINITY, f64::min), v.iter().copied().fold(0.0, f64::max)];
    report(
        "coverage",
        serde_json::json!({
            "units": 30, "within_2sd": within, "errors": total, "fraction": frac, "mean_z2": mean_z2,
            "corner_noise_px": COVERAGE_CORNER_PX, "outline_noise_px": COVERAGE_OUTLINE_PX,
            "corner_sigma_px": range(&sigmas[0]), "outline_sigma_px": range(&sigmas[1]),
            "stops_found": stops_found, "stop_statistic_mean": mean_t,
        }),
    );
    assert!((0.88..=0.99).contains(&frac), "{within} of {total} within 2σ ({frac:.3})");
    // Found in 4 or more of 30 at 1 % each: probability 3e-4. The statistic's mean is 3 for χ²
    // with 3 degrees of freedom; over 30 units its standard error is √(6/30) = 0.45, so a mean
    // outside [1.5, 4.5] (3.3 standard errors) says it is not that distribution.
    assert!(stops_found <= 3, "a centred circle taken for a field stop in {stops_found} of 30 units");
    assert!((1.5..=4.5).contains(&mean_t), "the stop test's mean statistic {mean_t} (3 for χ²₃)");
}

/// Corners through one section leave one of the mirror's pose parameters undetermined: the
/// cylinder is unchanged by a shift along its axis (dz), the bowl by a turn about its axis of
/// revolution (ry). Shown first from the forward model itself (independent of the adjustment):
/// the unit with its mirror shifted 1 mm along z images the cylinder's corners at the same pixels
/// (within 1e-6 px, the solver's precision; corners that the shifted seam moves to the other
/// section aside) and the bowl's elsewhere, and with the mirror turned 1° about y the reverse. Then the adjustment names each case, before adjusting, with what to
/// add; with that parameter held, the same views are accepted.
#[test]
fn boards_through_one_section_are_named_as_degenerate() {
    use mirrorview_optics::{MirrorPose, Section, Solved};
    let d = data();
    let bd = board();
    let unit = Rig::new(*d.true_rig.mirror(), *d.true_rig.camera());
    let moved =
        |rotation: [f64; 3], decenter: [f64; 3]| unit.with_pose(MirrorPose::new(rotation, decenter).unwrap());
    // Every corner of every frame: (frame, corner, section, pixel) through `rig`.
    let image = |rig: &Rig| -> Vec<(usize, usize, Section, [f64; 2])> {
        let mut out = Vec::new();
        for (k, f) in d.truth.frames.iter().enumerate() {
            let b = &f.boards[0];
            let r = b.rotation_deg.map(f64::to_radians);
            let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
            for c in 0..bd.corners() {
                let [x, y] = bd.point(c);
                let p = rot.apply(Vec3::new(x, y, 0.0)) + Vec3::from(b.position_mm);
                if let Solved::Pixel(s, px) = rig.solve_target_unbounded(Target::Point(p)) {
                    out.push((k, c, s, px));
                }
            }
        }
        out
    };
    let at_rest = image(&unit);
    let shift = |other: &[(usize, usize, Section, [f64; 2])], section: Section| -> f64 {
        at_rest
            .iter()
            .filter(|a| a.2 == section)
            .filter_map(|a| other.iter().find(|b| (b.0, b.1, b.2) == (a.0, a.1, a.2)))
            .map(|b| {
                let a = at_rest.iter().find(|a| (a.0, a.1) == (b.0, b.1)).unwrap();
                (a.3[0] - b.3[0]).hypot(a.3[1] - b.3[1])
            })
            .fold(0.0, f64::max)
    };
    let dz = image(&moved([0.0; 3], [0.0, 0.0, 1.0]));
    let ry = image(&moved([0.0, 1.0, 0.0], [0.0; 3]));
    let (dz_cyl, dz_bowl, ry_cyl, ry_bowl) = (
        shift(&dz, Section::Cylinder),
        shift(&dz, Section::Bowl),
        shift(&ry, Section::Cylinder),
        shift(&ry, Section::Bowl),
    );
    eprintln!("dz 1 mm: cylinder {dz_cyl:.2e} px, bowl {dz_bowl:.2e} px; ry 1°: cylinder {ry_cyl:.2e} px, bowl {ry_bowl:.2e} px");
    assert!(
        dz_cyl < 1e-6 && dz_bowl > 1.0 && ry_bowl < 1e-6 && ry_cyl > 1.0,
        "{dz_cyl} {dz_bowl} {ry_cyl} {ry_bowl}"
    );

    // The true unit's corners, 0.05 px of noise, of one section only (boards with 15 or more).
    let through = |want: Section| -> Vec<Observation> {
        let mut rng = mirrorview_calib::bench_support::SeededRng(7);
        let mut out = Vec::new();
        for k in 0..d.truth.frames.len() {
            let mine: Vec<_> = image(&d.true_rig).into_iter().filter(|a| a.0 == k && a.2 == want).collect();
            if mine.len() >= 15 {
                let corners =
                    mine.iter().map(|a| [a.3[0] + 0.05 * rng.gauss(), a.3[1] + 0.05 * rng.gauss()]).collect();
                out.push(Observation {
                    name: format!("frame {k}"),
                    ids: mine.iter().map(|a| a.1).collect(),
                    corners,
                });
            }
        }
        out
    };
    let nominal = d.scene.restorer.rig;
    for (section, param, other) in [(Section::Bowl, "ry", "cylinder"), (Section::Cylinder, "dz", "bowl")] {
        let obs = through(section);
        assert!(obs.len() >= 6, "{section:?}: {} boards", obs.len());
        // Everything free, and the mirror's pose alone (the lens held): named.
        let mut lens_held = DEFAULT_FIXED;
        lens_held[..7].iter_mut().for_each(|h| *h = true);
        for (what, fixed) in [("all free", DEFAULT_FIXED), ("lens held", lens_held)] {
            let err = calibrate(&nominal, &bd, &obs, None, fixed).err().unwrap();
            let msg = err.to_string();
            assert!(
                matches!(err, Error::Degenerate { .. })
                    && msg.contains(&format!("so {param} is undetermined"))
                    && msg.contains(&format!("add views whose board shows in the {other}")),
                "{section:?}, {what}: {msg}"
            );
        }
        // That parameter held too: the pose is determined (converged, every σ finite).
        let mut held = lens_held;
        held[Param::from_name(param).unwrap()] = true;
        let c = calibrate(&d.true_rig, &bd, &obs, None, held)
            .unwrap_or_else(|e| panic!("{section:?}, {param} held: {e}"));
        c.check().unwrap_or_else(|e| panic!("{section:?}, {param} held: {e}"));
    }
}

/// A unit whose lens is wider than the mirror (26° half-angle against the mirror's 20°): no
/// image circle inside the frame, the mirror's rim against the black housing the only outline
/// (the sim's default sensor noise, 12 views, from the nominal config as in the tests above).
/// The rim, projected through the unit's model, takes the circle's part: the outline's rays are
/// the rim's, and the principal point, which the corners alone cannot separate from the mirror's
/// yaw and decentre, is measured.
#[test]
fn a_unit_whose_lens_shows_no_image_circle_is_calibrated_from_its_rim() {
    let path = scene_path("calibration-unit");
    let mut cfg: SceneConfig = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let mut optics: mirrorview_restore::Config =
        toml::from_str(&std::fs::read_to_string(path.parent().unwrap().join(&cfg.optics)).unwrap()).unwrap();
    optics.camera.lens_half_fov_deg = Some(26.0);
    cfg.effects.push(EffectConfig { kind: "noise".into(), ..EffectConfig::default() });
    let scene = cfg.build(optics).unwrap();
    let names: Vec<(u64, String)> = (0..12).map(|k| (k, format!("frame {k}"))).collect();
    let truth = truth_unit(&scene.truth(&names)).to_vec();
    let images: Vec<Image> = rendered(&scene, 12)
        .into_iter()
        .enumerate()
        .map(|(k, gray)| Image { name: format!("frame {k}"), gray })
        .collect();
    let nominal = scene.restorer.rig;
    let fixed = DEFAULT_FIXED;
    let mut runs = Vec::new();
    for outline in [true, false] {
        let what = if outline { "rim" } else { "corners only" };
        let out = calibrate_images(&nominal, &board(), &images, fixed, outline, None, &|l| {
            eprintln!("{what}: {l}")
        })
        .unwrap_or_else(|e| panic!("{what}: {e}"));
        let c = out.calibration;
        c.check().unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_eq!(c.images.len(), 12, "{what}: boards lost: {:?}", out.skipped);
        let (got, sd) = (c.unit.to_vec(), c.stddev.to_vec());
        for p in Param::free(&fixed) {
            let e = got[p] - truth[p];
            eprintln!("{what}: {} off by {e:+.6} ± {:.6} ({:+.2} σ)", p.name(), sd[p], e / sd[p]);
            assert!(
                e.abs() <= 3.0 * sd[p],
                "{what}: {} = {} (truth {}) ± {}",
                p.name(),
                got[p],
                truth[p],
                sd[p]
            );
        }
        report(
            "rim",
            serde_json::json!({
                "outline": outline, "edge": c.outline_edge, "rays": c.outline_rays,
                "outline_rms_px": c.outline_rms_px, "rms_px": c.rms_px,
                "errors": Param::free(&fixed).into_iter()
                    .map(|p| serde_json::json!({"param": p.name(), "error": got[p] - truth[p], "sd": sd[p], "truth": truth[p]}))
                    .collect::<Vec<_>>(),
            }),
        );
        runs.push((c, got, sd));
    }
    let ((rim, got, sd), (corners, got0, sd0)) = (&runs[0], &runs[1]);
    assert_eq!(rim.outline_edge, Some("rim"));
    assert_eq!(corners.outline_edge, None);
    let err = |v: &[f64; NPARAMS], p: Param| (v[p] - truth[p]).abs();
    // Measured 2026-12-25 (the rim; in brackets): 132 of the outline's 136 rays on the rim
    // (the rest near the lens's edge), their RMS 0.063 px, the corners' 0.013 px.
    assert!(rim.outline_rays >= 120, "{} rim rays", rim.outline_rays);
    assert!(rim.outline_rms_px.unwrap() <= 0.19 && rim.rms_px <= 0.04, "{rim:?}");
    // 3× the errors measured: focal (0.205 px), cx (0.195 px), cy (0.564 px), k1 (0.00065),
    // rotation (rx 0.0375°), decentre (dz 0.018 mm).
    assert!(err(got, Param::Focal) <= 0.62, "focal off by {}", err(got, Param::Focal));
    assert!(
        err(got, Param::Cx) <= 0.6 && err(got, Param::Cy) <= 1.7,
        "{:?}",
        [got[Param::Cx], got[Param::Cy]]
    );
    assert!(err(got, Param::K1) <= 0.002, "k1 off by {}", err(got, Param::K1));
    assert!(
        Param::ROTATION.iter().all(|&p| err(got, p) <= 0.11),
        "{:?}",
        &got[Param::Rx.index()..=Param::Rz.index()]
    );
    assert!(
        Param::DECENTER.iter().all(|&p| err(got, p) <= 0.055),
        "{:?}",
        &got[Param::Dx.index()..=Param::Dz.index()]
    );
    // What the rim adds: corners alone leave cx, rz and dx in one valley (measured: 2.32 px,
    // 0.122°, 0.091 mm off; with the rim 0.195 px, 0.008°, 0.008 mm — 12–15× closer), and
    // σ(cx) halves (1.20 → 0.54 px).
    for p in [Param::Cx, Param::Rz, Param::Dx] {
        assert!(
            err(got, p) * 4.0 <= err(got0, p),
            "{}: rim {} vs corners only {}",
            p.name(),
            err(got, p),
            err(got0, p)
        );
    }
    assert!(
        sd[Param::Cx] <= 0.6 * sd0[Param::Cx],
        "σ(cx): rim {} vs corners only {}",
        sd[Param::Cx],
        sd0[Param::Cx]
    );
}

/// 12 views with the sim's sensor noise of the unit behind the field stop [`STOP_CENTRE`],
/// [`STOP_RADIUS`] (a 3 px soft edge): the images and the truth, rendered once for the tests
/// that use them.
fn stopped_views() -> &'static (Vec<Image>, Unit) {
    static VIEWS: OnceLock<(Vec<Image>, Unit)> = OnceLock::new();
    VIEWS.get_or_init(|| stopped_views_of(STOP_CENTRE, STOP_RADIUS))
}

fn stopped_views_of(centre: [f64; 2], radius: f64) -> (Vec<Image>, Unit) {
    let stop = EffectConfig {
        kind: "field_stop".into(),
        center_px: Some(centre),
        radius_px: Some(radius),
        edge_px: Some(3.0),
        ..EffectConfig::default()
    };
    // With the sim's sensor noise (noise-free, the corners alone put the focal length 3.4σ off:
    // their detector error, correlated over a board, is not in their σ — docs/calibration.md).
    let noise = EffectConfig { kind: "noise".into(), ..EffectConfig::default() };
    let scene = scene_with("calibration-unit", [stop, noise]);
    let names: Vec<(u64, String)> = (0..12).map(|k| (k, format!("frame {k}"))).collect();
    let truth = truth_unit(&scene.truth(&names));
    let images = rendered(&scene, 12)
        .into_iter()
        .enumerate()
        .map(|(k, gray)| Image { name: format!("frame {k}"), gray })
        .collect();
    (images, truth)
}

/// The field stop of the tests below: radius 355 px against the lens circle's 363.7 (the true
/// focal length times tan α, through the true distortion), centre 3 px right of and 2 px above
/// the true principal point (652, 352), so that the whole stop lies inside the lens circle.
const STOP_CENTRE: [f64; 2] = [655.0, 350.0];
const STOP_RADIUS: f64 = 355.0;

/// A field stop inside the lens's image circle and off its centre, with a prior that says it is
/// the lens circle within 0.05 px: the outline is not the model's even as a stop under that
/// prior, and with it the adjustment finds no descent. It is left out, said so in the result,
/// and the corners alone calibrate — no result biased by it, and no failure where a calibration
/// exists.
#[test]
fn an_outline_the_model_does_not_have_is_left_out_by_name() {
    let (images, truth) = stopped_views();
    let truth = truth.to_vec();
    let lines = std::sync::Mutex::new(Vec::new());
    let tight = mirrorview_calib::StopPrior { centre_sd_px: 0.05, radius_sd_px: 0.05 };
    let out = calibrate_images(
        &data().scene.restorer.rig,
        &board(),
        images,
        DEFAULT_FIXED,
        true,
        Some(tight),
        &|l| {
            eprintln!("{l}");
            lines.lock().unwrap().push(l.to_owned());
        },
    )
    .unwrap();
    let c = &out.calibration;
    c.check().unwrap();
    let why = c.outline_refused.as_deref().expect("the outline refused");
    assert!(why.contains("does not fit the unit's model") && why.contains("under the prior given"), "{why}");
    assert!(lines.lock().unwrap().iter().any(|l| l.contains(why)), "said in the progress");
    assert_eq!((c.outline_edge, c.outline_rays, c.groups.len()), (None, 0, 1), "corners only");
    assert!(c.stop.is_none() && c.stop_test.is_none());
    let (got, sd) = (c.unit.to_vec(), c.stddev.to_vec());
    for p in Param::free(&DEFAULT_FIXED) {
        let e = got[p] - truth[p];
        eprintln!("{} off by {e:+.6} ± {:.6}", p.name(), sd[p]);
        assert!(e.abs() <= 3.0 * sd[p], "{} = {} (truth {}) ± {}", p.name(), got[p], truth[p], sd[p]);
    }
}

/// The same stop with what is known of it given as a prior (centre within 3 px of the principal
/// point, radius within 10 px of the lens circle's, 1σ): its offset and radius are estimated with
/// the unit, the outline takes part, every truth lies within 3σ — the stop's own offset and
/// radius too, against the scene's stop and the true lens circle's radius computed through the
/// true unit. The prior is wide against what the corners say of the principal point (σ 1.2 /
/// 0.35 px), so the stop's offset is measured as the corners place the principal point and the
/// result is that of the corners alone (measured: cx 2.41 ± 1.12 px against 2.32 ± 1.20), now
/// with the outline's radius and centre fitted (0.022 px RMS) instead of left out.
#[test]
fn a_field_stop_off_the_principal_point_is_estimated_under_its_prior() {
    let (images, truth) = stopped_views();
    let prior = mirrorview_calib::StopPrior { centre_sd_px: 3.0, radius_sd_px: 10.0 };
    let nominal = data().scene.restorer.rig;
    let out =
        calibrate_images(&nominal, &board(), images, DEFAULT_FIXED, true, Some(prior), &|l| eprintln!("{l}"))
            .unwrap();
    let c = &out.calibration;
    c.check().unwrap();
    assert_eq!((c.outline_refused.as_deref(), c.outline_edge), (None, Some("circle")));
    assert!(c.outline_rays >= 100, "{} rays on the stop", c.outline_rays);
    let (got, sds, want) = stop_within_3_sd(c, truth, &nominal, STOP_CENTRE, STOP_RADIUS);
    let (u, sd, t) = (c.unit.to_vec(), c.stddev.to_vec(), truth.to_vec());
    for p in Param::free(&DEFAULT_FIXED) {
        let e = u[p] - t[p];
        eprintln!("{} off by {e:+.6} ± {:.6} ({:.1} σ)", p.name(), sd[p], e.abs() / sd[p]);
        assert!(e.abs() <= 3.0 * sd[p], "{} = {} (truth {}) ± {}", p.name(), u[p], t[p], sd[p]);
    }
    report(
        "stop",
        serde_json::json!({
            "rays": c.outline_rays, "outline_rms_px": c.outline_rms_px,
            "stop": got, "stop_sd": sds, "stop_truth": want,
            "errors": Param::free(&DEFAULT_FIXED).into_iter()
                .map(|p| serde_json::json!({"param": p.name(), "error": u[p] - t[p], "sd": sd[p], "truth": t[p]}))
                .collect::<Vec<_>>(),
        }),
    );
}

/// The stop `c` estimated against the truth's, relative to the true lens circle: its centre from
/// the true principal point; its radius from the true circle's mean radius about that point (the
/// lens cone through the true unit's distortion, bisected on 72 rays — the model's own circle).
/// Each within 3 of its σ, the σ finite; returns (estimate, σ, truth).
fn stop_within_3_sd(
    c: &mirrorview_calib::Calibration,
    truth: &Unit,
    nominal: &Rig,
    centre: [f64; 2],
    radius: f64,
) -> ([f64; 3], [f64; 3], [f64; 3]) {
    let stop = c.stop.expect("the stop estimated");
    let true_rig = truth.rig(nominal).unwrap();
    let pp = [truth.cx, truth.cy];
    let lens_r = (0..72)
        .map(|k| {
            let th = f64::from(k) * std::f64::consts::TAU / 72.0;
            mirrorview_calib::circle_radius(&true_rig, pp, th, 360.0).unwrap()
        })
        .sum::<f64>()
        / 72.0;
    let want = [centre[0] - pp[0], centre[1] - pp[1], radius - lens_r];
    let got = [stop.offset_px[0], stop.offset_px[1], stop.radius_px];
    let sds = [stop.offset_sd_px[0], stop.offset_sd_px[1], stop.radius_sd_px];
    eprintln!("lens circle {lens_r:.3} px; stop {got:?} ± {sds:?}, truth {want:?}");
    for i in 0..3 {
        assert!(sds[i] > 0.0 && sds[i].is_finite(), "stop[{i}] σ {}", sds[i]);
        assert!((got[i] - want[i]).abs() <= 3.0 * sds[i], "stop[{i}] {} vs {} ± {}", got[i], want[i], sds[i]);
    }
    (got, sds, want)
}

/// A field stop at the lens circle's own radius (364 px against 363.7), its centre 3 px right of
/// and 2 px above the principal point, calibrated without a prior: the circle, taken as the
/// lens's, converges (measured: 46 rays at 0.70 px RMS) and would put cx 0.70 ± 0.18 px off
/// (3.9σ). The test of the circle against a free stop finds it (χ² far above the 11.3 of 3
/// degrees of freedom at 1 %), the stop is estimated under the wide prior, and every truth lies
/// within 3σ — the stop's offset and radius too.
#[test]
fn a_field_stop_near_the_lens_circle_is_found_without_a_prior() {
    const CENTRE: [f64; 2] = [655.0, 350.0];
    const RADIUS: f64 = 359.0;
    let (images, truth) = stopped_views_of(CENTRE, RADIUS);
    let nominal = data().scene.restorer.rig;
    let out = calibrate_images(&nominal, &board(), &images, DEFAULT_FIXED, true, None, &|l| eprintln!("{l}"))
        .unwrap();
    let c = &out.calibration;
    c.check().unwrap();
    assert_eq!((c.outline_refused.as_deref(), c.outline_edge), (None, Some("circle")));
    let t = c.stop_test.expect("the stop tested");
    eprintln!("stop test: {t:?}");
    assert!(t.found && t.statistic.is_some_and(|x| x > t.threshold), "{t:?}");
    assert_eq!(c.stop.map(|s| s.prior_sd_px), Some([20.0, 20.0]), "under the wide prior");
    stop_within_3_sd(c, &truth, &nominal, CENTRE, RADIUS);
    let (u, sd, tr) = (c.unit.to_vec(), c.stddev.to_vec(), truth.to_vec());
    for p in Param::free(&DEFAULT_FIXED) {
        let e = u[p] - tr[p];
        eprintln!("{} off by {e:+.6} ± {:.6} ({:.1} σ)", p.name(), sd[p], e.abs() / sd[p]);
        assert!(e.abs() <= 3.0 * sd[p], "{} = {} (truth {}) ± {}", p.name(), u[p], tr[p], sd[p]);
    }
}

/// The stop of the tests above (355 px, 8.7 px inside the lens circle, 3.6 px off its centre)
/// without a prior: the circle as the lens's finds no descent (measured: RMS 3.8 px); the fit
/// with the stop freed under the wide prior, tried from the same start, converges: the stop is
/// found, estimated, and every truth lies within 3σ — the stop's too.
#[test]
fn a_field_stop_the_lens_circle_cannot_fit_is_found_without_a_prior() {
    let (images, truth) = stopped_views();
    let nominal = data().scene.restorer.rig;
    let out = calibrate_images(&nominal, &board(), images, DEFAULT_FIXED, true, None, &|l| eprintln!("{l}"))
        .unwrap();
    let c = &out.calibration;
    c.check().unwrap();
    assert_eq!((c.outline_refused.as_deref(), c.outline_edge), (None, Some("circle")));
    let t = c.stop_test.expect("the stop tested");
    assert_eq!((t.statistic, t.found), (None, true), "{t:?}");
    stop_within_3_sd(c, truth, &nominal, STOP_CENTRE, STOP_RADIUS);
    let (u, sd, tr) = (c.unit.to_vec(), c.stddev.to_vec(), truth.to_vec());
    for p in Param::free(&DEFAULT_FIXED) {
        let e = u[p] - tr[p];
        eprintln!("{} off by {e:+.6} ± {:.6} ({:.1} σ)", p.name(), sd[p], e.abs() / sd[p]);
        assert!(e.abs() <= 3.0 * sd[p], "{} = {} (truth {}) ± {}", p.name(), u[p], tr[p], sd[p]);
    }
}
