//! Choosing a V4L2 capture mode and watching the frames: what a device offers (formats, sizes,
//! frame intervals) and the choice among them for a [`crate::CameraSpec`], the frozen-image
//! detector and the driver-sequence mapping. Platform independent (tested without a device); the
//! capture itself (feature `v4l2`, Linux) uses it.

use std::fmt;

use crate::camera::CaptureFormat;
use crate::error::Result;

/// A frame interval as V4L2 gives it: `num/den` seconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Interval {
    /// Numerator (s).
    pub num: u32,
    /// Denominator.
    pub den: u32,
}

impl Interval {
    /// Frames per second.
    pub fn fps(self) -> f64 {
        if self.num == 0 {
            0.0
        } else {
            f64::from(self.den) / f64::from(self.num)
        }
    }
}

/// The frame rates a device offers at one format and size.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Rates {
    /// A list of intervals.
    Discrete {
        /// The intervals, as enumerated.
        intervals: Vec<Interval>,
    },
    /// Any interval between two (continuous or stepwise).
    Range {
        /// Shortest interval (highest rate).
        min: Interval,
        /// Longest interval (lowest rate).
        max: Interval,
    },
}

impl Rates {
    /// The highest rate offered.
    pub fn max_fps(&self) -> f64 {
        match self {
            Rates::Discrete { intervals } => intervals.iter().map(|i| i.fps()).fold(0.0, f64::max),
            Rates::Range { min, .. } => min.fps(),
        }
    }

    /// The interval that gives `fps` (within 0.5 %), or the highest rate for `None`.
    pub fn pick(&self, fps: Option<f64>) -> Option<Interval> {
        let close = |i: Interval, f: f64| (i.fps() - f).abs() <= 0.005 * f;
        match (self, fps) {
            (Rates::Discrete { intervals }, None) => {
                intervals.iter().copied().max_by(|a, b| a.fps().total_cmp(&b.fps()))
            }
            (Rates::Discrete { intervals }, Some(f)) => intervals.iter().copied().find(|&i| close(i, f)),
            (Rates::Range { min, .. }, None) => Some(*min),
            (Rates::Range { min, max }, Some(f)) => {
                let i = Interval { num: 1000, den: (f * 1000.0).round() as u32 };
                (i.fps() <= min.fps() * 1.005 && i.fps() >= max.fps() * 0.995).then_some(i)
            }
        }
    }
}

impl fmt::Display for Rates {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Rates::Discrete { intervals } => {
                let mut fps: Vec<f64> = intervals.iter().map(|i| i.fps()).collect();
                fps.sort_by(f64::total_cmp);
                let list: Vec<String> =
                    fps.iter().map(|f| format!("{}", (f * 1000.0).round() / 1000.0)).collect();
                write!(f, "{} fps", list.join("/"))
            }
            Rates::Range { min, max } => write!(f, "{:.3}–{:.3} fps", max.fps(), min.fps()),
        }
    }
}

/// One way a device can capture: a format at a size with its rates.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Mode {
    /// Four-character code as the driver reports it (`YUYV`, `MJPG`, ...).
    pub fourcc: String,
    /// The format, when mirrorview captures it.
    pub format: Option<CaptureFormat>,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Rates offered at this size.
    pub rates: Rates,
}

/// What was chosen for a capture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Choice {
    /// Format.
    pub format: CaptureFormat,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Frame interval.
    pub interval: Interval,
}

/// Chooses how to capture `size` from `modes`: the spec's format and rate if given, else the
/// format with the highest rate at that size (ties: the order of [`CaptureFormat::ALL`]) at
/// its highest rate. The error lists what the device offers.
pub fn choose(
    modes: &[Mode],
    format: Option<CaptureFormat>,
    size: (u32, u32),
    fps: Option<f64>,
) -> Result<Choice, String> {
    let mut best: Option<(Choice, f64, usize)> = None;
    for m in modes {
        let Some(f) = m.format else { continue };
        if (m.width, m.height) != size || format.is_some_and(|want| want != f) {
            continue;
        }
        let Some(interval) = m.rates.pick(fps) else { continue };
        let rank = CaptureFormat::ALL.iter().position(|&x| x == f).unwrap_or(usize::MAX);
        let c = Choice { format: f, width: m.width, height: m.height, interval };
        let better = match &best {
            None => true,
            Some((_, r, k)) => {
                interval.fps() > *r * 1.005 || ((interval.fps() - r).abs() <= 0.005 * r && rank < *k)
            }
        };
        if better {
            best = Some((c, interval.fps(), rank));
        }
    }
    best.map(|(c, _, _)| c).ok_or_else(|| {
        let want = format!(
            "{} {}x{}{}",
            format.map_or("any of yuyv/mjpeg/rgb24/grey".to_owned(), |f| f.name().to_owned()),
            size.0,
            size.1,
            fps.map_or(String::new(), |f| format!(" at {f} fps"))
        );
        format!("cannot capture {want}; the device offers: {}", describe_modes(modes))
    })
}

/// `YUYV 640x480 (1/2/5/.../25 fps), ...; GREY ...; also, not captured by mirrorview: UYVY, ...`
/// — every size and rate of the formats mirrorview captures, the other formats by name.
pub fn describe_modes(modes: &[Mode]) -> String {
    if modes.is_empty() {
        return "no capture formats".into();
    }
    let mut out: Vec<String> = Vec::new();
    let mut others: Vec<&str> = Vec::new();
    let mut i = 0;
    while i < modes.len() {
        let code = &modes[i].fourcc;
        let mut sizes = Vec::new();
        let supported = modes[i].format.is_some();
        while i < modes.len() && &modes[i].fourcc == code {
            sizes.push(format!("{}x{} ({})", modes[i].width, modes[i].height, modes[i].rates));
            i += 1;
        }
        if supported {
            out.push(format!("{code} {}", sizes.join(", ")));
        } else if !others.contains(&code.as_str()) {
            others.push(code);
        }
    }
    if out.is_empty() {
        out.push("none of yuyv/mjpeg/rgb24/grey".into());
    }
    if !others.is_empty() {
        out.push(format!("also, not captured by mirrorview: {}", others.join(", ")));
    }
    out.join("; ")
}

/// A four-character code's bytes (padded with spaces).
pub fn fourcc_bytes(code: &str) -> [u8; 4] {
    let mut b = [b' '; 4];
    for (d, s) in b.iter_mut().zip(code.bytes()) {
        *d = s;
    }
    b
}

/// Counts identical frames in a row by a 64-bit content hash (xxh3; ~30 GB/s, so a 720p YUYV
/// frame costs ~60 µs). A real sensor's noise changes every frame; bit-identical frames mean
/// the camera or its driver is re-sending a stale image.
#[derive(Clone, Debug, Default)]
pub struct FreezeDetector {
    last: Option<u64>,
    repeats: u32,
}

impl FreezeDetector {
    /// Feeds one frame's bytes; returns how many frames in a row before it had the same content.
    pub fn feed(&mut self, data: &[u8]) -> u32 {
        let h = xxhash_rust::xxh3::xxh3_64(data);
        self.repeats = if self.last == Some(h) { self.repeats.saturating_add(1) } else { 0 };
        self.last = Some(h);
        self.repeats
    }

    /// Forgets the last frame (after a reconnect).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

/// Maps a driver's 32-bit frame sequence onto the source's 64-bit one: increasing across wraps
/// and reconnects; a jump of more than one is frames the driver dropped.
#[derive(Clone, Debug, Default)]
pub struct SequenceMap {
    last_driver: Option<u32>,
    last: Option<u64>,
}

impl SequenceMap {
    /// The source sequence of a frame with the driver's sequence `driver`.
    pub fn next(&mut self, driver: u32) -> u64 {
        let seq = match (self.last, self.last_driver) {
            (None, _) => 0,
            // First frame of a new session (after a reconnect): continue without a gap.
            (Some(l), None) => l + 1,
            (Some(l), Some(d)) => l + u64::from(driver.wrapping_sub(d).max(1)),
        };
        self.last_driver = Some(driver);
        self.last = Some(seq);
        seq
    }

    /// A new streaming session starts (the driver's counter restarts).
    pub fn restart(&mut self) {
        self.last_driver = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mode(code: &str, w: u32, h: u32, fps: &[u32]) -> Mode {
        Mode {
            fourcc: code.into(),
            format: CaptureFormat::from_fourcc(fourcc_bytes(code)),
            width: w,
            height: h,
            rates: Rates::Discrete { intervals: fps.iter().map(|&f| Interval { num: 1, den: f }).collect() },
        }
    }

    #[test]
    fn choose_prefers_the_highest_rate_then_yuyv() {
        // A typical UVC camera: YUYV is slow at 720p, MJPEG is not.
        let uvc = [
            mode("YUYV", 640, 480, &[30, 15]),
            mode("YUYV", 1280, 720, &[10, 5]),
            mode("MJPG", 640, 480, &[30, 15]),
            mode("MJPG", 1280, 720, &[30, 15]),
        ];
        let c = choose(&uvc, None, (1280, 720), None).unwrap();
        assert_eq!((c.format, c.interval.fps()), (CaptureFormat::Mjpeg, 30.0));
        let c = choose(&uvc, None, (640, 480), None).unwrap();
        assert_eq!((c.format, c.interval.fps()), (CaptureFormat::Yuyv, 30.0), "tie → YUYV");
        let c = choose(&uvc, Some(CaptureFormat::Yuyv), (1280, 720), Some(5.0)).unwrap();
        assert_eq!((c.format, c.interval), (CaptureFormat::Yuyv, Interval { num: 1, den: 5 }));
        let e = choose(&uvc, Some(CaptureFormat::Yuyv), (1280, 720), Some(30.0)).unwrap_err();
        assert!(e.contains("cannot capture yuyv 1280x720 at 30 fps"), "{e}");
        assert!(e.contains("YUYV 640x480 (15/30 fps), 1280x720 (5/10 fps); MJPG 640x480"), "{e}");
        let e = choose(&uvc, None, (800, 600), None).unwrap_err();
        assert!(e.contains("any of yuyv/mjpeg/rgb24/grey 800x600"), "{e}");
        let e =
            choose(&[mode("UYVY", 640, 480, &[30]), mode("UYVY", 320, 240, &[30])], None, (640, 480), None)
                .unwrap_err();
        assert!(
            e.ends_with("offers: none of yuyv/mjpeg/rgb24/grey; also, not captured by mirrorview: UYVY"),
            "{e}"
        );
    }

    #[test]
    fn ranges_pick_the_asked_rate_inside_them() {
        let r = Rates::Range { min: Interval { num: 1, den: 60 }, max: Interval { num: 1, den: 1 } };
        assert_eq!(r.pick(None), Some(Interval { num: 1, den: 60 }));
        assert_eq!(r.pick(Some(29.97)).map(|i| i.fps()), Some(29.97));
        assert_eq!(r.pick(Some(61.0)), None);
        assert_eq!(r.max_fps(), 60.0);
    }

    #[test]
    fn fourcc_round_trip() {
        for f in CaptureFormat::ALL {
            assert_eq!(CaptureFormat::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!(CaptureFormat::from_fourcc(*b"UYVY"), None);
    }

    #[test]
    fn freeze_detector_counts_identical_frames_in_a_row() {
        let mut d = FreezeDetector::default();
        assert_eq!(d.feed(b"a"), 0);
        assert_eq!(d.feed(b"a"), 1);
        assert_eq!(d.feed(b"a"), 2);
        assert_eq!(d.feed(b"b"), 0);
        assert_eq!(d.feed(b"b"), 1);
        d.reset();
        assert_eq!(d.feed(b"b"), 0);
    }

    #[test]
    fn sequence_map_counts_gaps_wraps_and_restarts() {
        let mut s = SequenceMap::default();
        assert_eq!(s.next(7), 0);
        assert_eq!(s.next(8), 1);
        assert_eq!(s.next(11), 4, "two frames dropped");
        s.restart();
        assert_eq!(s.next(0), 5, "a new session continues without a gap");
        assert_eq!(s.next(u32::MAX), 5 + u64::from(u32::MAX));
        assert_eq!(s.next(0), 6 + u64::from(u32::MAX), "the driver's counter wraps");
        assert_eq!(s.next(0), 7 + u64::from(u32::MAX), "a repeated number still advances");
    }
}
