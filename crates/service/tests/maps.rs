//! `[service] map_step`: with 0 (the default) the service restores from fixed-point maps, with
//! N from subsampled maps with a node every N pixels — its RGB8 frames are, byte for byte, the
//! offline restore of the same camera image through `MapBuilder::fixed_map` or
//! `MapBuilder::sub_map(N)` of the same view. The two maps' restores differ (checked), so the
//! comparison tells which map the service used.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use common::{config, start_with};
use mirrorview_restore::{remap, ImageMut, ImageRef, Interp, MapBuilder, MapRef, PixelFormat};
use mirrorview_service::proto::{Encoding, StreamFramesRequest};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_come_from_the_configured_map() {
    let mut cfg = config(30);
    assert_eq!(cfg.service.map_step, 0, "fixed-point maps by default");
    // The still source's image, as the service reads it.
    let path = cfg.service.source.strip_prefix("still:").unwrap().rsplit_once('@').unwrap().0.to_owned();
    let cam = image::open(&path).unwrap().to_rgb8();
    let src = ImageRef::packed(cam.width(), cam.height(), PixelFormat::Rgb8, cam.as_raw()).unwrap();
    let r = cfg.optics.build().unwrap();
    let fill = cfg.service.fill;
    let offline = |view: &str, step: u32| {
        let v = r.views.iter().find(|v| v.name == view).unwrap();
        let b = MapBuilder::new(&r.rig, v, &r.mount);
        let g = b.geometry();
        let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
        let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out).unwrap();
        match step {
            0 => remap(&src, MapRef::Fixed(&b.fixed_map()), Interp::Bilinear, fill, &mut dst).unwrap(),
            s => remap(&src, MapRef::Sub(&b.sub_map(s)), Interp::Bilinear, fill, &mut dst).unwrap(),
        }
        out
    };
    for step in [0, 8, 5] {
        cfg.service.map_step = step;
        let mut s = start_with(&cfg).await;
        for view in ["panorama", "reverse"] {
            let want = offline(view, step);
            if step != 0 {
                assert_ne!(want, offline(view, 0), "{view}: the sub{step} and fixed restores are the same");
            }
            let mut st = s.frames(view, Encoding::Rgb8).await;
            let f = st.message().await.unwrap().expect("a frame");
            drop(st);
            assert!(
                f.data[..] == want[..],
                "{view}, map_step {step}: not the offline restore through its map"
            );
        }
        s.shutdown().await;
    }
}

/// Subsampled maps on the planes route (`jpeg_from_planes`: restored straight into YUV 4:2:0
/// planes): the served JPEG is byte for byte the JPEG of the offline restore through
/// `sub_map(8)`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn subsampled_maps_on_the_planes_route() {
    let mut cfg = config(30);
    cfg.service.map_step = 8;
    cfg.service.jpeg_from_planes = true;
    let path = cfg.service.source.strip_prefix("still:").unwrap().rsplit_once('@').unwrap().0.to_owned();
    let cam = image::open(&path).unwrap().to_rgb8();
    let src = ImageRef::packed(cam.width(), cam.height(), PixelFormat::Rgb8, cam.as_raw()).unwrap();
    let r = cfg.optics.build().unwrap();
    let v = r.views.iter().find(|v| v.name == "panorama").unwrap();
    let b = MapBuilder::new(&r.rig, v, &r.mount);
    let (w, h) = (b.geometry().width, b.geometry().height);
    assert_eq!(w % 16, 0, "the planes route needs a width that is a multiple of 16");
    let mut rgb = vec![0u8; 3 * (w * h) as usize];
    let mut dst = ImageMut::packed(w, h, PixelFormat::Rgb8, &mut rgb).unwrap();
    remap(&src, MapRef::Sub(&b.sub_map(8)), Interp::Bilinear, cfg.service.fill, &mut dst).unwrap();
    let mut c = turbojpeg::Compressor::new().unwrap();
    c.set_quality(80).unwrap();
    c.set_subsamp(turbojpeg::Subsamp::Sub2x2).unwrap();
    let img = turbojpeg::Image {
        pixels: &rgb[..],
        width: w as usize,
        pitch: 3 * w as usize,
        height: h as usize,
        format: turbojpeg::PixelFormat::RGB,
    };
    let want = c.compress_to_vec(img).unwrap();
    let mut s = start_with(&cfg).await;
    let req =
        StreamFramesRequest { view: "panorama".into(), encoding: Encoding::Jpeg as i32, jpeg_quality: 80 };
    let mut st = s.client.stream_frames(req).await.unwrap().into_inner();
    let f = st.message().await.unwrap().expect("a frame");
    drop(st);
    assert!(f.data[..] == want[..], "the served JPEG is not the sub8 restore's JPEG");
    s.shutdown().await;
}

/// A `map_step` outside 0 and 2..=64 is refused at start, naming the key and the range.
#[test]
fn a_map_step_out_of_range_is_refused() {
    for bad in [1, 65, 1000] {
        let mut cfg = config(30);
        cfg.service.map_step = bad;
        let err = mirrorview_service::Service::new(&cfg).err().expect("refused").to_string();
        assert!(
            err.contains("service.map_step") && err.contains("[2, 64]") && err.contains(&bad.to_string()),
            "{bad}: {err}"
        );
    }
}
