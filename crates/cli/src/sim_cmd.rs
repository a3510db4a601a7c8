//! `mirrorview sim`: render a scene (one frame, a sequence, or a view's ground truth).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_sim::SceneConfig;

use crate::image_io::write;

#[derive(Args, Debug)]
pub struct SimArgs {
    /// Scene file (deploy/scenes/*.toml).
    #[arg(long)]
    scene: PathBuf,
    /// Output image (.png/.jpg) for one frame.
    #[arg(long, required_unless_present_any = ["out_dir", "compare"])]
    output: Option<PathBuf>,
    /// Time of the (first) frame, seconds from the scene's start.
    #[arg(long, default_value_t = 0.0)]
    time: f64,
    /// Render N frames at the scene's fps into --out-dir (frame_00000.png, ...).
    #[arg(long, requires = "out_dir")]
    frames: Option<u64>,
    /// Output directory for --frames.
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// Print the stages that ran and their times as JSON (stderr for sequences).
    #[arg(long)]
    report: bool,
    /// Render the view --view directly from the mirror's focus F (the restoration's ideal).
    #[arg(long, requires = "view")]
    ground_truth: bool,
    /// View name for --ground-truth / --compare (from the scene's optics config).
    #[arg(long)]
    view: Option<String>,
    /// Restore --view from the rendered frame and compare it with the ground truth: prints PSNR
    /// and SSIM (JSON); with --output, writes restored | ground truth side by side.
    #[arg(long, requires = "view", conflicts_with = "ground_truth")]
    compare: bool,
    /// With --compare: restore through this config (e.g. what `mirrorview calibrate` wrote)
    /// instead of the scene's own optics, which still render the unit.
    #[arg(long, requires = "compare")]
    restore_config: Option<PathBuf>,
}

pub fn run(a: &SimArgs) -> anyhow::Result<ExitCode> {
    if !a.time.is_finite() || a.time < 0.0 {
        bail!("--time {}: must be finite and ≥ 0 seconds", a.time);
    }
    let scene = SceneConfig::load(&a.scene)?;
    if a.compare {
        let view = a.view.as_deref().unwrap_or_default();
        let interp = mirrorview_restore::Interp::Bilinear;
        let (acc, [_, restored, gt]) = match &a.restore_config {
            None => scene.chain_accuracy(view, a.time, interp)?,
            Some(p) => {
                let mut r = crate::config::load(Some(p))?;
                // The scene's mount and views, the measured optics.
                r.mount = scene.restorer.mount;
                r.views = scene.restorer.views.clone();
                scene.chain_accuracy_from(&r, view, a.time, interp)?
            }
        };
        println!("{}", serde_json::to_string(&acc)?);
        if let Some(out) = &a.output {
            let (w, h) = (restored.width as usize, restored.height as usize);
            let mut both = Vec::with_capacity(6 * w * h);
            for j in 0..h {
                both.extend_from_slice(&restored.rgb[3 * w * j..3 * w * (j + 1)]);
                both.extend_from_slice(&gt.rgb[3 * w * j..3 * w * (j + 1)]);
            }
            write(out, 2 * w as u32, h as u32, 3, &both)?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    if a.ground_truth {
        let view = a.view.as_deref().unwrap_or_default();
        let img = scene.render_ground_truth(view, a.time)?;
        let out = a.output.as_ref().context("--ground-truth writes --output")?;
        write(out, img.width, img.height, 3, &img.rgb)?;
        return Ok(ExitCode::SUCCESS);
    }
    match (a.frames, &a.out_dir) {
        (Some(n), Some(dir)) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let mut written = Vec::new();
            for k in 0..n {
                let t = a.time + k as f64 / scene.fps;
                let (img, report) = scene.render(t, k);
                let name = format!("frame_{k:05}.png");
                let path = dir.join(&name);
                write(&path, img.width, img.height, 3, &img.rgb)?;
                eprintln!("frame {k}/{n} t={t:.3}s {:.1} ms -> {}", report.total_ms, path.display());
                if a.report {
                    eprintln!("{}", serde_json::to_string(&report)?);
                }
                // The scene's own frame number at t (the targets' pose index).
                written.push(((t * scene.fps).round().max(0.0) as u64, name));
            }
            // What a calibration should recover: the unit as rendered, each board's pose.
            let truth = dir.join("truth.json");
            std::fs::write(&truth, serde_json::to_string_pretty(&scene.truth(&written))? + "\n")
                .with_context(|| format!("writing {}", truth.display()))?;
            eprintln!("truth -> {}", truth.display());
        }
        _ => {
            let (img, report) = scene.render(a.time, 0);
            let out = a.output.as_ref().context("give --output (or --frames N --out-dir DIR)")?;
            write(out, img.width, img.height, 3, &img.rgb)?;
            if a.report {
                println!("{}", serde_json::to_string_pretty(&report)?);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
