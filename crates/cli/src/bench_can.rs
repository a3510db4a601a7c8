//! `mirrorview bench can`: how fast the CAN path decides, and how soon the shown view follows.
//!
//! 1. Decode + policy per frame, in a tight loop over a log (what the bus task adds per frame).
//! 2. The running service: a camera at 30 fps (a still frame), the log replayed in real time
//!    through the service's own replay source, a gRPC client on `auto`. Reported: the service's
//!    CAN read → decision latency (GetStatus), and per view change caused by a CAN frame, the
//!    frames captured after that frame arrived that still showed the old view (the design says 0)
//!    and the delay from its arrival to the first frame showing the new view.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use mirrorview_service::can::parse_log;
use mirrorview_service::can::{decide, CanConfig, Fed, Tracker, Views};
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Service, ServiceConfig};
use serde_json::json;

#[derive(Args, Debug)]
pub struct CanBenchArgs {
    /// The log (candump -L); its first `--seconds` are replayed in real time.
    #[arg(long, default_value = "tests/can/timeline.log")]
    log: PathBuf,
    /// Seconds of the log to replay through the service.
    #[arg(long, default_value_t = 21.0)]
    seconds: f64,
    /// Camera frame rate of the served still frame.
    #[arg(long, default_value_t = 30)]
    fps: u32,
}

const CONFIG: &str = include_str!("../../../deploy/serve-can.toml");

pub fn run(a: &CanBenchArgs) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&a.log).with_context(|| format!("reading {}", a.log.display()))?;
    let entries = parse_log(&text)?;
    anyhow::ensure!(!entries.is_empty(), "{}: no frames", a.log.display());
    let scratch = crate::scratch::Scratch::new("bench-can")?;
    let dir = scratch.path();
    std::fs::create_dir_all(dir.join("can"))?;
    std::fs::write(dir.join("can/body.dbc"), include_str!("../../../deploy/can/body.dbc"))?;
    // A still camera frame of the paper's size.
    let cam = dir.join("cam.png");
    let rgb = vec![90u8; 640 * 480 * 3];
    crate::image_io::write(&cam, 640, 480, 3, &rgb)?;
    let t0 = entries[0].t;
    let excerpt: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .zip(&entries)
        .filter(|(_, e)| e.t - t0 < a.seconds)
        .map(|(l, _)| l)
        .collect();
    let log = dir.join("replay.log");
    std::fs::write(&log, excerpt.join("\n") + "\n")?;
    let cfg_text = CONFIG
        .replace(
            "source = \"sim:scenes/highway-blindspot.toml\"",
            &format!("source = \"still:{}@{}\"", cam.display(), a.fps),
        )
        .replace("source = \"socketcan:vcan0\"", &format!("source = \"candump:{}\"", log.display()));
    let cfg_path = dir.join("bench.toml");
    std::fs::write(&cfg_path, cfg_text)?;
    let cfg = ServiceConfig::load(&cfg_path)?;

    // 1. Decode + policy per frame.
    let can: &CanConfig = cfg.can.as_ref().context("[can]")?;
    let mapping = can.resolve(&cfg.base)?;
    let views = Views { default: "p".into(), left: "l".into(), right: "r".into(), reverse: "g".into() };
    let mut tracker = Tracker::new(mapping.policy.clone());
    let start = Instant::now();
    let mut per_frame = Vec::new();
    for round in 0..20 {
        for e in &entries {
            let at = start + Duration::from_secs_f64(f64::from(round) * 30.0 + (e.t - t0));
            let t = Instant::now();
            if let Fed::Observed(obs) = mapping.feed(&e.msg) {
                for o in obs {
                    tracker.push(at, o);
                }
                let s = tracker.at(at);
                std::hint::black_box(decide(&s, None, &views, tracker.config(), at));
            }
            if round > 0 {
                per_frame.push(t.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
    per_frame.sort_by(f64::total_cmp);
    let q = |v: &[f64], p: f64| v[((v.len() - 1) as f64 * p).round() as usize];

    // 2. The service.
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let (changes, lat) = rt.block_on(async {
        let svc = Service::new(&cfg)?;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = format!("http://{}", listener.local_addr()?);
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(svc.serve(listener, async move {
            let _ = stop_rx.await;
        }));
        let mut c = MirrorviewClient::connect(addr).await?.max_decoding_message_size(16 << 20);
        let mut frames = c
            .stream_frames(proto::StreamFramesRequest { view: "auto".into(), encoding: Encoding::Jpeg as i32, jpeg_quality: 0 })
            .await?
            .into_inner();
        let mut vs = c.stream_vehicle_state(proto::StreamVehicleStateRequest {}).await?.into_inner();
        let states = tokio::spawn(async move {
            let mut out = Vec::new();
            while let Ok(Some(v)) = vs.message().await {
                out.push(v);
            }
            out
        });
        let mut seen = Vec::new();
        let end = Instant::now() + Duration::from_secs_f64(a.seconds + 1.0);
        while let Ok(Ok(Some(f))) = tokio::time::timeout_at(end.into(), frames.message()).await {
            seen.push(f);
        }
        let st = c.get_status(proto::GetStatusRequest {}).await?.into_inner();
        let _ = stop_tx.send(());
        let _ = server.await;
        let states = states.await?;
        // Changes caused by a CAN frame: decided_unix_ns moved and the view changed.
        let mut out = Vec::new();
        let mut last_decided = 0;
        let mut last_view = String::new();
        for v in &states {
            if v.decided_unix_ns != last_decided && v.active_view != last_view && last_decided != 0 {
                let a = v.decided_unix_ns;
                let first = seen.iter().find(|f| f.capture_unix_ns >= a);
                let late_before_first_new = seen
                    .iter()
                    .filter(|f| f.capture_unix_ns >= a)
                    .take_while(|f| f.view != v.active_view)
                    .count();
                out.push(json!({
                    "view": v.active_view, "reason": v.reason, "decided_by": v.decided_by,
                    "frames_late": late_before_first_new,
                    "arrival_to_first_frame_ms": first.map(|f| (f.capture_unix_ns.saturating_sub(a)) as f64 / 1e6),
                }));
            }
            last_decided = v.decided_unix_ns;
            last_view = v.active_view.clone();
        }
        Ok::<_, anyhow::Error>((out, st.can_decision_latency.unwrap_or_default()))
    })?;
    let delays: Vec<f64> = changes.iter().filter_map(|c| c["arrival_to_first_frame_ms"].as_f64()).collect();
    let worst_late = changes.iter().filter_map(|c| c["frames_late"].as_u64()).max().unwrap_or(0);
    println!(
        "{}",
        json!({
            "log": a.log.display().to_string(),
            "frames_in_log": entries.len(),
            "decode_policy_us": { "p50": q(&per_frame, 0.5), "p99": q(&per_frame, 0.99), "max": q(&per_frame, 1.0) },
            "service_read_to_decision_us": { "p50": lat.p50_us, "p99": lat.p99_us, "max": lat.max_us, "samples": lat.samples },
            "camera_fps": a.fps,
            "view_changes_from_can": changes.len(),
            "worst_frames_late": worst_late,
            "arrival_to_first_new_frame_ms": {
                "mean": delays.iter().sum::<f64>() / delays.len().max(1) as f64,
                "max": delays.iter().copied().fold(0.0, f64::max),
                "frame_period_ms": 1000.0 / f64::from(a.fps),
            },
            "changes": changes,
        })
    );
    Ok(ExitCode::SUCCESS)
}
