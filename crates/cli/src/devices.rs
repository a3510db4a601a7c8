//! `mirrorview devices` (the cameras present and what they offer) and `mirrorview capture` (frames
//! from any source, their metadata as JSON lines, optionally recorded raw).

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_capture::{open, Error as CaptureError, SourceSpec};

#[derive(Args, Debug)]
pub struct DevicesArgs {
    /// Print one JSON array instead of a listing.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
pub struct CaptureArgs {
    /// A source: `v4l2:/dev/video0[@format=yuyv,size=1280x720,fps=30,...]`, `sim:SCENE`,
    /// `still:IMAGE[@FPS]`, `dir:DIR[@FPS]`.
    #[arg(long)]
    source: String,
    /// Frames to capture, then exit.
    #[arg(long, default_value_t = 60)]
    frames: u64,
    /// Give up after this many seconds without reaching `--frames`.
    #[arg(long, default_value_t = 60.0)]
    timeout_s: f64,
    /// Frame size for a V4L2 source whose spec has none.
    #[arg(long, value_parser = parse_size)]
    size: Option<(u32, u32)>,
    /// Append each frame's bytes (as captured: YUYV, RGB8) to this file.
    #[arg(long)]
    raw: Option<PathBuf>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    s.split_once('x')
        .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
        .filter(|&(w, h)| w > 0 && h > 0)
        .ok_or_else(|| format!("{s:?}: expected WxH, e.g. 1280x720"))
}

#[cfg(target_os = "linux")]
pub fn devices(a: &DevicesArgs) -> anyhow::Result<ExitCode> {
    let list = mirrorview_capture::v4l2::list_devices();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&list)?);
        return Ok(ExitCode::SUCCESS);
    }
    if list.is_empty() {
        println!("no V4L2 capture devices (looked at /dev/video*)");
        return Ok(ExitCode::SUCCESS);
    }
    for d in &list {
        println!("{}  card {:?}  driver {}  bus {}", d.path.display(), d.card, d.driver, d.bus);
        let mut last = "";
        let mut others: Vec<&str> = Vec::new();
        for m in &d.modes {
            let Some(f) = m.format else {
                if !others.contains(&m.fourcc.as_str()) {
                    others.push(&m.fourcc);
                }
                continue;
            };
            if m.fourcc != last {
                println!("  {} (format={f})", m.fourcc);
                last = &m.fourcc;
            }
            println!("    {}x{}: {}", m.width, m.height, m.rates);
        }
        if !others.is_empty() {
            println!("  also offered, not captured by mirrorview: {}", others.join(", "));
        }
        println!("  use: source = \"v4l2:{}\" (or \"v4l2:card={}\")", d.path.display(), d.card);
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(not(target_os = "linux"))]
pub fn devices(_: &DevicesArgs) -> anyhow::Result<ExitCode> {
    bail!("listing V4L2 devices needs Linux")
}

pub fn capture(a: &CaptureArgs) -> anyhow::Result<ExitCode> {
    let spec = SourceSpec::parse(&a.source)?;
    let mut source = open(&spec, a.size)?;
    eprintln!("capture: {}", source.describe());
    let mut raw = match &a.raw {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let deadline = Instant::now() + Duration::from_secs_f64(a.timeout_s.max(0.0));
    let mut got = 0;
    let mut last: Option<u64> = None;
    let mut dropped = 0;
    let out = std::io::stdout();
    let mut out = out.lock();
    while got < a.frames {
        if Instant::now() > deadline {
            bail!("{got} of {} frames in {} s", a.frames, a.timeout_s);
        }
        let f = match source.next_frame() {
            Ok(f) => f,
            Err(
                e @ (CaptureError::NoCamera { .. }
                | CaptureError::Lost { .. }
                | CaptureError::Stalled { .. }
                | CaptureError::BadFrame { .. }),
            ) => {
                writeln!(out, "{}", serde_json::json!({ "event": e.to_string() }))?;
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        if let Some(l) = last {
            dropped += f.sequence.saturating_sub(l + 1);
        }
        last = Some(f.sequence);
        let age_us = f.captured.elapsed().as_micros() as u64;
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "sequence": f.sequence,
                "capture_unix_ns": f.capture_unix_ns,
                "age_us": age_us,
                "width": f.width,
                "height": f.height,
                "stride": f.stride,
                "format": format!("{:?}", f.format),
                "bytes": f.data.len(),
                "hash": format!("{:016x}", xxhash_rust::xxh3::xxh3_64(f.data)),
                "frozen": f.frozen,
                "dropped_so_far": dropped,
            })
        )?;
        if let Some(w) = raw.as_mut() {
            w.write_all(f.data)?;
        }
        got += 1;
    }
    if let Some(mut w) = raw {
        w.flush()?;
    }
    Ok(ExitCode::SUCCESS)
}
