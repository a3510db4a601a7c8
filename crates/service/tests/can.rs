//! CAN end to end on the host: candump logs replayed by the service's own replay source (fast and
//! in real time), decoded with the example DBC, through the policy, to a real gRPC client.
//! (On a real bus: the test bed's tests/vm/test_can.py, python-can's player on vcan0.)
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use std::time::{Duration, Instant};

use common::*;
use mirrorview_service::proto::{self, Encoding, SignalState};
use mirrorview_service::ServiceConfig;

/// The paper's views from a still frame at `fps`, with `[can]` replaying `log`.
fn can_config(log: &std::path::Path, fast: bool, fps: u32) -> ServiceConfig {
    let mut cfg = config(fps);
    let mapping = std::fs::read_to_string(repo("deploy/can/mapping.toml")).unwrap();
    let mapping = mapping
        .replace(
            "source = \"socketcan:vcan0\"",
            &format!("source = \"candump:{}{}\"", log.display(), if fast { "@fast" } else { "" }),
        )
        .replace("dbc = \"can/body.dbc\"", &format!("dbc = {:?}", repo("deploy/can/body.dbc")));
    #[derive(serde::Deserialize)]
    struct T {
        can: mirrorview_service::can::CanConfig,
    }
    cfg.can = Some(toml::from_str::<T>(&mapping).unwrap().can);
    cfg
}

/// The first `secs` of tests/can/timeline.log.
fn excerpt(secs: f64) -> std::path::PathBuf {
    let text = std::fs::read_to_string(repo("tests/can/timeline.log")).unwrap();
    let entries = mirrorview_service::can::parse_log(&text).unwrap();
    let t0 = entries[0].t;
    let keep: Vec<&str> =
        text.lines().zip(&entries).filter(|(_, e)| e.t - t0 < secs).map(|(l, _)| l).collect();
    let p = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-can-{}-{secs}.log", std::process::id()));
    std::fs::write(&p, keep.join("\n") + "\n").unwrap();
    p
}

async fn status(s: &mut Running) -> proto::Status {
    s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fast_replay_counts_every_frame_and_ends_in_signal_timeout() {
    let log = repo("tests/can/timeline.log");
    let n_lines = std::fs::read_to_string(&log).unwrap().lines().count() as u64;
    let mut s = start_with(&can_config(&log, true, 30)).await;
    let deadline = Instant::now() + Duration::from_secs(20);
    let st = loop {
        let st = status(&mut s).await;
        let b = st.can_bus.clone().unwrap();
        // The bus task is done and the decoder has taken every frame.
        if st.can_state == "replay finished" && b.decoded + b.wrong_length == b.frames {
            break st;
        }
        assert!(Instant::now() < deadline, "replay did not finish: {st:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let bus = st.can_bus.unwrap();
    assert_eq!(bus.frames, n_lines, "every frame of the log");
    assert_eq!(bus.wrong_length, 20, "the 20 frames with a wrong DLC are ignored and counted");
    assert_eq!(bus.decoded, n_lines - 20);
    assert!(bus.source.ends_with("timeline.log (as fast as possible)"), "{}", bus.source);
    // The log ends with the left lamp on, then silence: held, then unknown after 1 s.
    let mut vs =
        s.client.stream_vehicle_state(proto::StreamVehicleStateRequest {}).await.unwrap().into_inner();
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let v =
            tokio::time::timeout_at(deadline.into(), vs.message()).await.expect("in time").unwrap().unwrap();
        if v.reason == "signal_timeout" {
            assert_eq!(v.active_view, "panorama");
            assert_eq!(v.turn_left_state, SignalState::Unknown as i32);
            assert_eq!(v.reason_detail, "turn_left, turn_right, hazard, reverse not heard for 1000 ms");
            assert!(v.source.starts_with("can:candump:"), "{}", v.source);
            break;
        }
    }
    let lat = status(&mut s).await.can_decision_latency.unwrap();
    assert_eq!(lat.samples, (n_lines - 20).min(1000), "one sample per decoded frame (window 1000)");
    s.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_time_replay_switches_on_the_first_frame_after_the_deciding_can_frame() {
    // 0–2 s cruising, 2–5 s the left lamp blinking (last on frame at 4.9 s), to 6.4 s cruising.
    let log = excerpt(6.4);
    let mut s = start_with(&can_config(&log, false, 30)).await;
    let t_start_unix = mirrorview_service_unix_now();
    let mut frames = s.frames("auto", Encoding::Jpeg).await;
    let mut vs =
        s.client.stream_vehicle_state(proto::StreamVehicleStateRequest {}).await.unwrap().into_inner();
    let states = tokio::spawn(async move {
        let mut out = Vec::new();
        while let Ok(Some(v)) = vs.message().await {
            out.push(v);
        }
        out
    });
    let mut seen: Vec<proto::Frame> = Vec::new();
    let end = Instant::now() + Duration::from_millis(7300);
    while Instant::now() < end {
        match tokio::time::timeout_at(end.into(), frames.message()).await {
            Ok(Ok(Some(f))) => seen.push(f),
            _ => break,
        }
    }
    s.shutdown().await;
    let states = states.await.unwrap();
    // The views `auto` showed, in order, without flicker in the blinker's off phases.
    let mut runs: Vec<(String, String)> = Vec::new();
    for f in &seen {
        let r = (f.view.clone(), f.reason.clone());
        if runs.last() != Some(&r) {
            runs.push(r);
        }
    }
    let want: Vec<(String, String)> =
        [("panorama", "default"), ("blindspot-left", "turn_left"), ("panorama", "default")]
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
    // On a loaded machine the replay's first frame can arrive more than the 1 s time-out after the
    // start (its timers run late, never early): until a signal is heard `auto` rightly says
    // `signal_timeout`. That is allowed only before the first frame showing `default`.
    if runs.first().is_some_and(|r| r.1 == "signal_timeout") {
        runs.remove(0);
        let first_default = seen.iter().position(|f| f.reason == "default").expect("a default frame");
        assert!(
            seen[first_default..]
                .iter()
                .take_while(|f| f.reason != "turn_left")
                .all(|f| f.reason == "default"),
            "signal_timeout after the log's first frame was heard"
        );
    }
    assert_eq!(runs, want, "{} frames", seen.len());
    // The switch to the left view: decided by the first "left on" frame (2.0 s into the log).
    let left = states.iter().find(|v| v.reason == "turn_left").expect("a turn_left state");
    assert!(left.decided_by.starts_with("0x3E8 BODY_LIGHTS TURN_LAMP_LEFT=1"), "{}", left.decided_by);
    let a = left.decided_unix_ns;
    let rel = (a - t_start_unix) as f64 / 1e9;
    // Never before the log's time; later only by scheduling on a busy machine (the replay's
    // timers run late, never early), so the upper bound is loose: the ordering checks below
    // carry the test.
    assert!((1.95..3.5).contains(&rel), "decided {rel:.3} s after start (the log says 2.0 s)");
    // Every frame captured after that frame arrived shows the left view (until the hold ends)…
    let first_after = seen.iter().position(|f| f.capture_unix_ns >= a).expect("frames after the switch");
    assert_eq!(
        seen[first_after].view, "blindspot-left",
        "the first frame captured after the deciding CAN frame"
    );
    // …and every frame captured before it the old one.
    assert!(seen[..first_after].iter().all(|f| f.view == "panorama"));
    // The reaction is counted in frames (0 late: the position checks above), not in ms: how
    // soon the next frame is captured depends on the machine's load, not on the decision.
    let reaction_ms = (seen[first_after].capture_unix_ns - a) as f64 / 1e6;
    eprintln!("reaction: the next frame was captured {reaction_ms:.1} ms after the deciding CAN frame");
    // Back to default 800 ms after the last "on" frame (4.9 s): between 5.6 and 6.2 s.
    let back = seen[first_after..].iter().find(|f| f.view == "panorama").unwrap();
    let rel = (back.capture_unix_ns - a) as f64 / 1e9 + 2.0;
    // The hold is never cut short (5.7 s = the last "on" at 4.9 s + 800 ms, less one frame);
    // the upper bound allows a late replay timer or capture on a busy machine.
    assert!((5.6..7.0).contains(&rel), "default again at {rel:.3} s (log time)");
    // The state says when the hold ran out (the last "on" frame + 800 ms), not when a capture
    // noticed it: by the first frame that shows it, and at the hold's end in log time (the
    // lower bound allows the 2.0 s frame, the reference, to have been read late itself).
    let back_state = states.iter().rev().find(|v| v.reason == "default").unwrap();
    let due = (back_state.changed_unix_ns as f64 - a as f64) / 1e9 + 2.0;
    assert!(back_state.changed_unix_ns <= back.capture_unix_ns, "due {due:.3} s, after the frame showing it");
    assert!((5.65..7.0).contains(&due), "the hold ran out at {due:.3} s (log time 5.7 s)");
    assert_eq!(left.changed_unix_ns, left.decided_unix_ns, "a frame's change is stamped with its arrival");
}

fn mirrorview_service_unix_now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// A vehicle with only the two turn lamps on this bus: no hazard switch, no gear. The mapping
/// needs neither; they are NOT_MAPPED (not UNKNOWN) in VehicleState and GetStatus, never a reason
/// for signal_timeout, and both lamps blinking together show as hazard.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lamps_only_mapping_switches_sides_and_shows_hazard_when_both_blink() {
    // BODY_LIGHTS every 100 ms: 0–1 s off, 1–2.5 s left blinking (1.5 Hz), 2.5–3.5 s off,
    // 3.5–5 s both blinking, 5–6 s off.
    let mut lines = Vec::new();
    for k in 0..60u32 {
        let ms = k * 100;
        let on = (ms % 666) < 333;
        let byte = match ms {
            1000..=2499 => u8::from(on),
            3500..=4999 => u8::from(on) * 3,
            _ => 0,
        };
        lines.push(format!("({}.{:03}) vcan0 3E8#{byte:02X}00", 100 + ms / 1000, ms % 1000));
    }
    let log = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-lamps-{}.log", std::process::id()));
    std::fs::write(&log, lines.join("\n") + "\n").unwrap();
    let mut cfg = can_config(&log, false, 30);
    cfg.can.as_mut().unwrap().signals.retain(|k, _| k == "turn_left" || k == "turn_right");
    let mut s = start_with(&cfg).await;
    let mut vs =
        s.client.stream_vehicle_state(proto::StreamVehicleStateRequest {}).await.unwrap().into_inner();
    let mut reasons: Vec<String> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    // Until the replay's last "off" frames are in: the log lasts 6 s.
    while !(reasons.iter().any(|r| r == "hazard") && reasons.last().is_some_and(|r| r == "default")) {
        let v =
            tokio::time::timeout_at(deadline.into(), vs.message()).await.expect("in time").unwrap().unwrap();
        if v.source.starts_with("can:") && v.bus.as_ref().is_some_and(|b| b.frames > 0) {
            assert_eq!(v.hazard_state, SignalState::NotMapped as i32, "{v:?}");
            assert_eq!(v.reverse_state, SignalState::NotMapped as i32, "{v:?}");
            assert_ne!(v.reason, "signal_timeout", "lamps heard, nothing else mapped: {v:?}");
            if reasons.last() != Some(&v.reason) {
                reasons.push(v.reason.clone());
            }
        }
    }
    assert_eq!(reasons, ["default", "turn_left", "default", "hazard", "default"]);
    let st = status(&mut s).await;
    let v = st.vehicle.expect("GetStatus carries the vehicle state");
    assert_eq!(
        (v.hazard_state, v.reverse_state),
        (SignalState::NotMapped as i32, SignalState::NotMapped as i32)
    );
    assert_eq!(v.turn_left_state, SignalState::Off as i32);
    s.shutdown().await;
}
