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
