//! V4L2 capture against a real driver, vivid, in the test bed (`tests/vm/cargo-test -p mirrorview
//! --test vivid`; scripts/test runs it). Ignored elsewhere: they need /dev/video0 from vivid and
//! root (sysfs unbind/bind, v4l2-ctl). Each test leaves vivid as it found it; run one at a time.
//!
//! What they check: format negotiation (YUYV, RGB24, GREY; MJPEG, which vivid lacks, is refused
//! with the list of what it offers), 60 frames with increasing sequence numbers and moving
//! content, `mirrorview serve` from /dev/video0 to a gRPC client, the device unbound and rebound
//! mid-stream (clients see "no signal", the stream recovers), a stall and a frozen image.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding, Signal};
use serde_json::Value;

mod common;
use common::{repo, Server, BIN};

const DEV: &str = "/dev/video0";
const DRIVER: &str = "/sys/bus/platform/drivers/vivid";

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mirrorview-vivid-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

/// `mirrorview serve` with the paper's optics and views on `source`, on a free loopback port.
fn serve(source: &str) -> Server {
    let optics = std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap();
    let cfg = tmp(&format!("serve-{}.toml", source.len()));
    std::fs::write(&cfg, format!("{optics}\n[service]\nsource = {source:?}\n")).unwrap();
    Server::start(&cfg)
}

fn ctl(args: &[&str]) {
    let out = Command::new("v4l2-ctl").arg("-d").arg(DEV).args(args).output().expect("v4l2-ctl (v4l-utils)");
    assert!(out.status.success(), "v4l2-ctl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

fn wait_for(what: &str, secs: u64, cond: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    while !cond() {
        assert!(Instant::now() < deadline, "{what}: not within {secs} s");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Unbinds vivid's platform device (as if the camera were unplugged); binds it again when dropped
/// if the test did not (so a failing test leaves the device for the next one).
fn unbind() -> Unplugged {
    std::fs::write(format!("{DRIVER}/unbind"), "vivid.0").expect("unbinding vivid (root, in the test bed)");
    wait_for("/dev/video0 gone", 10, || !Path::new(DEV).exists());
    Unplugged
}

struct Unplugged;

impl Drop for Unplugged {
    fn drop(&mut self) {
        if !Path::new(DEV).exists() {
            let _ = std::fs::write(format!("{DRIVER}/bind"), "vivid.0");
        }
    }
}

/// Restores a vivid control to its default when dropped.
struct Control(&'static str, &'static str);

impl Control {
    fn set(name: &'static str, value: &str, default: &'static str) -> Control {
        ctl(&["-c", &format!("{name}={value}")]);
        Control(name, default)
    }
}

impl Drop for Control {
    fn drop(&mut self) {
        if Path::new(DEV).exists() {
            let _ =
                Command::new("v4l2-ctl").args(["-d", DEV, "-c", &format!("{}={}", self.0, self.1)]).status();
        }
    }
}

/// Binds it again (plugged back in); its controls are back at their defaults.
fn bind() {
    std::fs::write(format!("{DRIVER}/bind"), "vivid.0").expect("binding vivid");
    wait_for("/dev/video0 back", 10, || Path::new(DEV).exists());
}

fn capture(source: &str, frames: u32, raw: Option<&Path>) -> (Vec<Value>, String, bool) {
    let mut cmd = Command::new(BIN);
    cmd.args(["capture", "--source", source, "--frames", &frames.to_string(), "--timeout-s", "120"]);
    if let Some(r) = raw {
        cmd.arg("--raw").arg(r);
    }
    let out = cmd.output().unwrap();
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|v| v.get("sequence").is_some())
        .collect();
    (lines, String::from_utf8_lossy(&out.stderr).into_owned(), out.status.success())
}

#[test]
#[ignore = "needs vivid: run in the test bed (tests/vm/cargo-test -p mirrorview --test vivid)"]
fn negotiates_yuyv_rgb24_grey_and_refuses_mjpeg_with_the_offer() {
    let out = Command::new(BIN).args(["devices", "--json"]).output().unwrap();
    assert!(out.status.success());
    let list: Value = serde_json::from_slice(&out.stdout).unwrap();
    let vivid = list.as_array().unwrap().iter().find(|d| d["path"] == DEV).expect("vivid listed");
    assert_eq!(vivid["driver"], "vivid");
    assert!(vivid["modes"]
        .as_array()
        .unwrap()
        .iter()
        .any(|m| m["fourcc"] == "YUYV" && m["width"] == 640 && m["format"] == "yuyv"));

    for (spec, format, stride) in [
        ("format=yuyv", "Yuyv", 640),
        ("format=rgb24", "Rgb8", 960),
        ("format=grey", "Rgb8", 960), // GREY expanded to RGB
        ("fps=30", "Yuyv", 640),      // no format: YUYV has the highest rate, and wins ties
    ] {
        let (frames, err, ok) = capture(&format!("v4l2:{DEV}@size=320x180,{spec}"), 3, None);
        assert!(ok, "{spec}: {err}");
        assert_eq!(frames.len(), 3, "{spec}");
        for f in &frames {
            assert_eq!(
                (f["format"].as_str(), f["stride"].as_u64()),
                (Some(format), Some(stride)),
                "{spec}: {f}"
            );
            assert_eq!((f["width"].as_u64(), f["height"].as_u64()), (Some(320), Some(180)));
        }
        if spec == "format=grey" {
            // Gray expanded: every pixel has R = G = B.
            let raw = tmp("grey.rgb");
            let (_, err, ok) = capture(&format!("v4l2:{DEV}@size=320x180,{spec}"), 1, Some(&raw));
            assert!(ok, "{err}");
            let b = std::fs::read(&raw).unwrap();
            assert!(b.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]));
        }
    }
    let (_, err, ok) = capture(&format!("v4l2:{DEV}@format=mjpeg,size=320x180"), 1, None);
    assert!(!ok);
    assert!(err.contains("cannot capture mjpeg 320x180; the device offers: YUYV 320x180 ("), "{err}");
    assert!(err.contains("also, not captured by mirrorview: UYVY"), "{err}");
    let (_, err, ok) = capture(&format!("v4l2:{DEV}@size=640x480,fps=30"), 1, None);
    assert!(!ok);
    assert!(
        err.contains("640x480 (1/2/4/5/10/12.5/15/25 fps)"),
        "vivid's webcam input tops out at 25 fps there: {err}"
    );
    let (_, err, ok) = capture("v4l2:card=no-such-camera", 1, None);
    assert!(
        !ok && err
            .contains("no camera with card name \"no-such-camera\"; present: /dev/video0 (card \"vivid\""),
        "{err}"
    );
}

/// The shift (px) that best maps row `a` onto row `b`, and the fraction of pixels it matches.
fn best_shift(a: &[u8], b: &[u8]) -> (i64, f64) {
    let n = a.len() as i64;
    let mut best = (0, 0.0);
    for dx in -64..=64i64 {
        let (mut hit, mut all) = (0, 0);
        for x in 64..n - 64 {
            all += 1;
            if a[(x - dx) as usize] == b[x as usize] {
                hit += 1;
            }
        }
        let r = f64::from(hit) / f64::from(all);
        if r > best.1 {
            best = (dx, r);
        }
    }
    best
}

#[test]
#[ignore = "needs vivid: run in the test bed (tests/vm/cargo-test -p mirrorview --test vivid)"]
fn sixty_frames_with_increasing_sequence_and_moving_content() {
    let moving = Control::set("horizontal_movement", "5", "3"); // "Move Right"; default "No Movement"
    let raw = tmp("moving.yuyv");
    let (w, h) = (640usize, 480usize);
    let (frames, err, ok) = capture(&format!("v4l2:{DEV}@format=yuyv,size={w}x{h}"), 60, Some(&raw));
    drop(moving);
    assert!(ok, "{err}");
    assert_eq!(frames.len(), 60);
    let seq: Vec<u64> = frames.iter().map(|f| f["sequence"].as_u64().unwrap()).collect();
    assert!(seq.windows(2).all(|p| p[1] > p[0]), "strictly increasing: {seq:?}");
    let dropped = seq[59] - seq[0] - 59;
    assert_eq!(frames[59]["dropped_so_far"].as_u64(), Some(dropped), "gaps are counted as drops");
    // Timestamps from the driver: increasing, and not in the future.
    let ts: Vec<u64> = frames.iter().map(|f| f["capture_unix_ns"].as_u64().unwrap()).collect();
    assert!(ts.windows(2).all(|p| p[1] > p[0]), "{ts:?}");
    let bytes = std::fs::read(&raw).unwrap();
    assert_eq!(bytes.len(), 60 * w * h * 2);
    // Moving content: a row below the on-screen text of frame k+1 is frame k's shifted right
    // (luma samples; vivid moves the pattern a few px per frame period).
    let luma_row = |k: usize, y: usize| -> Vec<u8> {
        let f = &bytes[k * w * h * 2..][..w * h * 2];
        f[y * w * 2..][..w * 2].iter().step_by(2).copied().collect()
    };
    let mut shifts = Vec::new();
    for k in 0..59 {
        let (dx, r) = best_shift(&luma_row(k, 400), &luma_row(k + 1, 400));
        assert!(r > 0.9, "frame {k}→{}: best shift {dx} px matches only {r:.2}", k + 1);
        shifts.push(dx);
    }
    assert!(shifts.iter().all(|&d| d > 0), "moving right every frame: {shifts:?}");
}

async fn stream(c: &mut MirrorviewClient<tonic::transport::Channel>) -> tonic::Streaming<proto::Frame> {
    let req = proto::StreamFramesRequest {
        view: "panorama".into(),
        encoding: Encoding::Rgb8 as i32,
        jpeg_quality: 0,
    };
    c.stream_frames(req).await.unwrap().into_inner()
}

/// Reads frames until one satisfies `pred`, at most `secs`; returns it and the ones before.
async fn until(
    st: &mut tonic::Streaming<proto::Frame>,
    secs: u64,
    what: &str,
    pred: impl Fn(&proto::Frame) -> bool,
) -> (proto::Frame, Vec<proto::Frame>) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    let mut seen = Vec::new();
    loop {
        let f = tokio::time::timeout_at(deadline, st.message())
            .await
            .unwrap_or_else(|_| panic!("{what}: not within {secs} s"))
            .unwrap()
            .expect("stream open");
        if pred(&f) {
            return (f, seen);
        }
        seen.push(f);
    }
}

async fn status(c: &mut MirrorviewClient<tonic::transport::Channel>) -> proto::Status {
    c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner()
}

fn live(f: &proto::Frame) -> bool {
    f.signal == Signal::Live as i32
}

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

#[test]
#[ignore = "needs vivid: run in the test bed (tests/vm/cargo-test -p mirrorview --test vivid)"]
fn serve_from_video0_survives_the_camera_unplugged_and_back() {
    rt().block_on(async {
        // The shipped camera config, as a user would start it.
        let srv = Server::start(&repo("deploy/serve-camera.toml"));
        let mut c = srv.client().await;
        let mut st = stream(&mut c).await;
        let (first, _) = until(&mut st, 60, "a live frame", live).await;
        assert_eq!((first.width, first.height, first.view.as_str()), (640, 360, "panorama"));
        assert_eq!(first.data.len(), 640 * 360 * 3);
        let (next, _) = until(&mut st, 30, "a second live frame", live).await;
        assert!(next.sequence > first.sequence);
        let s = status(&mut c).await;
        assert_eq!(s.units[0].capture_state, "running", "{s:?}");
        assert!(s.units[0].source.contains("\"vivid\", yuyv 640x480 at 25 fps"), "{}", s.units[0].source);

        let unplugged = unbind();
        let (gone, _) = until(&mut st, 30, "a no-signal frame after unbinding", |f| !live(f)).await;
        assert!(
            [Signal::Lost as i32, Signal::NoCamera as i32].contains(&gone.signal),
            "lost, or already looking for it again: {gone:?}"
        );
        assert!(gone.sequence >= next.sequence, "a no-signal frame carries the last live sequence");
        until(&mut st, 30, "no camera while unbound", |f| f.signal == Signal::NoCamera as i32).await;
        let s = status(&mut c).await;
        assert_eq!(s.units[0].capture_state, "no camera", "{s:?}");

        bind();
        drop(unplugged);
        let (back, _) = until(&mut st, 60, "live again after rebinding", live).await;
        assert!(back.sequence > next.sequence, "sequence continues across the reconnect");
        let s = status(&mut c).await;
        assert_eq!(s.units[0].capture_state, "running");
        let states: Vec<&str> = s.units[0].capture_events.iter().map(|e| e.state.as_str()).collect();
        let i = states.iter().position(|&x| x == "no signal").unwrap_or_else(|| panic!("{states:?}"));
        let j = states[i..].iter().position(|&x| x == "no camera").map(|j| i + j).expect("then no camera");
        assert!(states[j..].contains(&"running"), "then running: {states:?}");
        assert!(s.units[0].capture_faults >= 1);
    });
}

#[test]
#[ignore = "needs vivid: run in the test bed (tests/vm/cargo-test -p mirrorview --test vivid)"]
fn serve_starts_without_a_camera_and_picks_it_up_when_it_appears() {
    let unplugged = unbind();
    rt().block_on(async {
        let srv = serve("v4l2:card=vivid@size=640x480");
        let mut c = srv.client().await;
        let mut st = stream(&mut c).await;
        let (f, _) = until(&mut st, 30, "a frame", |_| true).await;
        assert_eq!(f.signal, Signal::NoCamera as i32);
        let s = status(&mut c).await;
        assert_eq!(s.units[0].capture_state, "no camera");
        assert!(
            s.units[0].capture_detail.contains("no camera with card name \"vivid\""),
            "{}",
            s.units[0].capture_detail
        );
        bind();
        drop(unplugged);
        until(&mut st, 60, "live once vivid is there", live).await;
        assert_eq!(status(&mut c).await.units[0].capture_state, "running");
    });
}

#[test]
#[ignore = "needs vivid: run in the test bed (tests/vm/cargo-test -p mirrorview --test vivid)"]
fn a_stall_and_a_frozen_image_are_reported_and_never_shown_as_live() {
    rt().block_on(async {
        let srv = serve(&format!("v4l2:{DEV}@stall_ms=400,freeze_frames=8"));
        let mut c = srv.client().await;
        let mut st = stream(&mut c).await;
        until(&mut st, 60, "live", live).await;
        let dropped0 = status(&mut c).await.units[0].frames_dropped_by_source;

        // vivid keeps every buffer: no frame at all.
        let dropping = Control::set("percentage_of_dropped_buffers", "100", "0");
        until(&mut st, 30, "stalled", |f| f.signal == Signal::Stalled as i32).await;
        let s = status(&mut c).await;
        assert_eq!(s.units[0].capture_state, "stalled", "{s:?}");
        assert!(s.units[0].capture_detail.contains("no frame for"), "{}", s.units[0].capture_detail);
        drop(dropping);
        until(&mut st, 30, "live after the stall", live).await;
        let s = status(&mut c).await;
        assert!(
            s.units[0].frames_dropped_by_source > dropped0,
            "vivid counted the frames it kept back: {} → {}",
            dropped0,
            s.units[0].frames_dropped_by_source
        );

        // No moving test pattern, no on-screen text: every frame identical.
        let still = Control::set("osd_text_mode", "2", "0");
        let (frozen, before) = until(&mut st, 60, "frozen", |f| f.signal == Signal::Frozen as i32).await;
        assert!(before.iter().all(live), "live until frozen");
        assert!(
            frozen.data.chunks_exact(3).any(|p| p == [255, 255, 255]),
            "the no-signal image, not the stale one"
        );
        let s = status(&mut c).await;
        assert_eq!(s.units[0].capture_state, "frozen", "{s:?}");
        drop(still);
        until(&mut st, 30, "live once the image changes", live).await;
        let states: Vec<String> =
            status(&mut c).await.units[0].capture_events.iter().map(|e| e.state.clone()).collect();
        assert!(
            states.ends_with(&["stalled".into(), "running".into(), "frozen".into(), "running".into()]),
            "{states:?}"
        );
    });
}
