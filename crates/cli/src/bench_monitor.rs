//! `mirrorview bench monitor`: what the blind-spot monitor costs per frame on one core — the
//! ground grids sampled from the camera frame and the detector, tracker and state machine of
//! each watched side — on a scene's frames rendered once up front (RGB8 and YUYV, as cameras
//! deliver), with the scene's speed as the CAN signal and without (the ground estimate). JSON.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use mirrorview_monitor::{Format, FrameRef, Monitor, MonitorConfig, Side, Vehicle};
use mirrorview_sim::SceneConfig;

#[derive(Args, Debug)]
pub struct MonitorBenchArgs {
    /// The scene: rendered once, then fed frame after frame.
    #[arg(long, default_value = "deploy/scenes/monitor/overtake-left-720p.toml")]
    scene: PathBuf,
    /// Frames rendered (and fed in a loop).
    #[arg(long, default_value_t = 90)]
    frames: u64,
    /// Passes over the frames per configuration.
    #[arg(long, default_value_t = 3)]
    passes: u32,
}

/// The `p` quantile of `v` (sorted in place), the nearest rank: `bench monitor`'s and `bench
/// video`'s.
pub(crate) fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

pub fn run(a: &MonitorBenchArgs) -> anyhow::Result<()> {
    let scene = SceneConfig::load(&a.scene)?;
    let unit = scene.unit_as_rendered()?;
    let cam = unit.rig.camera();
    let (w, h) = (cam.width(), cam.height());
    eprintln!("bench monitor: rendering {} frames of {} ({w}×{h})…", a.frames, a.scene.display());
    let t0 = Instant::now();
    let frames: Vec<(f64, Vec<u8>)> = (0..a.frames)
        .map(|k| {
            let t = k as f64 / scene.fps;
            (t, scene.render(t, k).0.rgb)
        })
        .collect();
    let yuyv: Vec<Vec<u8>> =
        frames.iter().map(|(_, rgb)| mirrorview_restore::color::yuyv_from_rgb(rgb, w as usize)).collect();
    eprintln!(
        "bench monitor: rendered in {:.1} s; timing on this thread (one core)",
        t0.elapsed().as_secs_f64()
    );
    let build = Instant::now();
    let probe = Monitor::new(&unit, &MonitorConfig::default())?;
    let build_ms = build.elapsed().as_secs_f64() * 1e3;
    let sides: Vec<&str> =
        Side::BOTH.into_iter().filter(|&s| probe.grid(s).is_some()).map(Side::name).collect();
    let cells: usize = Side::BOTH.into_iter().filter_map(|s| probe.grid(s)).map(|g| g.nx * g.ny).sum();
    for (format, speed) in [(Format::Rgb8, true), (Format::Yuyv, true), (Format::Rgb8, false)] {
        let mut times = Vec::new();
        for _ in 0..a.passes {
            // A fresh monitor per pass: the loop's jump back to frame 0 is not a scene.
            let mut m = Monitor::new(&unit, &MonitorConfig::default())?;
            for (k, (t, rgb)) in frames.iter().enumerate() {
                let data = match format {
                    Format::Yuyv => &yuyv[k][..],
                    _ => &rgb[..],
                };
                let f = FrameRef::new(format, w, h, data)?;
                let v = Vehicle { speed_mps: speed.then(|| scene.ego.speed_mps(*t)), ..Default::default() };
                let s = Instant::now();
                let r = m.process(*t, &f, &v).context("monitor")?;
                times.push(s.elapsed().as_secs_f64() * 1e3);
                std::hint::black_box(r);
            }
        }
        let n = times.len();
        let mean = times.iter().sum::<f64>() / n as f64;
        let (p50, p99, max) =
            (percentile(&mut times, 0.5), percentile(&mut times, 0.99), percentile(&mut times, 1.0));
        let per_side = if sides.is_empty() { 0.0 } else { p50 / sides.len() as f64 };
        println!(
            "{}",
            serde_json::json!({
                "bench": "monitor",
                "scene": a.scene.display().to_string(),
                "width": w, "height": h,
                "format": format!("{format:?}").to_lowercase(),
                "speed": if speed { "can" } else { "ground" },
                "sides": sides, "cells": cells,
                "frames": n,
                "ms_per_frame": {"mean": mean, "p50": p50, "p99": p99, "max": max},
                "ms_per_side_p50": per_side,
                "grid_build_ms": build_ms,
                "threads": 1,
            })
        );
    }
    Ok(())
}
