//! A capture thread that panics stops the service with an error naming the unit and the panic
//! (the process then exits non-zero, and systemd's `Restart=always` restarts it), instead of
//! serving a camera that no longer captures; the clients' streams end.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::Duration;

use common::*;
use mirrorview_capture::{Frame, FrameSource};
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::{Error, Service};
use tokio::net::TcpListener;

/// The configured source; once armed, `left` more frames, then the capture code panics, as a
/// bug in a source or a kernel would.
struct PanicsAfter {
    inner: Box<dyn FrameSource>,
    left: u32,
    armed: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl FrameSource for PanicsAfter {
    fn describe(&self) -> String {
        format!("{} (panics after {} frames)", self.inner.describe(), self.left)
    }
    fn size(&self) -> (u32, u32) {
        self.inner.size()
    }
    fn fps(&self) -> f64 {
        self.inner.fps()
    }
    fn next_frame(&mut self) -> mirrorview_capture::Result<Frame<'_>> {
        if self.armed.load(std::sync::atomic::Ordering::Relaxed) {
            if self.left == 0 {
                panic!("injected fault in the source");
            }
            self.left -= 1;
        }
        self.inner.next_frame()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_capture_thread_panic_stops_the_service_with_an_error() {
    let cfg = config(30);
    let mut svc = Service::new(&cfg).unwrap();
    let source =
        mirrorview_capture::open(&mirrorview_capture::SourceSpec::parse(&cfg.service.source).unwrap(), None)
            .unwrap();
    let armed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    svc.set_source(0, Box::new(PanicsAfter { inner: source, left: 10, armed: armed.clone() })).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    // The caller never asks to stop: the panic alone must end `serve`.
    let task = tokio::spawn(svc.serve(listener, std::future::pending()));
    let mut client = MirrorviewClient::connect(addr).await.unwrap();
    let mut stream = client.stream_frames(req("panorama")).await.unwrap().into_inner();
    // A frame first (the stream works), then the fault is armed: 10 more frames, then the panic.
    assert!(stream.message().await.unwrap().is_some(), "a frame before the fault");
    armed.store(true, std::sync::atomic::Ordering::Relaxed);
    let mut frames = 1;
    while let Ok(Some(_)) = stream.message().await {
        frames += 1;
    }
    assert!(frames >= 1, "the stream served the source's frames before the panic");
    // The first frame, at most one captured before arming was seen, then at most the 10 armed.
    assert!(frames <= 12, "{frames} frames from a source that panics 10 frames after arming");
    // A guard against a hang, not a speed assumption: the service stops on its own at once.
    let result = tokio::time::timeout(Duration::from_secs(60), task).await.expect("serve returned").unwrap();
    match result {
        Err(Error::CapturePanicked { unit, message }) => {
            assert_eq!(unit, cfg.service.unit_name);
            assert_eq!(message, "injected fault in the source");
        }
        other => panic!("serve returned {other:?}, not CapturePanicked"),
    }
}

#[test]
fn a_replacement_source_is_checked() {
    let cfg = config(30);
    let mut svc = Service::new(&cfg).unwrap();
    let open = || {
        mirrorview_capture::open(&mirrorview_capture::SourceSpec::parse(&cfg.service.source).unwrap(), None)
            .unwrap()
    };
    let e = svc.set_source(3, open()).unwrap_err().to_string();
    assert!(e.contains("unit = 3: must be in 0..1"), "{e}");
    assert!(svc.set_source(0, open()).is_ok());
}
