//! Properties of the view-selection policy over random signal timelines (injected clock: every
//! instant is `t0 + ms`).
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::time::{Duration, Instant};

use mirrorview_can::{decide, Observation, Override, PolicyConfig, Reason, Signal, Tracker, Tri, Views};
use proptest::prelude::*;

const FLAGS: [Signal; 4] = [Signal::TurnLeft, Signal::TurnRight, Signal::Hazard, Signal::Reverse];

fn views() -> Views {
    Views { default: "pano".into(), left: "left".into(), right: "right".into(), reverse: "rev".into() }
}

fn cfg() -> PolicyConfig {
    PolicyConfig {
        blink_hold: Duration::from_millis(800),
        timeout: Some(Duration::from_millis(1000)),
        lamp: vec![Signal::TurnLeft, Signal::TurnRight],
        blind_spot_switch: false,
        ..PolicyConfig::default()
    }
}

/// Random frames: (ms since t0, signal index, on).
fn timeline() -> impl Strategy<Value = Vec<(u64, usize, bool)>> {
    prop::collection::vec((0u64..6000, 0usize..4, any::<bool>()), 0..120).prop_map(|mut v| {
        v.sort_by_key(|e| e.0);
        v
    })
}

/// Sorted instants to ask about (the policy is asked in time order, as frames are captured).
fn instants() -> impl Strategy<Value = Vec<u64>> {
    prop::collection::vec(0u64..7000, 1..40).prop_map(|mut v| {
        v.sort_unstable();
        v
    })
}

/// What the policy decides at each of `times` (ascending), fed `events`.
fn run(
    events: &[(u64, usize, bool)],
    times: &[u64],
    ovr: Option<&Override>,
    t0: Instant,
) -> Vec<(String, Reason)> {
    assert!(times.windows(2).all(|w| w[0] <= w[1]));
    let mut tr = Tracker::new(cfg());
    for &(ms, s, on) in events {
        tr.push(t0 + Duration::from_millis(ms), Observation::Flag(FLAGS[s], on));
    }
    times
        .iter()
        .map(|&ms| {
            let t = t0 + Duration::from_millis(ms);
            decide(&tr.at(t), ovr, &views(), &cfg(), t)
        })
        .collect()
}

/// The last frame of signal `s` at or before `ms`.
fn last(events: &[(u64, usize, bool)], s: usize, ms: u64) -> Option<(u64, bool)> {
    events.iter().rev().find(|e| e.1 == s && e.0 <= ms).map(|e| (e.0, e.2))
}

/// The last "on" frame of `s` at or before `ms`.
fn last_on(events: &[(u64, usize, bool)], s: usize, ms: u64) -> Option<u64> {
    events.iter().rev().find(|e| e.1 == s && e.0 <= ms && e.2).map(|e| e.0)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    /// Reverse heard on, recently: the reverse view, whatever else is on and any override.
    #[test]
    fn reverse_overrides_everything(events in timeline(), times in instants()) {
        let t0 = Instant::now();
        let ovr = Override { view: "left".into(), until: t0 + Duration::from_secs(100), until_unix_ns: 0 };
        let got = run(&events, &times, Some(&ovr), t0);
        for (&ms, (view, reason)) in times.iter().zip(&got) {
            let reverse_on = last(&events, 3, ms).is_some_and(|(at, on)| on && ms - at <= 1000);
            prop_assert_eq!(reverse_on, *reason == Reason::Reverse, "at {} ms", ms);
            if reverse_on {
                prop_assert_eq!(view.as_str(), "rev");
            } else {
                prop_assert_eq!(*reason, Reason::Override, "an override in force wins over the rest");
            }
        }
    }

    /// A turn view is only ever chosen from a signal heard within the time-out and on within the
    /// hold; hazard (or both lamps) never shows a side.
    #[test]
    fn turn_views_need_a_fresh_on_signal(events in timeline(), times in instants()) {
        let t0 = Instant::now();
        for (&ms, (view, reason)) in times.iter().zip(run(&events, &times, None, t0)) {
            let fresh = |s: usize| last(&events, s, ms).is_some_and(|(at, _)| ms - at <= 1000);
            // The model: heard within the time-out, and on now or (lamps) on within the hold.
            let on = |s: usize| {
                fresh(s)
                    && (last(&events, s, ms).unwrap().1
                        || (s < 2 && last_on(&events, s, ms).is_some_and(|at| ms - at <= 800)))
            };
            match reason {
                Reason::TurnLeft => {
                    prop_assert!(on(0) && !on(1) && !on(2));
                    prop_assert_eq!(view.as_str(), "left");
                }
                Reason::TurnRight => {
                    prop_assert!(on(1) && !on(0));
                    prop_assert_eq!(view.as_str(), "right");
                }
                Reason::Hazard => {
                    prop_assert!(on(2) || (on(0) && on(1)));
                    prop_assert_eq!(view.as_str(), "pano");
                }
                Reason::SignalTimeout => {
                    prop_assert_eq!(view.as_str(), "pano");
                    prop_assert!((0..4).any(|s| !fresh(s)), "a timeout names an unknown signal");
                }
                Reason::Default => prop_assert!((0..4).all(fresh) && !(0..4).any(on)),
                _ => {}
            }
        }
    }

    /// A lamp blinking with an off phase shorter than the hold keeps its side, without a single
    /// frame of flicker, from its first "on" until the hold after its last one.
    #[test]
    fn a_blinker_holds_its_side(period_ms in 400u64..1500, duty in 0.3f64..0.7, cycles in 2u64..6, frame_ms in 20u64..120) {
        let on_ms = ((period_ms as f64 * duty) as u64).max(frame_ms);
        let t0 = Instant::now();
        let end = cycles * period_ms;
        let mut events = Vec::new();
        let mut t = 0;
        while t <= end + 2000 {
            let lamp = t < end && t % period_ms < on_ms;
            events.push((t, 0usize, lamp));
            for s in 1..4 {
                events.push((t, s, false));
            }
            t += frame_ms;
        }
        let ons: Vec<u64> = events.iter().filter(|e| e.1 == 0 && e.2).map(|e| e.0).collect();
        // The off phase as the frames sample it must fit in the hold.
        prop_assume!(ons.windows(2).all(|w| w[1] - w[0] <= 800));
        let last_on_ms = *ons.last().unwrap();
        let times: Vec<u64> = (0..end + 1500).step_by(7).collect();
        for (&ms, (_, reason)) in times.iter().zip(run(&events, &times, None, t0)) {
            let want = if ms <= last_on_ms + 800 { Reason::TurnLeft } else { Reason::Default };
            prop_assert_eq!(reason, want, "at {} ms (last on {} ms)", ms, last_on_ms);
        }
    }

    /// The decision at t depends only on frames that arrived by t: frames arriving later change
    /// nothing about it, however they are queued.
    #[test]
    fn decisions_ignore_the_future(events in timeline(), later in timeline(), cut in 0u64..6000) {
        let t0 = Instant::now();
        let before: Vec<_> = events.iter().copied().filter(|e| e.0 <= cut).collect();
        let after: Vec<_> = later.iter().copied().map(|(ms, s, on)| (cut + 1 + ms, s, on)).collect();
        let mut all = before.clone();
        all.extend(after);
        let times = [cut];
        prop_assert_eq!(run(&before, &times, None, t0), run(&all, &times, None, t0));
    }
}

#[test]
fn an_override_lasts_until_it_expires() {
    let t0 = Instant::now();
    let mut tr = Tracker::new(cfg());
    for s in FLAGS {
        tr.push(t0, Observation::Flag(s, false));
    }
    let ovr = Override { view: "right".into(), until: t0 + Duration::from_millis(300), until_unix_ns: 0 };
    let at = |ms: u64, tr: &mut Tracker| {
        let t = t0 + Duration::from_millis(ms);
        decide(&tr.at(t), Some(&ovr), &views(), &cfg(), t)
    };
    assert_eq!(at(299, &mut tr), ("right".into(), Reason::Override));
    assert_eq!(at(300, &mut tr), ("pano".into(), Reason::Default));
    assert_eq!(tr.states(t0 + Duration::from_millis(300)).get(Signal::TurnLeft), Tri::Off);
}
