//! The blind-spot monitor against the simulator's truth: each scene of deploy/scenes/monitor
//! rendered frame by frame through the exact optics (mirrorview-sim) and read back through the
//! unit's model (mirrorview-monitor), its per-side states compared with the zones' occupancy
//! the scene's truth states — two independent paths (a ray tracer and a forward-model ground
//! grid) meet only in the image.
//!
//! Margins come from the measured figures (docs/monitoring.md, `scripts/measure-monitor`):
//! onset within [`ONSET_EARLY_S`] before and [`ONSET_LATE_S`] after the truth, release within
//! [`RELEASE_LATE_S`] after it; a frame outside those windows in a warning state is a false one
//! and fails.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;

use mirrorview_monitor::{
    Format, FrameRef, Monitor, MonitorConfig, Reason, Report, Side, SpeedSource, State, Vehicle,
};
use mirrorview_sim::{EffectConfig, Scene, SceneConfig};

/// The goal for detection latency is 300 ms; measured −50…+0 ms on the scenes (the
/// ground mapping puts a body's front a few cm ahead of its bottom edge), −230 ms when a
/// truck comes in from the front (its rear face smears forward).
const ONSET_LATE_S: f64 = 0.3;
/// How early a warning may come (a vehicle 0.5–0.8 m from the zone's edge).
const ONSET_EARLY_S: f64 = 0.3;
/// The goal for release is 500 ms; measured 300–430 ms.
const RELEASE_LATE_S: f64 = 0.5;

fn scene_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenes/monitor").join(format!("{name}.toml"))
}

struct Run {
    scene: Scene,
    frames: Vec<(f64, Report)>,
}

#[derive(Clone, Copy, Default)]
struct Opts {
    /// No speed signal: the monitor estimates the ego speed from the ground.
    no_speed: bool,
    /// The speed signal jumps to 0 on every third frame.
    jumping_speed: bool,
    turn_left: bool,
}

fn effect(kind: &str, f: impl FnOnce(&mut EffectConfig)) -> EffectConfig {
    let mut e = EffectConfig { kind: kind.into(), ..Default::default() };
    f(&mut e);
    e
}

/// Runs the monitor over frames `from_s .. from_s + n / fps` of `name`.
fn run(name: &str, from_s: f64, n: u64, effects: &[EffectConfig], o: Opts) -> Run {
    let scene = SceneConfig::load_with_effects(&scene_path(name), effects).unwrap();
    let unit = scene.unit_as_rendered().unwrap();
    let mut monitor = Monitor::new(&unit, &MonitorConfig::default()).unwrap();
    let k0 = (from_s * scene.fps).round() as u64;
    let mut frames = Vec::new();
    for k in k0..k0 + n {
        let t = k as f64 / scene.fps;
        let (img, _) = scene.render(t, k);
        let frame = FrameRef::new(Format::Rgb8, img.width, img.height, &img.rgb).unwrap();
        let speed = scene.ego.speed_mps(t);
        let vehicle = Vehicle {
            speed_mps: if o.no_speed {
                None
            } else if o.jumping_speed && k % 3 == 0 {
                Some(0.0)
            } else {
                Some(speed)
            },
            turn_left: o.turn_left,
            turn_right: false,
        };
        frames.push((t, monitor.process(t, &frame, &vehicle).unwrap()));
    }
    Run { scene, frames }
}

fn side(r: &Report, s: Side) -> &mirrorview_monitor::SideReport {
    match s {
        Side::Left => &r.left,
        Side::Right => &r.right,
    }
}

/// The truth's warning interval on `s`: (first, last) time a vehicle is in the blind-spot zone.
fn truth_occupied(run: &Run, s: Side) -> Option<(f64, f64)> {
    let times: Vec<f64> = run
        .frames
        .iter()
        .map(|(t, _)| *t)
        .filter(|&t| {
            let z = run.scene.truth_zones(t);
            !match s {
                Side::Left => z.left.blind.is_empty(),
                Side::Right => z.right.blind.is_empty(),
            }
        })
        .collect();
    Some((*times.first()?, *times.last()?))
}

/// Every frame after the start-up is available, and `occupied`/`alert` exactly in the truth's
/// interval within the margins.
fn check_occupancy(run: &Run, s: Side, warn: State) {
    let (on, off) = truth_occupied(run, s).expect("the scene's truth has the zone occupied");
    let mut first = None;
    let mut last = None;
    for (t, r) in &run.frames[10..] {
        let sr = side(r, s);
        assert_ne!(sr.state, State::Unavailable, "t = {t:.3}: {s:?} unavailable ({:?})", sr.reason);
        if sr.state == warn {
            first.get_or_insert(*t);
            last = Some(*t);
            assert!(
                *t >= on - ONSET_EARLY_S && *t <= off + RELEASE_LATE_S,
                "t = {t:.3}: {warn:?} outside the truth's [{on:.3}, {off:.3}] and its margins"
            );
        } else if *t >= on + ONSET_LATE_S && *t <= off {
            panic!("t = {t:.3}: {:?} while the truth has the zone occupied since {on:.3}", sr.state);
        }
    }
    let (first, last) = (first.expect("a warning"), last.expect("a warning"));
    eprintln!("{s:?}: truth [{on:.3}, {off:.3}] s, warned [{first:.3}, {last:.3}] s");
}

#[test]
fn a_car_overtaking_on_the_left_is_seen_in_the_zone_and_released() {
    // 2.0 … 7.0 s: the front enters the zone at 2.92 s, the rear leaves at 6.25 s.
    let r = run("overtake-left", 2.0, 150, &[], Opts::default());
    check_occupancy(&r, Side::Left, State::Occupied);
    // A left unit does not see the right side: it says so, always.
    for (t, rep) in &r.frames {
        assert_eq!(rep.right.state, State::Unavailable, "t = {t}");
        assert_eq!(rep.right.reason, Some(Reason::NotCovered));
    }
    // Position: the tracked front against the truth's while in the zone, within 0.4 m (the
    // grid's 0.1 m cells, the front's bottom edge vs the body's).
    let mut worst: f64 = 0.0;
    for (t, rep) in &r.frames {
        let truth = r.scene.truth_vehicles(*t)[0];
        if !(-3.5..1.0).contains(&truth.front_x_m) {
            continue;
        }
        let o = rep.left.objects.iter().filter(|o| o.in_blind).max_by(|a, b| a.x_m.total_cmp(&b.x_m));
        let o = o.unwrap_or_else(|| panic!("t = {t}: no object in the zone"));
        worst = worst.max((o.x_m - truth.front_x_m).abs());
        assert!((o.vx_mps - 3.0).abs() < 1.0, "t = {t}: vx {} against 3.0", o.vx_mps);
    }
    assert!(worst < 0.4, "front position error {worst} m");
}

#[test]
fn a_car_overtaking_on_the_right_is_seen_by_the_right_unit() {
    let r = run("overtake-right", 2.0, 150, &[], Opts::default());
    check_occupancy(&r, Side::Right, State::Occupied);
    assert!(r.frames.iter().all(|(_, rep)| rep.left.reason == Some(Reason::NotCovered)));
}

#[test]
fn the_turn_signal_makes_an_occupied_side_an_alert() {
    let r = run("hold-left", 0.0, 45, &[], Opts { turn_left: true, ..Default::default() });
    check_occupancy(&r, Side::Left, State::Alert);
}

#[test]
fn clutter_at_25_mps_and_a_car_two_lanes_away_never_warn() {
    for name in ["clutter", "two-lanes-away"] {
        let r = run(name, 1.0, 120, &[], Opts::default());
        let warned: Vec<f64> =
            r.frames.iter().filter(|(_, rep)| rep.left.state.warns()).map(|(t, _)| *t).collect();
        assert!(warned.is_empty(), "{name}: warned at {warned:?}");
        assert!(r.frames[10..].iter().all(|(_, rep)| rep.left.state == State::Clear), "{name}");
    }
}

#[test]
fn a_car_half_outside_the_view_is_occupied_and_its_front_is_where_the_view_ends() {
    // Its front (x = 4.0 m) is beyond what the mirror shows of the lane, its rear in the zone.
    let r = run("half-outside", 0.0, 60, &[], Opts::default());
    check_occupancy(&r, Side::Left, State::Occupied);
    for (t, rep) in &r.frames[10..] {
        let o = rep.left.objects.iter().find(|o| o.in_blind).expect("the car in the zone");
        // The front it can see: inside the zone's reach, never ahead of the true front.
        assert!(o.x_m > 1.5 && o.x_m <= 4.0, "t = {t}: front at {} m", o.x_m);
        assert!((o.y_m - 2.6).abs() < 0.2 && o.vx_mps.abs() < 1.0, "t = {t}: {o:?}");
    }
}

#[test]
fn standing_still_a_passing_car_is_seen() {
    let r = run("standstill", 2.0, 150, &[], Opts::default());
    check_occupancy(&r, Side::Left, State::Occupied);
}

#[test]
fn without_a_speed_signal_the_ground_gives_the_speed() {
    let r = run("overtake-left", 2.0, 150, &[], Opts { no_speed: true, ..Default::default() });
    check_occupancy(&r, Side::Left, State::Occupied);
    for (t, rep) in &r.frames[10..] {
        assert_eq!(rep.left.speed_source, Some(SpeedSource::Ground), "t = {t}");
        // Measured 24.2–24.9 m/s (a −2 % bias of the median-residual minimum, smoothed over
        // frames): within 1.25 m/s (5 %) of 25 m/s. One frame's road shift is then off by at
        // most 4 cm, under the residual's one-cell tolerance.
        let v = rep.left.speed_mps.unwrap();
        assert!((v - 25.0).abs() < 1.25, "t = {t}: ground speed {v}");
    }
}

#[test]
fn a_jumping_speed_signal_is_not_believed() {
    // Every third frame says 0 m/s: a jump of 25 m/s in 33 ms, past MAX_ACCEL_MPS2.
    let r = run("overtake-left", 2.0, 150, &[], Opts { jumping_speed: true, ..Default::default() });
    check_occupancy(&r, Side::Left, State::Occupied);
    let mut from_ground = 0;
    for (t, rep) in &r.frames[10..] {
        // A rejected frame falls back to the ground's estimate (within 1.25 m/s, as without a
        // signal); the others use the signal.
        let v = rep.left.speed_mps.unwrap();
        assert!((v - 25.0).abs() < 1.25, "t = {t}: used speed {v}");
        from_ground += usize::from(rep.left.speed_source == Some(SpeedSource::Ground));
    }
    // One frame in three jumps (140 frames checked).
    assert!((40..=52).contains(&from_ground), "{from_ground} frames on the ground's speed");
}

#[test]
fn with_sensor_noise_the_car_is_still_seen_and_nothing_else() {
    let noise = effect("noise", |e| {
        e.shot = Some(0.5);
        e.read = Some(2.0);
    });
    let r = run("overtake-left", 2.0, 150, &[noise], Opts::default());
    check_occupancy(&r, Side::Left, State::Occupied);
}

#[test]
fn a_camera_that_cannot_see_is_unavailable_never_clear() {
    // Night beyond the limits: gain 0.15 puts the asphalt at 13 DN.
    let dark = effect("exposure", |e| e.gain = Some(0.15));
    let r = run("overtake-left", 2.0, 20, &[dark], Opts::default());
    for (t, rep) in &r.frames {
        assert_eq!(rep.left.state, State::Unavailable, "t = {t}");
    }
    assert_eq!(r.frames[19].1.left.reason.map(Reason::name), Some("too_dark"));
    // Blinded by the sun: gain 4 saturates the road.
    let bright = effect("exposure", |e| e.gain = Some(4.0));
    let r = run("overtake-left", 2.0, 20, &[bright], Opts::default());
    assert!(r.frames.iter().all(|(_, rep)| rep.left.state == State::Unavailable));
    assert_eq!(r.frames[19].1.left.reason.map(Reason::name), Some("too_bright"));
}

#[test]
fn a_frozen_camera_and_no_signal_are_unavailable() {
    let scene = SceneConfig::load(&scene_path("clutter")).unwrap();
    let unit = scene.unit_as_rendered().unwrap();
    let cfg = MonitorConfig::default();
    let mut m = Monitor::new(&unit, &cfg).unwrap();
    let v = Vehicle { speed_mps: Some(25.0), ..Default::default() };
    let mut states = Vec::new();
    for k in 0..12u64 {
        let t = k as f64 / 30.0;
        let (img, _) = scene.render(t, k);
        let f = FrameRef::new(Format::Rgb8, img.width, img.height, &img.rgb).unwrap();
        states.push(m.process(t, &f, &v).unwrap().left.state);
    }
    assert_eq!(states[11], State::Clear);
    // The same frame over and over: unavailable once `frozen_frames` identical frames came.
    let (img, _) = scene.render(0.4, 12);
    let f = FrameRef::new(Format::Rgb8, img.width, img.height, &img.rgb).unwrap();
    let mut frozen_at = None;
    for k in 12..40u64 {
        let r = m.process(k as f64 / 30.0, &f, &v).unwrap();
        if r.left.state == State::Unavailable && frozen_at.is_none() {
            frozen_at = Some(k - 12 + 1);
            assert_eq!(r.left.reason, Some(Reason::Frozen));
        }
        if frozen_at.is_some() {
            assert_eq!(r.left.state, State::Unavailable, "frame {k}");
        }
    }
    // Before the freeze, the identical frames are read as road that did not move at 25 m/s:
    // the ground match fails first or the freeze is seen; either way within frozen_frames.
    assert!(frozen_at.unwrap() <= u64::from(cfg.frozen_frames), "{frozen_at:?}");
    let r = m.no_signal(2.0);
    assert_eq!((r.left.state, r.left.reason), (State::Unavailable, Some(Reason::NoSignal)));
    assert_eq!(r.right.reason, Some(Reason::NotCovered));
}

#[test]
fn the_frame_must_be_the_cameras_size() {
    let scene = SceneConfig::load(&scene_path("clutter")).unwrap();
    let mut m = Monitor::new(&scene.unit_as_rendered().unwrap(), &MonitorConfig::default()).unwrap();
    let data = vec![0u8; 320 * 240 * 3];
    let f = FrameRef::new(Format::Rgb8, 320, 240, &data).unwrap();
    let e = m.process(0.0, &f, &Vehicle::default()).unwrap_err().to_string();
    assert!(e.contains("frame.size") && e.contains("640×480"), "{e}");
}

/// `mirrorview monitor --config FILE --source SPEC`: the monitor on frames a source delivers (here
/// the hold-left scene through the `sim:` source, prerendered, so frames come at their rate),
/// through a serve config's unit, read back from its JSON.
#[test]
fn the_command_reads_any_frame_source_through_a_configs_unit() {
    let dir =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("monitor-source-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let optics = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/paper-table1.toml"),
    )
    .unwrap();
    let cfg = dir.join("unit.toml");
    std::fs::write(
        &cfg,
        format!(
            "{optics}\n[mount]\nposition_m = [2.0, 1.0, 1.0]\nyaw_deg = 180.0\n\n[service]\nsource = \
             \"still:/nonexistent.png@10\"\n\n[monitor]\n"
        ),
    )
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_mirrorview");
    let source = format!("sim:{}@prerender", scene_path("hold-left").display());
    let out = std::process::Command::new(bin)
        .args(["monitor", "--config"])
        .arg(&cfg)
        .args(["--source", &source, "--frames", "75", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let frames = v["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 75);
    assert_eq!((v["unit"].as_str(), v["coverage"]["right"].as_f64()), (Some("main"), Some(0.0)));
    let mut last_t = -1.0;
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f["sequence"].as_u64(), Some(k as u64), "every frame, in order");
        let t = f["t"].as_f64().unwrap();
        assert!(t >= last_t, "frame {k}: t {t} after {last_t}");
        last_t = t;
        // The right side is not this unit's: never clear.
        assert_eq!(f["right"]["state"].as_str(), Some("unavailable"), "frame {k}");
        // The car holds in the left zone the whole scene (truth): occupied once the monitor has
        // its first look back (0.2 s; 0.5 s allowed).
        if t > 0.5 {
            assert_eq!(f["left"]["state"].as_str(), Some("occupied"), "frame {k} at {t} s");
            let o = &f["left"]["objects"][0];
            assert!(o["x_m"].as_f64().is_some() && o["y_m"].as_f64().unwrap() > 0.5, "{o}");
        }
    }
    // Frames come at the source's rate: 74 periods at 30 fps at least (a pacer never runs early).
    assert!(last_t >= 74.0 / 30.0 - 0.01, "{last_t}");
    // Errors name what is wrong.
    for (args, want) in [
        (vec!["--unit", "nope"], "--unit \"nope\": the config's units are main"),
        (vec!["--speed-mps", "nan"], "--speed-mps NaN"),
        (vec!["--frames", "0"], "--frames 0"),
    ] {
        let out = std::process::Command::new(bin)
            .args(["monitor", "--config"])
            .arg(&cfg)
            .args(["--source", &source])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(want), "{args:?}: {err}");
    }
}
