//! A camera that is not there: the service starts anyway, says "no camera" in GetStatus and
//! streams the no-signal frame (never nothing, never a stale image). Real code end to end: the
//! V4L2 source looks for a device node that does not exist. (Against a real device, vivid, the
//! VM tests in crates/cli/tests/vivid.rs cover loss, return, stalls and freezes.)
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report
#![cfg(target_os = "linux")]

mod common;

use common::*;
use mirrorview_service::proto::{self, Encoding, Signal};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missing_camera_is_reported_and_clients_see_no_signal() {
    let cfg = config_with_source("v4l2:/dev/mirrorview-test-no-such-camera");
    let mut s = start_with(&cfg).await;
    let mut st = s.frames("panorama", Encoding::Rgb8).await;
    let f = until(&mut st, |_| true).await;
    assert_eq!(f.signal, Signal::NoCamera as i32, "{f:?}");
    assert_eq!((f.width, f.height), (640, 360));
    // The no-signal image: a red border, a dark ground, white letters.
    let px = |x: u32, y: u32| &f.data[3 * (y * f.width + x) as usize..][..3];
    assert_eq!(px(0, 0), [200, 0, 0]);
    assert_eq!(px(40, 40), [24, 24, 24]);
    assert!(f.data.chunks_exact(3).any(|p| p == [255, 255, 255]));
    // Repeated while the camera is missing (new displays get it too).
    let g = until(&mut st, |_| true).await;
    assert_eq!(g.signal, Signal::NoCamera as i32);

    let status = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    assert_eq!(status.units[0].capture_state, "no camera", "{status:?}");
    assert!(
        status.units[0].capture_detail.contains("/dev/mirrorview-test-no-such-camera does not exist"),
        "{}",
        status.units[0].capture_detail
    );
    assert_eq!(status.units[0].frames_captured, 0);
    assert_eq!(status.units[0].capture_faults, 1, "starting → no camera is one fault");
    let states: Vec<&str> = status.units[0].capture_events.iter().map(|e| e.state.as_str()).collect();
    assert_eq!(states, ["no camera"]);
    s.shutdown().await;
}
