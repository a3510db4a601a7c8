//! The service over loopback with a real tonic client: streaming, `auto` following overrides
//! and vehicle state, a slow client not slowing a fast one, disconnects, errors, and 200
//! connect/disconnect cycles without leaks (tests/leaks.rs).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::Duration;

use common::{req, start, until};
use mirrorview_service::proto::mirrorview_client::MirrorviewClient;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Gear, VehicleInput};
use tonic::transport::Channel;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_jpeg_frames_of_a_view() {
    let mut s = start(30).await;
    let views = s.client.list_views(proto::ListViewsRequest {}).await.unwrap().into_inner();
    let names: Vec<&str> = views.views.iter().map(|v| v.name.as_str()).collect();
    assert_eq!(names, ["panorama", "blindspot-left", "blindspot-right", "reverse"]);
    assert_eq!(views.default_view, "panorama");
    let mut st = s.client.stream_frames(req("blindspot-right")).await.unwrap().into_inner();
    let mut last = None;
    for _ in 0..10 {
        let f = st.message().await.unwrap().expect("a frame");
        assert_eq!(
            (f.view.as_str(), f.width, f.height, f.reason.as_str()),
            ("blindspot-right", 480, 360, "fixed")
        );
        assert_eq!(f.jpeg_quality, 80);
        if let Some(l) = last {
            assert!(f.sequence > l);
        }
        last = Some(f.sequence);
        let img = image::load_from_memory_with_format(&f.data, image::ImageFormat::Jpeg).unwrap();
        assert_eq!((img.width(), img.height()), (480, 360));
    }
    // Raw RGB8 too, sized exactly.
    let mut raw = s.frames("reverse", Encoding::Rgb8).await;
    let f = raw.message().await.unwrap().unwrap();
    assert_eq!(f.data.len(), 3 * 400 * 400);
    let snap = s
        .client
        .get_snapshot(proto::SnapshotRequest { view: "panorama".into(), encoding: 0, jpeg_quality: 50 })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((snap.width, snap.height, snap.jpeg_quality), (640, 360, 50));
    drop(st);
    drop(raw);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_follows_overrides_and_vehicle_state() {
    let mut s = start(30).await;
    let mut st = s.client.stream_frames(req("auto")).await.unwrap().into_inner();
    let f = st.message().await.unwrap().unwrap();
    assert_eq!((f.view.as_str(), f.reason.as_str()), ("panorama", "default"));
    let r = s
        .client
        .set_view_override(proto::SetViewOverrideRequest {
            view: "blindspot-left".into(),
            duration_ms: 60_000,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.active_view, "blindspot-left");
    let f = until(&mut st, |f| f.view == "blindspot-left").await;
    assert_eq!(f.reason, "override");
    // Reverse overrides everything, the override included.
    s.vehicle
        .send(VehicleInput { gear: Gear::Reverse, source: "test".into(), ..VehicleInput::default() })
        .await
        .unwrap();
    let f = until(&mut st, |f| f.view == "reverse").await;
    assert_eq!(f.reason, "reverse");
    let mut vs =
        s.client.stream_vehicle_state(proto::StreamVehicleStateRequest {}).await.unwrap().into_inner();
    let state = vs.message().await.unwrap().unwrap();
    assert_eq!((state.active_view.as_str(), state.gear), ("reverse", proto::Gear::Reverse as i32));
    assert_eq!(state.override_view, "blindspot-left");
    // Out of reverse, the override shows again; cleared, the default.
    s.vehicle
        .send(VehicleInput { gear: Gear::Drive, source: "test".into(), ..VehicleInput::default() })
        .await
        .unwrap();
    until(&mut st, |f| f.view == "blindspot-left").await;
    s.client
        .set_view_override(proto::SetViewOverrideRequest { view: String::new(), duration_ms: 0 })
        .await
        .unwrap();
    let f = until(&mut st, |f| f.view == "panorama").await;
    assert_eq!(f.reason, "default");
    // A turn signal.
    s.vehicle
        .send(VehicleInput {
            turn_right: true,
            gear: Gear::Drive,
            source: "test".into(),
            ..VehicleInput::default()
        })
        .await
        .unwrap();
    let f = until(&mut st, |f| f.view == "blindspot-right").await;
    assert_eq!(f.reason, "turn_right");
    drop((st, vs));
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_client_does_not_slow_a_fast_one() {
    let s = start(30).await;
    let mut fast_c = s.client.clone();
    // Latest-frame-wins starts where the transport's buffers end: HTTP/2 flow control (the
    // client's window; a display client keeps it small, as this one does: 64 KiB) plus hyper's
    // per-stream send buffer on the server (~400 KiB), so a slow client first drains ~20 stale
    // frames (~21 KB each here: ~0.7 s at 30 fps), then skips.
    let mut fast = fast_c.stream_frames(req("panorama")).await.unwrap().into_inner();
    fast.message().await.unwrap().unwrap();
    let endpoint = Channel::from_shared(s.addr.clone()).unwrap().initial_stream_window_size(64 * 1024);
    let mut slow_c = MirrorviewClient::new(endpoint.connect().await.unwrap());
    let mut slow = slow_c.stream_frames(req("panorama")).await.unwrap().into_inner();
    let mut status_c = s.client.clone();
    let slow_task = tokio::spawn(async move {
        // One frame, then stall while the camera captures 90 more (counted by the server, not by
        // the wall clock: a busy machine captures slower; the transport's buffers hold ~20),
        // then drain 40 frames. This is also the check that the stalled client does not hold
        // the camera back: a capture that waited for it would stop once its ~20 frames of buffer
        // were full, and the 90 would never come. (Comparing the camera's rate before and
        // during the stall measured the machine instead: other tests of this binary start and
        // end meanwhile, and a debug build's simulated camera runs CPU-bound at 9-12 fps.)
        let first = slow.message().await.unwrap().unwrap().sequence;
        let captured = |st: proto::Status| st.units[0].frames_captured;
        let at_first = captured(status_c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner());
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        loop {
            let now = captured(status_c.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner());
            if now >= at_first + 90 {
                break;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "the camera captured {} frames in 120 s",
                now - at_first
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let mut seqs = vec![first];
        let mut missed = 0;
        for _ in 0..40 {
            let f = slow.message().await.unwrap().unwrap();
            seqs.push(f.sequence);
            missed = f.missed;
        }
        (seqs, missed)
    });
    // Then while the slow client stalls: 50 frames (of the 90 its stall lasts).
    let first = fast.message().await.unwrap().unwrap();
    let mut n = 1u64;
    let mut last = first.clone();
    for _ in 0..49 {
        last = fast.message().await.unwrap().unwrap();
        n += 1;
    }
    let produced = last.sequence - first.sequence + 1;
    // The fast client gets ≥ 95 % of the frames the camera produced meanwhile.
    assert!(n as f64 >= 0.95 * produced as f64, "fast client got {n} of {produced}");
    let (seqs, missed) = slow_task.await.unwrap();
    // It skipped: 41 frames span far more than 41 sequence numbers (90 were captured during the
    // stall, ~20 fit in the buffers), and the server counted the frames it dropped for it: every
    // gap, less any frames the source itself skipped (sequence numbers never published).
    let span = seqs[seqs.len() - 1] - seqs[0];
    assert!(span > 60 && missed > 20, "slow client: sequences {seqs:?}, missed {missed}");
    assert!(missed <= span - 40, "missed {missed}: more than the gaps in {seqs:?}");
    drop(fast);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn errors_are_not_found_and_invalid_argument() {
    let mut s = start(30).await;
    let e = s.client.stream_frames(req("nope")).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
    assert!(e.message().contains("\"nope\"") && e.message().contains("panorama"), "{}", e.message());
    for bad in [
        proto::StreamFramesRequest { view: "panorama".into(), encoding: 7, jpeg_quality: 0 },
        proto::StreamFramesRequest { view: "panorama".into(), encoding: 1, jpeg_quality: 101 },
    ] {
        let e = s.client.stream_frames(bad).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{}", e.message());
    }
    for (view, duration_ms, code, says) in [
        ("panorama", 4_000_000, tonic::Code::InvalidArgument, "duration_ms"),
        ("elsewhere", 10, tonic::Code::NotFound, "\"elsewhere\""),
    ] {
        let r = proto::SetViewOverrideRequest { view: view.into(), duration_ms };
        let e = s.client.set_view_override(r).await.unwrap_err();
        assert_eq!(e.code(), code);
        assert!(e.message().contains(says), "{}", e.message());
    }
    let e = s
        .client
        .get_snapshot(proto::SnapshotRequest { view: "nope".into(), encoding: 0, jpeg_quality: 0 })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_is_serving_and_status_reports() {
    let mut s = start(30).await;
    let channel = Channel::from_shared(s.addr.clone()).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let r = health
        .check(tonic_health::pb::HealthCheckRequest { service: "mirrorview.v1.Mirrorview".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    let mut st = s.client.stream_frames(req("panorama")).await.unwrap().into_inner();
    for _ in 0..5 {
        st.message().await.unwrap().unwrap();
    }
    let status = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let u0 = &status.units[0];
    assert_eq!(u0.capture_state, "running");
    assert_eq!(u0.capture_state_code(), proto::CaptureState::Running);
    assert!(u0.capture_events.iter().any(|e| e.state_code() == proto::CaptureState::Running), "{u0:?}");
    // Reported (its value is the machine's business: a busy one captures slower).
    assert!(u0.capture_fps > 0.0 && u0.frames_captured >= 5, "{status:?}");
    // v1 clients written before `units` read the first unit's fields at the top level: still there.
    #[allow(deprecated)]
    {
        assert_eq!((&status.capture_state, &status.source), (&u0.capture_state, &u0.source));
        assert_eq!((status.capture_faults, status.frames_bad), (u0.capture_faults, u0.frames_bad));
        assert_eq!(status.capture_events, u0.capture_events);
    }
    assert_eq!(status.clients.len(), 1);
    assert!(status.latency.unwrap().samples > 0);
    assert_eq!(status.can_state, "none");
    drop(st);
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services() {
    // What `grpcurl -plaintext ADDR list` asks.
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    let s = start(30).await;
    let channel = Channel::from_shared(s.addr.clone()).unwrap().connect().await.unwrap();
    let mut c = ServerReflectionClient::new(channel);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut resp = c.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let msg = resp.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else { panic!("{msg:?}") };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(names.contains(&"mirrorview.v1.Mirrorview".to_owned()), "{names:?}");
    assert!(names.contains(&"grpc.health.v1.Health".to_owned()), "{names:?}");
    drop(resp);
    s.shutdown().await;
}
