//! The camera's blind-spot monitor in the running service, over loopback with a real tonic
//! client: a car holding in the left blind spot (deploy/scenes/monitor/hold-left.toml, rendered
//! live) is `occupied` on StreamBlindSpot, in GetStatus and in the vehicle state, an `alert`
//! with the left turn signal, and with `switch_view` it switches `auto`; a frozen camera is
//! `unavailable`, never `clear`; without `[monitor]` both sides say `disabled`.
//!
//! Counted from the data (frame sequences, states), never from wall-clock rates: each wait is
//! for a state, bounded only so a broken build fails instead of hanging.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::Duration;

use common::{config, config_with_source, repo, start_with};
use mirrorview_service::proto::{self, MonitorState};
use mirrorview_service::{ServiceConfig, VehicleInput};
use tokio_stream::StreamExt;

/// A generous bound for a state to show up (frames render live: ~60 ms each here, slower under
/// load); the assertions are on what arrives, not on when.
const PATIENCE: Duration = Duration::from_secs(120);

/// The paper's unit at the left mirror as the monitor scenes mount it, fed by `source`, with
/// `[monitor]` and `extra` appended to it.
fn monitored(source: &str, extra: &str) -> ServiceConfig {
    let base = config_with_source(source);
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-monitor-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let optics = std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap();
    static CALLS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let path = dir.join(format!("monitored-{call}.toml"));
    std::fs::write(
        &path,
        format!(
            "{optics}\n[mount]\nposition_m = [2.0, 1.0, 1.0]\nyaw_deg = 180.0\n\n[service]\nsource = {:?}\n\n[monitor]\n{extra}\n",
            base.service.source
        ),
    )
    .unwrap();
    ServiceConfig::load(&path).unwrap()
}

fn state(side: &Option<proto::BlindSpotSide>) -> MonitorState {
    side.as_ref().and_then(|s| MonitorState::try_from(s.state).ok()).unwrap_or(MonitorState::Unspecified)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_car_in_the_blind_spot_is_occupied_then_an_alert_on_every_interface() {
    let scene = repo("deploy/scenes/monitor/hold-left.toml");
    let cfg = monitored(&format!("sim:{}", scene.display()), "switch_view = true");
    let mut r = start_with(&cfg).await;
    let mut stream = r.client.stream_blind_spot(proto::StreamBlindSpotRequest {}).await.unwrap().into_inner();
    // Until the monitor has seen enough frames it says nothing: unavailable, never clear.
    let mut seen_states = Vec::new();
    let occupied = tokio::time::timeout(PATIENCE, async {
        while let Some(m) = stream.next().await {
            let m = m.unwrap();
            assert!(m.enabled);
            // The right side: no camera sees it.
            assert_eq!(state(&m.right), MonitorState::Unavailable);
            assert_eq!(m.right.as_ref().unwrap().reason, "not_covered");
            let left = state(&m.left);
            assert_ne!(left, MonitorState::Clear, "the car is in the zone from the first frame: {m:?}");
            seen_states.push(left);
            if left == MonitorState::Occupied {
                return m;
            }
        }
        panic!("stream ended");
    })
    .await
    .expect("occupied within the patience");
    let left = occupied.left.unwrap();
    assert_eq!(left.unit, "main");
    assert!(left.sequence > 0 && left.capture_unix_ns > 0);
    // The tracked car: its front 0.25 m (truth) within the 0.4 m of the offline tests.
    let o = left.objects.iter().find(|o| o.in_blind_zone).expect("an object in the zone");
    assert!((o.x_m - 0.25).abs() < 0.4, "front at {} m", o.x_m);
    assert!(o.y_m > 2.4 && o.y_m < 2.8, "near side at {} m (truth 2.6)", o.y_m);
    // No speed signal: the ground gives it. (Its value is the scene's 0.83 m per frame over the
    // capture stamps' interval: a live render slower than 30 fps stamps frames further apart
    // than the scene's 1/30 s, so it is not the scene's 25 m/s here; the offline tests check the
    // value.)
    assert_eq!(left.speed_source, "ground");
    assert!(left.has_ego_speed && left.ego_speed_mps > 1.0, "{}", left.ego_speed_mps);
    // GetStatus and the vehicle state say the same; switch_view turns auto to the left view.
    let st = r.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let b = st.blind_spot.unwrap();
    assert_eq!(state(&b.left), MonitorState::Occupied, "{b:?}");
    let v = st.vehicle.unwrap();
    assert_eq!(v.monitor_left, MonitorState::Occupied as i32);
    assert_eq!(v.monitor_right, MonitorState::Unavailable as i32);
    assert_eq!((v.active_view.as_str(), v.reason.as_str()), ("blindspot-left", "camera_blind_spot_left"));
    assert_eq!(v.reason_code, proto::ViewReason::CameraBlindSpotLeft as i32);
    // The left turn signal on: an alert.
    r.vehicle
        .send(VehicleInput { turn_left: true, source: "test".into(), ..Default::default() })
        .await
        .unwrap();
    tokio::time::timeout(PATIENCE, async {
        while let Some(m) = stream.next().await {
            if state(&m.unwrap().left) == MonitorState::Alert {
                return;
            }
        }
    })
    .await
    .expect("alert with the turn signal");
    r.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_camera_is_unavailable_and_never_clear() {
    // A still image, frame after frame: bit-identical grids, `frozen_frames` of them.
    let still = config(30).service.source;
    let mut r = start_with(&monitored(&still, "frozen_frames = 5")).await;
    let mut stream = r.client.stream_blind_spot(proto::StreamBlindSpotRequest {}).await.unwrap().into_inner();
    let reason = tokio::time::timeout(PATIENCE, async {
        while let Some(m) = stream.next().await {
            let m = m.unwrap();
            let left = m.left.unwrap();
            assert_eq!(left.state, MonitorState::Unavailable as i32, "{left:?}");
            if left.reason == "frozen" {
                return left.reason;
            }
        }
        panic!("stream ended");
    })
    .await
    .expect("frozen within the patience");
    assert_eq!(reason, "frozen");
    r.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_monitor_both_sides_say_disabled() {
    let mut r = start_with(&config(10)).await;
    let st = r.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let b = st.blind_spot.unwrap();
    assert!(!b.enabled);
    for side in [b.left, b.right] {
        let side = side.unwrap();
        assert_eq!((side.state, side.reason.as_str()), (MonitorState::Unavailable as i32, "disabled"));
    }
    let v = st.vehicle.unwrap();
    assert_eq!(v.monitor_left, MonitorState::Unavailable as i32);
    r.shutdown().await;
}

#[test]
fn bad_monitor_keys_name_the_field() {
    let still = "still:/nonexistent.png@10";
    for (extra, field) in [
        ("stale_ms = 10", "monitor.stale_ms"),
        ("frozen_frames = 1", "monitor.frozen_frames"),
        ("[monitor.zones]\nlateral_m = [3.0, 1.0]", "monitor.zones.lateral_m"),
    ] {
        let cfg = monitored(still, extra);
        let e = cfg.build().unwrap_err().to_string();
        assert!(e.contains(field), "{extra}: {e}");
    }
}

/// `[can.transmit]` is checked when the config is built: the message and signals against the
/// DBC, the interface (from `[can] source` or its own), and that there is a monitor to report.
#[test]
fn can_transmit_is_resolved_against_the_dbc_and_says_what_is_wrong() {
    let still = "still:/nonexistent.png@10";
    let dbc = repo("deploy/can/body.dbc");
    let can = |source: &str, transmit: &str| {
        format!(
            "[can]\nsource = {source:?}\ndbc = {dbc:?}\n[can.signals]\nturn_left = {{ message = \"BODY_LIGHTS\", \
             signal = \"TURN_LAMP_LEFT\", on = [1] }}\n[can.transmit]\nmessage = \"CAMERA_BSM\"\n\
             left_signal = \"CAM_BSM_LEFT\"\nright_signal = \"CAM_BSM_RIGHT\"\n{transmit}\n"
        )
    };
    let plan =
        monitored(still, &can("socketcan:vcan0", "counter_signal = \"CAM_BSM_COUNTER\"")).build().unwrap();
    let tx = plan.can_tx.expect("[can.transmit] resolved");
    assert_eq!(
        (tx.interface.as_str(), tx.cycle, tx.message_name()),
        ("vcan0", Duration::from_millis(100), "CAMERA_BSM")
    );
    let plan =
        monitored(still, &can("candump:x.log", "interface = \"can1\"\ncycle_ms = 50")).build().unwrap();
    assert_eq!(plan.can_tx.unwrap().interface, "can1");
    for (source, transmit, want) in [
        ("candump:x.log", "", "can.transmit.interface"),
        ("socketcan:vcan0", "cycle_ms = 2000", "can.transmit.cycle_ms: 2000: must be in 10..=1000"),
        ("socketcan:vcan0", "counter_signal = \"NOPE\"", "can.transmit.counter_signal"),
        ("socketcan:vcan0", "values = { alert = 8 }", "alert: 8 does not fit CAM_BSM_LEFT (3 bits)"),
    ] {
        let e = monitored(still, &can(source, transmit)).build().unwrap_err().to_string();
        assert!(e.contains(want), "{transmit}: want {want:?} in {e}");
    }
    // The service would read its own message back.
    let own = can("socketcan:vcan0", "").replace(
        "[can.transmit]",
        "blind_spot_left = { message = \"CAMERA_BSM\", signal = \"CAM_BSM_LEFT\", on = [1] }\n[can.transmit]",
    );
    let e = monitored(still, &own).build().unwrap_err().to_string();
    assert!(e.contains("would read its own warning"), "{e}");
    // Without an enabled monitor there is nothing to send.
    let off = monitored(still, &format!("enabled = false\n{}", can("socketcan:vcan0", "")));
    let e = off.build().unwrap_err().to_string();
    assert!(e.contains("can.transmit") && e.contains("[monitor]"), "{e}");
}

/// Two units, one per side (deploy/two-cameras.toml's layout): the left unit's camera watches the
/// left zone, the right unit's the right one, each fed its own scene with a car holding in its
/// zone (hold-left / hold-right, rendered live). Each side is `occupied` on the word of the unit
/// that sees it (named in `unit`), and a right turn signal makes only the right side an `alert`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_units_each_watch_their_own_side() {
    let optics = std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap();
    let right_optics = optics
        .replace("[mirror]", "[units.mirror]")
        .replace("[camera]", "[units.camera]")
        .replace("[[views]]", "[[units.views]]")
        .replace("name = \"", "name = \"right-");
    let scene = |s: &str| repo(&format!("deploy/scenes/monitor/{s}.toml")).display().to_string();
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-two-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("two.toml");
    std::fs::write(
        &path,
        format!(
            "{optics}\n[mount]\nposition_m = [2.0, 1.0, 1.0]\nyaw_deg = 180.0\n\n[service]\nsource = \"sim:{}\"\n\
             turn_right_view = \"right-blindspot-left\"\n\n[monitor]\n\n[[units]]\nname = \"right\"\nsource = \
             \"sim:{}\"\n\n{right_optics}\n[units.mount]\nposition_m = [2.0, -1.0, 1.0]\nyaw_deg = 0.0\n",
            scene("hold-left"),
            scene("hold-right"),
        ),
    )
    .unwrap();
    let cfg = ServiceConfig::load(&path).unwrap();
    let mut r = start_with(&cfg).await;
    let mut stream = r.client.stream_blind_spot(proto::StreamBlindSpotRequest {}).await.unwrap().into_inner();
    let both = tokio::time::timeout(PATIENCE, async {
        while let Some(m) = stream.next().await {
            let m = m.unwrap();
            for side in [&m.left, &m.right] {
                // Both cars are in their zones from the first frame.
                assert_ne!(state(side), MonitorState::Clear, "{m:?}");
            }
            if state(&m.left) == MonitorState::Occupied && state(&m.right) == MonitorState::Occupied {
                return m;
            }
        }
        panic!("stream ended");
    })
    .await
    .expect("both sides occupied within the patience");
    assert_eq!(
        (both.left.as_ref().unwrap().unit.as_str(), both.right.as_ref().unwrap().unit.as_str()),
        ("main", "right")
    );
    let y = |s: &Option<proto::BlindSpotSide>| {
        s.as_ref().unwrap().objects.iter().find(|o| o.in_blind_zone).map(|o| o.y_m)
    };
    // Near sides at ±2.6 m (truth), left positive.
    let (yl, yr) = (y(&both.left).unwrap(), y(&both.right).unwrap());
    assert!((yl - 2.6).abs() < 0.2 && (yr + 2.6).abs() < 0.2, "near sides {yl} / {yr} m");
    r.vehicle
        .send(VehicleInput { turn_right: true, source: "test".into(), ..Default::default() })
        .await
        .unwrap();
    tokio::time::timeout(PATIENCE, async {
        while let Some(m) = stream.next().await {
            let m = m.unwrap();
            assert_ne!(state(&m.left), MonitorState::Alert, "the left signal is off: {m:?}");
            if state(&m.right) == MonitorState::Alert {
                return;
            }
        }
    })
    .await
    .expect("right alert with the right turn signal");
    r.shutdown().await;
}
