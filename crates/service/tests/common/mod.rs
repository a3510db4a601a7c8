//! Test harness: a service on `127.0.0.1:0` with the paper's views, fed by a still frame of the
//! highway scene, and a real tonic client.
#![allow(clippy::unwrap_used, clippy::expect_used, dead_code)] // tests: a failed expectation is the report

use std::path::PathBuf;
use std::time::{Duration, Instant};

use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Service, ServiceConfig, VehicleInput};
use tokio::net::TcpListener;
use tonic::transport::Channel;

pub fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

/// A config serving the paper's views from a still frame of the highway scene at `fps`.
pub fn config(fps: u32) -> ServiceConfig {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-grpc-{}-{fps}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cam = dir.join("cam.png");
    if !cam.exists() {
        let scene = mirrorview_sim::SceneConfig::load(&repo("deploy/scenes/highway-blindspot.toml")).unwrap();
        let img = scene.render(4.0, 0).0;
        // Written beside and renamed: tests in parallel read it complete or not at all.
        let part = dir.join(format!("cam-{:?}.png", std::thread::current().id()).replace(['(', ')'], ""));
        image::save_buffer(&part, &img.rgb, img.width, img.height, image::ExtendedColorType::Rgb8).unwrap();
        std::fs::rename(&part, &cam).unwrap();
    }
    config_with_source(&format!("still:{}@{fps}", cam.display()))
}

/// The paper's views fed by `source`.
pub fn config_with_source(source: &str) -> ServiceConfig {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-grpc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let optics = std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap();
    let text = format!("{optics}\n[service]\nsource = {source:?}\n");
    // One file per call: tests of one binary run in parallel threads of one process, and a file
    // named by the source alone was rewritten by one test while another read it (CI saw it empty).
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = dir.join(format!("serve-{:x}-{call}.toml", xxh(source)));
    std::fs::write(&path, text).unwrap();
    ServiceConfig::load(&path).unwrap()
}

fn xxh(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

pub struct Running {
    pub client: MirrorviewClient<Channel>,
    pub addr: String,
    pub probe: mirrorview_service::Probe,
    pub vehicle: tokio::sync::mpsc::Sender<VehicleInput>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<mirrorview_service::Result<()>>,
}

pub async fn start(fps: u32) -> Running {
    start_with(&config(fps)).await
}

pub async fn start_with(cfg: &ServiceConfig) -> Running {
    let svc = Service::new(cfg).unwrap();
    let probe = svc.probe();
    let vehicle = svc.vehicle_input();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(svc.serve(listener, async move {
        let _ = stopped.await;
    }));
    let client = MirrorviewClient::connect(addr.clone()).await.unwrap().max_decoding_message_size(16 << 20);
    Running { client, addr, probe, vehicle, stop: Some(stop), task }
}

impl Running {
    /// Opens a frame stream of `view` in `encoding` at the server's default quality.
    pub async fn frames(&mut self, view: &str, encoding: Encoding) -> tonic::Streaming<proto::Frame> {
        let r = proto::StreamFramesRequest { view: view.into(), encoding: encoding as i32, jpeg_quality: 0 };
        self.client.stream_frames(r).await.unwrap().into_inner()
    }

    /// Asks the server to stop and waits for the graceful shutdown (streams end, capture stops).
    pub async fn shutdown(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(10), self.task)
            .await
            .expect("graceful shutdown")
            .unwrap()
            .unwrap();
    }
}

pub fn req(view: &str) -> proto::StreamFramesRequest {
    proto::StreamFramesRequest { view: view.into(), encoding: Encoding::Jpeg as i32, jpeg_quality: 0 }
}

/// Reads frames until one satisfies `pred` (10 s at most).
pub async fn until(
    st: &mut tonic::Streaming<proto::Frame>,
    pred: impl Fn(&proto::Frame) -> bool,
) -> proto::Frame {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let f =
            tokio::time::timeout_at(deadline.into(), st.message()).await.expect("in time").unwrap().unwrap();
        if pred(&f) {
            return f;
        }
    }
}

/// Polls `cond` until true (10 s at most).
pub async fn wait_until(cond: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !cond() {
        assert!(Instant::now() < deadline, "condition not reached in 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
