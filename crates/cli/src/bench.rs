//! `mirrorview bench remap`: time one view's remap on this device (no cargo needed), as JSON.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use mirrorview_restore::{remap, yuyv_from_rgb, ImageMut, ImageRef, Interp, PixelFormat};
use serde_json::json;

use crate::config::load;
use crate::image_io::read_rgb;
use crate::restore_cmd::{check_size, BuiltMap, MapKind};

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Time remapping one view: median and minimum per frame over `--iters` runs.
    Remap(RemapArgs),
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SourceFormat {
    Rgb,
    Yuyv,
    Gray,
}

#[derive(Args, Debug)]
pub struct RemapArgs {
    /// Config file.
    #[arg(long)]
    config: PathBuf,
    /// The view's name.
    #[arg(long)]
    view: String,
    /// Camera image (PNG/JPEG) of the config's camera size.
    #[arg(long)]
    input: PathBuf,
    /// nearest, bilinear or bicubic.
    #[arg(long, default_value = "bilinear")]
    interp: Interp,
    /// Map storage: f32, fixed or subN.
    #[arg(long, default_value = "fixed")]
    map: MapKind,
    /// Source format the image is converted to before timing (yuyv: the fused path).
    #[arg(long, value_enum, default_value = "rgb")]
    format: SourceFormat,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Timed iterations (after 3 warm-up runs).
    #[arg(long, default_value_t = 50)]
    iters: usize,
    /// Print JSON (the default output is the same JSON; the flag is accepted for scripts).
    #[arg(long)]
    json: bool,
}

pub fn run(cmd: &BenchCmd) -> anyhow::Result<ExitCode> {
    let BenchCmd::Remap(a) = cmd;
    let r = load(Some(&a.config))?;
    let builder = r.builder(&a.view)?;
    let img = read_rgb(&a.input)?;
    check_size(&r, img.width, img.height, &a.input)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let threads = pool.current_num_threads();
    let t = Instant::now();
    let map = pool.install(|| BuiltMap::build(&builder, a.map));
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    let (src_data, fmt) = match a.format {
        SourceFormat::Rgb => (img.data.clone(), PixelFormat::Rgb8),
        SourceFormat::Yuyv => (yuyv_from_rgb(&img.data, img.width as usize), PixelFormat::Yuyv),
        SourceFormat::Gray => (img.data.chunks_exact(3).map(|p| p[1]).collect(), PixelFormat::Gray8),
    };
    let src = ImageRef::packed(img.width, img.height, fmt, &src_data)?;
    let g = builder.geometry();
    let out_fmt = if fmt == PixelFormat::Gray8 { PixelFormat::Gray8 } else { PixelFormat::Rgb8 };
    let mut out = vec![0u8; out_fmt.bytes_per_pixel() * (g.width * g.height) as usize];
    let iters = a.iters.max(1);
    let mut times = Vec::with_capacity(iters);
    pool.install(|| -> anyhow::Result<()> {
        for k in 0..iters + 3 {
            let mut dst = ImageMut::packed(g.width, g.height, out_fmt, &mut out)?;
            let t = Instant::now();
            remap(&src, map.as_ref(), a.interp, [0, 0, 0], &mut dst)?;
            if k >= 3 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(())
    })?;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let pixels = f64::from(g.width) * f64::from(g.height);
    let v = json!({
        "view": a.view,
        "width": g.width,
        "height": g.height,
        "interp": format!("{:?}", a.interp).to_lowercase(),
        "map": format!("{:?}", a.map).to_lowercase(),
        "format": format!("{:?}", a.format).to_lowercase(),
        "threads": threads,
        "iters": iters,
        "ms_median": median,
        "ms_min": times[0],
        "mpix_per_s": pixels / median / 1e3,
        "map_build_ms": build_ms,
        "map_bytes": map.bytes(),
        "avx2": mirrorview_restore::avx2_available(),
    });
    println!("{v}");
    Ok(ExitCode::SUCCESS)
}
