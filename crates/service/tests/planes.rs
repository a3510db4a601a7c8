//! With `[service] jpeg_from_planes = true` the service's JPEG frames come from YUV 4:2:0 planes
//! (restored straight into them) and are byte for byte the JPEG of the RGB8 frame it serves for
//! the same view and camera frame: the planes route changes the cost, not one decoded pixel. Its own test binary, so the process-wide
//! count of AVX2 conversion steps belongs to this test alone.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use common::{config, start_with};
use mirrorview_restore::cpu::{avx2_available, yuv420_avx2_steps_run};
use mirrorview_service::proto::{self, Encoding};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jpeg_frames_from_planes_are_the_rgb_frames_jpeg() {
    // A still camera frame: every captured frame is the same image, so frames of different
    // sequences of one view are comparable.
    let mut cfg = config(30);
    assert!(!cfg.service.jpeg_from_planes, "off by default");
    // Off: JPEG frames come from RGB8 (no plane conversion runs).
    let mut s = start_with(&cfg).await;
    let before = yuv420_avx2_steps_run();
    let mut st = s.frames("panorama", Encoding::Jpeg).await;
    for _ in 0..3 {
        st.message().await.unwrap().expect("a frame");
    }
    drop(st);
    assert_eq!(yuv420_avx2_steps_run(), before, "planes were computed with jpeg_from_planes off");
    s.shutdown().await;
    cfg.service.jpeg_from_planes = true;
    let mut s = start_with(&cfg).await;
    for view in ["blindspot-right", "reverse", "panorama"] {
        for quality in [60, 80, 95] {
            let before = yuv420_avx2_steps_run();
            // JPEG only: the planes route (widths 480, 400, 640 are multiples of 16).
            let mut st = s
                .client
                .stream_frames(proto::StreamFramesRequest {
                    view: view.into(),
                    encoding: Encoding::Jpeg as i32,
                    jpeg_quality: quality,
                })
                .await
                .unwrap()
                .into_inner();
            let mut jpeg = None;
            for _ in 0..3 {
                jpeg = Some(st.message().await.unwrap().expect("a frame"));
            }
            drop(st);
            let jpeg = jpeg.unwrap();
            if avx2_available() {
                assert!(yuv420_avx2_steps_run() > before, "{view}: the JPEG frames did not come from planes");
            }
            // RGB8 only: the RGB route; encoded here as the service encodes RGB8.
            let mut raw = s.frames(view, Encoding::Rgb8).await;
            let rgb = raw.message().await.unwrap().unwrap();
            drop(raw);
            assert_eq!((rgb.width, rgb.height), (jpeg.width, jpeg.height));
            let mut c = turbojpeg::Compressor::new().unwrap();
            c.set_quality(quality as i32).unwrap();
            c.set_subsamp(turbojpeg::Subsamp::Sub2x2).unwrap();
            let (w, h) = (rgb.width as usize, rgb.height as usize);
            let img = turbojpeg::Image {
                pixels: &rgb.data[..],
                width: w,
                pitch: 3 * w,
                height: h,
                format: turbojpeg::PixelFormat::RGB,
            };
            let want = c.compress_to_vec(img).unwrap();
            assert!(
                jpeg.data[..] == want[..],
                "{view} q{quality}: the served JPEG is not the RGB8 frame's JPEG"
            );
        }
    }
    s.shutdown().await;
}
