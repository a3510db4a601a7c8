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
}
