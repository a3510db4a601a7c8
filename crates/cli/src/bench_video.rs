//! `mirrorview bench video`: H.264 (OpenH264, `mirrorview_service::h264`) against JPEG
//! (libjpeg-turbo) on the same work — the same restored view of a scene's frames, handed to both
//! as the same YUV 4:2:0 planes, each encoded on this thread — with each codec's bitrate at the
//! scene's frame rate, its encode time per frame, and the PSNR and SSIM of the decoded Y plane
//! against the planes encoded (and, with `--noise`, against the same frames rendered without the
//! noise).
//! JSON lines, one per codec setting.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use mirrorview_restore::accuracy::{psnr_plane, ssim_plane};
use mirrorview_restore::{remap_rgb, yuv420_from_rgb, Interp, MapRef, Yuv420Layout};
use mirrorview_service::h264::{Effort, H264Config, H264};
use mirrorview_sim::{EffectConfig, SceneConfig};
use serde_json::json;

use crate::bench_monitor::percentile;

#[derive(Args, Debug)]
pub struct VideoBenchArgs {
    /// The scene, rendered frame by frame through its own optics.
    #[arg(long, default_value = "deploy/scenes/highway-blindspot-720p.toml")]
    pub scene: PathBuf,
    /// The view restored and encoded.
    #[arg(long, default_value = "panorama")]
    pub view: String,
    /// Frames (from the scene's start, at its frame rate; 2..=3600).
    #[arg(long, default_value_t = 90)]
    pub frames: u64,
    /// H.264 target bitrates (kbit/s), comma-separated.
    #[arg(long, default_value = "1000,2000,4000")]
    pub bitrates: String,
    /// JPEG quality (1..=100).
    #[arg(long, default_value_t = 80)]
    pub quality: u32,
    /// H.264's IDR interval (frames).
    #[arg(long, default_value_t = 30)]
    pub keyframe_interval: u32,
    /// H.264 encoder efforts (OpenH264's complexity: low, medium, high), comma-separated; each
    /// bitrate runs at each.
    #[arg(long, default_value = "medium")]
    pub effort: String,
    /// Render with the sim's sensor noise (the `noise` effect at its defaults), as a camera
    /// delivers: noise is what costs a video codec most.
    #[arg(long)]
    pub noise: bool,
    /// Also write the planes every codec was given to DIR/planes.yuv (raw I420, the frames one
    /// after another; with `--noise` the noise-free ones to DIR/planes-noise-free.yuv), so that
    /// another encoder can be measured on the same input (`scripts/video-encoders`).
    #[arg(long)]
    pub dump_planes: Option<PathBuf>,
}

pub fn run(a: &VideoBenchArgs) -> anyhow::Result<()> {
    if !(2..=3600).contains(&a.frames) {
        anyhow::bail!("--frames {}: allowed 2..=3600", a.frames);
    }
    if !(1..=100).contains(&a.quality) {
        anyhow::bail!("--quality {}: allowed 1..=100", a.quality);
    }
    let bitrates: Vec<u32> = a
        .bitrates
        .split(',')
        .map(|s| {
            s.trim().parse::<u32>().with_context(|| format!("--bitrates: {s:?} is not a number of kbit/s"))
        })
        .collect::<anyhow::Result<_>>()?;
    let efforts: Vec<Effort> = a
        .effort
        .split(',')
        .map(|s| Effort::parse(s.trim()).map_err(|e| anyhow::anyhow!("--effort: {e}")))
        .collect::<anyhow::Result<_>>()?;
    let extra: Vec<EffectConfig> =
        if a.noise { vec![EffectConfig { kind: "noise".into(), ..EffectConfig::default() }] } else { vec![] };
    let scene = SceneConfig::load_with_effects(&a.scene, &extra)?;
    let b = scene.restorer.builder(&a.view)?;
    let g = b.geometry();
    let map = b.fixed_map();
    let (w, h) = (g.width as usize, g.height as usize);
    let layout = Yuv420Layout { width: g.width, height: g.height };
    eprintln!(
        "bench video: rendering {} frames of {} ({}), view {} {w}×{h}…",
        a.frames,
        a.scene.display(),
        if a.noise { "with sensor noise" } else { "noise-free" },
        a.view
    );
    let t0 = Instant::now();
    let restore = |scene: &mirrorview_sim::Scene, k: u64| -> anyhow::Result<Vec<u8>> {
        let cam = scene.render(k as f64 / scene.fps, k).0;
        let rgb = remap_rgb(&cam.rgb, cam.width, cam.height, MapRef::Fixed(&map), Interp::Bilinear, [0; 3])?;
        let mut p = vec![0u8; layout.len()];
        yuv420_from_rgb(&rgb, g.width, g.height, &mut p)?;
        Ok(p)
    };
    let planes: Vec<Vec<u8>> = (0..a.frames).map(|k| restore(&scene, k)).collect::<anyhow::Result<_>>()?;
    // With noise, the same frames without it: the scene itself, which a codec that smooths the
    // noise away is closer to than to the noisy planes it was given.
    let clean: Option<Vec<Vec<u8>>> = if a.noise {
        let quiet = SceneConfig::load(&a.scene)?;
        Some((0..a.frames).map(|k| restore(&quiet, k)).collect::<anyhow::Result<_>>()?)
    } else {
        None
    };
    if let Some(dir) = &a.dump_planes {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let write = |name: &str, frames: &[Vec<u8>]| -> anyhow::Result<()> {
            let p = dir.join(name);
            std::fs::write(&p, frames.concat()).with_context(|| format!("writing {}", p.display()))
        };
        write("planes.yuv", &planes)?;
        if let Some(c) = &clean {
            write("planes-noise-free.yuv", c)?;
        }
    }
    let clean_db =
        |got: &[u8], stride: usize, k: usize| clean.as_ref().map(|c| psnr_plane(got, stride, &c[k], w, h));
    let clean_ssim = |got: &[u8], stride: usize, k: usize| {
        clean.as_ref().and_then(|c| ssim_plane(got, stride, &c[k], w, h))
    };
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    eprintln!(
        "bench video: rendered and restored in {:.1} s; encoding on this thread",
        t0.elapsed().as_secs_f64()
    );
    let seconds = a.frames as f64 / scene.fps;
    let common = json!({"scene": a.scene.display().to_string(), "view": a.view, "size": format!("{w}x{h}"),
        "frames": a.frames, "fps": scene.fps, "noise": a.noise});

    // JPEG from the planes (the service's planes route), decoded back to planes.
    let mut c = turbojpeg::Compressor::new()?;
    c.set_quality(a.quality as i32)?;
    c.set_subsamp(turbojpeg::Subsamp::Sub2x2)?;
    let (mut times, mut bytes, mut db, mut db_clean) = (Vec::new(), 0usize, Vec::new(), Vec::new());
    let (mut ss, mut ss_clean) = (Vec::new(), Vec::new());
    for (k, p) in planes.iter().enumerate() {
        let img = turbojpeg::YuvImage {
            pixels: &p[..],
            width: w,
            align: 1,
            height: h,
            subsamp: turbojpeg::Subsamp::Sub2x2,
        };
        let t = Instant::now();
        let jpeg = c.compress_yuv_to_vec(img)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        bytes += jpeg.len();
        let back = turbojpeg::decompress_to_yuv(&jpeg)?;
        // The Y plane first, its rows padded to the image's alignment.
        let stride = w.next_multiple_of(back.align.max(1));
        db.push(psnr_plane(&back.pixels, stride, p, w, h));
        db_clean.extend(clean_db(&back.pixels, stride, k));
        ss.extend(ssim_plane(&back.pixels, stride, p, w, h));
        ss_clean.extend(clean_ssim(&back.pixels, stride, k));
    }
    let jpeg_mbit = bytes as f64 * 8.0 / seconds / 1e6;
    println!(
        "{}",
        json!({"codec": "jpeg", "encoder": "libjpeg-turbo (turbojpeg crate)", "quality": a.quality, "subsampling": "4:2:0",
            "mbit_s": jpeg_mbit, "bytes_per_frame": bytes as f64 / a.frames as f64,
            "encode_ms_p50": percentile(&mut times, 0.5), "encode_ms_p99": percentile(&mut times, 0.99),
            "psnr_y_db": mean(&db), "psnr_y_noise_free_db": mean(&db_clean),
            "ssim_y": mean(&ss), "ssim_y_noise_free": mean(&ss_clean), "common": common})
    );

    for (kbps, effort) in bitrates.iter().flat_map(|&b| efforts.iter().map(move |&e| (b, e))) {
        let cfg = H264Config {
            bitrate_kbps: kbps,
            fps: scene.fps as f32,
            keyframe_interval: a.keyframe_interval,
            effort,
        };
        let mut enc = H264::new(g.width, g.height, &cfg).map_err(anyhow::Error::msg)?;
        let mut dec = openh264::decoder::Decoder::new()?;
        let (mut times, mut bytes, mut db, mut db_clean, mut idr_bytes) =
            (Vec::new(), 0usize, Vec::new(), Vec::new(), Vec::new());
        let (mut ss, mut ss_clean) = (Vec::new(), Vec::new());
        for (k, p) in planes.iter().enumerate() {
            let t = Instant::now();
            let out = enc.encode_yuv420(p).map_err(anyhow::Error::msg)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            bytes += out.data.len();
            if out.keyframe {
                idr_bytes.push(out.data.len() as f64);
            }
            let pic = dec.decode(&out.data)?.context("an access unit that decodes to no picture")?;
            use openh264::formats::YUVSource;
            db.push(psnr_plane(pic.y(), pic.strides().0, p, w, h));
            db_clean.extend(clean_db(pic.y(), pic.strides().0, k));
            ss.extend(ssim_plane(pic.y(), pic.strides().0, p, w, h));
            ss_clean.extend(clean_ssim(pic.y(), pic.strides().0, k));
        }
        let mbit = bytes as f64 * 8.0 / seconds / 1e6;
        println!(
            "{}",
            json!({"codec": "h264", "encoder": "OpenH264 (openh264 crate, built from source), Baseline, 1 thread",
                "target_kbps": kbps, "effort": effort.name(), "keyframe_interval": a.keyframe_interval,
                "mbit_s": mbit, "bytes_per_frame": bytes as f64 / a.frames as f64,
                "idr_bytes_mean": idr_bytes.iter().sum::<f64>() / idr_bytes.len().max(1) as f64,
                "encode_ms_p50": percentile(&mut times, 0.5), "encode_ms_p99": percentile(&mut times, 0.99),
                "psnr_y_db": mean(&db), "psnr_y_noise_free_db": mean(&db_clean),
                "ssim_y": mean(&ss), "ssim_y_noise_free": mean(&ss_clean),
                "jpeg_bitrate_ratio": jpeg_mbit / mbit, "common": common})
        );
    }
    Ok(())
}
