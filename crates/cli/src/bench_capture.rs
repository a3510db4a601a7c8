//! `mirrorview bench capture`: from recorded camera buffers to a restored view, per frame, on the
//! path the V4L2 source takes — YUYV straight from the buffer into the fused YUYV → RGB remap, or
//! an MJPEG frame decoded by libjpeg-turbo and remapped. scripts/bench-capture runs OpenCV's
//! cvtColor + remap (and imdecode + remap) on the same buffers in the same run.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_capture::decode_mjpeg;
use mirrorview_capture::Frame;
use mirrorview_restore::{remap, ImageMut, Interp, MapRef, PixelFormat};
use serde_json::json;

#[derive(Args, Debug)]
pub struct CaptureBenchArgs {
    /// Optics and views; the camera size must be the recording's.
    #[arg(long, default_value = "deploy/hd-720p.toml")]
    config: PathBuf,
    /// The view restored.
    #[arg(long, default_value = "panorama")]
    view: String,
    /// Raw YUYV frames, back to back (`mirrorview capture --raw`), of the camera's size.
    #[arg(long)]
    yuyv: Option<PathBuf>,
    /// A directory of MJPEG frames (*.jpg, name order), of the camera's size.
    #[arg(long)]
    mjpeg: Option<PathBuf>,
    /// Worker threads for the remap (1: the CPU time of one frame).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Timed frames (cycling through the recording, after 5 warm-up frames).
    #[arg(long, default_value_t = 200)]
    iters: usize,
}

fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

pub fn run(a: &CaptureBenchArgs) -> anyhow::Result<ExitCode> {
    let r = crate::config::load(Some(&a.config))?;
    let view = r.view(&a.view)?;
    let (w, h) = (r.rig.camera().width(), r.rig.camera().height());
    let map = r.builder(&view.name)?.fixed_map();
    let g = map.geometry;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads).build().context("worker threads")?;
    let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
    let iters = a.iters.max(1);
    let (kind, frames): (&str, Vec<Vec<u8>>) = match (&a.yuyv, &a.mjpeg) {
        (Some(p), None) => {
            let bytes = std::fs::read(p).with_context(|| format!("reading {}", p.display()))?;
            let n = 2 * (w * h) as usize;
            if bytes.is_empty() || bytes.len() % n != 0 {
                bail!(
                    "{}: {} bytes is not a whole number of {w}x{h} YUYV frames ({n} bytes each)",
                    p.display(),
                    bytes.len()
                );
            }
            ("yuyv", bytes.chunks_exact(n).map(<[u8]>::to_vec).collect())
        }
        (None, Some(d)) => {
            let mut paths: Vec<PathBuf> = std::fs::read_dir(d)
                .with_context(|| format!("reading {}", d.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
                .collect();
            paths.sort();
            if paths.is_empty() {
                bail!("{}: no .jpg frames", d.display());
            }
            ("mjpeg", paths.iter().map(std::fs::read).collect::<Result<_, _>>()?)
        }
        _ => bail!("give one of --yuyv FILE or --mjpeg DIR"),
    };
    let mut decoder = None;
    let mut rgb = Vec::new();
    let mut times = Vec::with_capacity(iters);
    let mut cpu0 = 0.0;
    pool.install(|| -> anyhow::Result<()> {
        for k in 0..iters + 5 {
            if k == 5 {
                cpu0 = cpu_s();
            }
            let buf = &frames[k % frames.len()];
            let t = Instant::now();
            // What the V4L2 source lends for this buffer, then what the pipeline does with it.
            let frame = if kind == "yuyv" {
                frame_of(w, h, 2 * w as usize, PixelFormat::Yuyv, buf)
            } else {
                decode_mjpeg(&mut decoder, buf, w, h, &mut rgb).map_err(anyhow::Error::msg)?;
                frame_of(w, h, 3 * w as usize, PixelFormat::Rgb8, &rgb)
            };
            let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out)?;
            remap(&frame.image()?, MapRef::Fixed(&map), Interp::Bilinear, [0, 0, 0], &mut dst)?;
            if k >= 5 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(())
    })?;
    let cpu_ms = (cpu_s() - cpu0) * 1e3 / iters as f64;
    times.sort_by(f64::total_cmp);
    println!(
        "{}",
        json!({
            "input": kind,
            "camera": format!("{w}x{h}"),
            "view": view.name,
            "out": format!("{}x{}", g.width, g.height),
            "threads": pool.current_num_threads(),
            "frames_recorded": frames.len(),
            "iters": iters,
            "ms_median": times[times.len() / 2],
            "ms_p90": times[times.len() * 9 / 10],
            "ms_min": times[0],
            "cpu_ms_per_frame": cpu_ms,
        })
    );
    Ok(ExitCode::SUCCESS)
}

fn frame_of(w: u32, h: u32, stride: usize, format: PixelFormat, data: &[u8]) -> Frame<'_> {
    Frame {
        sequence: 0,
        captured: Instant::now(),
        capture_unix_ns: 0,
        width: w,
        height: h,
        stride,
        format,
        data,
        frozen: false,
    }
}
