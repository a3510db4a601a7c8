//! `mirrorview serve`, `mirrorview demo` and the `mirrorview view` client.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Service, ServiceConfig};

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// Config file: `[mirror]`, `[camera]`, `[mount]`, `[[views]]`, `[service]` (with
    /// `[service.tls]`), `[can]`; or one `[[units]]` per camera (deploy/two-cameras.toml).
    #[arg(long)]
    config: PathBuf,
    /// Listen address, overriding `service.listen`.
    #[arg(long)]
    listen: Option<String>,
}

#[cfg(feature = "sim")]
#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Listen address.
    #[arg(long, default_value = "127.0.0.1:50051")]
    listen: String,
    /// The web display's address (open it in a browser; docs/web.md).
    #[arg(long, default_value = "127.0.0.1:8080")]
    web: String,
    /// A candump `-L` log to replay (looped) instead of the built-in drive
    /// (deploy/can/demo-drive.log: cruise, left turn, cruise, right turn, reverse; 4 s each),
    /// decoded with the example DBC (deploy/can/body.dbc).
    #[arg(long)]
    can_log: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct ViewArgs {
    /// Server URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    server: String,
    /// A view name, or `auto`.
    #[arg(long, default_value = "auto")]
    view: String,
    /// Frames to save, then exit.
    #[arg(long, default_value_t = 30)]
    frames: u64,
    /// Output: a directory (frame_00000.jpg, ... for jpeg; .png for rgb8), or with `--encoding
    /// h264` a file: the access units one after another, a raw H.264 Annex B stream starting at
    /// an IDR, which ffmpeg, ffprobe and players read (`ffplay FILE.h264`).
    #[arg(long)]
    out: PathBuf,
    /// jpeg, rgb8 (saved as .png) or h264 (the server's [service.h264] rate; see --out).
    #[arg(long, default_value = "jpeg")]
    encoding: String,
    /// JPEG quality, 1..=100 (0: the server's default).
    #[arg(long, default_value_t = 0)]
    quality: u32,
    /// TLS: the CA certificate (PEM) the server's certificate must chain to (use an https:// URL).
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// Mutual TLS: this client's certificate (PEM), with --tls-key.
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// Mutual TLS: this client's private key (PEM).
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// TLS: the name the server's certificate must carry (default: the URL's host).
    #[arg(long)]
    tls_domain: Option<String>,
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Resolves on SIGINT or SIGTERM.
async fn signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {},
        _ = term => {},
    }
    eprintln!("mirrorview: shutting down");
}

/// `web`: the web display's URL, when it is on.
async fn serve_service(svc: Service, listen: &str, web: Option<String>) -> anyhow::Result<()> {
    let listener =
        tokio::net::TcpListener::bind(listen).await.with_context(|| format!("binding {listen}"))?;
    let addr = listener.local_addr()?;
    eprintln!("mirrorview: serving on {addr} (gRPC mirrorview.v1.Mirrorview, health, reflection)");
    if let Some(web) = web {
        eprintln!("  watch:   {web} (the web display, in a browser)");
    }
    eprintln!("  connect: mirrorview view --server http://{addr} --view auto --frames 30 --out frames/");
    eprintln!("  or:      grpcurl -plaintext {addr} list");
    svc.serve(listener, signal()).await?;
    Ok(())
}

pub fn serve(a: &ServeArgs) -> anyhow::Result<ExitCode> {
    let cfg = ServiceConfig::load(&a.config)?;
    let listen = a.listen.clone().unwrap_or_else(|| cfg.service.listen.clone());
    let svc = Service::new(&cfg).with_context(|| format!("config {}", a.config.display()))?;
    let scheme = if cfg.service.tls.is_some() { "https" } else { "http" };
    let web = cfg.service.web.as_ref().map(|w| format!("{scheme}://{}/", w.listen));
    runtime()?.block_on(serve_service(svc, &listen, web))?;
    Ok(ExitCode::SUCCESS)
}

#[cfg(feature = "sim")]
pub fn demo(a: &DemoArgs) -> anyhow::Result<ExitCode> {
    // Embedded defaults, written where the service can read them.
    let scratch = crate::scratch::Scratch::new("demo")?;
    let dir = scratch.path();
    std::fs::create_dir_all(dir.join("scenes")).with_context(|| format!("creating {}", dir.display()))?;
    std::fs::create_dir_all(dir.join("can"))?;
    let optics = include_str!("../../../deploy/paper-table1.toml");
    std::fs::write(dir.join("paper-table1.toml"), optics)?;
    std::fs::write(
        dir.join("scenes/demo-drive.toml"),
        include_str!("../../../deploy/scenes/demo-drive.toml"),
    )?;
    std::fs::write(dir.join("can/body.dbc"), include_str!("../../../deploy/can/body.dbc"))?;
    let log = match &a.can_log {
        Some(p) => std::fs::canonicalize(p).with_context(|| format!("--can-log {}", p.display()))?,
        None => {
            let p = dir.join("can/demo-drive.log");
            std::fs::write(&p, include_str!("../../../deploy/can/demo-drive.log"))?;
            p
        }
    };
    let mapping = include_str!("../../../deploy/can/mapping.toml");
    let mapping = &mapping[mapping.find("\n[can]\n").context("the embedded mapping has [can]")? + 1..];
    let config = dir.join("demo.toml");
    std::fs::write(
        &config,
        format!(
            "{optics}\n# The unit at the left mirror, as the scene renders it (the monitor reads the road through it).\n[mount]\nposition_m = [2.0, 1.0, 1.0]\nyaw_deg = 180.0\n\n[service]\nsource = \"sim:scenes/demo-drive.toml\"\nlisten = {:?}\n\n[service.web]\nlisten = {:?}\n\n[monitor]\n\n{}",
            a.listen,
            a.web,
            mapping
                .replace("source = \"socketcan:vcan0\"", &format!("source = \"candump:{}\"", log.display()))
        ),
    )?;
    let cfg = ServiceConfig::load(&config)?;
    let mut svc = Service::new(&cfg)?;
    // Looped: the drive repeats for as long as the demo runs.
    svc.set_can_source(mirrorview_service::can::BusSource::Candump {
        path: log.clone(),
        fast: false,
        looped: true,
    })?;
    eprintln!(
        "mirrorview demo: the demo-drive scene (highway-blindspot at 50 km/h) simulated live at 30 fps, its blind spots monitored; the view follows CAN frames replayed from {} (looped), decoded with the example DBC",
        if a.can_log.is_some() { log.display().to_string() } else { "the built-in drive (cruise, left, cruise, right, reverse; 4 s each)".into() }
    );
    let rt = runtime()?;
    rt.block_on(serve_service(svc, &a.listen, Some(format!("http://{}/", a.web))))?;
    Ok(ExitCode::SUCCESS)
}

pub fn view(a: &ViewArgs) -> anyhow::Result<ExitCode> {
    let encoding = match a.encoding.as_str() {
        "jpeg" => Encoding::Jpeg,
        "rgb8" => Encoding::Rgb8,
        "h264" => Encoding::H264,
        other => bail!("--encoding {other:?}: must be jpeg, rgb8 or h264"),
    };
    if a.quality > 100 {
        bail!("--quality {}: must be in [1, 100], or 0 for the server's default", a.quality);
    }
    if encoding == Encoding::H264 && a.quality != 0 {
        bail!("--quality {}: only for jpeg (an H.264 stream's rate is the server's [service.h264] bitrate_kbps)", a.quality);
    }
    // H.264: one file, each access unit appended as it arrives (a stopped client leaves a
    // stream that plays up to its last frame).
    let mut h264_out = if encoding == Encoding::H264 {
        if a.out.is_dir() {
            bail!(
                "--out {}: a directory; with --encoding h264 it names the stream's file (e.g. view.h264)",
                a.out.display()
            );
        }
        if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        Some(std::fs::File::create(&a.out).with_context(|| format!("creating {}", a.out.display()))?)
    } else {
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        None
    };
    runtime()?.block_on(async {
        // A small HTTP/2 window keeps at most a few frames in flight, so a slow display skips to
        // the latest frame instead of draining a backlog.
        let mut endpoint =
            tonic::transport::Endpoint::from_shared(a.server.clone())?.initial_stream_window_size(256 * 1024);
        if let Some(ca) = &a.tls_ca {
            let read = |p: &PathBuf| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
            let mut tls = tonic::transport::ClientTlsConfig::new()
                .ca_certificate(tonic::transport::Certificate::from_pem(read(ca)?));
            if let (Some(c), Some(k)) = (&a.tls_cert, &a.tls_key) {
                tls = tls.identity(tonic::transport::Identity::from_pem(read(c)?, read(k)?));
            }
            if let Some(d) = &a.tls_domain {
                tls = tls.domain_name(d.clone());
            }
            endpoint = endpoint.tls_config(tls)?;
        }
        let channel = endpoint
            .connect()
            .await
            .with_context(|| format!("connecting to {}", a.server))?;
        let mut client = MirrorviewClient::new(channel).max_decoding_message_size(64 << 20);
        let mut stream = client
            .stream_frames(proto::StreamFramesRequest { view: a.view.clone(), encoding: encoding as i32, jpeg_quality: a.quality })
            .await
            .map_err(|s| anyhow::anyhow!("{}: {}", s.code(), s.message()))?
            .into_inner();
        for k in 0..a.frames {
            let Some(f) = stream.message().await.map_err(|s| anyhow::anyhow!("{}: {}", s.code(), s.message()))? else {
                bail!("the server ended the stream after {k} frames");
            };
            let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
            let latency_ms = now.saturating_sub(f.capture_unix_ns) as f64 / 1e6;
            let path = if let Some(file) = &mut h264_out {
                use std::io::Write;
                if k == 0 && !f.keyframe {
                    bail!("the server's first H.264 frame is not an IDR (a stream must start at one)");
                }
                file.write_all(&f.data).with_context(|| format!("writing {}", a.out.display()))?;
                a.out.clone()
            } else if f.encoding == Encoding::Rgb8 as i32 {
                let p = a.out.join(format!("frame_{k:05}.png"));
                crate::image_io::write(&p, f.width, f.height, 3, &f.data)?;
                p
            } else {
                let p = a.out.join(format!("frame_{k:05}.jpg"));
                std::fs::write(&p, &f.data)?;
                p
            };
            println!(
                "frame {k} seq={} view={} reason={} signal={} {}x{} bytes={} keyframe={} missed={} latency_ms={latency_ms:.2} server_latency_ms={:.2} -> {}",
                f.sequence,
                f.view,
                f.reason,
                proto::Signal::try_from(f.signal).map_or("unknown", |s| s.as_str_name()).trim_start_matches("SIGNAL_").to_lowercase(),
                f.width,
                f.height,
                f.data.len(),
                f.keyframe,
                f.missed,
                f.server_latency_us as f64 / 1e3,
                path.display()
            );
        }
        Ok::<(), anyhow::Error>(())
    })?;
    Ok(ExitCode::SUCCESS)
}
