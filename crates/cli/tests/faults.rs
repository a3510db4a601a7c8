//! Fault injection on the host: a display client process killed (SIGKILL) in the middle of a raw
//! RGB8 stream. The service keeps serving another client without a gap and reports the fault in
//! GetStatus (`clients_gone`, `client_events`). (Camera removed and returned, vcan down and up:
//! the test bed's crates/cli/tests/vivid.rs and tests/vm/test_can.py.)
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mirrorview_service::proto::{self, Encoding};

mod common;
use common::{repo, Server, BIN};

#[test]
fn a_client_killed_mid_stream_is_reported_and_the_others_go_on() {
    let server = Server::start(&repo("deploy/serve-paper.toml"));
    let addr = server.addr.clone();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let mut c = server.client().await;
        let req = proto::StreamFramesRequest {
            view: "panorama".into(),
            encoding: Encoding::Jpeg as i32,
            jpeg_quality: 0,
        };
        let mut survivor = c.stream_frames(req).await.unwrap().into_inner();
        survivor.message().await.unwrap().unwrap();
        // The victim: a real client process on a raw RGB8 stream (big frames: one is always in flight).
        let out = std::env::temp_dir().join(format!("mirrorview-faults-{}", std::process::id()));
        let mut victim = Command::new(BIN)
            .args([
                "view",
                "--server",
                &addr,
                "--view",
                "blindspot-left",
                "--encoding",
                "rgb8",
                "--frames",
                "100000",
                "--out",
            ])
            .arg(&out)
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let st = c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
            if st.clients.iter().any(|k| k.view == "blindspot-left" && k.frames_sent >= 3) {
                break;
            }
            assert!(Instant::now() < deadline, "the victim never streamed");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        victim.kill().unwrap(); // SIGKILL: no goodbye on the connection
        victim.wait().unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        let st = loop {
            let st = c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
            if st.clients_gone >= 1 {
                break st;
            }
            assert!(Instant::now() < deadline, "the killed client was never reported: {st:?}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let ev = st.client_events.iter().find(|e| e.state == "client_gone").unwrap();
        assert!(ev.detail.contains("on blindspot-left went away mid-stream after"), "{}", ev.detail);
        assert_eq!(st.clients.len(), 1, "only the survivor is left: {:?}", st.clients);
        // The survivor never stopped: frames keep coming, consecutive publications.
        let a = survivor.message().await.unwrap().unwrap();
        let b = survivor.message().await.unwrap().unwrap();
        assert!(b.sequence > a.sequence);
        assert_eq!(st.units[0].capture_state, "running");
        let _ = std::fs::remove_dir_all(&out);
    });
    drop(server);
}
