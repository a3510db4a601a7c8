//! `mirrorview monitor`: the blind-spot monitor offline, frame by frame — on a simulated scene
//! (with the scene's truth beside each frame), or on any frame source through a serve config's
//! unit (`--config`, `--source`): one JSON object with every frame's per-side state and tracked
//! objects, or a line per state change.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use mirrorview_monitor::{Format, FrameRef, Monitor, Report, Vehicle};
use mirrorview_sim::SceneConfig;

#[derive(Args, Debug)]
pub struct MonitorArgs {
    /// Scene file (deploy/scenes/*.toml): rendered frame by frame at its fps.
    #[arg(long, required_unless_present = "config", conflicts_with_all = ["config", "source"])]
    scene: Option<PathBuf>,
    /// A serve config (`mirrorview serve --config`): its unit's optics and mount, its `[monitor]`
    /// (zones, ego; defaults without it) and its source, frames read as they come (the times are
    /// the frames' capture instants).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// With `--config`: read this source instead of the unit's (`v4l2:/dev/video0`,
    /// `dir:FRAMES@30`, `still:IMG@10`, `sim:SCENE[@prerender]`; paths from the current folder).
    #[arg(long, value_name = "SPEC", requires = "config")]
    source: Option<String>,
    /// With `--config`: the unit (by name; default the first).
    #[arg(long, requires = "config")]
    unit: Option<String>,
    /// With `--config`: a constant ego speed (m/s), as a mapped CAN speed signal would give it;
    /// without it the monitor estimates the speed from the ground.
    #[arg(long, value_name = "M_PER_S", requires = "config")]
    speed_mps: Option<f64>,
    /// Print one JSON object `{"frames": [{"t", "left", "right", "truth"}], …}` instead of a line
    /// per state change.
    #[arg(long)]
    json: bool,
    /// Frames to run (default: the scene's duration × fps; with `--config`, 300).
    #[arg(long)]
    frames: Option<u64>,
    /// Where the ego speed comes from: the scene's own (as a mapped CAN speed signal would say),
    /// or none (the monitor estimates it from the ground).
    #[arg(long, value_enum, default_value_t = SpeedArg::Scene, conflicts_with = "config")]
    speed: SpeedArg,
    /// Hold a turn signal on for the whole run.
    #[arg(long, value_enum)]
    turn: Option<TurnArg>,
    /// Add an effect to the scene's own: `KIND` or `KIND:key=value,key=value` (e.g. `noise`,
    /// `defocus:radius_px=2`, `exposure:gain=0.1`); repeatable.
    #[arg(long = "add-effect", value_name = "EFFECT", conflicts_with = "config")]
    add_effect: Vec<String>,
    /// Write each frame's detector pictures into DIR (side_NNNNN.png: the road grid as sampled,
    /// its residual against the ego-motion-compensated earlier frame ×4, the closed mask; x to
    /// the right from the closing zone's rear to ahead of the blind-spot zone, one pixel per
    /// 0.1 m cell, scaled ×2).
    #[arg(long, value_name = "DIR")]
    dump: Option<PathBuf>,
}

fn dump(dir: &std::path::Path, k: u64, monitor: &Monitor) -> anyhow::Result<()> {
    for side in mirrorview_monitor::Side::BOTH {
        let Some(det) = monitor.detector(side) else { continue };
        let Some((g, r, m)) = det.last() else { continue };
        let grid = det.grid();
        let (nx, ny) = (grid.nx, grid.ny);
        let scale = 2usize;
        let (w, h) = (nx * scale, (3 * ny + 2) * scale);
        let mut img = image::RgbImage::new(w as u32, h as u32);
        for y in 0..h {
            for x in 0..w {
                let (i, band) = (x / scale, y / scale);
                let (panel, row) = (band / (ny + 1), band % (ny + 1));
                if row == ny {
                    continue;
                }
                // Rows from the far side down to the ego, as seen from above with x to the right.
                let j = if side == mirrorview_monitor::Side::Left { ny - 1 - row } else { row };
                let c = j * nx + i;
                let px = match panel {
                    0 if grid.valid[c] => [g[c].clamp(0.0, 255.0) as u8; 3],
                    1 if r.get(c).is_some_and(|v| v.is_finite()) => {
                        [(r[c] * 4.0).clamp(0.0, 255.0) as u8, 0, 0]
                    }
                    2 if m.get(c).copied().unwrap_or(false) => [255, 255, 0],
                    0 => [0, 0, 60],
                    _ => [0, 0, 0],
                };
                img.put_pixel(x as u32, y as u32, image::Rgb(px));
            }
        }
        let path = dir.join(format!("{}_{k:05}.png", side.name()));
        img.save(&path).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// `KIND[:key=value,…]` → an effect entry (values as TOML: numbers, arrays).
fn parse_effect(s: &str) -> anyhow::Result<mirrorview_sim::EffectConfig> {
    let (kind, params) = s.split_once(':').unwrap_or((s, ""));
    let mut table = toml::Table::new();
    table.insert("kind".into(), toml::Value::String(kind.to_owned()));
    for kv in params.split(',').filter(|p| !p.is_empty()) {
        let Some((k, v)) = kv.split_once('=') else {
            bail!("--add-effect {s:?}: {kv:?} is not key=value");
        };
        let value: toml::Table = toml::from_str(&format!("v = {v}"))
            .with_context(|| format!("--add-effect {s:?}: value of {k}"))?;
        table.insert(k.to_owned(), value["v"].clone());
    }
    toml::Value::Table(table).try_into().with_context(|| format!("--add-effect {s:?}"))
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum SpeedArg {
    Scene,
    None,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum TurnArg {
    Left,
    Right,
}

#[derive(serde::Serialize)]
struct Frame<'a> {
    #[serde(flatten)]
    report: &'a Report,
    truth: &'a TruthStates,
}

#[derive(serde::Serialize)]
struct TruthStates {
    left: &'static str,
    right: &'static str,
    /// Every vehicle's box at the frame's time (the scene's truth).
    vehicles: Vec<mirrorview_sim::TruthVehicle>,
}

/// Each side's coverage of its blind-spot zone, for the JSON.
fn coverage_json(monitor: &Monitor) -> serde_json::Value {
    use mirrorview_monitor::Side;
    serde_json::json!({"left": monitor.coverage(Side::Left), "right": monitor.coverage(Side::Right)})
}

/// One line per state change (`--json` off).
fn print_change(t: f64, report: &Report, truth: Option<(&str, &str)>) {
    println!(
        "t={t:.3} s  left {}{}  right {}{}{}",
        report.left.state.name(),
        report.left.reason.map(|r| format!(" ({})", r.name())).unwrap_or_default(),
        report.right.state.name(),
        report.right.reason.map(|r| format!(" ({})", r.name())).unwrap_or_default(),
        truth.map(|(l, r)| format!("  (truth: left {l}, right {r})")).unwrap_or_default(),
    );
}

pub fn run(a: &MonitorArgs) -> anyhow::Result<()> {
    let scene_path = match (&a.scene, &a.config) {
        (Some(s), _) => s,
        (None, Some(c)) => return run_source(a, c),
        (None, None) => bail!("give --scene FILE, or --config FILE [--source SPEC]"),
    };
    let extra = a.add_effect.iter().map(|e| parse_effect(e)).collect::<anyhow::Result<Vec<_>>>()?;
    let scene = SceneConfig::load_with_effects(scene_path, &extra)?;
    let unit = scene.unit_as_rendered()?;
    let text =
        std::fs::read_to_string(scene_path).with_context(|| format!("reading {}", scene_path.display()))?;
    // The scene's [monitor] (zones, ego outline), or the defaults.
    let cfg: toml::Table = toml::from_str(&text)?;
    let config: mirrorview_monitor::MonitorConfig = match cfg.get("monitor") {
        Some(v) => v.clone().try_into().context("scene: [monitor]")?,
        None => Default::default(),
    };
    let mut monitor = Monitor::new(&unit, &config)?;
    let n = a.frames.unwrap_or_else(|| scene.frame_count());
    if n == 0 || n > 100_000 {
        bail!("--frames {n}: must be in [1, 100000]");
    }
    tracing::info!(
        frames = n,
        left_coverage = monitor.coverage(mirrorview_monitor::Side::Left),
        right_coverage = monitor.coverage(mirrorview_monitor::Side::Right),
        "monitoring {}",
        scene_path.display()
    );
    let mut frames = Vec::with_capacity(n as usize);
    let mut last_states = None;
    for k in 0..n {
        let t = k as f64 / scene.fps;
        let (img, _) = scene.render(t, k);
        let frame = FrameRef::new(Format::Rgb8, img.width, img.height, &img.rgb)?;
        let vehicle = Vehicle {
            speed_mps: (a.speed == SpeedArg::Scene).then(|| scene.ego.speed_mps(t)),
            turn_left: a.turn == Some(TurnArg::Left),
            turn_right: a.turn == Some(TurnArg::Right),
        };
        let report = monitor.process(t, &frame, &vehicle)?;
        if let Some(dir) = &a.dump {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            dump(dir, k, &monitor)?;
        }
        let truth = scene.truth_zones(t);
        let states = (report.left.state, report.right.state);
        if !a.json && last_states != Some(states) {
            print_change(t, &report, Some((truth.left.state, truth.right.state)));
            last_states = Some(states);
        }
        if k % 30 == 0 {
            tracing::debug!(frame = k, of = n, "monitor");
        }
        frames.push((
            report,
            TruthStates {
                left: truth.left.state,
                right: truth.right.state,
                vehicles: scene.truth_vehicles(t),
            },
        ));
    }
    if a.json {
        let frames: Vec<Frame<'_>> = frames.iter().map(|(r, t)| Frame { report: r, truth: t }).collect();
        let out = serde_json::json!({
            "scene": scene_path.display().to_string(),
            "fps": scene.fps,
            "zones": monitor.zones(),
            "coverage": coverage_json(&monitor),
            "frames": frames,
        });
        println!("{}", serde_json::to_string(&out)?);
    }
    Ok(())
}

/// `--config FILE [--source SPEC]`: the unit's monitor on frames as a source delivers them.
fn run_source(a: &MonitorArgs, config: &std::path::Path) -> anyhow::Result<()> {
    let cfg = mirrorview_service::ServiceConfig::load(config)?;
    let plan = cfg.build()?;
    let names: Vec<&str> = plan.units.iter().map(|u| u.name.as_str()).collect();
    let unit = match &a.unit {
        Some(n) => plan
            .units
            .iter()
            .find(|u| &u.name == n)
            .with_context(|| format!("--unit {n:?}: the config's units are {}", names.join(", ")))?,
        None => plan.units.first().context("the config has no unit")?,
    };
    let spec = match &a.source {
        Some(s) => mirrorview_capture::SourceSpec::parse(s)?,
        None => unit.source.clone(),
    };
    if let Some(v) = a.speed_mps {
        if !(v.is_finite() && v.abs() <= 100.0) {
            bail!("--speed-mps {v}: must be a number in [-100, 100] m/s");
        }
    }
    let n = a.frames.unwrap_or(300);
    if n == 0 || n > 1_000_000 {
        bail!("--frames {n}: must be in [1, 1000000]");
    }
    let mc = plan.monitor.as_ref().map(|m| m.monitor_config()).unwrap_or_default();
    let mut monitor = Monitor::new(&unit.restorer, &mc)?;
    let cam = unit.restorer.rig.camera();
    let mut source = mirrorview_capture::open(&spec, Some((cam.width(), cam.height())))?;
    if source.size() != (cam.width(), cam.height()) {
        bail!(
            "{}: frames are {}x{}, the unit's camera is {}x{}",
            source.describe(),
            source.size().0,
            source.size().1,
            cam.width(),
            cam.height()
        );
    }
    tracing::info!(
        frames = n,
        unit = unit.name,
        left_coverage = monitor.coverage(mirrorview_monitor::Side::Left),
        right_coverage = monitor.coverage(mirrorview_monitor::Side::Right),
        "monitoring {}",
        source.describe()
    );
    let vehicle = Vehicle {
        speed_mps: a.speed_mps,
        turn_left: a.turn == Some(TurnArg::Left),
        turn_right: a.turn == Some(TurnArg::Right),
    };
    #[derive(serde::Serialize)]
    struct SourceFrame {
        #[serde(flatten)]
        report: Report,
        sequence: u64,
    }
    let mut frames = Vec::new();
    let (mut first, mut last_states) = (None, None);
    for k in 0..n {
        let frame = match source.next_frame() {
            Ok(f) => f,
            Err(e) if frames.is_empty() => return Err(e).context("the first frame"),
            Err(e) => {
                tracing::warn!("frame {k}: {e}; stopping after {} frames", frames.len());
                break;
            }
        };
        let t0 = *first.get_or_insert(frame.captured);
        let t = frame.captured.saturating_duration_since(t0).as_secs_f64();
        let fr = FrameRef::from_image(&frame.image()?)?;
        let report = monitor.process(t, &fr, &vehicle)?;
        if !a.json && last_states != Some((report.left.state, report.right.state)) {
            print_change(t, &report, None);
            last_states = Some((report.left.state, report.right.state));
        }
        if k % 30 == 0 {
            tracing::debug!(frame = k, of = n, "monitor");
        }
        frames.push(SourceFrame { report, sequence: frame.sequence });
    }
    if a.json {
        let out = serde_json::json!({
            "source": source.describe(),
            "unit": unit.name,
            "fps": source.fps(),
            "zones": monitor.zones(),
            "coverage": coverage_json(&monitor),
            "frames": frames,
        });
        println!("{}", serde_json::to_string(&out)?);
    }
    Ok(())
}
