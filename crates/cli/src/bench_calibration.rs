//! `mirrorview bench calibration`: how well `calibrate` measures a simulated unit, against the
//! number of board poses and the sensor noise, and how long it takes; JSON lines.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use mirrorview_calib::{calibrate_images, Checkerboard, Gray, Image, Param, Unit, DEFAULT_FIXED};
use mirrorview_restore::Interp;
use mirrorview_sim::{EffectConfig, SceneConfig};

#[derive(Args, Debug)]
pub struct CalibrationBenchArgs {
    /// A calibration scene (its unit is the truth; a 7×4 board of 30 mm squares).
    #[arg(long, default_value = "deploy/scenes/calibration-unit-24.toml")]
    scene: PathBuf,
    /// Numbers of views to calibrate from (spread over the scene's poses), comma-separated.
    #[arg(long, default_value = "3,5,10,20")]
    views: String,
    /// Sensor read noise (the `noise` effect's `read`, DN; shot noise 0.5 with it), comma-separated;
    /// 0 renders without the effect.
    #[arg(long, default_value = "0,2")]
    noise: String,
    /// The scene whose panorama measures each calibration: rendered as the unit, restored through
    /// what was measured (same camera as the calibration scene).
    #[arg(long, default_value = "deploy/scenes/highway-blindspot-720p.toml")]
    highway: PathBuf,
    /// With and without the mirror's outline in the adjustment: `both`, `on` or `off`.
    #[arg(long, default_value = "both")]
    outline: String,
}

fn list<T: std::str::FromStr>(s: &str, what: &str) -> anyhow::Result<Vec<T>> {
    s.split(',')
        .map(|v| v.trim().parse::<T>().map_err(|_| anyhow::anyhow!("--{what}: {v:?} is not a number")))
        .collect()
}

pub fn run(a: &CalibrationBenchArgs) -> anyhow::Result<ExitCode> {
    let views: Vec<usize> = list(&a.views, "views")?;
    let noise: Vec<f64> = list(&a.noise, "noise")?;
    let text = std::fs::read_to_string(&a.scene).with_context(|| format!("reading {}", a.scene.display()))?;
    let base: SceneConfig =
        toml::from_str(&text).with_context(|| format!("parsing {}", a.scene.display()))?;
    let dir = a.scene.parent().unwrap_or(std::path::Path::new("."));
    let optics_path = dir.join(&base.optics);
    let optics: mirrorview_restore::Config = toml::from_str(&std::fs::read_to_string(&optics_path)?)
        .with_context(|| format!("parsing {}", optics_path.display()))?;
    let board = Checkerboard::parse("checkerboard:7x4:30")?;
    // The highway on the same camera: nominal, the unit uncalibrated, then each calibration.
    let hw_text =
        std::fs::read_to_string(&a.highway).with_context(|| format!("reading {}", a.highway.display()))?;
    let hw: SceneConfig = toml::from_str(&hw_text)?;
    let unit_effects: Vec<EffectConfig> = base
        .effects
        .iter()
        .filter(|e| matches!(e.kind.as_str(), "misalignment" | "lens_distortion" | "intrinsics"))
        .cloned()
        .collect();
    let panorama =
        |effects: &[EffectConfig], restore: Option<&mirrorview_restore::Config>| -> anyhow::Result<f64> {
            let mut c = hw.clone();
            c.effects = effects.to_vec();
            let s = c.build(optics.clone())?;
            Ok(match restore {
                None => s.chain_accuracy("panorama", 3.0, Interp::Bilinear)?.0.psnr_db,
                Some(r) => s.chain_accuracy_from(&r.build()?, "panorama", 3.0, Interp::Bilinear)?.0.psnr_db,
            })
        };
    let nominal_db = panorama(&[], None)?;
    let uncalibrated_db = panorama(&unit_effects, None)?;
    println!(
        "{}",
        serde_json::json!({"panorama_nominal_unit_db": nominal_db, "panorama_uncalibrated_db": uncalibrated_db})
    );
    for &read in &noise {
        let mut cfg = base.clone();
        if read > 0.0 {
            cfg.effects.push(EffectConfig {
                kind: "noise".into(),
                read: Some(read),
                shot: Some(0.5),
                ..EffectConfig::default()
            });
        }
        let scene = cfg.build(optics.clone())?;
        let n = scene.frame_count() as usize;
        eprintln!("rendering {n} frames (noise {read} DN) ...");
        let frames: Vec<Image> = (0..n as u64)
            .map(|k| {
                let (img, _) = scene.render(k as f64 / scene.fps, k);
                Image {
                    name: format!("frame {k}"),
                    gray: Gray::from_rgb(img.width as usize, img.height as usize, &img.rgb),
                }
            })
            .collect();
        let names: Vec<(u64, String)> = (0..n as u64).map(|k| (k, format!("frame {k}"))).collect();
        let truth = scene.truth(&names);
        let t = Unit {
            focal_px: truth.camera.focal_px,
            cx: truth.camera.cx,
            cy: truth.camera.cy,
            k1: truth.camera.k1,
            k2: truth.camera.k2,
            p1: truth.camera.p1,
            p2: truth.camera.p2,
            rotation_deg: truth.mirror_pose.rotation_deg,
            decenter_mm: truth.mirror_pose.decenter_mm,
            aspect: truth.camera.fy_px / truth.camera.focal_px,
        }
        .to_vec();
        let modes: &[bool] = match a.outline.as_str() {
            "both" => &[true, false],
            "on" => &[true],
            "off" => &[false],
            other => anyhow::bail!("--outline {other:?}: both, on or off"),
        };
        for (&v, &outline) in views.iter().flat_map(|v| modes.iter().map(move |m| (v, m))) {
            if v == 0 || v > n {
                anyhow::bail!("--views {v}: the scene has {n} poses");
            }
            // Spread over the poses (the scene lists them band by band, cylinder and bowl).
            let pick: Vec<Image> = (0..v)
                .map(|i| {
                    let f = &frames[i * n / v];
                    Image { name: f.name.clone(), gray: f.gray.clone() }
                })
                .collect();
            let fixed = DEFAULT_FIXED;
            let t0 = std::time::Instant::now();
            let out = calibrate_images(&scene.restorer.rig, &board, &pick, fixed, outline, None, &|_| {});
            let secs = t0.elapsed().as_secs_f64();
            let row = match out {
                Ok(o) => {
                    let c = &o.calibration;
                    let (got, sd) = (c.unit.to_vec(), c.stddev.to_vec());
                    let mut err = serde_json::Map::new();
                    let mut sds = serde_json::Map::new();
                    let mut truth = serde_json::Map::new();
                    let mut within = true;
                    for p in Param::free(&fixed) {
                        truth.insert(p.name().into(), t[p].into());
                        err.insert(p.name().into(), (got[p] - t[p]).into());
                        sds.insert(p.name().into(), sd[p].into());
                        within &= (got[p] - t[p]).abs() <= 3.0 * sd[p];
                    }
                    let mut r = optics.clone();
                    c.unit.set_in(&mut r.mirror, &mut r.camera);
                    let db = panorama(&unit_effects, Some(&r))?;
                    serde_json::json!({"views": v, "outline": outline, "outline_rms_px": c.outline_rms_px, "noise_read_dn": read, "images_used": c.images.len(),
                        "rms_px": c.rms_px, "time_s": secs, "rounds": o.rounds, "converged": c.converged, "truth": truth, "error": err, "stddev": sds,
                        "truth_within_3_sd": within, "stop_test": c.stop_test, "panorama_db": db, "panorama_loss_db": nominal_db - db})
                }
                Err(e) => {
                    serde_json::json!({"views": v, "outline": outline, "noise_read_dn": read, "time_s": secs, "failed": e.to_string()})
                }
            };
            println!("{row}");
        }
    }
    Ok(ExitCode::SUCCESS)
}
