//! `mirrorview design`: the paper's Section V figures for a config.

use std::path::Path;
use std::process::ExitCode;

use mirrorview_optics::Footprint;

use crate::config::load;

pub fn run(config: Option<&Path>, json: bool) -> anyhow::Result<ExitCode> {
    let rig = load(config)?.rig;
    let d = rig.design_figures();
    if json {
        println!("{}", serde_json::to_string_pretty(&d)?);
        return Ok(ExitCode::SUCCESS);
    }
    let m = rig.mirror();
    let cam = rig.camera();
    println!(
        "mirror  a={} b={} h1={} h2={} w={} mm   c={:.4} mm  y_rim={:.4} mm",
        m.a_mm(),
        m.b_mm(),
        m.h1_mm(),
        m.h2_mm(),
        m.w_mm(),
        d.c_mm,
        d.y_rim_mm
    );
    println!(
        "camera  {}x{} px  focal={} px  principal=({}, {})",
        cam.width(),
        cam.height(),
        cam.focal_px(),
        cam.cx(),
        cam.cy()
    );
    println!();
    println!("{:<28}{:>12}", "figure", "degrees");
    println!("{:<28}{:>12.3}", "lens FOV needed (2α)", d.lens_fov_deg);
    println!("{:<28}{:>12.3}", "lens FOV in use", d.lens_in_use_fov_deg);
    println!("{:<28}{:>12.3}", "horizontal FOV (2β)", d.horizontal_fov_deg);
    println!("{:<28}{:>12.3}", "vertical up", d.vertical_up_deg);
    println!("{:<28}{:>12.3}", "vertical down", d.vertical_down_deg);
    println!("{:<28}{:>12.3}", "vertical FOV", d.vertical_fov_deg);
    println!();
    println!(
        "image circle radius {:.2} px, lens circle {:.2} px ({})",
        d.image_circle_radius_px,
        d.lens_circle_radius_px,
        if d.lens_circle_on_sensor { "fits the sensor" } else { "cut by the sensor edges" }
    );
    if let Some(u) = &d.unit {
        println!();
        println!(
            "this unit: mirror rotated [{:.4}, {:.4}, {:.4}]°, decentred [{:.4}, {:.4}, {:.4}] mm; \
             lens k1 = {}, k2 = {}, p1 = {}, p2 = {}",
            u.rotation_deg[0],
            u.rotation_deg[1],
            u.rotation_deg[2],
            u.decenter_mm[0],
            u.decenter_mm[1],
            u.decenter_mm[2],
            u.k1,
            u.k2,
            u.p1,
            u.p2
        );
        println!("(the figures above are the design's; the footprints below are this unit's)");
    }
    for (name, f) in [("cylinder", &d.cylinder), ("bowl", &d.bowl)] {
        println!("{name:<9} {}", footprint_line(f));
    }
    Ok(ExitCode::SUCCESS)
}

fn footprint_line(f: &Footprint) -> String {
    match f.bounds_px {
        Some([u0, v0, u1, v1]) => format!(
            "{:>8} px ({:5.1} % of sensor)  u {u0}..={u1}  v {v0}..={v1}",
            f.pixels,
            100.0 * f.sensor_fraction
        ),
        None => "no pixels".to_owned(),
    }
}

/// `design --zones PNG`: the monitor's zones over what the unit sees (a top view).
pub fn zones(config: Option<&Path>, png: &Path, json: bool) -> anyhow::Result<ExitCode> {
    use anyhow::Context;
    use mirrorview_monitor::{Monitor, MonitorConfig, Side};
    let (unit, monitor_cfg) = match config {
        None => (load(None)?, MonitorConfig::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            let t: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
            // The tables' own keys, the rest of a serve config skipped.
            let pick = |from: &toml::Table, keys: &[&str]| {
                toml::Value::Table(
                    keys.iter().filter_map(|k| from.get(*k).map(|v| ((*k).to_owned(), v.clone()))).collect(),
                )
            };
            let cfg: mirrorview_restore::Config = pick(&t, &["mirror", "camera", "mount"])
                .try_into()
                .with_context(|| format!("{}: [mirror], [camera], [mount]", p.display()))?;
            // A serve config's [monitor] has service keys too; the monitor's own are these.
            let m = match t.get("monitor").and_then(|m| m.as_table()) {
                Some(m) => pick(m, &["ego", "zones", "frozen_frames"])
                    .try_into()
                    .with_context(|| format!("{}: [monitor]", p.display()))?,
                None => MonitorConfig::default(),
            };
            (cfg.build().with_context(|| format!("config {}", p.display()))?, m)
        }
    };
    let monitor = Monitor::new(&unit, &monitor_cfg)?;
    let z = *monitor.zones();
    // x from the closing zone's rear to 8 m ahead of the eye point, y ±(zone + 2 m).
    let ppm = 20.0;
    let (x_lo, x_hi) = (z.left.closing.x_m[0] - 1.0, z.ego.eye_point_x_m + 8.0);
    let y_hi = z.left.blind.y_m[1] + 2.0;
    let (w, h) = ((2.0 * y_hi * ppm) as u32, ((x_hi - x_lo) * ppm) as u32);
    // Forward up, left to the left (seen from above).
    let px = |x: f64, y: f64| ((y_hi - y) * ppm, (x_hi - x) * ppm);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([28, 28, 30]));
    let fill = |img: &mut image::RgbImage, x0: f64, x1: f64, y0: f64, y1: f64, c: [u8; 3], a: f32| {
        let (u0, v0) = px(x1, y1);
        let (u1, v1) = px(x0, y0);
        for v in v0.max(0.0) as u32..(v1 as u32).min(h) {
            for u in u0.max(0.0) as u32..(u1 as u32).min(w) {
                let p = img.get_pixel_mut(u, v);
                for (v, &ck) in p.0.iter_mut().zip(&c) {
                    *v = (f32::from(*v) * (1.0 - a) + f32::from(ck) * a) as u8;
                }
            }
        }
    };
    let half = z.ego.width_m / 2.0;
    fill(&mut img, z.ego.rear_bumper_x_m, z.ego.rear_bumper_x_m + 4.6, -half, half, [200, 200, 200], 0.8);
    for s in Side::BOTH {
        let sz = z.side(s);
        fill(
            &mut img,
            sz.closing.x_m[0],
            sz.closing.x_m[1],
            sz.closing.y_m[0],
            sz.closing.y_m[1],
            [40, 110, 230],
            0.45,
        );
        fill(
            &mut img,
            sz.blind.x_m[0],
            sz.blind.x_m[1],
            sz.blind.y_m[0],
            sz.blind.y_m[1],
            [240, 170, 20],
            0.55,
        );
    }
    let mut coverage = serde_json::Map::new();
    for s in Side::BOTH {
        if let Some(g) = monitor.grid(s) {
            for j in 0..g.ny {
                for i in 0..g.nx {
                    if g.valid[j * g.nx + i] && (i + j) % 2 == 0 {
                        let (u, v) = px(g.x_m(i), g.y_m(j));
                        if (0.0..f64::from(w)).contains(&u) && (0.0..f64::from(h)).contains(&v) {
                            img.put_pixel(u as u32, v as u32, image::Rgb([60, 220, 90]));
                        }
                    }
                }
            }
        }
        coverage.insert(
            s.name().into(),
            serde_json::json!({
                "blind_zone_seen": monitor.coverage(s),
                "watched": monitor.grid(s).is_some(),
                "closing_zone_seen": monitor.grid(s).map_or(0.0, |g| g.closing_coverage()),
            }),
        );
    }
    let m = unit.mount.position_m;
    fill(&mut img, m.x - 0.15, m.x + 0.15, m.y - 0.15, m.y + 0.15, [230, 40, 40], 1.0);
    img.save(png).with_context(|| format!("writing {}", png.display()))?;
    let out = serde_json::json!({ "zones": z, "coverage": coverage, "png": png.display().to_string() });
    if json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for s in Side::BOTH {
            let c = &coverage[s.name()];
            println!(
                "{:<5}  blind-spot zone x {:.1}..{:.1} m, y {:.1}..{:.1} m: {:.0} % seen{}; closing zone {:.0} % seen",
                s.name(),
                z.side(s).blind.x_m[0],
                z.side(s).blind.x_m[1],
                z.side(s).blind.y_m[0],
                z.side(s).blind.y_m[1],
                100.0 * c["blind_zone_seen"].as_f64().unwrap_or(0.0),
                if c["watched"].as_bool().unwrap_or(false) { " (watched)" } else { " (not watched: below 90 %)" },
                100.0 * c["closing_zone_seen"].as_f64().unwrap_or(0.0),
            );
        }
        println!("wrote {}", png.display());
    }
    Ok(ExitCode::SUCCESS)
}
