//! What a V4L2 source is asked for: the device (a path, a card name or a bus), the pixel format,
//! size and rate, and the robustness knobs. Platform independent (parsing and checks); the
//! capture itself is in `v4l2.rs`.

use std::fmt;
use std::path::PathBuf;

use crate::error::{Error, Result};

/// Which camera.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeviceSel {
    /// A device node (`/dev/video0`, or a udev symlink such as `/dev/v4l/by-id/...`).
    Path(PathBuf),
    /// The driver's card name (`v4l2-ctl --info` "Card type"): exact, else a unique
    /// case-insensitive substring.
    Card(String),
    /// The bus info (`usb-0000:00:14.0-2`, `platform:vivid-000`), exact.
    Bus(String),
}

impl fmt::Display for DeviceSel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSel::Path(p) => write!(f, "{}", p.display()),
            DeviceSel::Card(c) => write!(f, "card={c}"),
            DeviceSel::Bus(b) => write!(f, "bus={b}"),
        }
    }
}

/// A pixel format mirrorview captures.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CaptureFormat {
    /// YUYV 4:2:2, handed to restore's fused YUYV → RGB path without a copy.
    Yuyv,
    /// Motion JPEG, decoded by libjpeg-turbo.
    Mjpeg,
    /// Packed RGB, 8 bits per channel (`RGB3`).
    Rgb24,
    /// 8-bit gray (`GREY`), expanded to RGB.
    Grey,
}

impl CaptureFormat {
    /// All, in the order preferred when two offer the same rate (cheapest path first).
    pub const ALL: [CaptureFormat; 4] =
        [CaptureFormat::Yuyv, CaptureFormat::Mjpeg, CaptureFormat::Rgb24, CaptureFormat::Grey];

    /// The V4L2 four-character code.
    pub fn fourcc(self) -> [u8; 4] {
        match self {
            CaptureFormat::Yuyv => *b"YUYV",
            CaptureFormat::Mjpeg => *b"MJPG",
            CaptureFormat::Rgb24 => *b"RGB3",
            CaptureFormat::Grey => *b"GREY",
        }
    }

    /// The format of a four-character code, if mirrorview captures it.
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.fourcc() == code)
    }

    /// The name used in specs and listings.
    pub fn name(self) -> &'static str {
        match self {
            CaptureFormat::Yuyv => "yuyv",
            CaptureFormat::Mjpeg => "mjpeg",
            CaptureFormat::Rgb24 => "rgb24",
            CaptureFormat::Grey => "grey",
        }
    }
}

impl fmt::Display for CaptureFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A V4L2 source as configured: `v4l2:DEVICE[@KEY=VALUE,...]`.
///
/// DEVICE is a path (`/dev/video0`), `card=NAME` or `bus=INFO`. Keys:
/// `format` (yuyv, mjpeg, rgb24, grey; default: the one with the highest rate at the size, YUYV
/// first on ties), `size` (WxH; default: the camera size of the optics config), `fps` (default:
/// the highest offered), `buffers` (mmap buffers, 2..=32, default 4), `stall_ms` (no frame for
/// this long = stalled, 50..=60000, default 1000), `freeze_frames` (this many identical frames in
/// a row = frozen, 0 = off, else 2..=100000, default 30).
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSpec {
    /// Which camera.
    pub device: DeviceSel,
    /// Pixel format; `None` = choose.
    pub format: Option<CaptureFormat>,
    /// Frame size; `None` = the caller's (the service: the optics config's camera).
    pub size: Option<(u32, u32)>,
    /// Frame rate; `None` = the highest offered at the size.
    pub fps: Option<f64>,
    /// mmap buffers.
    pub buffers: u32,
    /// No frame for this long = stalled (ms).
    pub stall_ms: u32,
    /// Identical frames in a row that count as frozen (0 = no check).
    pub freeze_frames: u32,
}

impl CameraSpec {
    /// Defaults for `device`.
    pub fn new(device: DeviceSel) -> Self {
        CameraSpec {
            device,
            format: None,
            size: None,
            fps: None,
            buffers: 4,
            stall_ms: 1000,
            freeze_frames: 30,
        }
    }

    /// Parses the part after `v4l2:`.
    pub fn parse(rest: &str) -> Result<Self> {
        let spec = format!("v4l2:{rest}");
        let bad = |why: String| Error::BadSpec { spec: spec.clone(), why };
        let (dev, opts) = match rest.split_once('@') {
            Some((d, o)) => (d, Some(o)),
            None => (rest, None),
        };
        let device = if let Some(c) = dev.strip_prefix("card=") {
            DeviceSel::Card(c.to_owned())
        } else if let Some(b) = dev.strip_prefix("bus=") {
            DeviceSel::Bus(b.to_owned())
        } else {
            DeviceSel::Path(dev.into())
        };
        if matches!(&device, DeviceSel::Card(s) | DeviceSel::Bus(s) if s.is_empty()) || dev.is_empty() {
            return Err(
                bad("the device is empty (a path such as /dev/video0, card=NAME or bus=INFO)".into()),
            );
        }
        let mut c = CameraSpec::new(device);
        for kv in opts.into_iter().flat_map(|o| o.split(',')).filter(|s| !s.is_empty()) {
            let (k, v) = kv.split_once('=').ok_or_else(|| bad(format!("option {kv:?} is not KEY=VALUE")))?;
            let int = |lo: u32, hi: u32| -> Result<u32> {
                match v.parse::<u32>() {
                    Ok(n) if (lo..=hi).contains(&n) => Ok(n),
                    _ => Err(bad(format!("{k} = {v:?}: must be an integer in {lo}..={hi}"))),
                }
            };
            match k {
                "format" => {
                    c.format = match v.to_ascii_lowercase().as_str() {
                        "auto" => None,
                        name => Some(CaptureFormat::ALL.into_iter().find(|f| f.name() == name).ok_or_else(
                            || bad(format!("format = {v:?}: must be auto, yuyv, mjpeg, rgb24 or grey")),
                        )?),
                    }
                }
                "size" => {
                    let parsed = v
                        .split_once(['x', 'X'])
                        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)));
                    match parsed {
                        Some((w, h)) if (1..=16384).contains(&w) && (1..=16384).contains(&h) => {
                            c.size = Some((w, h))
                        }
                        _ => return Err(bad(format!("size = {v:?}: must be WxH with each in 1..=16384"))),
                    }
                }
                "fps" => match v.parse::<f64>() {
                    Ok(f) if f.is_finite() && f > 0.0 && f <= 1000.0 => c.fps = Some(f),
                    _ => return Err(bad(format!("fps = {v:?}: must be a number in (0, 1000]"))),
                },
                "buffers" => c.buffers = int(2, 32)?,
                "stall_ms" => c.stall_ms = int(50, 60_000)?,
                "freeze_frames" => {
                    c.freeze_frames = int(0, 100_000)?;
                    if c.freeze_frames == 1 {
                        return Err(bad("freeze_frames = 1: must be 0 (off) or in 2..=100000".into()));
                    }
                }
                _ => {
                    return Err(bad(format!(
                        "unknown option {k:?} (format, size, fps, buffers, stall_ms, freeze_frames)"
                    )))
                }
            }
        }
        Ok(c)
    }
}

impl fmt::Display for CameraSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "v4l2:{}", self.device)
    }
}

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

/// Decodes one MJPEG frame of `w`×`h` into packed RGB8 with libjpeg-turbo (a decompressor made
/// on first use and kept). UVC cameras often leave out the Huffman tables (DHT); libjpeg-turbo
/// supplies the standard ones then.
pub fn decode_mjpeg(
    decoder: &mut Option<turbojpeg::Decompressor>,
    jpeg: &[u8],
    w: u32,
    h: u32,
    rgb: &mut Vec<u8>,
) -> std::result::Result<(), String> {
    if decoder.is_none() {
        *decoder = Some(turbojpeg::Decompressor::new().map_err(|e| format!("libjpeg-turbo: {e}"))?);
    }
    let Some(d) = decoder.as_mut() else { unreachable!("set above") };
    let header = d.read_header(jpeg).map_err(|e| format!("not a JPEG frame: {e}"))?;
    if (header.width, header.height) != (w as usize, h as usize) {
        return Err(format!("a {}x{} JPEG in a {w}x{h} stream", header.width, header.height));
    }
    rgb.resize(3 * (w * h) as usize, 0);
    let image = turbojpeg::Image {
        pixels: rgb.as_mut_slice(),
        width: w as usize,
        pitch: 3 * w as usize,
        height: h as usize,
        format: turbojpeg::PixelFormat::RGB,
    };
    d.decompress(jpeg, image).map_err(|e| format!("corrupt JPEG frame: {e}"))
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

    #[test]
    fn parses_paths_cards_buses_and_options() {
        let c = CameraSpec::parse("/dev/video0").unwrap();
        assert_eq!(c, CameraSpec::new(DeviceSel::Path("/dev/video0".into())));
        let c = CameraSpec::parse(
            "card=vivid@format=mjpeg,size=1280x720,fps=30,buffers=6,stall_ms=500,freeze_frames=0",
        )
        .unwrap();
        assert_eq!(c.device, DeviceSel::Card("vivid".into()));
        assert_eq!(c.format, Some(CaptureFormat::Mjpeg));
        assert_eq!(c.size, Some((1280, 720)));
        assert_eq!(c.fps, Some(30.0));
        assert_eq!((c.buffers, c.stall_ms, c.freeze_frames), (6, 500, 0));
        assert_eq!(
            CameraSpec::parse("bus=platform:vivid-000").unwrap().device,
            DeviceSel::Bus("platform:vivid-000".into())
        );
    }

    #[test]
    fn rejects_bad_options_naming_the_field_and_range() {
        for (spec, needle) in [
            ("", "device is empty"),
            ("card=", "device is empty"),
            ("/dev/video0@format=h264", "format = \"h264\": must be auto, yuyv"),
            ("/dev/video0@size=1280", "size = \"1280\": must be WxH"),
            ("/dev/video0@size=0x10", "each in 1..=16384"),
            ("/dev/video0@fps=0", "fps = \"0\": must be a number in (0, 1000]"),
            ("/dev/video0@buffers=1", "buffers = \"1\": must be an integer in 2..=32"),
            ("/dev/video0@stall_ms=10", "stall_ms = \"10\": must be an integer in 50..=60000"),
            ("/dev/video0@freeze_frames=1", "must be 0 (off) or in 2..=100000"),
            ("/dev/video0@speed=3", "unknown option \"speed\""),
            ("/dev/video0@fps", "is not KEY=VALUE"),
        ] {
            let e = CameraSpec::parse(spec).unwrap_err().to_string();
            assert!(e.contains(needle), "{spec}: {e}");
        }
    }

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
