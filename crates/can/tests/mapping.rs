//! The shipped example DBC and mapping: decoding every signal kind, resolving names, and the
//! errors a wrong mapping gets.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;

use mirrorview_can::parse_frame;
use mirrorview_can::{CanConfig, Database, Fed, Observation, Signal};

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

fn db() -> Database {
    Database::parse(&std::fs::read_to_string(repo("deploy/can/body.dbc")).unwrap(), "body.dbc").unwrap()
}

fn mapping_config() -> CanConfig {
    let text = std::fs::read_to_string(repo("deploy/can/mapping.toml")).unwrap();
    #[derive(serde::Deserialize)]
    struct T {
        can: CanConfig,
    }
    toml::from_str::<T>(&text).unwrap().can
}

#[test]
fn example_dbc_decodes_every_signal_kind() {
    let db = db();
    let gear = db.message_named("GEAR_STATUS").unwrap();
    // GEAR_POS (Motorola 4 bits from bit 7) = 1 "R"; VEHICLE_SPEED (Motorola 16, ×0.01) = 0x1234;
    // LAT_ACCEL (Motorola signed 12 bits from bit 39) = -2 → -0.02; ENGINE_TEMP (Intel signed,
    // ×0.5 + 40) = -10 → 35.
    let f = parse_frame("3E9#1000123400200000").unwrap();
    let mut f = f;
    let mut data = f.data().to_vec();
    let lat = gear.signals.iter().find(|s| s.name == "LAT_ACCEL").unwrap();
    mirrorview_can::put_raw(lat, -2, &mut data);
    let temp = gear.signals.iter().find(|s| s.name == "ENGINE_TEMP").unwrap();
    mirrorview_can::put_raw(temp, -10, &mut data);
    f = mirrorview_can::CanMsg::new(f.id, false, mirrorview_can::Kind::Data, &data).unwrap();
    let d = gear.decode(&f).unwrap();
    let get = |n: &str| d.iter().find(|x| x.name == n).unwrap().clone();
    assert_eq!((get("GEAR_POS").raw, get("GEAR_POS").label.as_deref()), (1, Some("R")));
    assert!((get("VEHICLE_SPEED").physical - 46.6).abs() < 1e-9, "{:?}", get("VEHICLE_SPEED"));
    assert_eq!(get("LAT_ACCEL").raw, -2);
    assert!((get("LAT_ACCEL").physical + 0.02).abs() < 1e-12);
    assert_eq!((get("ENGINE_TEMP").raw, get("ENGINE_TEMP").physical), (-10, 35.0));
    // Multiplexed: page 0 carries the left warning, page 1 the right one.
    let bsm = db.message_named("BSM_STATUS").unwrap();
    assert_eq!(bsm.dbc_id, 0x18FF_1000 | 0x8000_0000);
    let names = |frame: &str| -> Vec<String> {
        bsm.decode(&parse_frame(frame).unwrap()).unwrap().into_iter().map(|d| d.name).collect()
    };
    assert_eq!(
        names("18FF1000#0001000000000000"),
        ["BSM_PAGE", "BSM_LEFT_WARN", "BSM_LEFT_LEVEL", "BSM_RANGE"]
    );
    assert_eq!(
        names("18FF1000#0101000000000000"),
        ["BSM_PAGE", "BSM_RIGHT_WARN", "BSM_RIGHT_LEVEL", "BSM_RANGE"]
    );
    assert_eq!(
        names("18FF1000#0201000000000000"),
        ["BSM_PAGE", "BSM_RANGE"],
        "page 2: no multiplexed signal"
    );
}

#[test]
fn the_shipped_mapping_resolves_and_turns_frames_into_observations() {
    let m = mapping_config().resolve_with(&db()).unwrap();
    assert_eq!(m.ids, [1000, 1001, 0x18FF_1000 | 0x8000_0000]);
    assert_eq!(m.policy.blink_hold.as_millis(), 800);
    assert_eq!(m.policy.lamp, [Signal::TurnLeft, Signal::TurnRight]);
    let fed = |s: &str| m.feed(&parse_frame(s).unwrap());
    assert_eq!(
        fed("3E8#0100"),
        Fed::Observed(vec![
            Observation::Flag(Signal::Hazard, false),
            Observation::Flag(Signal::TurnLeft, true),
            Observation::Flag(Signal::TurnRight, false),
        ])
    );
    assert_eq!(
        fed("3E9#1000123400000000"),
        Fed::Observed(vec![Observation::Flag(Signal::Reverse, true), Observation::Speed(46.6)])
    );
    assert_eq!(fed("3E8#01"), Fed::WrongLength { message: "BODY_LIGHTS".into(), got: 1, want: 2 });
    assert_eq!(
        fed("3E8#0100000000000000"),
        Fed::WrongLength { message: "BODY_LIGHTS".into(), got: 8, want: 2 }
    );
    assert_eq!(fed("123#00"), Fed::Ignored);
    // The right warning is on page 1 only: page 0 says nothing about it.
    assert_eq!(
        fed("18FF1000#0001000000000000"),
        Fed::Observed(vec![Observation::Flag(Signal::BlindSpotLeft, true)])
    );
}

#[test]
fn a_wrong_mapping_names_the_key_and_what_the_dbc_has() {
    let db = db();
    let with = |edit: &dyn Fn(&mut CanConfig)| {
        let mut c = mapping_config();
        edit(&mut c);
        c.resolve_with(&db).unwrap_err().to_string()
    };
    let e = with(&|c| c.signals.get_mut("turn_left").unwrap().message = "LIGHTS".into());
    assert!(e.contains("can.signals.turn_left.message: \"LIGHTS\" is not in the DBC; its messages: BODY_LIGHTS, GEAR_STATUS, BSM_STATUS"), "{e}");
    let e = with(&|c| c.signals.get_mut("turn_left").unwrap().signal = "LEFT".into());
    assert!(
        e.contains(
            "can.signals.turn_left.signal: \"LEFT\" is not in BODY_LIGHTS; its signals: TURN_LAMP_LEFT"
        ),
        "{e}"
    );
    let e = with(&|c| {
        c.signals.get_mut("reverse").unwrap().on = vec![mirrorview_can::Value::Name("REVERSE".into())]
    });
    assert!(e.contains("\"REVERSE\" is not in GEAR_STATUS.GEAR_POS's value table: P (0), R (1), N (2), D (3), INVALID (15)"), "{e}");
    let e =
        with(&|c| c.signals.get_mut("hazard").unwrap().on = vec![mirrorview_can::Value::Name("ON".into())]);
    assert!(e.contains("BODY_LIGHTS.HAZARD_SWITCH has no value table; give raw integers"), "{e}");
    // Only what switches a view is required: speed alone does not.
    let e = with(&|c| c.signals.retain(|k, _| k == "speed"));
    assert!(
        e.contains(
            "can.signals: only speed mapped: map at least one of turn_left, turn_right, hazard, reverse"
        ),
        "{e}"
    );
    let e = with(&|c| c.signals.clear());
    assert!(e.contains("can.signals: no signal mapped"), "{e}");
    // Blind-spot warnings alone switch views only when asked to.
    let e = with(&|c| c.signals.retain(|k, _| k.starts_with("blind_spot")));
    assert!(e.contains("only blind_spot_left, blind_spot_right mapped"), "{e}");
    let mut c = mapping_config();
    c.signals.retain(|k, _| k.starts_with("blind_spot"));
    c.switch_on_blind_spot_warning = true;
    assert!(c.resolve_with(&db).is_ok());
    let e = with(&|c| c.blink_hold_ms = 9000);
    assert!(e.contains("can.blink_hold_ms: 9000: must be in 0..=5000"), "{e}");
    let e = with(&|c| c.signal_timeout_ms = 10);
    assert!(e.contains("can.signal_timeout_ms: 10: must be in 50..=60000"), "{e}");
    let e = with(&|c| c.signals.get_mut("reverse").unwrap().kind = Some("lamp".into()));
    assert!(e.contains("lamp (blink hold) applies to turn_left, turn_right and hazard"), "{e}");
    let e = with(&|c| {
        let m = c.signals["turn_left"].clone();
        c.signals.insert("wipers".into(), m);
    });
    assert!(
        e.contains(
            "can.signals.wipers: unknown vehicle signal; known: turn_left, turn_right, hazard, reverse"
        ),
        "{e}"
    );
    // By ID works as well as by name.
    let mut c = mapping_config();
    c.signals.get_mut("turn_left").unwrap().message = "0x3E8".into();
    assert!(c.resolve_with(&db).is_ok());
}

#[test]
fn a_mapping_with_only_the_two_lamps_switches_sides_and_shows_hazard_when_both_blink() {
    use mirrorview_can::{decide, Reason, Tracker, Tri, Views};
    use std::time::{Duration, Instant};
    let db = db();
    let mut c = mapping_config();
    c.signals.retain(|k, _| k == "turn_left" || k == "turn_right");
    let m = c.resolve_with(&db).unwrap();
    assert!(m.is_mapped(Signal::TurnLeft) && !m.is_mapped(Signal::Hazard) && !m.is_mapped(Signal::Reverse));
    let views = Views { default: "pano".into(), left: "L".into(), right: "R".into(), reverse: "rev".into() };
    let mut tr = Tracker::new(m.policy.clone());
    let t0 = Instant::now();
    let at = |ms: u64| t0 + Duration::from_millis(ms);
    // BODY_LIGHTS: bit 0 left lamp, bit 1 right lamp (deploy/can/body.dbc), every 100 ms.
    let mut feed = |ms: u64, byte: u8| {
        let Fed::Observed(obs) = m.feed(&parse_frame(&format!("3E8#{byte:02X}00")).unwrap()) else {
            panic!("BODY_LIGHTS not decoded")
        };
        for o in obs {
            tr.push(at(ms), o);
        }
    };
    let mut timeline = Vec::new();
    // 0–1 s nothing on, 1–3 s the left lamp blinking (1.5 Hz), 3–4 s off (the hold lets go),
    // 4–6 s the right lamp blinking, 6–7 s off, 7–9 s both blinking together (hazard), 9–10 s off.
    for k in 0..100u64 {
        let ms = k * 100;
        let phase_on = (ms % 666) < 333;
        let (l, r) = match ms {
            1000..=2999 => (phase_on, false),
            4000..=5999 => (false, phase_on),
            7000..=8999 => (phase_on, phase_on),
            _ => (false, false),
        };
        feed(ms, u8::from(l) | (u8::from(r) << 1));
    }
    for ms in (50..10_000).step_by(50) {
        let s = tr.at(at(ms));
        // Not mapped is its own state, never unknown: no signal_timeout from them.
        assert_eq!((s.get(Signal::Hazard), s.get(Signal::Reverse)), (Tri::NotMapped, Tri::NotMapped));
        assert!(tr.unknown(at(ms)).is_empty(), "at {ms} ms: {:?}", tr.unknown(at(ms)));
        let (view, reason) = decide(&s, None, &views, tr.config(), at(ms));
        if timeline.last().map(|(_, v, r): &(u64, String, Reason)| (v.clone(), *r))
            != Some((view.clone(), reason))
        {
            timeline.push((ms, view, reason));
        }
    }
    let got: Vec<(String, Reason)> = timeline.iter().map(|(_, v, r)| (v.clone(), *r)).collect();
    assert_eq!(
        got,
        [
            ("pano".to_string(), Reason::Default),
            ("L".to_string(), Reason::TurnLeft),
            ("pano".to_string(), Reason::Default),
            ("R".to_string(), Reason::TurnRight),
            ("pano".to_string(), Reason::Default),
            ("pano".to_string(), Reason::Hazard),
            ("pano".to_string(), Reason::Default),
        ],
        "{timeline:?}"
    );
    // Silence: the mapped lamps time out, and only they are named.
    let late = at(9_900 + 1_100);
    assert_eq!(tr.at(late).get(Signal::TurnLeft), Tri::Unknown);
    assert_eq!(tr.unknown(late), [Signal::TurnLeft, Signal::TurnRight]);
    assert_eq!(decide(&tr.at(late), None, &views, tr.config(), late).1, Reason::SignalTimeout);
}

#[test]
fn a_bad_dbc_is_an_error_naming_the_file() {
    let e = Database::parse("BO_ 1 X: 1 Y\n SG_ A : 4|8@1+ (1,0) [0|1] \"\" Y\n", "bad.dbc")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("DBC bad.dbc") && e.contains("X.A: bits reach bit 11, past the message's 1 bytes"),
        "{e}"
    );
    let e = Database::parse("this is not a dbc", "junk.dbc").unwrap_err().to_string();
    assert!(e.starts_with("DBC junk.dbc: "), "{e}");
}

#[test]
fn absurd_start_bits_and_lengths_are_named_errors_not_overflows() {
    let parse = |text: &str| Database::parse(text, "absurd.dbc").unwrap_err().to_string();
    for (text, want) in [
        (
            "BO_ 1 X: 8 Y\n SG_ A : 4294967295|8@1+ (1,0) [0|1] \"\" Y\n",
            "X.A: start bit 4294967295 (0..=511)",
        ),
        (
            "BO_ 1 X: 8 Y\n SG_ A : 18446744073709551615|64@0+ (1,0) [0|1] \"\" Y\n",
            "X.A: start bit 18446744073709551615 (0..=511)",
        ),
        (
            "BO_ 1 X: 8 Y\n SG_ A : 0|18446744073709551615@1+ (1,0) [0|1] \"\" Y\n",
            "length 18446744073709551615 bits",
        ),
        (
            "BO_ 1 X: 18446744073709551615 Y\n SG_ A : 0|8@1+ (1,0) [0|1] \"\" Y\n",
            "X: length 18446744073709551615 bytes (0..=64)",
        ),
        (
            "BO_ 1 X: 64 Y\n SG_ A : 505|64@1+ (1,0) [0|1] \"\" Y\n",
            "start bit 505, 64 bits: reaches past 64 bytes",
        ),
        (
            "BO_ 1 X: 64 Y\n SG_ A : 503|64@0+ (1,0) [0|1] \"\" Y\n",
            "start bit 503, 64 bits: reaches past 64 bytes",
        ),
    ] {
        let e = parse(text);
        assert!(e.contains(want), "{text:?}: {e}");
    }
    // The largest legal ones still parse: a 64-bit Motorola signal ending in the last byte.
    assert!(Database::parse("BO_ 1 X: 64 Y\n SG_ A : 455|64@0+ (1,0) [0|1] \"\" Y\n", "ok.dbc").is_ok());
}
