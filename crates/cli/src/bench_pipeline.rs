//! `mirrorview bench pipeline`: the service end to end over loopback with real gRPC clients.

use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
#[cfg(feature = "sim")]
use mirrorview_restore::color::yuyv_from_rgb;
#[cfg(feature = "sim")]
use mirrorview_restore::{
    remap, remap_rgb, remap_yuv420, yuv420_from_rgb, Config, ImageMut, ImageRef, Interp, MapRef, PixelFormat,
    Yuv420Layout,
};
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Service, ServiceConfig, UnitConfig};
use serde_json::json;

use crate::bench::PipelineArgs;

/// The client runtime's thread name (15 bytes: Linux's limit), by which their CPU time is told
/// apart from the server's.
const CLIENT_THREADS: &str = "mv-bench-client";

/// The name and CPU time (user + system, seconds) in a `/proc/…/stat` line: `pid (comm) state …`
/// with utime, stime the 14th and 15th fields (the comm may hold spaces and parentheses: it ends
/// at the last ")").
fn stat_cpu_s(stat: &str) -> (&str, f64) {
    let (head, rest) = stat.rsplit_once(')').unwrap_or(("", ""));
    let name = head.split_once('(').map_or("", |(_, n)| n);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (name, (tick(11) + tick(12)) / 100.0) // CLK_TCK is 100 on Linux
}

/// Process CPU time (user + system) from /proc/self/stat, seconds.
fn cpu_s() -> f64 {
    stat_cpu_s(&std::fs::read_to_string("/proc/self/stat").unwrap_or_default()).1
}

/// CPU time of this process's live threads named `name` (/proc/self/task/*/stat), seconds.
fn threads_cpu_s(name: &str) -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else { return 0.0 };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("stat")).ok())
        .map(|stat| match stat_cpu_s(&stat) {
            (n, s) if n == name => s,
            _ => 0.0,
        })
        .sum()
}

fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .unwrap_or(0.0)
        / 1024.0
}

fn unix_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

pub fn run(a: &PipelineArgs) -> anyhow::Result<ExitCode> {
    let counts: Vec<usize> = a
        .clients
        .split(',')
        .map(|c| c.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .context("--clients: comma-separated counts")?;
    if counts.iter().any(|&c| c == 0 || c > 256) || !(a.seconds > 0.0 && a.seconds <= 600.0) {
        bail!("--clients must be in [1, 256] each and --seconds in (0, 600]");
    }
    if !(1..=2).contains(&a.cameras) {
        bail!("--cameras = {}: must be 1 or 2", a.cameras);
    }
    if a.cameras == 1 && a.camera_phase_ms != 0.0 {
        bail!("--camera-phase-ms places the second camera's frames: it needs --cameras 2");
    }
    let optics =
        std::fs::read_to_string(&a.config).with_context(|| format!("reading {}", a.config.display()))?;
    let scene = std::fs::canonicalize(&a.scene).with_context(|| format!("{}", a.scene.display()))?;
    // YUYV frames, as a USB camera delivers them (converted once when pre-rendered): the
    // service restores straight from YUYV, and the OpenCV side it is compared with starts from
    // the same bytes (scripts/bench-pipeline).
    let text = format!("{optics}\n[service]\nsource = \"sim:{}@prerender,yuyv\"\n", scene.display());
    let mut cfg: ServiceConfig = toml::from_str(&text).context("building the service config")?;
    cfg.service.restore_threads = a.restore_threads;
    cfg.service.map_step = a.map_step;
    if let Some(pin) = a.pin_restore_threads {
        cfg.service.pin_restore_threads = pin;
    }
    if a.cameras == 2 {
        // The second camera: the same optics and scene, every view again under `b-…`.
        let mut optics = cfg.optics.clone();
        for v in &mut optics.views {
            v.name = format!("b-{}", v.name);
        }
        let source = format!("{},phase_ms={}", cfg.service.source, a.camera_phase_ms);
        cfg.units.push(UnitConfig { name: "b".into(), source, optics });
    }
    let views: Vec<String> = match &a.same_view {
        Some(v) => vec![v.clone()],
        None => cfg
            .unit_configs()
            .iter()
            .flat_map(|(_, u)| u.optics.views.iter().map(|v| v.name.clone()))
            .collect(),
    };
    if let Some(dir) = &a.dump {
        dump(a, dir, &optics)?;
    }
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    // The clients on a runtime of their own, so that their CPU time can be told from the
    // server's (in a vehicle the display clients are other machines).
    let clients = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name(CLIENT_THREADS)
        .enable_all()
        .build()?;
    for &n in &counts {
        let svc = Service::new(&cfg)?;
        let threads = svc.restore_threads();
        let mut row =
            rt.block_on(measure(svc, n, &views, Duration::from_secs_f64(a.seconds), clients.handle()))?;
        row["restore_threads"] = threads.into();
        row["pin_restore_threads"] = cfg.service.pin_restore_threads.into();
        row["map_step"] = cfg.service.map_step.into();
        if a.cameras == 2 {
            row["camera_phase_ms"] = a.camera_phase_ms.into();
        }
        println!("{row}");
    }
    Ok(ExitCode::SUCCESS)
}

async fn measure(
    svc: Service,
    n: usize,
    views: &[String],
    window: Duration,
    clients: &tokio::runtime::Handle,
) -> anyhow::Result<serde_json::Value> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = format!("http://{}", listener.local_addr()?);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server_task = tokio::spawn(svc.serve(listener, async move {
        let _ = stopped.await;
    }));
    let mut status = MirrorviewClient::connect(addr.clone()).await?;
    let mut tasks = Vec::new();
    for k in 0..n {
        let addr = addr.clone();
        let view = views[k % views.len()].clone();
        tasks.push(clients.spawn(async move {
            let ch = tonic::transport::Endpoint::from_shared(addr)?
                .initial_stream_window_size(256 * 1024)
                .connect()
                .await?;
            let mut c = MirrorviewClient::new(ch).max_decoding_message_size(64 << 20);
            let mut st = c
                .stream_frames(proto::StreamFramesRequest {
                    view,
                    encoding: Encoding::Jpeg as i32,
                    jpeg_quality: 80,
                })
                .await?
                .into_inner();
            // Warm up: 15 frames, then measure over the window.
            for _ in 0..15 {
                st.message().await?;
            }
            let t0 = Instant::now();
            let mut lat_us = Vec::new();
            let mut server_us = Vec::new();
            while t0.elapsed() < window {
                let Some(f) = st.message().await? else { break };
                lat_us.push(unix_ns().saturating_sub(f.capture_unix_ns) / 1000);
                server_us.push(f.server_latency_us);
            }
            Ok::<_, anyhow::Error>((lat_us, server_us, t0.elapsed().as_secs_f64()))
        }));
    }
    // Let the clients warm up, then sample CPU and captured frames over the same window.
    tokio::time::sleep(Duration::from_millis(800)).await;
    let captured_now = |st: &proto::Status| st.units.iter().map(|u| u.frames_captured).collect::<Vec<_>>();
    let cap0 = captured_now(&status.get_status(proto::GetStatusRequest {}).await?.into_inner());
    let (cpu0, client0, t0) = (cpu_s(), threads_cpu_s(CLIENT_THREADS), Instant::now());
    let mut all = Vec::new();
    let mut server = Vec::new();
    let mut min_fps = f64::INFINITY;
    for t in tasks {
        let (lat, srv, secs) = t.await??;
        min_fps = min_fps.min(lat.len() as f64 / secs);
        all.extend(lat);
        server.extend(srv);
    }
    let (cpu, client_cpu, secs) =
        (cpu_s() - cpu0, threads_cpu_s(CLIENT_THREADS) - client0, t0.elapsed().as_secs_f64());
    // The server's share: the process less the client threads (a client thread that ended within
    // the window would count as the server's: the split errs on the server's side).
    let server_cpu = (cpu - client_cpu).max(0.0);
    let st = status.get_status(proto::GetStatusRequest {}).await?.into_inner();
    let per_camera: Vec<f64> =
        captured_now(&st).iter().zip(&cap0).map(|(now, before)| (now - before) as f64 / secs).collect();
    let captured = captured_now(&st).iter().zip(&cap0).map(|(now, before)| now - before).sum::<u64>();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rss = rss_mib();
    let _ = stop.send(());
    server_task.await??;
    all.sort_unstable();
    server.sort_unstable();
    let pick = |v: &Vec<u64>, p: f64| {
        v.get(((v.len().max(1) - 1) as f64 * p).round() as usize).copied().unwrap_or(0) as f64 / 1e3
    };
    let q = |p: f64| pick(&all, p);
    Ok(json!({
        "clients": n,
        "seconds": secs,
        "cameras": per_camera.len(),
        "capture_fps": per_camera.iter().copied().fold(f64::INFINITY, f64::min),
        "capture_fps_per_camera": per_camera,
        "min_client_fps": min_fps,
        "latency_p50_ms": q(0.5),
        "latency_p99_ms": q(0.99),
        "latency_max_ms": q(1.0),
        "server_latency_p50_ms": pick(&server, 0.5),
        "server_latency_p99_ms": pick(&server, 0.99),
        "cpu_ms_per_frame": 1e3 * cpu / captured.max(1) as f64,
        "cpu_cores_busy": cpu / secs,
        "cpu_share_of_machine": cpu / secs / cores as f64,
        "server_cpu_ms_per_frame": 1e3 * server_cpu / captured.max(1) as f64,
        "server_cpu_share_of_machine": server_cpu / secs / cores as f64,
        "client_cpu_share_of_machine": client_cpu / secs / cores as f64,
        "rss_mib": rss,
        "views": views.len().min(n),
        "note": "cpu_* and RSS are the whole process: server and its in-process clients; server_cpu_* leaves out the clients' threads (their own runtime, threads mv-bench-client), client_cpu_* is theirs; per frame is per captured frame of all cameras",
    }))
}

/// Writes the first camera frame (PNG, raw YUYV), the restored panorama (PNG) and our JPEG encode
/// time for it.
#[cfg(feature = "sim")]
fn dump(a: &PipelineArgs, dir: &std::path::Path, optics: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let scene = mirrorview_sim::SceneConfig::load(&a.scene)?;
    let cam = scene.render(0.0, 0).0;
    crate::image_io::write(&dir.join("camera.png"), cam.width, cam.height, 3, &cam.rgb)?;
    std::fs::write(dir.join("camera.yuyv"), yuyv_from_rgb(&cam.rgb, cam.width as usize))?;
    let r = toml::from_str::<Config>(optics)?.build()?;
    let b = r.builder("panorama")?;
    let g = b.geometry();
    let map = b.fixed_map();
    let out = remap_rgb(&cam.rgb, cam.width, cam.height, MapRef::Fixed(&map), Interp::Bilinear, [0; 3])?;
    crate::image_io::write(&dir.join("panorama.png"), g.width, g.height, 3, &out)?;
    let mut c = turbojpeg::Compressor::new()?;
    c.set_quality(80)?;
    c.set_subsamp(turbojpeg::Subsamp::Sub2x2)?;
    // Median of 50 encodes after 10 warm-up ones.
    let median_ms = |encode: &mut dyn FnMut() -> anyhow::Result<Vec<u8>>| -> anyhow::Result<f64> {
        let mut times = Vec::new();
        for k in 0..60 {
            let t = Instant::now();
            let v = encode()?;
            if k >= 10 {
                times.push(t.elapsed().as_secs_f64() * 1e3);
            }
            std::hint::black_box(v);
        }
        times.sort_by(f64::total_cmp);
        Ok(times[times.len() / 2])
    };
    let (w, h) = (g.width as usize, g.height as usize);
    let from_rgb = |c: &mut turbojpeg::Compressor, rgb: &[u8]| -> anyhow::Result<Vec<u8>> {
        let img = turbojpeg::Image {
            pixels: rgb,
            width: w,
            pitch: 3 * w,
            height: h,
            format: turbojpeg::PixelFormat::RGB,
        };
        Ok(c.compress_to_vec(img)?)
    };
    let rgb_ms = median_ms(&mut || from_rgb(&mut c, &out))?;
    // The same image handed over as YUV 4:2:0 planes (exactly libjpeg's own: the JPEG is the
    // same bytes): libjpeg-turbo then skips its colour conversion and downsampling.
    let layout = Yuv420Layout { width: g.width, height: g.height };
    let mut planes = vec![0u8; layout.len()];
    yuv420_from_rgb(&out, g.width, g.height, &mut planes)?;
    let from_planes = |c: &mut turbojpeg::Compressor, planes: &[u8]| -> anyhow::Result<Vec<u8>> {
        let img = turbojpeg::YuvImage {
            pixels: planes,
            width: w,
            align: 1,
            height: h,
            subsamp: turbojpeg::Subsamp::Sub2x2,
        };
        Ok(c.compress_yuv_to_vec(img)?)
    };
    let yuv_ms = median_ms(&mut || from_planes(&mut c, &planes))?;
    // The whole per-view cost on one thread, from the YUYV camera frame the service receives:
    // restore + encode by the RGB8 route and by the planes route (what the service runs for JPEG
    // clients at widths that are a multiple of 16).
    let yuyv = yuyv_from_rgb(&cam.rgb, cam.width as usize);
    let src = ImageRef::packed(cam.width, cam.height, PixelFormat::Yuyv, &yuyv)?;
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut rgb = vec![0u8; 3 * w * h];
    let into_rgb = |rgb: &mut [u8]| -> anyhow::Result<()> {
        let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, rgb)?;
        Ok(remap(&src, MapRef::Fixed(&map), Interp::Bilinear, [0; 3], &mut dst)?)
    };
    let into_planes = |planes: &mut [u8]| -> anyhow::Result<()> {
        Ok(remap_yuv420(&src, MapRef::Fixed(&map), Interp::Bilinear, [0; 3], planes)?)
    };
    let rgb_route_ms = one.install(|| {
        median_ms(&mut || {
            into_rgb(&mut rgb)?;
            from_rgb(&mut c, &rgb)
        })
    })?;
    let planes_route_ms = one.install(|| {
        median_ms(&mut || {
            into_planes(&mut planes)?;
            from_planes(&mut c, &planes)
        })
    })?;
    let restore_ms = one.install(|| median_ms(&mut || into_planes(&mut planes).map(|()| Vec::new())))?;
    let restore_rgb_ms = one.install(|| median_ms(&mut || into_rgb(&mut rgb).map(|()| Vec::new())))?;
    println!(
        "{}",
        json!({
            "restore_into_rgb_ms": restore_rgb_ms,
            "jpeg_encode_ms": rgb_ms,
            "jpeg_encode_from_yuv420_planes_ms": yuv_ms,
            "per_view_rgb_route_ms": rgb_route_ms,
            "per_view_planes_route_ms": planes_route_ms,
            "restore_into_planes_ms": restore_ms,
            "per_view_note": "one thread, median of 50 after 10 warm-up: restore (fixed map, bilinear) from the YUYV camera frame + JPEG; the planes route writes libjpeg's own YUV 4:2:0 planes, so its JPEG is the RGB route's, byte for byte",
            "jpeg_size": format!("{}x{}", g.width, g.height), "quality": 80, "subsampling": "4:2:0",
            "encoder": "libjpeg-turbo (turbojpeg crate)",
        })
    );
    Ok(())
}

/// Without the simulator, `--dump` cannot render the scene.
#[cfg(not(feature = "sim"))]
fn dump(_: &PipelineArgs, _: &std::path::Path, _: &str) -> anyhow::Result<()> {
    anyhow::bail!("--dump renders the scene: this build has no simulator (the CLI's `sim` feature)")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The stat line's name and utime + stime, with a name that holds spaces and parentheses
    /// (proc(5): the name ends at the last ")"); utime 250 and stime 75 ticks of 1/100 s.
    #[test]
    fn a_stat_line_gives_its_name_and_cpu_time() {
        let line = "4242 (a (b) c) S 1 4242 4242 0 -1 4194560 10 0 0 0 250 75 0 0 20 0 3 0 100 0 0";
        let (name, s) = stat_cpu_s(line);
        assert_eq!(name, "a (b) c");
        assert!((s - 3.25).abs() < 1e-12, "{s}");
        assert_eq!(stat_cpu_s(""), ("", 0.0));
    }

    /// A thread of a given name is found among the process's threads and its CPU time counted;
    /// another name counts nothing. The thread spins until its own stat (read through
    /// /proc/thread-self, not the task list) shows 50 ms of CPU, then waits, alive, while its
    /// time is summed.
    #[test]
    fn threads_are_told_apart_by_name() {
        let (done, wait) = std::sync::mpsc::channel::<()>();
        let (ready, spun) = std::sync::mpsc::channel::<f64>();
        let t = std::thread::Builder::new()
            .name("mv-test-spin".into())
            .spawn(move || {
                let own = || stat_cpu_s(&std::fs::read_to_string("/proc/thread-self/stat").unwrap()).1;
                let mut x = 0u64;
                while own() < 0.05 {
                    for k in 0..100_000u64 {
                        x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(k));
                    }
                }
                ready.send(own()).unwrap();
                wait.recv().unwrap();
            })
            .unwrap();
        let own = spun.recv().unwrap();
        let found = threads_cpu_s("mv-test-spin");
        done.send(()).unwrap();
        t.join().unwrap();
        // The thread is blocked between the two readings: they differ by at most a tick.
        assert!(found >= 0.05 && (found - own).abs() <= 0.011, "found {found} s, the thread's own {own} s");
        assert_eq!(threads_cpu_s("mv-no-such"), 0.0);
    }
}
