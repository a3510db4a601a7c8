//! H.264 streams (`ENCODING_H264`) over a real gRPC client: the access units decode in order to
//! the view they announce, a client starts at an IDR, clients joining together share one IDR
//! under the rate limit, a client that missed frames resumes at the next IDR, `auto` switching
//! to a view of another size starts a new stream, the no-signal picture comes in the same
//! stream, and what the encoder does is in GetStatus. Counted from the frames themselves
//! (sequence numbers, `missed`, capture times), never from the wall clock.
#![cfg(feature = "h264")]
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::collections::HashMap;
use std::time::Duration;

use common::{config_with_source, repo, start_with, until};
use mirrorview_service::h264::nal_types;
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Gear, ServiceConfig, VehicleInput};
use tonic::transport::Channel;

/// Frames of the highway scene at six moments 0.1 s apart (a moving vehicle), rendered once
/// per test binary into a folder for a `dir:` source; `noisy`: with noise of ±8 levels added
/// to every channel (a new pattern each frame, so that P-frames are large).
fn moving_frames(noisy: bool) -> std::path::PathBuf {
    static DIRS: std::sync::Mutex<Vec<(bool, std::path::PathBuf)>> = std::sync::Mutex::new(Vec::new());
    let mut dirs = DIRS.lock().unwrap();
    if let Some((_, d)) = dirs.iter().find(|(n, _)| *n == noisy) {
        return d.clone();
    }
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-h264-{}-{noisy}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scene = mirrorview_sim::SceneConfig::load(&repo("deploy/scenes/highway-blindspot.toml")).unwrap();
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    for k in 0..6 {
        let mut img = scene.render(4.0 + 0.1 * f64::from(k), 0).0;
        if noisy {
            for v in &mut img.rgb {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *v = (i32::from(*v) + (state % 17) as i32 - 8).clamp(0, 255) as u8;
            }
        }
        let p = dir.join(format!("f{k}.png"));
        image::save_buffer(&p, &img.rgb, img.width, img.height, image::ExtendedColorType::Rgb8).unwrap();
    }
    dirs.push((noisy, dir.clone()));
    dir
}

/// The paper's views from the moving frames at `fps` (source options after it, e.g.
/// `,stall_after=20`), with `[service.h264]` set to `h264` (TOML lines).
fn config(fps: u32, source_opts: &str, h264: &str) -> ServiceConfig {
    config_of(false, fps, source_opts, h264)
}

/// As [`config`], from the noisy frames if `noisy`.
fn config_of(noisy: bool, fps: u32, source_opts: &str, h264: &str) -> ServiceConfig {
    let mut cfg = config_with_source(&format!("dir:{}@{fps}{source_opts}", moving_frames(noisy).display()));
    let h: mirrorview_service::H264Section = toml::from_str(h264).unwrap();
    cfg.service.h264 = h;
    cfg
}

fn h264_req(view: &str) -> proto::StreamFramesRequest {
    proto::StreamFramesRequest { view: view.into(), encoding: Encoding::H264 as i32, jpeg_quality: 0 }
}

/// A decoder of one client's stream (OpenH264's: the structural check; tests/python decodes
/// with FFmpeg through PyAV, an independent decoder).
struct Decoder(openh264::decoder::Decoder);

impl Decoder {
    fn new() -> Self {
        Decoder(openh264::decoder::Decoder::new().unwrap())
    }

    /// Decodes one access unit: its picture's size and Y plane (rows packed).
    fn decode(&mut self, f: &proto::Frame) -> ((usize, usize), Vec<u8>) {
        use openh264::formats::YUVSource;
        let pic = self
            .0
            .decode(&f.data)
            .unwrap_or_else(|e| panic!("frame {} ({} bytes): {e}", f.sequence, f.data.len()))
            .unwrap_or_else(|| panic!("frame {}: no picture", f.sequence));
        let (w, h) = pic.dimensions();
        let stride = pic.strides().0;
        let y = (0..h).flat_map(|r| pic.y()[r * stride..r * stride + w].iter().copied()).collect();
        ((w, h), y)
    }
}

/// Checks what every H.264 frame must be: the encoding, no JPEG quality, and `keyframe` exactly
/// when the access unit is an IDR led by its SPS and PPS (NAL types 7, 8, then 5).
fn check_frame(f: &proto::Frame) {
    assert_eq!((f.encoding, f.jpeg_quality), (Encoding::H264 as i32, 0));
    let types = nal_types(&f.data);
    if f.keyframe {
        assert_eq!(&types[..2], &[7, 8], "frame {}: SPS and PPS first: {types:?}", f.sequence);
        assert!(types[2..].iter().all(|&t| t == 5), "frame {}: IDR slices: {types:?}", f.sequence);
    } else {
        assert!(types.iter().all(|&t| t == 1), "frame {}: P slices only: {types:?}", f.sequence);
    }
}

/// The Y plane of RGB8 as the encoder sees it (libjpeg-turbo's full-range conversion).
fn luma(rgb: &[u8], w: u32, h: u32) -> Vec<u8> {
    let mut planes = vec![0; mirrorview_restore::Yuv420Layout { width: w, height: h }.len()];
    mirrorview_restore::yuv420_from_rgb(rgb, w, h, &mut planes).unwrap();
    planes.truncate((w * h) as usize);
    planes
}

fn stream_status(st: &proto::Status, view: &str) -> proto::StreamStatus {
    st.streams
        .iter()
        .find(|s| s.view == view && s.encoding == Encoding::H264 as i32)
        .cloned()
        .unwrap_or_else(|| panic!("no H.264 stream of {view} in {:?}", st.streams))
}

/// The stream starts at an IDR, the rest are P-frames that decode in order, and each decoded
/// picture is the view the RGB8 stream of the same capture shows: PSNR-Y ≥ 30 dB (OpenH264 at
/// the default 1 Mbit/s on these 640×360 frames measured 38–42 dB; 30 dB is where structure,
/// not just noise, would differ). The metadata is the JPEG frames'.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_h264_stream_decodes_to_the_view_it_announces() {
    let mut s = start_with(&config(10, "", "")).await;
    let mut rgb = s.frames("panorama", Encoding::Rgb8).await;
    let mut h = s.client.stream_frames(h264_req("panorama")).await.unwrap().into_inner();
    let rgb_task = tokio::spawn(async move {
        let mut by_seq = HashMap::new();
        for _ in 0..40 {
            let f = rgb.message().await.unwrap().unwrap();
            by_seq.insert(f.sequence, f.data);
        }
        by_seq
    });
    let mut dec = Decoder::new();
    let mut got = Vec::new();
    let mut last_seq = None;
    for k in 0..30 {
        let f = h.message().await.unwrap().unwrap();
        check_frame(&f);
        assert_eq!((f.view.as_str(), f.reason.as_str(), f.width, f.height), ("panorama", "fixed", 640, 360));
        assert_eq!(f.signal, proto::Signal::Live as i32);
        if k == 0 {
            assert!(f.keyframe, "the first frame is an IDR");
        }
        assert!(last_seq.is_none_or(|l| f.sequence > l), "sequences increase");
        last_seq = Some(f.sequence);
        let (size, y) = dec.decode(&f);
        assert_eq!(size, (640, 360));
        got.push((f.sequence, f.missed, y));
    }
    let by_seq = rgb_task.await.unwrap();
    let mut compared = 0;
    for (seq, _, y) in &got {
        if let Some(rgb) = by_seq.get(seq) {
            let db = mirrorview_restore::accuracy::psnr_plane(y, 640, &luma(rgb, 640, 360), 640, 360);
            assert!(db >= 30.0, "frame {seq}: {db:.1} dB");
            compared += 1;
        }
    }
    assert!(compared >= 10, "{compared} frames of both streams had the same capture");
    let st = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let ss = stream_status(&st, "panorama");
    assert_eq!((ss.bitrate_kbps, ss.jpeg_quality), (1000, 0));
    assert!(ss.keyframes >= 1 && ss.frames_published >= 30, "{ss:?}");
    let enc = ss.encode.unwrap();
    assert!(enc.samples >= 30 && enc.p50_us > 0 && enc.p50_us <= enc.p99_us, "{enc:?}");
    s.shutdown().await;
}

/// A client that joins a running stream gets an IDR first; clients joining together share one,
/// made no sooner than `min_idr_interval_ms` after the last: three clients joining right after
/// the first one's IDR all start at the same frame, published ≥ 2 s (less 10 ms: the publish
/// times are read from capture time + server latency, two clocks read µs apart) after it, and
/// the channel made exactly two IDRs (no interval IDR: keyframe_interval is 3600 frames).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_joining_together_share_one_rate_limited_idr() {
    let mut s = start_with(&config(10, "", "keyframe_interval = 3600\nmin_idr_interval_ms = 2000")).await;
    let mut a = s.client.stream_frames(h264_req("panorama")).await.unwrap().into_inner();
    let first = a.message().await.unwrap().unwrap();
    assert!(first.keyframe);
    let mut joined = Vec::new();
    for _ in 0..3 {
        joined.push(s.client.stream_frames(h264_req("panorama")).await.unwrap().into_inner());
    }
    let mut firsts = Vec::new();
    for st in &mut joined {
        let f = st.message().await.unwrap().unwrap();
        check_frame(&f);
        assert!(f.keyframe, "a joining client starts at an IDR");
        // It decodes on its own: the start of a stream.
        Decoder::new().decode(&f);
        firsts.push(f);
    }
    assert!(firsts.iter().all(|f| f.sequence == firsts[0].sequence), "one shared IDR");
    let published = |f: &proto::Frame| f.capture_unix_ns as i64 + 1000 * f.server_latency_us as i64;
    let dt_ms = (published(&firsts[0]) - published(&first)) as f64 / 1e6;
    assert!(dt_ms >= 1990.0, "the shared IDR came {dt_ms:.0} ms after the first");
    let st = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let ss = stream_status(&st, "panorama");
    assert_eq!((ss.subscribers, ss.keyframes), (4, 2), "{ss:?}");
    assert!(ss.idr_requests >= 1, "{ss:?}");
    drop((a, joined));
    s.shutdown().await;
}

/// A client that stops reading misses frames (latest frame wins: nothing queues for it beyond
/// the transport's buffers) and, reading again, resumes at an IDR: wherever `missed` grows, the
/// frame is a keyframe, and every frame it got decodes in order. From noisy frames at 8 Mbit/s
/// (~50 kB a frame: the buffers fill in a few dozen frames). Twice, each time pausing until
/// the channel has published enough to overflow the buffers between (the client's 16 KiB HTTP/2
/// window, hyper's ~400 KiB send buffer: 1 MiB in frames of the mean size seen, plus 20) —
/// counted from the server's publications, not from time.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_missed_frames_resumes_at_an_idr() {
    let s = start_with(&config_of(
        true,
        20,
        "",
        "bitrate_kbps = 8000\nkeyframe_interval = 3600\nmin_idr_interval_ms = 0",
    ))
    .await;
    let endpoint = Channel::from_shared(s.addr.clone()).unwrap().initial_stream_window_size(16 * 1024);
    let mut c = MirrorviewClient::new(endpoint.connect().await.unwrap());
    let mut status_c = s.client.clone();
    let mut st = c.stream_frames(h264_req("panorama")).await.unwrap().into_inner();
    let mut frames: Vec<proto::Frame> = Vec::new();
    for _ in 0..2 {
        for _ in 0..5 {
            frames.push(st.message().await.unwrap().unwrap());
        }
        let published = |st: proto::Status| stream_status(&st, "panorama").frames_published;
        let p0 = published(status_c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner());
        let mean = frames.iter().map(|f| f.data.len()).sum::<usize>() / frames.len();
        let need = (1 << 20) / mean.max(1) as u64 + 20;
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        loop {
            let p = published(status_c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner());
            if p >= p0 + need {
                break;
            }
            assert!(std::time::Instant::now() < deadline, "{} of {need} frames published in 120 s", p - p0);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let before = frames.last().unwrap().missed;
        for k in 0.. {
            let f = st.message().await.unwrap().unwrap();
            let skipped = f.missed > before;
            frames.push(f);
            if skipped {
                break;
            }
            assert!(k < need + 100, "no frame skipped after {k} frames");
        }
    }
    assert!(frames[0].keyframe);
    let mut dec = Decoder::new();
    let mut resumes = 0;
    for (k, f) in frames.iter().enumerate() {
        check_frame(f);
        if k > 0 && f.missed > frames[k - 1].missed {
            assert!(f.keyframe, "frame {} after {} missed: not an IDR", f.sequence, f.missed);
            resumes += 1;
        }
        dec.decode(f);
    }
    assert_eq!(resumes, 2);
    // The stream is left open and unread: the shutdown closes it (after its 5-s grace) rather
    // than wait for the client (the harness allows 10 s).
    s.shutdown().await;
    drop(st);
}

/// `auto` switching to a view of another size (the panorama, 640×360, to the reverse view,
/// 400×400) starts a new stream: its first frame is an IDR with the new size's SPS, and the
/// client's one decoder follows it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_switching_to_another_size_starts_at_an_idr() {
    let mut s = start_with(&config(10, "", "keyframe_interval = 3600")).await;
    let mut st = s.client.stream_frames(h264_req("auto")).await.unwrap().into_inner();
    let mut dec = Decoder::new();
    let f = st.message().await.unwrap().unwrap();
    assert!(f.keyframe && f.view == "panorama");
    assert_eq!(dec.decode(&f).0, (640, 360));
    s.vehicle
        .send(VehicleInput { gear: Gear::Reverse, source: "test".into(), ..VehicleInput::default() })
        .await
        .unwrap();
    let mut last = f;
    let f = loop {
        let f = st.message().await.unwrap().unwrap();
        check_frame(&f);
        if f.view == "reverse" {
            break f;
        }
        dec.decode(&f);
        assert!(f.missed == last.missed || f.keyframe, "resumed at an IDR");
        last = f;
    };
    assert!(f.keyframe, "the first frame of the new view is an IDR");
    assert_eq!((f.width, f.height, f.reason.as_str()), (400, 400, "reverse"));
    assert_eq!(dec.decode(&f).0, (400, 400));
    let f = until(&mut st, |f| !f.keyframe).await;
    assert_eq!(dec.decode(&f).0, (400, 400), "P-frames of the new size decode after its IDR");
    s.shutdown().await;
}

/// When the camera stalls, the NO SIGNAL picture comes in the same H.264 stream (one decoder
/// shows both): after the source's 20 frames, frames marked STALLED that decode in order after
/// the live ones.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_no_signal_picture_comes_in_the_same_stream() {
    let mut s = start_with(&config(20, ",stall_after=20,stall_ms=100", "")).await;
    let mut st = s.client.stream_frames(h264_req("panorama")).await.unwrap().into_inner();
    let mut dec = Decoder::new();
    let mut live = 0;
    let mut stalled = 0;
    let mut prev: Option<proto::Frame> = None;
    while stalled < 5 {
        let f = st.message().await.unwrap().unwrap();
        check_frame(&f);
        if prev.as_ref().is_none_or(|p| f.missed > p.missed) {
            assert!(f.keyframe, "a stream (re)starts at an IDR");
        }
        assert_eq!(dec.decode(&f).0, (640, 360));
        if f.signal == proto::Signal::Live as i32 {
            assert_eq!(stalled, 0, "no live frame after the stall");
            live += 1;
        } else {
            assert_eq!(f.signal, proto::Signal::Stalled as i32);
            stalled += 1;
        }
        prev = Some(f);
    }
    assert!(live >= 1, "live frames before the stall");
    s.shutdown().await;
}

/// An encoder that cannot keep up with the camera is reported: every encode longer than the
/// camera's frame period counts in `encodes_late`. The camera here delivers at 1000 fps (a 1-ms
/// period); the count must match the encode times the same status reports: at least half the
/// encodes when the median is over 1 ms, none when even the longest is under it — and some are
/// over it: the stream's first frame is an IDR (measured 10 ms in the test build, P-frames 1.6 ms
/// p50; an IDR of 640×360 under 1 ms would take an encoder an order of magnitude faster).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn encodes_longer_than_the_frame_period_are_counted_late() {
    let mut s = start_with(&config(1000, "", "")).await;
    let mut st = s.client.stream_frames(h264_req("panorama")).await.unwrap().into_inner();
    for _ in 0..20 {
        st.message().await.unwrap().unwrap();
    }
    let status = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    drop(st);
    let ss = stream_status(&status, "panorama");
    let enc = ss.encode.unwrap();
    assert!(enc.samples >= 20 && enc.samples < 1000, "{enc:?}");
    assert!(ss.encodes_late <= enc.samples, "{ss:?}");
    if enc.max_us <= 1000 {
        assert_eq!(ss.encodes_late, 0, "{ss:?}");
    }
    if enc.p50_us > 1000 {
        assert!(2 * ss.encodes_late >= enc.samples, "{ss:?}");
    }
    assert!(ss.encodes_late > 0, "no encode took over 1 ms: {ss:?}");
    s.shutdown().await;
}

/// What H.264 cannot do is refused by name: a JPEG quality with it, a snapshot in it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn h264_requests_it_cannot_serve_are_refused_by_name() {
    let mut s = start_with(&config(10, "", "")).await;
    let r = proto::StreamFramesRequest { jpeg_quality: 80, ..h264_req("panorama") };
    let e = s.client.stream_frames(r).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(
        e.message().contains("jpeg_quality = 80") && e.message().contains("bitrate_kbps"),
        "{}",
        e.message()
    );
    let r =
        proto::SnapshotRequest { view: "panorama".into(), encoding: Encoding::H264 as i32, jpeg_quality: 0 };
    let e = s.client.get_snapshot(r).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("snapshot") && e.message().contains("StreamFrames"), "{}", e.message());
    s.shutdown().await;
}

/// `[service.h264]` out of range is refused at start by its key, with the range.
#[test]
fn h264_settings_out_of_range_are_refused_by_key() {
    for (line, says) in [
        ("bitrate_kbps = 10", "service.h264.bitrate_kbps = 10: must be in 50..=50000"),
        ("keyframe_interval = 0", "service.h264.keyframe_interval = 0"),
        ("fps = 0.0", "service.h264.fps = 0"),
        ("effort = \"max\"", "service.h264.effort = \"max\""),
        ("min_idr_interval_ms = 20000", "service.h264.min_idr_interval_ms = 20000"),
    ] {
        let cfg = config(10, "", line);
        let e = mirrorview_service::Service::new(&cfg).err().unwrap_or_else(|| panic!("{line} accepted"));
        assert!(e.to_string().contains(says), "{line}: {e}");
    }
}
