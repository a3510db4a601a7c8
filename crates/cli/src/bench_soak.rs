//! `mirrorview bench soak`: N clients on loopback for M minutes against `mirrorview serve` run as
//! a child process (so its RSS, threads and file descriptors are its own, read from /proc). Each
//! client streams a view (spread over the four) and reconnects every `--reconnect-s` seconds, so
//! stream set-up and tear-down are exercised all along. Every `--sample-s` one JSON line: the
//! frame rate each client received, the server's RSS, threads, open FDs, streams and capture
//! state. At the end a verdict: frame rate held (every client ≥ 90 % of the camera's rate over
//! each window) and nothing grew (RSS within 20 MiB, threads and FDs back to their start values
//! after the clients leave).

use std::path::PathBuf;
use std::process::{ExitCode, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use serde_json::json;

#[derive(Args, Debug)]
pub struct SoakArgs {
    /// Concurrent clients.
    #[arg(long, default_value_t = 50)]
    clients: usize,
    /// Duration (minutes).
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Each client closes its stream and opens a new one this often (s; 0 = never).
    #[arg(long, default_value_t = 30.0)]
    reconnect_s: f64,
    /// Seconds between samples.
    #[arg(long, default_value_t = 10.0)]
    sample_s: f64,
    /// The serve config (default: the paper's views, the simulated highway pre-rendered at 30 fps).
    #[arg(long, default_value = "deploy/serve-paper.toml")]
    config: PathBuf,
}

fn proc_figures(pid: u32) -> (f64, usize, usize) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count());
    (field("VmRSS:") / 1024.0, field("Threads:") as usize, fds)
}

pub fn run(a: &SoakArgs) -> anyhow::Result<ExitCode> {
    if a.clients == 0 || a.clients > 500 || !(a.minutes > 0.0 && a.minutes <= 24.0 * 60.0) {
        bail!("--clients must be in [1, 500] and --minutes in (0, 1440]");
    }
    let cfg = std::fs::canonicalize(&a.config).with_context(|| a.config.display().to_string())?;
    let text = std::fs::read_to_string(&cfg)?;
    // The scene pre-rendered (the camera side costs nothing per frame), by absolute path; room for
    // the clients' streams and requests.
    let base_dir = cfg.parent().context("config folder")?;
    let text = text
        .replace(
            "source = \"sim:scenes/highway-blindspot.toml\"",
            &format!(
                "source = \"sim:{}@prerender\"",
                base_dir.join("scenes/highway-blindspot.toml").display()
            ),
        )
        .replace("fill = [0, 0, 0]", "fill = [0, 0, 0]\nmax_clients = 512\nmax_requests_per_s = 10000");
    let scratch = crate::scratch::Scratch::new("soak")?;
    let dir = scratch.path();
    let soak_cfg = dir.join("soak.toml");
    std::fs::write(&soak_cfg, text)?;
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let mut child = std::process::Command::new(std::env::current_exe()?)
        .args(["serve", "--listen", &format!("127.0.0.1:{port}"), "--config"])
        .arg(&soak_cfg)
        .stderr(Stdio::null())
        .spawn()?;
    let pid = child.id();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let result = rt.block_on(async {
        let url = format!("http://127.0.0.1:{port}");
        let mut c = loop {
            if let Ok(c) = MirrorviewClient::connect(url.clone()).await {
                break c;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        let views: Vec<String> = c
            .list_views(proto::ListViewsRequest {})
            .await?
            .into_inner()
            .views
            .into_iter()
            .map(|v| v.name)
            .collect();
        // Warm up, then the baseline.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let base = proc_figures(pid);
        let counts: Arc<Vec<AtomicU64>> = Arc::new((0..a.clients).map(|_| AtomicU64::new(0)).collect());
        let end = Instant::now() + Duration::from_secs_f64(a.minutes * 60.0);
        let mut tasks = Vec::new();
        for k in 0..a.clients {
            let (url, view, counts) = (url.clone(), views[k % views.len()].clone(), counts.clone());
            let reconnect = (a.reconnect_s > 0.0).then(|| Duration::from_secs_f64(a.reconnect_s));
            tasks.push(tokio::spawn(async move {
                let Ok(ep) = tonic::transport::Endpoint::from_shared(url) else { return };
                let ep = ep.initial_stream_window_size(256 * 1024);
                let Ok(ch) = ep.connect().await else {
                    eprintln!("soak: client {k} could not connect");
                    return;
                };
                let mut c = MirrorviewClient::new(ch).max_decoding_message_size(16 << 20);
                // Stagger the reconnects over the period.
                let mut next = Instant::now()
                    + reconnect
                        .map_or(Duration::MAX / 4, |r| r.mul_f64((k as f64 + 1.0) / 50.0 % 1.0 + 0.01));
                while Instant::now() < end {
                    let req = proto::StreamFramesRequest {
                        view: view.clone(),
                        encoding: Encoding::Jpeg as i32,
                        jpeg_quality: 0,
                    };
                    let Ok(resp) = c.stream_frames(req).await else {
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    };
                    let mut st = resp.into_inner();
                    let stop = next.min(end);
                    while let Ok(Ok(Some(_))) = tokio::time::timeout_at(stop.into(), st.message()).await {
                        counts[k].fetch_add(1, Ordering::Relaxed);
                    }
                    next = Instant::now() + reconnect.unwrap_or(Duration::MAX / 4);
                }
            }));
        }
        let mut last: Vec<u64> = vec![0; a.clients];
        let mut worst_ratio: f64 = f64::INFINITY;
        let mut max_rss: f64 = 0.0;
        let mut windows = 0;
        let t0 = Instant::now();
        let mut captured_last =
            c.get_status(proto::GetStatusRequest {}).await?.into_inner().units[0].frames_captured;
        while Instant::now() + Duration::from_secs_f64(a.sample_s) <= end {
            let w0 = Instant::now();
            tokio::time::sleep(Duration::from_secs_f64(a.sample_s)).await;
            let dt = w0.elapsed().as_secs_f64();
            let now: Vec<u64> = counts.iter().map(|c| c.load(Ordering::Relaxed)).collect();
            let fps: Vec<f64> = now.iter().zip(&last).map(|(n, l)| (n - l) as f64 / dt).collect();
            last = now;
            let (rss, threads, fds) = proc_figures(pid);
            max_rss = max_rss.max(rss);
            let st = c.get_status(proto::GetStatusRequest {}).await?.into_inner();
            let min_fps = fps.iter().copied().fold(f64::INFINITY, f64::min);
            // The camera's rate over this very window (frames captured / time), not its smoothed
            // estimate: a late frame followed by a quick one must not count as 40 fps.
            let camera = (st.units[0].frames_captured - captured_last) as f64 / dt;
            captured_last = st.units[0].frames_captured;
            windows += 1;
            // The first window includes the clients' start-up.
            if windows > 1 {
                worst_ratio = worst_ratio.min(min_fps / camera.max(1e-9));
            }
            println!(
                "{}",
                json!({
                    "t_s": t0.elapsed().as_secs_f64().round(),
                    "camera_fps": camera,
                    "client_fps_min": min_fps,
                    "client_fps_mean": fps.iter().sum::<f64>() / fps.len() as f64,
                    "rss_mib": rss, "threads": threads, "fds": fds,
                    "streams": st.clients.len(), "capture_state": st.units[0].capture_state,
                })
            );
        }
        for t in tasks {
            let _ = t.await;
        }
        // Clients gone: the streams must be gone, threads and FDs back to the baseline.
        tokio::time::sleep(Duration::from_secs(3)).await;
        let st = c.get_status(proto::GetStatusRequest {}).await?.into_inner();
        let after = proc_figures(pid);
        Ok::<_, anyhow::Error>((
            base,
            after,
            worst_ratio,
            max_rss,
            st.clients.len(),
            st.units[0].frames_captured,
            windows,
        ))
    });
    let _ = child.kill();
    let _ = child.wait();
    let (base, after, worst, max_rss, streams_left, captured, windows) = result?;
    // The first window is the clients' start-up: the rate is judged from the second on, and a
    // run too short for two windows has no data, which is no pass.
    let enough = windows >= 2;
    let held = enough && worst >= 0.9;
    let no_leak = streams_left == 0 && after.1 <= base.1 && after.2 <= base.2 && after.0 - base.0 < 20.0;
    println!(
        "{}",
        json!({
            "verdict": if held && no_leak { "pass" } else { "FAIL" },
            "clients": a.clients, "minutes": a.minutes, "reconnect_s": a.reconnect_s,
            "frames_captured": captured,
            "windows": windows,
            "reason": if !enough {
                format!("{windows} sample window(s): too short to judge (at least 2 of --sample-s)")
            } else if !held {
                format!("a client fell below 90 % of the camera's rate ({worst:.3})")
            } else if !no_leak {
                "streams, threads, FDs or RSS did not return to the baseline".into()
            } else {
                String::new()
            },
            "worst_client_fps_over_camera_fps": if enough { json!(worst) } else { json!(null) },
            "rss_mib": { "start": base.0, "max": max_rss, "after": after.0 },
            "threads": { "start": base.1, "after": after.1 },
            "fds": { "start": base.2, "after": after.2 },
            "streams_after": streams_left,
        })
    );
    Ok(if held && no_leak { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
