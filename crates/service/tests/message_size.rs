//! A frame beyond `service.max_message_bytes` ends its stream with RESOURCE_EXHAUSTED naming the
//! limit. (A test binary of its own: restoring an 8-megapixel view is heavy, and the frame-rate
//! tests in security.rs must not compete with it.)
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::Duration;

use common::*;
use mirrorview_service::proto::{self, Encoding};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_beyond_max_message_bytes_ends_the_stream_with_a_clear_error() {
    // A 4096×2048 RGB8 view is 25 MB: beyond 16 MiB. (2 fps: restoring 8 Mpx per frame must not
    // starve the tests running beside it.)
    let mut cfg = config(2);
    cfg.optics.views[0].width = 4096;
    cfg.optics.views[0].height = 2048;
    let mut s = start_with(&cfg).await;
    let req = proto::StreamFramesRequest {
        view: "panorama".into(),
        encoding: Encoding::Rgb8 as i32,
        jpeg_quality: 0,
    };
    let mut st = s.client.stream_frames(req).await.unwrap().into_inner();
    let e = tokio::time::timeout(Duration::from_secs(30), st.message()).await.expect("in time").unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
    assert!(
        e.message().contains("panorama frame of 25165824 bytes exceeds service.max_message_bytes = 16777216"),
        "{}",
        e.message()
    );
    s.shutdown().await;
}
