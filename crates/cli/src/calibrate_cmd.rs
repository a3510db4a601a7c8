//! `mirrorview calibrate`: measure a unit from images of a checkerboard seen through its mirror
//! (`--target`), or from the mirror's outline in one image of any scene (`--boundary`), and write
//! the config with what was measured.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use mirrorview_calib::{
    calibrate_boundary, calibrate_images, parse_fixed, Calibration, Checkerboard, Gray, Image, Param,
    SelfCalibration, Unit, NPARAMS,
};
use mirrorview_optics::{CameraConfig, MirrorConfig, OpticsConfig, Rig};

use crate::image_io::read_rgb;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// The unit's config (its `[mirror]` and `[camera]`, with any `[mirror.pose]` and distortion:
    /// the initial guess). Other tables are kept as they are in --out.
    #[arg(long)]
    config: PathBuf,
    /// The board: `checkerboard:COLSxROWS:SQUARE_MM`, inner corners (COLS + ROWS odd), e.g.
    /// `checkerboard:7x4:30`.
    #[arg(long, required_unless_present = "boundary", requires = "images")]
    target: Option<String>,
    /// Self-calibration from this one image of any scene: what the mirror's outline determines
    /// (the principal point, the image circle's radius as the focal length for the config's
    /// distortion, and the pose parameters it pins; the others held and reported as such). With
    /// --target, its estimate is the target calibration's initial guess when the config has no
    /// `[mirror.pose]`.
    #[arg(long, value_name = "IMAGE")]
    boundary: Option<PathBuf>,
    /// Images of the board (PNG/JPEG), as the camera saw them; 3 or more poses covering the
    /// cylinder and the bowl.
    images: Vec<PathBuf>,
    /// Write the input config with the measured `[camera]` and `[mirror.pose]` here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print one JSON object (the report) on stdout instead of the text report.
    #[arg(long)]
    json: bool,
    /// Hold these parameters at the config's values, comma-separated: focal_px, cx, cy, k1, k2,
    /// p1, p2, rx, ry, rz, dx, dy, dz, aspect, or the groups rotation, decenter, distortion,
    /// tangential, intrinsics (focal_px, cx, cy, aspect). Every parameter but the pixel aspect
    /// is estimated unless named here.
    #[arg(long, default_value = "")]
    fix: String,
    /// Estimate these even where --fix names them or they are held by default
    /// (`--fix distortion --free k1`; `--free aspect` measures fy_px / focal_px for a sensor
    /// whose pixels are not square, written as `fy_px`).
    #[arg(long, default_value = "")]
    free: String,
    /// Leave out the lens's image circle (where the mirror's image ends at the lens, measured in
    /// every image), which the adjustment otherwise adds from its second round: it pins the
    /// principal point, which the corners alone barely separate from the mirror's yaw and
    /// decentre (from the nominal config, 3–5 noisy views: within 0.13 px with it, up to 3.3 px
    /// off without; docs/calibration.md). A lens that shows no image circle leaves the mirror's
    /// rim as the outline, used the same way. For images where the mirror's edge is not seen
    /// cleanly.
    #[arg(long, conflicts_with = "outline")]
    no_outline: bool,
    /// The image circle in the adjustment: the default (kept for scripts written when it was
    /// not).
    #[arg(long, hide = true)]
    outline: bool,
    /// The lens's field stop is not taken to be its image circle: `CENTRE_PX,RADIUS_PX` is the
    /// prior, 1σ in pixels, on the stop's centre offset from the principal point (each axis)
    /// and on its radius's difference from focal·tan of the lens's half-angle; both are then
    /// estimated with the unit (reported as the outline's `stop`). Without it the image circle
    /// is the model's own, centred on the principal point: a stop off the centre then biases it
    /// (docs/calibration.md, "The field stop").
    #[arg(long, value_name = "CENTRE_PX,RADIUS_PX", value_parser = parse_stop_prior, conflicts_with = "no_outline")]
    stop_prior: Option<mirrorview_calib::StopPrior>,
    /// Report and write `--out` even when the adjustment did not converge or a σ is not finite
    /// (the file's header then says so); without it that is an error (exit 2, nothing written).
    #[arg(long)]
    allow_unconverged: bool,
}

/// `--stop-prior CENTRE_PX,RADIUS_PX`: two positive numbers of pixels.
fn parse_stop_prior(s: &str) -> Result<mirrorview_calib::StopPrior, String> {
    let v: Vec<&str> = s.split(',').map(str::trim).collect();
    let [c, r] = v.as_slice() else {
        return Err(format!("{s:?}: two numbers CENTRE_PX,RADIUS_PX (e.g. 3,4)"));
    };
    let num = |name: &str, t: &str| match t.parse::<f64>() {
        Ok(x) if x > 0.0 && x <= 1000.0 => Ok(x),
        _ => Err(format!("{name} {t:?}: a number of pixels in (0, 1000]")),
    };
    Ok(mirrorview_calib::StopPrior { centre_sd_px: num("CENTRE_PX", c)?, radius_sd_px: num("RADIUS_PX", r)? })
}

/// The config's optics as the calibration's initial guess, from a config of any command (only
/// `[mirror]` and `[camera]` are read).
fn load_optics(path: &Path) -> anyhow::Result<(String, Rig)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
    let rig = optics_of(&text).with_context(|| format!("config {}", path.display()))?;
    Ok((text, rig))
}

/// The unit a config's text describes: its top-level `[mirror]` and `[camera]` (the rest of the
/// file, whatever command it is for, is not read).
fn optics_of(text: &str) -> anyhow::Result<Rig> {
    let table: toml::Table = toml::from_str(text).context("parsing")?;
    let part = |name: &str| {
        table.get(name).cloned().with_context(|| {
            if table.contains_key("units") {
                format!("has [[units]]: calibrate one unit at a time, from a config with its own top-level [{name}]")
            } else {
                format!("no [{name}] table")
            }
        })
    };
    let mirror: MirrorConfig = part("mirror")?.try_into().context("[mirror]")?;
    let camera: CameraConfig = part("camera")?.try_into().context("[camera]")?;
    Ok(OpticsConfig { mirror, camera }.build()?)
}

pub fn run(a: &CalibrateArgs) -> anyhow::Result<ExitCode> {
    let (text, mut guess) = load_optics(&a.config)?;
    anyhow::ensure!(
        a.target.is_some() || a.images.is_empty(),
        "images of a board need --target checkerboard:COLSxROWS:SQUARE_MM (--boundary takes its one image itself)"
    );
    if let Some(path) = &a.boundary {
        let img = read_rgb(path)?;
        let (w, h) = (guess.camera().width(), guess.camera().height());
        anyhow::ensure!(
            (img.width, img.height) == (w, h),
            "{}: {}x{} image, the config's camera is {w}x{h}",
            path.display(),
            img.width,
            img.height
        );
        let gray = Gray::from_rgb(img.width as usize, img.height as usize, &img.data);
        let t0 = std::time::Instant::now();
        let sc =
            calibrate_boundary(&guess, &gray, &|line| eprintln!("{line}")).context("self-calibration")?;
        eprintln!("measured from the outline in {:.1} s", t0.elapsed().as_secs_f64());
        let Some(_) = &a.target else {
            let name = path.display().to_string();
            if a.json {
                println!("{}", serde_json::to_string(&boundary_json(&sc, &name))?);
            } else {
                print_boundary_report(&sc, &name);
            }
            let unusable = unusable(a, sc.check(), "self-calibration")?;
            if a.out.is_some() {
                let mut header = format!(
                    "# calibrated by mirrorview calibrate --boundary on {}: the mirror's outline in 1 image, RMS {:.4} px; held: {}\n",
                    utc_date(),
                    sc.rms_px,
                    held_names(&sc.fixed).join(", ")
                );
                if let Some(why) = unusable {
                    header += &format!(
                        "# calibrated by mirrorview calibrate --boundary, NOT USABLE AS IS (--allow-unconverged): {why}\n"
                    );
                }
                write_calibrated(a, &text, &sc.unit, header)?;
            }
            return Ok(ExitCode::SUCCESS);
        };
        if guess.pose().is_identity() {
            eprintln!("the outline's estimate is the initial guess (the config has no [mirror.pose])");
            guess = sc.unit.rig(&guess)?;
        } else {
            eprintln!("the config's [mirror.pose] is the initial guess; the outline's estimate is not used");
        }
    }
    let board = Checkerboard::parse(a.target.as_deref().unwrap_or_default())?;
    // Only the pixel aspect is held by default (square pixels, the config's fy_px if it has
    // one): a real lens has some tangential distortion, and holding p1/p2 at 0 against a unit
    // with p1 = 3e-4 put the principal point 11 σ off in a 6-view run.
    let mut fixed = mirrorview_calib::DEFAULT_FIXED;
    parse_fixed(&a.fix, &mut fixed)?;
    let mut freed = [false; NPARAMS];
    parse_fixed(&a.free, &mut freed)?;
    for (f, free) in fixed.iter_mut().zip(freed) {
        *f &= !free;
    }
    let (cam_w, cam_h) = (guess.camera().width(), guess.camera().height());
    let mut images = Vec::new();
    let mut unreadable = Vec::new();
    for path in &a.images {
        let name = path.display().to_string();
        match read_rgb(path) {
            Ok(img) if (img.width, img.height) == (cam_w, cam_h) => {
                images.push(Image {
                    name,
                    gray: Gray::from_rgb(img.width as usize, img.height as usize, &img.data),
                });
            }
            Ok(img) => {
                let why =
                    format!("{}x{} image, the config's camera is {cam_w}x{cam_h}", img.width, img.height);
                eprintln!("{name}: skipped: {why}");
                unreadable.push((name, why));
            }
            Err(e) => {
                eprintln!("{name}: skipped: {e:#}");
                unreadable.push((name, format!("{e:#}")));
            }
        }
    }
    let t0 = std::time::Instant::now();
    let out = calibrate_images(&guess, &board, &images, fixed, !a.no_outline, a.stop_prior, &|line| {
        eprintln!("{line}")
    })
    .context("calibration")?;
    eprintln!(
        "calibrated in {:.1} s, {} round(s) of detection and adjustment (corners moved ≤ {:.4} px in the last)",
        t0.elapsed().as_secs_f64(),
        out.rounds,
        out.last_corner_move_px
    );
    let cal = &out.calibration;
    let failed: Vec<(String, String)> =
        unreadable.into_iter().chain(out.skipped.iter().map(|(n, e)| (n.clone(), e.to_string()))).collect();
    let obs_len = cal.images.len();
    if a.json {
        println!("{}", serde_json::to_string(&report_json(cal, &failed))?);
    } else {
        print_report(cal, &failed);
    }
    let unusable = unusable(a, cal.check(), "calibration")?;
    if a.out.is_some() {
        let mut header = format!(
            "# calibrated by mirrorview calibrate on {}: {obs_len} images, RMS {:.4} px (mirrorview calibrate --json for the details)\n",
            utc_date(),
            cal.rms_px
        );
        if let Some(why) = unusable {
            header += &format!(
                "# calibrated by mirrorview calibrate, NOT USABLE AS IS (--allow-unconverged): {why}\n"
            );
        }
        write_calibrated(a, &text, &cal.unit, header)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// A result's `check`: not converged or undetermined is a named error (exit 2, nothing
/// written), unless `--allow-unconverged`, which warns and returns why (for `--out`'s header).
fn unusable(
    a: &CalibrateArgs,
    check: mirrorview_calib::Result<()>,
    what: &str,
) -> anyhow::Result<Option<String>> {
    match check {
        Ok(()) => Ok(None),
        Err(e) if a.allow_unconverged => {
            eprintln!("warning: {e} (--allow-unconverged: going on)");
            Ok(Some(e.to_string()))
        }
        Err(e) => Err(e).context(format!("{what} (--allow-unconverged to keep the estimate anyway)")),
    }
}

/// Writes `--out`: the config `text` with `unit` and `header`, checked to load first.
fn write_calibrated(a: &CalibrateArgs, text: &str, unit: &Unit, header: String) -> anyhow::Result<()> {
    let Some(out) = &a.out else { return Ok(()) };
    let written = header + &calibrated_toml(text, unit)?;
    // Checked before it is written: the result must load as the unit it describes.
    optics_of(&written).context("the calibrated config does not load (a bug)")?;
    std::fs::write(out, written).with_context(|| format!("writing {}", out.display()))?;
    eprintln!("calibrated config -> {}", out.display());
    // A bare file name's parent is "": the current directory.
    let dir_of = |p: &Path| {
        let d = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        d.canonicalize().ok()
    };
    if dir_of(&a.config) != dir_of(out) {
        eprintln!(
            "note: relative paths in the config (a DBC, scenes, certificates) are kept as written; they now resolve from {}",
            dir_of(out).map_or_else(|| ".".into(), |p| p.display().to_string())
        );
    }
    Ok(())
}

fn held_names(fixed: &[bool; NPARAMS]) -> Vec<&'static str> {
    Param::ALL.into_iter().filter(|&p| fixed[p]).map(Param::name).collect()
}

fn boundary_json(c: &SelfCalibration, path: &str) -> serde_json::Value {
    let problem = c.check().err().map(|e| e.to_string());
    serde_json::json!({
        "rms_px": c.rms_px,
        "images": [{"path": path, "corners": 0, "rms_px": c.rms_px}],
        "outline": {"rays": c.rays, "circle_rays": c.circle_rays, "rms_px": c.rms_px},
        "params": unit_json(&c.unit),
        "stddev": unit_json(&c.stddev),
        "fixed": held_names(&c.fixed),
        "iterations": c.iterations,
        "converged": c.converged,
        "usable": problem.is_none(),
        "problem": problem,
    })
}

fn print_boundary_report(c: &SelfCalibration, path: &str) {
    println!(
        "the mirror's outline in {path}: {} rays ({} on the lens's image circle), RMS {:.4} px",
        c.rays, c.circle_rays, c.rms_px
    );
    print_params(&c.unit, &c.stddev, &c.fixed, "1 σ of the outline's fit, with the n − k correction");
    println!(
        "\nheld (not determined by the outline, or never by it: the distortion): {}",
        held_names(&c.fixed).join(", ")
    );
}

fn print_params(u: &Unit, s: &Unit, fixed: &[bool; NPARAMS], what: &str) {
    let (u, s) = (u.to_vec(), s.to_vec());
    println!("\n{:<10} {:>14} {:>12}   ({what})", "parameter", "value", "stddev");
    for p in Param::ALL {
        let (name, unit) = (p.name(), p.unit());
        if fixed[p] {
            println!("{name:<10} {:>14.6} {:>12}   {unit}", u[p], "held");
        } else {
            println!("{name:<10} {:>14.6} {:>12.6}   {unit}", u[p], s[p]);
        }
    }
}

fn unit_json(u: &Unit) -> serde_json::Value {
    serde_json::json!({
        "focal_px": u.focal_px, "cx": u.cx, "cy": u.cy, "k1": u.k1, "k2": u.k2, "p1": u.p1, "p2": u.p2,
        "rotation_deg": u.rotation_deg, "decenter_mm": u.decenter_mm, "aspect": u.aspect,
    })
}

fn report_json(c: &Calibration, failed: &[(String, String)]) -> serde_json::Value {
    let problem = c.check().err().map(|e| e.to_string());
    let fixed = held_names(&c.fixed);
    serde_json::json!({
        "rms_px": c.rms_px,
        "outline": {"rays": c.outline_rays, "rms_px": c.outline_rms_px, "edge": c.outline_edge, "refused": c.outline_refused, "stop": c.stop, "stop_test": c.stop_test},
        "groups": c.groups,
        "images": c.images,
        "skipped": failed.iter().map(|(p, e)| serde_json::json!({"path": p, "error": e})).collect::<Vec<_>>(),
        "params": unit_json(&c.unit),
        "stddev": unit_json(&c.stddev),
        "fixed": fixed,
        "correlated": c.correlated.iter().map(|(a, b, r)| serde_json::json!({"a": a, "b": b, "correlation": r})).collect::<Vec<_>>(),
        "iterations": c.iterations,
        "converged": c.converged,
        "usable": problem.is_none(),
        "problem": problem,
        "residuals": c.n_residuals,
        "free_params": c.n_params,
        "boards": c.boards.iter().map(|b| serde_json::json!({
            "position_mm": [b.t_mm.x, b.t_mm.y, b.t_mm.z], "rotation_deg": b.rotation_deg()})).collect::<Vec<_>>(),
    })
}

fn print_report(c: &Calibration, failed: &[(String, String)]) {
    let corners: usize = c.images.iter().map(|i| i.corners).sum();
    println!("RMS reprojection error: {:.4} px over {corners} corners", c.rms_px);
    match c.outline_rms_px {
        Some(r) => println!(
            "the mirror's outline: {} rays on the {}, RMS {r:.4} px",
            c.outline_rays,
            if c.outline_edge == Some("rim") { "mirror's rim" } else { "lens's image circle" }
        ),
        None => match &c.outline_refused {
            Some(why) => println!("the mirror's outline: not used — {why}"),
            None => println!("the mirror's outline: not used"),
        },
    }
    if let Some(t) = &c.stop_test {
        match (t.statistic, t.found) {
            (Some(x), true) => println!(
                "the field stop test: χ² {x:.1} > {:.2} (3 degrees of freedom): the circle is not the lens's about the principal point; the stop is estimated",
                t.threshold
            ),
            (Some(x), false) => println!(
                "the field stop test: χ² {x:.2} ≤ {:.2} (3 degrees of freedom): the circle is the lens's, centred on the principal point",
                t.threshold
            ),
            (None, true) => println!(
                "the field stop test: the circle as the lens's does not fit at all; as a field stop it does, and the stop is estimated"
            ),
            (None, false) => println!(
                "the field stop test: not made (the fit with the stop freed did not converge); the circle is taken as the lens's"
            ),
        }
    }
    if let Some(s) = &c.stop {
        println!(
            "the field stop: centre {:+.3} ± {:.3}, {:+.3} ± {:.3} px from the principal point, radius {:+.3} ± {:.3} px from the lens circle's (prior σ {} / {} px)",
            s.offset_px[0], s.offset_sd_px[0], s.offset_px[1], s.offset_sd_px[1], s.radius_px, s.radius_sd_px,
            s.prior_sd_px[0], s.prior_sd_px[1]
        );
    }
    println!("{:<48} {:>7} {:>9}", "image", "corners", "RMS (px)");
    for i in &c.images {
        println!("{:<48} {:>7} {:>9.4}", i.path, i.corners, i.rms_px);
    }
    for (p, e) in failed {
        println!("{p:<48}    skipped: {e}");
    }
    println!(
        "\n{:<10} {:>9} {:>10} {:>14} {:>11}",
        "residuals", "count", "RMS (px)", "noise σ (px)", "redundancy"
    );
    for g in &c.groups {
        println!(
            "{:<10} {:>9} {:>10.4} {:>14.4} {:>11.1}",
            g.name, g.residuals, g.rms_px, g.sigma_px, g.redundancy
        );
    }
    print_params(
        &c.unit,
        &c.stddev,
        &c.fixed,
        &format!(
            "1 σ, each kind of residual weighted by its own estimated noise: n = {}, k = {}",
            c.n_residuals, c.n_params
        ),
    );
    if !c.converged {
        println!("\nwarning: the adjustment stopped without converging (no step lowered the error): the estimate may be poor; add views, or --fix one of each correlated pair");
    }
    if c.correlated.is_empty() {
        println!("\nno two free parameters correlated above 0.95");
    } else {
        println!("\npoorly determined (correlation above 0.95; more board poses, nearer boards, or --fix one of each pair):");
        for (a, b, r) in &c.correlated {
            println!("  {a} ~ {b}: {r:+.4}");
        }
    }
}

/// The input config with `[camera]`'s intrinsics and distortion and `[mirror.pose]` set to `u`,
/// everything else (comments included) as it was (a previous calibration's header dropped).
fn calibrated_toml(text: &str, u: &Unit) -> anyhow::Result<String> {
    use toml_edit::{value, Array, DocumentMut, Item, Table};
    // A previous calibration's header is replaced, not stacked.
    let body: String = text
        .lines()
        .skip_while(|l| l.starts_with("# calibrated by mirrorview"))
        .map(|l| format!("{l}\n"))
        .collect();
    let mut doc: DocumentMut = body.parse().context("parsing the config for editing")?;
    let cam = doc["camera"].as_table_mut().context("[camera] is not a table")?;
    cam["focal_px"] = value(u.focal_px);
    cam["cx"] = value(u.cx);
    cam["cy"] = value(u.cy);
    if u.aspect == 1.0 {
        cam.remove("fy_px");
    } else {
        cam["fy_px"] = value(u.fy_px());
    }
    for (key, v) in [("k1", u.k1), ("k2", u.k2), ("p1", u.p1), ("p2", u.p2)] {
        if v == 0.0 {
            cam.remove(key);
        } else {
            cam[key] = value(v);
        }
    }
    let mirror = doc["mirror"].as_table_mut().context("[mirror] is not a table")?;
    if !mirror.contains_key("pose") {
        mirror.insert("pose", Item::Table(Table::new()));
    }
    let pose = mirror["pose"].as_table_mut().context("[mirror.pose] is not a table")?;
    pose["rotation_deg"] = value(u.rotation_deg.iter().copied().collect::<Array>());
    pose["decenter_mm"] = value(u.decenter_mm.iter().copied().collect::<Array>());
    Ok(doc.to_string())
}

/// Today's date (UTC), `YYYY-MM-DD` (Howard Hinnant's civil-from-days).
fn utc_date() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

#[cfg(test)]
mod tests {
    /// The written config carries `fy_px` only for non-square pixels, drops a stale one, keeps
    /// the rest, and loads as the unit written.
    #[test]
    fn the_written_config_has_fy_px_only_for_non_square_pixels() {
        let text = include_str!("../../../deploy/paper-table1.toml");
        let mut u = mirrorview_calib::Unit::of_rig(&mirrorview_optics::Rig::paper_table1());
        u.aspect = 1.001;
        let tall = super::calibrated_toml(text, &u).unwrap();
        let cfg: mirrorview_restore::Config = toml::from_str(&tall).unwrap();
        assert_eq!(cfg.camera.fy_px, Some(u.fy_px()));
        assert_eq!(cfg.camera.build().unwrap().aspect(), u.fy_px() / u.focal_px);
        u.aspect = 1.0;
        let square = super::calibrated_toml(&tall, &u).unwrap();
        assert!(!square.contains("fy_px"), "{square}");
        assert_eq!(toml::from_str::<mirrorview_restore::Config>(&square).unwrap().camera.fy_px, None);
    }

    #[test]
    fn the_date_is_plausible() {
        let d = super::utc_date();
        assert_eq!(d.len(), 10);
        assert!(d.as_str() >= "2024-01-01", "{d}");
    }
}
