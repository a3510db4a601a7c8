//! The simulator: shipped scenes load and render, determinism (same seed → same bytes, any
//! thread count), each effect changes the image only when requested (and unrequested stages do
//! not run), restore(sim) against ground truth, vertical lines straight in the Mercator view's
//! upper section, and scene validation.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;

use mirrorview_restore::{remap, ImageMut, ImageRef, Interp, MapRef, PixelFormat};
use mirrorview_sim::{EffectConfig, Scene, SceneConfig};

fn scene_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenes").join(format!("{name}.toml"))
}

fn load(name: &str) -> Scene {
    SceneConfig::load(&scene_path(name)).unwrap()
}

fn with_effects(name: &str, effects: Vec<EffectConfig>) -> Scene {
    let path = scene_path(name);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut cfg: SceneConfig = toml::from_str(&text).unwrap();
    cfg.effects = effects;
    let optics = std::fs::read_to_string(path.parent().unwrap().join(&cfg.optics)).unwrap();
    cfg.build(toml::from_str(&optics).unwrap()).unwrap()
}

fn effect(kind: &str) -> EffectConfig {
    EffectConfig { kind: kind.into(), ..EffectConfig::default() }
}

#[test]
fn shipped_scenes_render() {
    for name in ["paper-fig8-box", "paper-fig12-checkerboard", "highway-blindspot", "parking-curb"] {
        let s = load(name);
        let (img, report) = s.render(1.0, 0);
        assert_eq!((img.width, img.height), (640, 480));
        assert_eq!(report.stages.len(), 1, "{name}: no effects listed, only the trace runs");
        assert!(report.ran("trace"));
        // The mirror's image circle is lit; the corners (no mirror) are black.
        assert_eq!(&img.rgb[..3], &[0, 0, 0]);
        let centre = 3 * (240 * 640 + 320);
        assert!(img.rgb[centre..centre + 3].iter().any(|&c| c > 0), "{name}: centre is black");
    }
}

#[test]
fn same_seed_same_bytes_any_thread_count() {
    let s = with_effects("highway-blindspot", vec![effect("noise"), effect("motion_blur")]);
    let render = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| s.render(2.0, 5).0)
    };
    let (a, b, c) = (render(1), render(2), render(3));
    assert!(a == b && b == c, "the render depends on the thread count");
    // A different frame number draws different noise.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let d = pool.install(|| s.render(2.0, 6).0);
    assert!(d != a);
}

#[test]
fn each_effect_changes_the_image_only_when_requested() {
    let plain = load("highway-blindspot").render(4.0, 0).0;
    for kind in [
        "self_occlusion",
        "vignetting",
        "noise",
        "defocus",
        "motion_blur",
        "exposure",
        "lens_distortion",
        "misalignment",
        "antialias",
    ] {
        let mut e = effect(kind);
        if kind == "exposure" {
            e.gain = Some(0.4); // low light
        }
        let s = with_effects("highway-blindspot", vec![e]);
        let (img, report) = s.render(4.0, 0);
        let names: Vec<&str> = report.stages.iter().map(|st| st.name).collect();
        assert_eq!(names, vec!["trace", kind], "{kind}: exactly the requested stage runs");
        let changed = img.rgb.iter().zip(&plain.rgb).filter(|(a, b)| a != b).count();
        assert!(changed > 100, "{kind}: changed only {changed} bytes");
    }
    // And with none listed, nothing but the trace runs and the bytes are those of `plain`.
    let (again, report) = load("highway-blindspot").render(4.0, 0);
    assert!(again == plain && report.stages.len() == 1);
}

/// Supersampling integrates every pixel the outline crosses, those whose centre falls outside
/// the mirror's image included (they were left black, and the outline's edge read 0.09 px inside
/// the geometric one; the calibration test `the_outline_is_the_units` measures the edge).
#[test]
fn antialias_integrates_the_outlines_outer_pixels() {
    let plain = load("highway-blindspot").render(4.0, 0).0;
    let mut e = effect("antialias");
    e.samples = Some(8);
    let (img, report) = with_effects("highway-blindspot", vec![e]).render(4.0, 0);
    let stage = report.stages.iter().find(|st| st.name == "antialias").unwrap();
    let traced = report.stages[0].pixels;
    // Lit now, black (not traced) without supersampling: partly covered pixels outside the outline.
    let outer = plain
        .rgb
        .chunks_exact(3)
        .zip(img.rgb.chunks_exact(3))
        .filter(|(p, a)| p.iter().all(|&c| c == 0) && a.iter().any(|&c| c > 0))
        .count() as u64;
    assert!(stage.pixels >= traced + outer, "{} integrated, {traced} traced, {outer} outer", stage.pixels);
    // The outline runs ~1,400 px around the image circle at 640×480: most of its outer pixels are lit.
    assert!(outer > 500, "{outer} outer pixels lit");
}

#[test]
fn motion_blur_touches_only_pixels_that_can_see_motion() {
    let s = with_effects("highway-blindspot", vec![effect("motion_blur")]);
    let (img, report) = s.render(4.0, 0);
    let stage = report.stages.iter().find(|st| st.name == "motion_blur").unwrap();
    let traced = report.stages[0].pixels;
    assert!(stage.pixels > 0 && stage.pixels * 4 < traced, "{} of {traced}", stage.pixels);
    let plain = load("highway-blindspot").render(4.0, 0).0;
    let changed_px = img.rgb.chunks(3).zip(plain.rgb.chunks(3)).filter(|(a, b)| a != b).count() as u64;
    assert!(changed_px <= stage.pixels);
}

fn restore(s: &Scene, view: &str, img: &mirrorview_sim::Image) -> (Vec<u8>, u32, u32, Vec<f32>) {
    let b = s.restorer.builder(view).unwrap();
    let g = b.geometry();
    let m = b.fixed_map();
    let f = b.float_map();
    let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
    let src = ImageRef::packed(img.width, img.height, PixelFormat::Rgb8, &img.rgb).unwrap();
    remap(
        &src,
        MapRef::Fixed(&m),
        Interp::Bilinear,
        [0; 3],
        &mut ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out).unwrap(),
    )
    .unwrap();
    (out, g.width, g.height, f.map_y)
}

#[test]
fn restored_views_match_ground_truth() {
    // Bounds sit ~2 dB under what was measured (docs/sim-accuracy.md): the gap to a perfect score
    // is the camera's lower resolution (the image circle is 362 px across; the views resample it)
    // and, for the cylinder's near objects, parallax. A geometric error of even a pixel drops
    // these by 5–10 dB.
    for (scene, view, min_psnr, min_ssim) in [
        ("paper-fig8-box", "panorama", 25.5, 0.88),
        ("highway-blindspot", "panorama", 26.0, 0.87),
        ("highway-blindspot", "blindspot-right", 25.0, 0.83),
        ("parking-curb", "reverse", 29.5, 0.85),
    ] {
        let s = load(scene);
        let (acc, _) = s.chain_accuracy(view, 3.0, Interp::Bilinear).unwrap();
        assert!(acc.psnr_db >= min_psnr, "{scene}/{view}: PSNR {:.2} dB", acc.psnr_db);
        assert!(acc.ssim.unwrap() >= min_ssim, "{scene}/{view}: SSIM {:?}", acc.ssim);
    }
    // The checkerboard floor aliases in the 362-px image circle; its cylinder part (the walls)
    // must still restore well.
    let s = load("paper-fig12-checkerboard");
    let (acc, _) = s.chain_accuracy("panorama", 0.0, Interp::Bilinear).unwrap();
    assert!(acc.psnr_cylinder_db >= 24.0, "{acc:?}");
}

#[test]
fn vertical_lines_are_straight_in_the_mercator_upper_section() {
    // The paper's "vertically rectilinear": the checker walls' vertical edges land on the same
    // panorama column in every row restored from the cylinder.
    let s = load("paper-fig12-checkerboard");
    let (img, _) = s.render(0.0, 0);
    let (pano, w, h, map_y) = restore(&s, "panorama", &img);
    let cy = s.restorer.rig.camera().cy() as f32;
    let luma = |i: usize, j: usize| {
        let p = 3 * (j * w as usize + i);
        0.299 * f64::from(pano[p]) + 0.587 * f64::from(pano[p + 1]) + 0.114 * f64::from(pano[p + 2])
    };
    // Rows restored from the cylinder, on the walls: 3.5°–11.5° of elevation, below every wall's
    // top and above the floor.
    let wu = w as usize;
    let rows: Vec<usize> = (0..h as usize)
        .filter(|&j| {
            let mid = map_y[j * wu + wu / 2];
            mid != -1.0 && mid < cy - 30.0 && mid > cy - 100.0
        })
        .collect();
    assert!(rows.len() > 20, "{} usable rows", rows.len());
    // Edge columns: local maxima of the central difference above 30 DN (bilinear resampling
    // spreads an edge over ~2 output pixels).
    let edges = |j: usize| -> Vec<usize> {
        let g = |i: usize| (luma(i + 1, j) - luma(i - 1, j)).abs();
        (wu / 4..3 * wu / 4)
            .filter(|&i| (i - 2..=i + 2).all(|k| map_y[j * wu + k] != -1.0))
            .filter(|&i| g(i) > 30.0 && g(i) >= g(i - 1) && g(i) > g(i + 1))
            .collect()
    };
    let reference = edges(rows[rows.len() / 2]);
    assert!(reference.len() >= 6, "{} edges in the reference row", reference.len());
    // A row through the corners where four squares meet blurs the edge there, so ~10 % of pairs
    // miss (measured 410 of 456 match); a curved or slanted line would miss in most rows away
    // from the reference. Control: the same columns shifted by 4 px must mostly miss.
    let score = |shift: usize| {
        let (mut checked, mut matched) = (0usize, 0usize);
        for &j in &rows {
            let e = edges(j);
            for &r in &reference {
                let r = r + shift;
                if (r - 3..=r + 3).any(|k| map_y[j * wu + k] == -1.0) {
                    continue; // outside the image circle in this row
                }
                checked += 1;
                matched += usize::from(e.iter().any(|c| c.abs_diff(r) <= 1));
            }
        }
        (matched, checked)
    };
    let (matched, checked) = score(0);
    assert!(checked > 100, "{checked} pairs");
    assert!(
        matched as f64 >= 0.85 * checked as f64,
        "{matched} of {checked} edges on the reference columns (±1 px)"
    );
    let (m4, c4) = score(4);
    assert!((m4 as f64) < 0.5 * c4 as f64, "control: {m4} of {c4} shifted columns matched");
}

#[test]
fn bad_scenes_name_the_field() {
    let base = std::fs::read_to_string(scene_path("highway-blindspot")).unwrap();
    let optics: mirrorview_restore::Config = toml::from_str(
        &std::fs::read_to_string(
            scene_path("highway-blindspot").parent().unwrap().join("../paper-table1.toml"),
        )
        .unwrap(),
    )
    .unwrap();
    for (from, to, want) in [
        ("size_m = [4.5, 1.8, 1.5]", "size_m = [4.5, -1.8, 1.5]", "vehicles[0].size_m"),
        ("fps = 30.0", "fps = 0.0", "time.fps"),
        ("kind = \"asphalt\"", "kind = \"grass\"", "ground.kind"),
        ("count = 2", "count = 0", "ground.lanes.count"),
        ("radius_m = 0.08", "radius_m = 0.0", "poles[0].radius_m"),
        ("seed = 7", "seed = 7\neffects = [{ kind = \"bloom\" }]", "effects[0].kind"),
        ("seed = 7", "seed = 7\neffects = [{ kind = \"noise\", radius_px = 2.0 }]", "effects[0].radius_px"),
        (
            "seed = 7",
            "seed = 7\neffects = [{ kind = \"defocus\", radius_px = 99.0 }]",
            "effects[0].radius_px = 99",
        ),
    ] {
        let text = base.replace(from, to);
        let cfg: SceneConfig = toml::from_str(&text).unwrap();
        let err = cfg.build(optics.clone()).unwrap_err().to_string();
        assert!(err.contains(want), "expected {want:?} in {err:?}");
    }
    let err = toml::from_str::<SceneConfig>(&base.replace("color = [180, 30, 30]", "colour = [180, 30, 30]"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("colour"), "{err}");
}

/// A unit rendered with an assembly error (the `misalignment` and `lens_distortion` effects:
/// the truth) and restored from a config: the nominal one loses what the issue measured, the
/// config that states the unit's pose and distortion ([mirror.pose], [camera] k1) gives back the
/// nominal unit's quality — the restoration is exact for a real unit once it is known.
#[test]
fn a_misaligned_unit_restores_like_a_nominal_one_from_its_own_config() {
    let path = scene_path("highway-blindspot");
    let text = std::fs::read_to_string(&path).unwrap();
    let cfg: SceneConfig = toml::from_str(&text).unwrap();
    let optics_text = std::fs::read_to_string(path.parent().unwrap().join(&cfg.optics)).unwrap();
    let nominal_optics: mirrorview_restore::Config = toml::from_str(&optics_text).unwrap();
    let (rotation, decenter, k1) = ([0.5, 0.3, 0.0], [0.5, 0.2, 0.3], -0.1);
    let truth = vec![
        EffectConfig {
            kind: "misalignment".into(),
            rotation_deg: Some(rotation),
            decenter_mm: Some(decenter),
            ..EffectConfig::default()
        },
        EffectConfig {
            kind: "lens_distortion".into(),
            k1: Some(k1),
            k2: Some(0.0),
            ..EffectConfig::default()
        },
    ];
    let psnr = |effects: Vec<EffectConfig>, optics: mirrorview_restore::Config| {
        let mut c = cfg.clone();
        c.effects = effects;
        let s = c.build(optics).unwrap();
        let (acc, _) = s.chain_accuracy("panorama", 3.0, Interp::Bilinear).unwrap();
        acc.psnr_db
    };
    let nominal = psnr(Vec::new(), nominal_optics.clone());
    let unknown = psnr(truth.clone(), nominal_optics.clone());
    let mut known_optics = nominal_optics;
    known_optics.mirror.pose =
        Some(mirrorview_optics::PoseConfig { rotation_deg: rotation, decenter_mm: decenter });
    known_optics.camera.k1 = k1;
    let known = psnr(truth, known_optics);
    eprintln!("panorama PSNR: nominal unit {nominal:.2} dB, misaligned unit restored as nominal {unknown:.2} dB, from its own config {known:.2} dB");
    assert!(
        unknown < nominal - 3.0,
        "the assembly error should cost several dB: {unknown:.2} vs {nominal:.2}"
    );
    assert!(
        (known - nominal).abs() <= 0.5,
        "restored from its own config: {known:.2} dB vs nominal {nominal:.2} dB"
    );
}

/// The calibration scene's boards are drawn where their truth says: each inner corner of the
/// board, projected by the *forward* model of the unit as rendered (its pose and lens from the
/// scene's effects; Newton's method), lands on a checker corner of the *backward*-traced image:
/// of the four points 1.5 px along the diagonals around it, one diagonal pair is dark and the
/// other bright.
#[test]
fn calibration_boards_render_where_their_truth_says() {
    let path = scene_path("calibration-unit");
    let s = SceneConfig::load(&path).unwrap();
    let truth = s.truth(&[(1, "f1".into()), (7, "f7".into())]);
    assert_eq!((truth.mirror_pose.rotation_deg, truth.camera.k1), ([0.5, 0.3, 0.0], -0.1));
    // The unit as rendered, as a rig: the truth's lens (not the optics file's), the mirror posed.
    let (tc, nominal) = (&truth.camera, s.restorer.rig.camera());
    assert!((tc.focal_px / nominal.focal_px() - 1.0).abs() > 0.02, "the unit's lens is not the config's");
    let cam = mirrorview_optics::Camera::new(
        tc.focal_px,
        tc.cx,
        tc.cy,
        nominal.width(),
        nominal.height(),
        nominal.lens_half_fov().map(f64::to_degrees),
    )
    .unwrap()
    .with_distortion(mirrorview_optics::Distortion::new(tc.k1, tc.k2, tc.p1, tc.p2).unwrap())
    .unwrap();
    let pose =
        mirrorview_optics::MirrorPose::new(truth.mirror_pose.rotation_deg, truth.mirror_pose.decenter_mm)
            .unwrap();
    let unit = mirrorview_optics::Rig::new(*s.restorer.rig.mirror(), cam).with_pose(pose);
    let mut checked = 0;
    for (frame, tf) in [(1u64, &truth.frames[0]), (7, &truth.frames[1])] {
        let img = s.render(frame as f64 / s.fps, frame).0;
        // Bilinear luminance at a sub-pixel position.
        let lum = |u: f64, v: f64| {
            let (x0, y0) = (u.floor(), v.floor());
            let (fx, fy) = (u - x0, v - y0);
            let at = |x: f64, y: f64| {
                let p = &img.rgb[3 * (y as usize * img.width as usize + x as usize)..][..3];
                (f64::from(p[0]) + f64::from(p[1]) + f64::from(p[2])) / 3.0
            };
            (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x0 + 1.0, y0))
                + fy * ((1.0 - fx) * at(x0, y0 + 1.0) + fx * at(x0 + 1.0, y0 + 1.0))
        };
        let b = tf.boards[0];
        let r = b.rotation_deg.map(f64::to_radians);
        let rot = mirrorview_optics::Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
        for j in 1..b.rows - 1 {
            for i in 1..b.cols - 1 {
                let p = mirrorview_optics::Vec3::from(b.position_mm)
                    + rot.apply(mirrorview_optics::Vec3::new(
                        f64::from(i) * b.square_mm,
                        f64::from(j) * b.square_mm,
                        0.0,
                    ));
                let target = mirrorview_optics::Target::Point(p);
                let Some(px) = unit.solve_target(target, &mut Default::default()).pixel() else {
                    continue; // past the rim for this pose
                };
                let (w, h) = (f64::from(img.width), f64::from(img.height));
                if px[0] < 4.0 || px[1] < 4.0 || px[0] > w - 5.0 || px[1] > h - 5.0 {
                    continue;
                }
                // Inside the four squares around the corner (≥ 4 px across in these views,
                // narrowest across the cylinder's columns): one diagonal pair darker than the
                // other by most of the print's contrast (20 vs 235; antialiasing blurs edges).
                let q = [
                    lum(px[0] - 1.5, px[1] - 1.5),
                    lum(px[0] + 1.5, px[1] - 1.5),
                    lum(px[0] + 1.5, px[1] + 1.5),
                    lum(px[0] - 1.5, px[1] + 1.5),
                ];
                let (d1, d2) = ((q[0], q[2]), (q[1], q[3]));
                let separated =
                    |dark: (f64, f64), bright: (f64, f64)| dark.0.max(dark.1) + 60.0 < bright.0.min(bright.1);
                assert!(
                    separated(d1, d2) || separated(d2, d1),
                    "frame {frame}, corner ({i}, {j}) at {px:?}: {q:?}"
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 15, "{checked} corners checked");
}

#[test]
fn bad_targets_name_the_field() {
    let path = scene_path("calibration-nominal");
    let base = std::fs::read_to_string(&path).unwrap();
    let optics: mirrorview_restore::Config =
        toml::from_str(&std::fs::read_to_string(path.parent().unwrap().join("../hd-720p.toml")).unwrap())
            .unwrap();
    for (from, to, want) in [
        ("cols = 7", "cols = 1", "targets[0].cols = 1: must be inner corners in 2..=64"),
        ("square_mm = 30.0", "square_mm = -3.0", "targets[0].square_mm"),
        ("kind = \"checkerboard\"", "kind = \"circles\"", "targets[0].kind"),
    ] {
        let cfg: SceneConfig = toml::from_str(&base.replace(from, to)).unwrap();
        let err = cfg.build(optics.clone()).unwrap_err().to_string();
        assert!(err.contains(want), "expected {want:?} in {err:?}");
    }
}

/// A scene from TOML text, its optics the paper's (deploy/paper-table1.toml).
fn from_text(text: &str) -> Scene {
    let cfg: SceneConfig = toml::from_str(text).unwrap();
    let optics =
        std::fs::read_to_string(scene_path("x").parent().unwrap().join("../paper-table1.toml")).unwrap();
    cfg.build(toml::from_str(&optics).unwrap()).unwrap()
}

const ROAD: &str = r#"
optics = "unused"
[mount]
position_m = [2.0, 1.0, 1.0]
yaw_deg = 180.0
[ground]
kind = "checkerboard"
square_m = 1.0
"#;

/// The ego's motion moves the road, not the vehicles: at 8 m/s, 0.5 s in, the road (ground,
/// a pole, a box, a wall) looks as if placed 4.0 m further back (an even number of 1 m
/// squares, so the checkerboard matches) at time 0 — rendered independently — while a
/// vehicle stays where its own velocity puts it.
#[test]
fn ego_speed_moves_the_road_back_and_leaves_vehicles_relative() {
    let things = |dx: f64| {
        format!(
            "[[poles]]\nbase_m = [{p}, 4.0]\nradius_m = 0.1\nheight_m = 1.5\ncolor = [200, 30, 30]\n\
             [[boxes]]\ncenter_m = [{b}, 3.0, 0.4]\nsize_m = [1.0, 0.6, 0.8]\ncolor = [30, 160, 30]\n\
             [[walls]]\nfrom_m = [{w0}, 6.0]\nto_m = [{w1}, 6.0]\nheight_m = 1.0\ncolor = [90, 90, 200]\n\
             [[vehicles]]\ncenter_m = [-3.0, 3.5, 0.75]\nsize_m = [4.5, 1.8, 1.5]\ncolor = [180, 30, 30]\n\
             velocity_mps = [1.0, 0.0, 0.0]\n",
            p = -5.0 - dx,
            b = -2.0 - dx,
            w0 = -20.0 - dx,
            w1 = 10.0 - dx
        )
    };
    let moving = from_text(&format!("{ROAD}[ego]\nspeed_mps = 8.0\n{}", things(0.0)));
    // The reference: still, the road 4 m back; the vehicle where it is at 0.5 s.
    let still = from_text(&format!(
        "{ROAD}{}",
        things(4.0)
            .replace("[-3.0, 3.5, 0.75]", "[-2.5, 3.5, 0.75]")
            .replace("velocity_mps = [1.0, 0.0, 0.0]", "")
    ));
    let (a, _) = moving.render(0.5, 15);
    let (b, _) = still.render(0.0, 0);
    // Square edges at exactly representable x: p.x + 4.0 and p.x round alike except within an
    // ulp of an edge; allow 0.05 % of the pixels.
    let differ = a.rgb.chunks(3).zip(b.rgb.chunks(3)).filter(|(p, q)| p != q).count();
    assert!(differ * 2000 <= a.rgb.len() / 3, "{differ} pixels differ");
    // And the motion is really there: 1 m of travel (0.125 s) flips every square's colour.
    let (c, _) = moving.render(0.125, 4);
    let moved = a.rgb.chunks(3).zip(c.rgb.chunks(3)).filter(|(p, q)| p != q).count();
    assert!(moved * 10 > a.rgb.len() / 3, "only {moved} pixels moved");
}

/// The ego's travel is the integral of its profile: against a trapezoidal sum on 10⁵ steps
/// (an independent integration), within 1e-6 m; before the first point and after the last the
/// speed holds.
#[test]
fn ego_profile_travel_is_the_integral_of_its_speed() {
    let s =
        from_text(&format!("{ROAD}[ego]\nprofile = [[1.0, 10.0], [3.0, 20.0], [4.0, 0.0], [6.0, 5.0]]\n"));
    for t_end in [0.0, 0.5, 1.0, 2.2, 3.0, 3.7, 5.0, 8.0] {
        let n = 100_000;
        let h = t_end / n as f64;
        let numeric: f64 = (0..n)
            .map(|i| h * (s.ego.speed_mps(i as f64 * h) + s.ego.speed_mps((i + 1) as f64 * h)) / 2.0)
            .sum();
        let exact = s.ego.displacement_m(t_end);
        assert!((exact - numeric).abs() < 1e-6, "t = {t_end}: {exact} vs {numeric}");
    }
    assert_eq!(s.ego.speed_mps(0.2), 10.0);
    assert_eq!(s.ego.speed_mps(2.0), 15.0);
    assert_eq!(s.ego.speed_mps(9.0), 5.0);
    // At speed 0 nothing moves and the travel is 0.
    let still = from_text(ROAD);
    assert_eq!(still.ego.displacement_m(5.0), 0.0);
    assert!(!still.ego.moves());
}

#[test]
fn bad_ego_motion_names_the_field() {
    for (toml, field) in [
        ("[ego]\nspeed_mps = 90.0\n", "ego.speed_mps"),
        ("[ego]\nspeed_mps = 10.0\nprofile = [[0.0, 1.0]]\n", "ego.profile"),
        ("[ego]\nprofile = []\n", "ego.profile"),
        ("[ego]\nprofile = [[1.0, 5.0], [1.0, 6.0]]\n", "ego.profile[1][0]"),
        ("[ego]\nprofile = [[0.0, 5.0], [2.0, -30.0]]\n", "ego.profile[1][1]"),
    ] {
        let cfg: SceneConfig = toml::from_str(&format!("{ROAD}{toml}")).unwrap();
        let optics =
            std::fs::read_to_string(scene_path("x").parent().unwrap().join("../paper-table1.toml")).unwrap();
        let e = cfg.build(toml::from_str(&optics).unwrap()).unwrap_err().to_string();
        assert!(e.contains(field), "{toml}: {e}");
    }
}

/// The truth per frame: the vehicles' boxes and the zones' occupancy (deploy/scenes/monitor's
/// overtaking car: front enters the zone at 2.92 s, rear leaves at 6.25 s).
#[test]
fn truth_states_vehicles_and_zone_occupancy() {
    let s = SceneConfig::load(&scene_path("monitor/overtake-left")).unwrap();
    let v = s.truth_vehicles(3.0);
    assert_eq!(v.len(), 1);
    assert!((v[0].center_m[0] - (-15.0 + 9.0)).abs() < 1e-12);
    assert!((v[0].front_x_m - (-3.75)).abs() < 1e-12);
    assert_eq!(s.truth_zones(2.9).left.state, "closing");
    assert_eq!(s.truth_zones(2.95).left.state, "occupied");
    assert_eq!(s.truth_zones(6.2).left.state, "occupied");
    assert_eq!(s.truth_zones(6.3).left.state, "clear");
    assert_eq!(s.truth_zones(4.0).right.state, "clear");
    let truth = s.truth(&[(90, "f90".into())]);
    assert_eq!(truth.frames[0].ego_speed_mps, 25.0);
    assert!((truth.frames[0].ego_travel_m - 75.0).abs() < 1e-9);
}

/// The contact shadow darkens the ground under a vehicle only, and only when listed.
#[test]
fn contact_shadow_darkens_only_under_vehicles() {
    let plain = SceneConfig::load(&scene_path("monitor/hold-left")).unwrap();
    let shadow = SceneConfig::load_with_effects(
        &scene_path("monitor/hold-left"),
        &[EffectConfig { kind: "contact_shadow".into(), strength: Some(0.6), ..Default::default() }],
    )
    .unwrap();
    let (a, _) = plain.render(1.0, 30);
    let (b, r) = shadow.render(1.0, 30);
    assert!(!r.stages.iter().any(|s| s.name == "contact_shadow" && s.ms.is_some()));
    let (mut darker, mut lighter) = (0, 0);
    for (p, q) in a.rgb.chunks(3).zip(b.rgb.chunks(3)) {
        let (lp, lq) =
            (p.iter().map(|&v| u32::from(v)).sum::<u32>(), q.iter().map(|&v| u32::from(v)).sum::<u32>());
        darker += usize::from(lq < lp);
        lighter += usize::from(lq > lp);
    }
    // The strip of ground the camera sees around the tyres and behind the car (the body hides
    // the rest of the footprint): a few hundred pixels at 640×480; none elsewhere, none lighter.
    assert_eq!(lighter, 0);
    assert!(darker > 100, "{darker} pixels darker");
}
