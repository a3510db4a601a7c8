//! `mirrorview monitor`: the blind-spot monitor offline, frame by frame, on a simulated scene —
//! one JSON object with every frame's per-side state and tracked objects, and the scene's truth
//! beside it.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::{Args, ValueEnum};
use mirrorview_monitor::{Format, FrameRef, Monitor, Report, Vehicle};
use mirrorview_sim::SceneConfig;

#[derive(Args, Debug)]
pub struct MonitorArgs {
    /// Scene file (deploy/scenes/*.toml): rendered frame by frame at its fps.
    #[arg(long)]
    scene: PathBuf,
    /// Print one JSON object `{"frames": [{"t", "left", "right", "truth"}], …}` instead of a line
    /// per state change.
    #[arg(long)]
    json: bool,
    /// Frames to run (default: the scene's duration × fps).
    #[arg(long)]
    frames: Option<u64>,
    /// Where the ego speed comes from: the scene's own (as a mapped CAN speed signal would say),
    /// or none (the monitor estimates it from the ground).
    #[arg(long, value_enum, default_value_t = SpeedArg::Scene)]
    speed: SpeedArg,
    /// Hold a turn signal on for the whole run.
    #[arg(long, value_enum)]
    turn: Option<TurnArg>,
    /// Add an effect to the scene's own: `KIND` or `KIND:key=value,key=value` (e.g. `noise`,
    /// `defocus:radius_px=2`, `exposure:gain=0.1`); repeatable.
    #[arg(long = "add-effect", value_name = "EFFECT")]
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

pub fn run(a: &MonitorArgs) -> anyhow::Result<()> {
    let extra = a.add_effect.iter().map(|e| parse_effect(e)).collect::<anyhow::Result<Vec<_>>>()?;
    let scene = SceneConfig::load_with_effects(&a.scene, &extra)?;
    let unit = scene.unit_as_rendered()?;
    let text = std::fs::read_to_string(&a.scene).with_context(|| format!("reading {}", a.scene.display()))?;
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
        a.scene.display()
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
            println!(
                "t={t:.3} s  left {}{}  right {}{}  (truth: left {}, right {})",
                report.left.state.name(),
                report.left.reason.map(|r| format!(" ({})", r.name())).unwrap_or_default(),
                report.right.state.name(),
                report.right.reason.map(|r| format!(" ({})", r.name())).unwrap_or_default(),
                truth.left.state,
                truth.right.state,
            );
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
            "scene": a.scene.display().to_string(),
            "fps": scene.fps,
            "zones": monitor.zones(),
            "coverage": {
                "left": monitor.coverage(mirrorview_monitor::Side::Left),
                "right": monitor.coverage(mirrorview_monitor::Side::Right),
            },
            "frames": frames,
        });
        println!("{}", serde_json::to_string(&out)?);
    }
    Ok(())
}
