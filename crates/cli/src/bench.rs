//! `mirrorview bench remap`: time one view's remap on this device (no cargo needed), as JSON.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use mirrorview_restore::accuracy::{geometric_error, psnr_rgb, reference_bicubic};
use mirrorview_restore::color::yuyv_from_rgb;
use mirrorview_restore::{
    remap, remap_yuv420, ImageMut, ImageRef, Interp, MapRef, PixelFormat, Yuv420Layout,
};
use serde_json::json;

use crate::restore_cmd::{BuiltMap, MapKind, ViewInput};

#[derive(Subcommand, Debug)]
pub enum BenchCmd {
    /// Time remapping one view: median and minimum per frame over `--iters` runs.
    Remap(RemapArgs),
    /// The whole pipeline over loopback: a 1280×720 camera (pre-rendered simulation, looped) at
    /// 30 fps, 1280×720 views, N real gRPC clients — latency p50/p99, fps held, CPU per frame,
    /// RSS — and our JPEG encode time. JSON lines.
    Pipeline(PipelineArgs),
    /// Recorded camera buffers (YUYV, or MJPEG frames) to a restored view, per frame, on the
    /// V4L2 source's path; JSON. scripts/bench-capture compares OpenCV on the same buffers.
    Capture(crate::bench_capture::CaptureBenchArgs),
    /// The CAN path: decode + policy per frame, and in a running service the read → decision
    /// latency and how many frames the shown view lags a deciding CAN frame; JSON.
    Can(crate::bench_can::CanBenchArgs),
    /// Soak: N clients for M minutes against `mirrorview serve` (a child process): frame rate held
    /// and nothing leaked (RSS, threads, file descriptors, streams); JSON lines and a verdict.
    Soak(crate::bench_soak::SoakArgs),
    /// What accuracy costs in time: every kernel × map storage (and the exact model per pixel
    /// with no map) — geometric error vs the exact f64 model, PSNR vs an f64-map bicubic
    /// restoration, time per frame with 1 and 2 threads, map memory and build time. JSON lines.
    Accuracy(AccuracyArgs),
    /// How well `calibrate` measures a simulated unit against the number of board poses and the
    /// sensor noise, with its time and the highway panorama restored from each result. JSON lines.
    #[cfg(feature = "sim")]
    Calibration(crate::bench_calibration::CalibrationBenchArgs),
    /// The blind-spot monitor's cost per frame on one core (grids sampled, detector, tracker,
    /// states of each watched side) on a scene's frames, RGB8 and YUYV, with and without a
    /// speed signal. JSON lines.
    #[cfg(feature = "sim")]
    Monitor(crate::bench_monitor::MonitorBenchArgs),
    /// H.264 (OpenH264) against JPEG on the same restored view of a scene's frames: bitrate,
    /// encode time per frame on one core, PSNR of the decoded Y plane. JSON lines.
    #[cfg(all(feature = "sim", feature = "h264"))]
    Video(crate::bench_video::VideoBenchArgs),
}

#[derive(Args, Debug)]
pub struct PipelineArgs {
    /// Optics and views (1280×720 camera).
    #[arg(long, default_value = "deploy/hd-720p.toml")]
    pub config: std::path::PathBuf,
    /// The scene, pre-rendered once and looped.
    #[arg(long, default_value = "deploy/scenes/highway-blindspot-720p.toml")]
    pub scene: std::path::PathBuf,
    /// Client counts to run, comma-separated.
    #[arg(long, default_value = "1,4,16")]
    pub clients: String,
    /// Seconds measured per client count.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Write the first camera frame (RGB PNG and raw YUYV) and its restored panorama here, for
    /// the OpenCV comparison (scripts/bench-pipeline).
    #[arg(long)]
    pub dump: Option<std::path::PathBuf>,
    /// Every client watches this one view (default: clients spread over all views, so each
    /// frame restores and encodes up to four views).
    #[arg(long)]
    pub same_view: Option<String>,
    /// Cameras in the one service (1 or 2): with 2, a second unit with the same optics and
    /// scene and its own copy of every view (`b-…`); clients spread over both units' views, and
    /// each row reports both cameras' capture rates and the share of the machine's cores used.
    #[arg(long, default_value_t = 1)]
    pub cameras: usize,
    /// With 2 cameras: the second camera's frames this many ms after the first's (in [0, 33.3):
    /// the simulated cameras share one frame grid; 0, the default, delivers both together, the
    /// worst case for latency). Each row reports it.
    #[arg(long, default_value_t = 0.0)]
    pub camera_phase_ms: f64,
    /// The service's `[service] restore_threads` (1..=256; 0 = its default: one per core;
    /// unpinned with one camera, one more): each row reports the count used.
    #[arg(long, default_value_t = 0)]
    pub restore_threads: u32,
    /// The service's `[service] pin_restore_threads` (true or false; absent: its default, true):
    /// each restore thread bound to one CPU. Each row reports the choice.
    #[arg(long)]
    pub pin_restore_threads: Option<bool>,
    /// The service's `[service] map_step` (0, the default: fixed-point maps; 2..=64: subsampled
    /// maps with a node every N output pixels): each row reports it.
    #[arg(long, default_value_t = 0)]
    pub map_step: u32,
}

#[derive(Args, Debug)]
pub struct AccuracyArgs {
    /// Config, view, and the photometric test image.
    #[command(flatten)]
    src: ViewInput,
    /// Timed iterations per case (after 2 warm-up runs).
    #[arg(long, default_value_t = 15)]
    iters: usize,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SourceFormat {
    Rgb,
    Yuyv,
    Gray,
}

/// What `bench remap` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OutputKind {
    /// The view as packed RGB8 (GRAY8 from a gray source).
    Rgb,
    /// libjpeg's YUV 4:2:0 planes of the view (the service's JPEG planes route; RGB8 and YUYV
    /// sources).
    Yuv420,
}

#[derive(Args, Debug)]
pub struct RemapArgs {
    /// Config, view and camera image.
    #[command(flatten)]
    src: ViewInput,
    /// nearest, bilinear or bicubic.
    #[arg(long, default_value = "bilinear")]
    interp: Interp,
    /// Map storage: f32, fixed or subN.
    #[arg(long, default_value = "fixed")]
    map: MapKind,
    /// Source format the image is converted to before timing (yuyv: the fused path).
    #[arg(long, value_enum, default_value = "rgb")]
    format: SourceFormat,
    /// Output: the RGB8 view, or libjpeg's YUV 4:2:0 planes of it (what the JPEG planes route
    /// restores into).
    #[arg(long, value_enum, default_value = "rgb")]
    into: OutputKind,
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
    match cmd {
        BenchCmd::Remap(a) => run_remap(a),
        BenchCmd::Accuracy(a) => run_accuracy(a),
        BenchCmd::Pipeline(a) => crate::bench_pipeline::run(a),
        BenchCmd::Capture(a) => crate::bench_capture::run(a),
        BenchCmd::Can(a) => crate::bench_can::run(a),
        BenchCmd::Soak(a) => crate::bench_soak::run(a),
        #[cfg(feature = "sim")]
        BenchCmd::Calibration(a) => crate::bench_calibration::run(a),
        #[cfg(feature = "sim")]
        BenchCmd::Monitor(a) => crate::bench_monitor::run(a).map(|()| ExitCode::SUCCESS),
        #[cfg(all(feature = "sim", feature = "h264"))]
        BenchCmd::Video(a) => crate::bench_video::run(a).map(|()| ExitCode::SUCCESS),
    }
}

fn median_ms(iters: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<f64> {
    let mut times = Vec::with_capacity(iters);
    for k in 0..iters + 2 {
        let t = Instant::now();
        f()?;
        if k >= 2 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

fn run_accuracy(a: &AccuracyArgs) -> anyhow::Result<ExitCode> {
    let (r, img) = a.src.load()?;
    let builder = r.builder(&a.src.view)?;
    let src = ImageRef::packed(img.width, img.height, PixelFormat::Rgb8, &img.data)?;
    let g = builder.geometry();
    let fill = [0u8, 0, 0];
    let (reference, valid) = reference_bicubic(&builder, &src, fill);
    let pools: Vec<rayon::ThreadPool> = [1, 2]
        .iter()
        .map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build())
        .collect::<Result<_, _>>()
        .context("starting the worker threads")?;
    let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
    // None = the exact model per pixel every frame (no stored map).
    let kinds = [
        None,
        Some(MapKind::F32),
        Some(MapKind::Fixed),
        Some(MapKind::Sub(4)),
        Some(MapKind::Sub(8)),
        Some(MapKind::Sub(16)),
    ];
    for kind in kinds {
        let t = Instant::now();
        let built = kind.map(|k| pools[1].install(|| BuiltMap::build(&builder, k)));
        let build_ms = t.elapsed().as_secs_f64() * 1e3;
        let exact_map;
        let geo = match &built {
            Some(m) => geometric_error(&builder, m.as_ref()),
            None => {
                exact_map = builder.float_map();
                geometric_error(&builder, MapRef::Float(&exact_map))
            }
        };
        for interp in [Interp::Nearest, Interp::Bilinear, Interp::Bicubic] {
            let mut ms = [0f64; 2];
            for (t, pool) in pools.iter().enumerate() {
                ms[t] = pool.install(|| {
                    median_ms(a.iters, || {
                        let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out)?;
                        match &built {
                            Some(m) => remap(&src, m.as_ref(), interp, fill, &mut dst)?,
                            None => {
                                let m = builder.float_map();
                                remap(&src, MapRef::Float(&m), interp, fill, &mut dst)?;
                            }
                        }
                        Ok(())
                    })
                })?;
            }
            let psnr = psnr_rgb(&out, &reference, &valid);
            let name = match kind {
                None => "exact".to_owned(),
                Some(k) => format!("{k:?}").to_lowercase().replace(['(', ')'], ""),
            };
            let v = json!({
                "width": g.width, "height": g.height, "view": a.src.view,
                "map": name,
                "interp": format!("{interp:?}").to_lowercase(),
                "geo_max_px": geo.max_px, "geo_rms_px": geo.rms_px,
                "validity_mismatch": geo.validity_mismatch, "valid": geo.valid,
                "psnr_db": if psnr.is_finite() { json!(psnr) } else { json!("inf") },
                "ms_1thread": ms[0], "ms_2threads": ms[1],
                "map_bytes": built.as_ref().map_or(0, BuiltMap::bytes),
                "map_build_ms_2threads": if built.is_some() { json!(build_ms) } else { json!(null) },
            });
            println!("{v}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Times `warm + iters` parallel copies (`chunk` bytes per task), each from and to the next pair
/// of `ring` in turn, and returns the last `iters` in ms, sorted.
fn copy_times_ms(ring: &mut [(Vec<u8>, Vec<u8>)], chunk: usize, warm: usize, iters: usize) -> Vec<f64> {
    use rayon::prelude::*;
    let n = ring.len();
    let mut times = Vec::with_capacity(iters);
    for k in 0..warm + iters {
        let (from, to) = &mut ring[k % n];
        let t = Instant::now();
        to.par_chunks_mut(chunk).zip(from.par_chunks(chunk)).for_each(|(d, s)| d.copy_from_slice(s));
        std::hint::black_box(&to);
        if k >= warm {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    times
}

/// The largest CPU cache's size from sysfs (`/sys/devices/system/cpu/cpu0/cache/index*/size`,
/// e.g. `32768K`); 32 MiB where it cannot be read.
fn last_level_cache_bytes() -> usize {
    let parse = |t: &str| {
        let t = t.trim();
        let (num, mul) = match t.as_bytes().last() {
            Some(b'K') => (&t[..t.len() - 1], 1 << 10),
            Some(b'M') => (&t[..t.len() - 1], 1 << 20),
            Some(b'G') => (&t[..t.len() - 1], 1 << 30),
            _ => (t, 1),
        };
        num.parse::<usize>().ok().map(|n| n * mul)
    };
    let sizes = std::fs::read_dir("/sys/devices/system/cpu/cpu0/cache")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| std::fs::read_to_string(e.path().join("size")).ok())
        .filter_map(|t| parse(&t));
    sizes.max().unwrap_or(32 << 20)
}

fn run_remap(a: &RemapArgs) -> anyhow::Result<ExitCode> {
    let (r, img) = a.src.load()?;
    let builder = r.builder(&a.src.view)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()
        .context("starting the worker threads")?;
    let threads = pool.current_num_threads();
    // The first build pays for thread start-up and fresh pages; the figure is the median of 5
    // builds after it (what switching to a not-yet-built view costs a running service).
    let t = Instant::now();
    let map = pool.install(|| BuiltMap::build(&builder, a.map));
    let first_build_ms = t.elapsed().as_secs_f64() * 1e3;
    let build_ms = pool.install(|| {
        median_ms(5, || {
            std::hint::black_box(BuiltMap::build(&builder, a.map));
            Ok(())
        })
    })?;
    let (src_data, fmt) = match a.format {
        SourceFormat::Rgb => (img.data.clone(), PixelFormat::Rgb8),
        SourceFormat::Yuyv => (yuyv_from_rgb(&img.data, img.width as usize), PixelFormat::Yuyv),
        SourceFormat::Gray => (img.data.chunks_exact(3).map(|p| p[1]).collect(), PixelFormat::Gray8),
    };
    let src = ImageRef::packed(img.width, img.height, fmt, &src_data)?;
    let g = builder.geometry();
    let out_fmt = if fmt == PixelFormat::Gray8 { PixelFormat::Gray8 } else { PixelFormat::Rgb8 };
    if a.into == OutputKind::Yuv420 && fmt == PixelFormat::Gray8 {
        anyhow::bail!("--into yuv420 needs an RGB or YUYV source (--format rgb or yuyv), not gray");
    }
    let planes = Yuv420Layout { width: g.width, height: g.height };
    let mut out = match a.into {
        OutputKind::Rgb => vec![0u8; out_fmt.bytes_per_pixel() * (g.width * g.height) as usize],
        OutputKind::Yuv420 => vec![0u8; planes.len()],
    };
    let iters = a.iters.max(1);
    let mut times = Vec::with_capacity(iters);
    pool.install(|| -> anyhow::Result<()> {
        for k in 0..iters + 3 {
            let t = if a.into == OutputKind::Yuv420 {
                let t = Instant::now();
                remap_yuv420(&src, map.as_ref(), a.interp, [0, 0, 0], &mut out)?;
                t
            } else {
                let mut dst = ImageMut::packed(g.width, g.height, out_fmt, &mut out)?;
                let t = Instant::now();
                remap(&src, map.as_ref(), a.interp, [0, 0, 0], &mut dst)?;
                t
            };
            if k >= 3 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
        Ok(())
    })?;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    // The floor (issue 17): a streaming copy that moves as many bytes as this remap must — the
    // source image and the map read, the view written — split over the same threads as it.
    let (read, written) = (src_data.len() + map.bytes(), out.len());
    let half = (read + written).div_ceil(2);
    let chunk = half.div_ceil(threads.max(1));
    let mut hot = vec![(vec![1u8; half], vec![0u8; half])];
    let floor = pool.install(|| copy_times_ms(&mut hot, chunk, 3, iters));
    drop(hot);
    let floor_median = floor[floor.len() / 2];
    // The same copy out of cache: each time a different pair from a ring of buffers twice the
    // last-level cache's size, so every byte comes from and goes to DRAM (the streaming rate the
    // issue's ~0.7 ms for a 720p remap's bytes assumed), each pair touched once before timing.
    let llc = last_level_cache_bytes();
    let pairs = (2 * llc).div_ceil(2 * half).max(2) + 1;
    let mut ring: Vec<(Vec<u8>, Vec<u8>)> = (0..pairs).map(|_| (vec![1u8; half], vec![2u8; half])).collect();
    let uncached = pool.install(|| copy_times_ms(&mut ring, chunk, pairs, iters));
    drop(ring);
    let uncached_median = uncached[uncached.len() / 2];
    let pixels = f64::from(g.width) * f64::from(g.height);
    let v = json!({
        "view": a.src.view,
        "width": g.width,
        "height": g.height,
        "interp": format!("{:?}", a.interp).to_lowercase(),
        "map": format!("{:?}", a.map).to_lowercase(),
        "format": format!("{:?}", a.format).to_lowercase(),
        "into": format!("{:?}", a.into).to_lowercase(),
        "threads": threads,
        "iters": iters,
        "ms_median": median,
        "ms_min": times[0],
        "mpix_per_s": pixels / median / 1e3,
        "map_build_ms": build_ms,
        "map_build_first_ms": first_build_ms,
        "map_bytes": map.bytes(),
        "avx2": mirrorview_restore::cpu::avx2_available(),
        "bytes_read": read,
        "bytes_written": written,
        "floor_ms_median": floor_median,
        "floor_ms_min": floor[0],
        "floor": "a copy of (bytes_read + bytes_written) / 2 bytes (as many bytes moved), same threads",
        "times_floor": median / floor_median,
        "floor_uncached_ms_median": uncached_median,
        "floor_uncached_ms_min": uncached[0],
        "floor_uncached": format!(
            "the same copy, each time through another of {pairs} buffer pairs ({} MiB, twice the {} MiB last-level cache)",
            (2 * half * pairs) >> 20,
            llc >> 20
        ),
        "times_floor_uncached": median / uncached_median,
    });
    println!("{v}");
    Ok(ExitCode::SUCCESS)
}
