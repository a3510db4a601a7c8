//! Two cameras in one service, against two vivid devices in the test bed
//! (`VIVID_PARAMS="n_devs=2 node_types=0x1,0x1" tests/vm/cargo-test -p mirrorview --test vivid_two`;
//! scripts/test runs it): deploy/two-cameras.toml with its cameras on /dev/video0 (left) and
//! /dev/video1 (right). Both units stream at once, each view from its own camera (the two vivid
//! instances show different test patterns), and unplugging the right camera (vivid's
//! `disconnect` control) shows NO SIGNAL on its views only, until it is back.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding, Signal};

mod common;
use common::{repo, Server};

fn ctl(dev: &str, arg: &str) {
    let ok = Command::new("v4l2-ctl").args(["-d", dev, "-c", arg]).status().unwrap().success();
    assert!(ok, "v4l2-ctl -d {dev} -c {arg}");
}

fn mean(f: &proto::Frame) -> f64 {
    f.data.iter().map(|&b| f64::from(b)).sum::<f64>() / f.data.len() as f64
}

async fn live_frame(c: &mut MirrorviewClient<tonic::transport::Channel>, view: &str) -> proto::Frame {
    let req =
        proto::StreamFramesRequest { view: view.into(), encoding: Encoding::Rgb8 as i32, jpeg_quality: 0 };
    let mut st = c.stream_frames(req).await.unwrap().into_inner();
    loop {
        let f = tokio::time::timeout(Duration::from_secs(60), st.message())
            .await
            .expect("a frame in time")
            .unwrap()
            .unwrap();
        if f.signal == Signal::Live as i32 {
            return f;
        }
    }
}

#[test]
#[ignore = "needs two vivid devices: run in the test bed (VIVID_PARAMS=\"n_devs=2 node_types=0x1,0x1\")"]
fn two_cameras_stream_at_once_each_from_its_own_device() {
    assert!(Path::new("/dev/video1").exists(), "two vivid devices (n_devs=2)");
    // Different pictures: 75 % colour bars on the left camera, solid white on the right one.
    ctl("/dev/video0", "test_pattern=0");
    ctl("/dev/video1", "test_pattern=6"); // "100% White"
    let text = std::fs::read_to_string(repo("deploy/two-cameras.toml"))
        .unwrap()
        .replace("/dev/mirrorview-left", "/dev/video0")
        .replace("/dev/mirrorview-right", "/dev/video1")
        .replace("source = \"socketcan:can0\"", "source = \"socketcan:vcan0\"")
        .replace("dbc = \"can/body.dbc\"", &format!("dbc = {:?}", repo("deploy/can/body.dbc")));
    let cfg = std::env::temp_dir().join(format!("mirrorview-two-{}.toml", std::process::id()));
    std::fs::write(&cfg, text).unwrap();
    let server = Server::start(&cfg);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let mut c = server.client().await;
        let left = live_frame(&mut c, "left-blindspot-left").await;
        let right = live_frame(&mut c, "right-blindspot-right").await;
        let (ml, mr) = (mean(&left), mean(&right));
        assert!(mr > ml + 20.0, "the right view comes from the white camera: left {ml:.1}, right {mr:.1}");
        let st = c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
        let units: Vec<(&str, &str)> =
            st.units.iter().map(|u| (u.name.as_str(), u.capture_state.as_str())).collect();
        assert_eq!(units, [("left", "running"), ("right", "running")], "{:?}", st.units);
        assert!(st.units[1].source.contains("/dev/video1"), "{}", st.units[1].source);
        // The right camera is unplugged: vivid's `disconnect` control acts as a USB disconnect of
        // that one instance (both instances share one platform device, so unbinding would take
        // both away). The node comes back once every handle on it is closed, i.e. once the
        // service lets go of the lost device; the right views show NO SIGNAL meanwhile and then
        // go live again, and the left camera never stops.
        let faults_before = (st.units[0].capture_faults, st.units[1].capture_faults);
        let req = proto::StreamFramesRequest {
            view: "right-blindspot-right".into(),
            encoding: Encoding::Jpeg as i32,
            jpeg_quality: 0,
        };
        let mut st_r = c.stream_frames(req).await.unwrap().into_inner();
        let next = |f: Option<proto::Frame>| f.expect("the stream goes on");
        let first =
            next(tokio::time::timeout(Duration::from_secs(30), st_r.message()).await.unwrap().unwrap());
        assert_eq!(first.signal, Signal::Live as i32);
        ctl("/dev/video1", "disconnect=1");
        let mut lost = None;
        let mut back = None;
        while back.is_none() {
            let f =
                next(tokio::time::timeout(Duration::from_secs(30), st_r.message()).await.unwrap().unwrap());
            match (f.signal == Signal::Live as i32, &lost) {
                (false, None) => lost = Some(f),
                (true, Some(_)) => back = Some(f),
                _ => {}
            }
        }
        let (lost, back) = (lost.unwrap(), back.unwrap());
        assert_eq!(lost.signal, Signal::Lost as i32, "the unplugged camera's view says NO SIGNAL");
        assert!(back.sequence > first.sequence, "the right unit's sequence continues after the reconnect");
        let l2 = live_frame(&mut c, "left-blindspot-left").await;
        assert!(l2.sequence > left.sequence, "the left camera streams on");
        let st = c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
        assert_eq!(st.units[0].capture_state, "running");
        assert_eq!(st.units[1].capture_state, "running");
        assert_eq!(
            st.units[0].capture_faults, faults_before.0,
            "the left unit saw no fault: {:?}",
            st.units[0]
        );
        assert!(
            st.units[1].capture_faults > faults_before.1,
            "the right unit's fault is counted: {:?}",
            st.units[1]
        );
    });
    drop(server);
    // As found: vivid's default pattern on both, no config left behind.
    ctl("/dev/video1", "test_pattern=0");
    let _ = std::fs::remove_file(&cfg);
}
