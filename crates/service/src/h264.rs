//! H.264 encoding of a view (issue: video that fits the vehicle's network): one encoder per
//! (view, rate), fed the restored view's YUV 4:2:0 planes (the layout the JPEG planes route
//! writes) or packed RGB8, giving one access unit per frame as Annex B (start codes), an IDR with
//! its SPS and PPS on the first frame, every `keyframe_interval` frames and when asked (a joining
//! client). The encoder is OpenH264 (Cisco's, BSD-2-Clause), built from the source the `openh264`
//! crate bundles; profile Baseline (no B-frames: a frame is sent as soon as it is encoded).
//!
//! The capture loop keeps one encoder per H.264 key (crates/service/src/capture.rs); `mirrorview
//! bench video` measures it. Built without the `h264` feature, the settings and [`nal_types`]
//! remain and [`H264::new`] says that this build has no encoder.

use bytes::Bytes;
#[cfg(feature = "h264")]
use openh264::encoder::{
    BitRate, Complexity, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, Profile,
    RateControlMode, UsageType, VuiConfig,
};
#[cfg(feature = "h264")]
use openh264::formats::YUVSlices;
#[cfg(feature = "h264")]
use openh264::OpenH264API;

/// What an encoder is asked for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct H264Config {
    /// Target bitrate (kbit/s, 50..=50000).
    pub bitrate_kbps: u32,
    /// The frame rate the rate control budgets for (frames per second, (0, 120]).
    pub fps: f32,
    /// An IDR at least every this many frames (1..=3600): where a client that lost frames
    /// resumes at the latest.
    pub keyframe_interval: u32,
    /// How hard the encoder searches (OpenH264's complexity): time per frame against bits.
    pub effort: Effort,
}

/// OpenH264's complexity setting: `low` spends the least time per frame, `high` the fewest bits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Effort {
    /// Fastest.
    Low,
    /// OpenH264's default.
    #[default]
    Medium,
    /// Fewest bits.
    High,
}

impl Effort {
    /// `low`, `medium` or `high`.
    pub fn parse(s: &str) -> Result<Effort, String> {
        match s {
            "low" => Ok(Effort::Low),
            "medium" => Ok(Effort::Medium),
            "high" => Ok(Effort::High),
            _ => Err(format!("effort {s:?}: allowed low, medium, high")),
        }
    }

    /// The name [`Effort::parse`] reads.
    pub fn name(self) -> &'static str {
        match self {
            Effort::Low => "low",
            Effort::Medium => "medium",
            Effort::High => "high",
        }
    }
}

/// A setting out of its range: the field, the value and what is allowed.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeError {
    /// The field's name (`bitrate_kbps`, …).
    pub field: &'static str,
    /// The value given.
    pub value: String,
    /// What is allowed, with the unit.
    pub allowed: &'static str,
}

impl std::fmt::Display for RangeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} = {}: allowed {}", self.field, self.value, self.allowed)
    }
}

impl H264Config {
    /// Checks each field against its range; the error names the field and the range.
    pub fn check(&self) -> Result<(), RangeError> {
        if !(50..=50_000).contains(&self.bitrate_kbps) {
            return Err(RangeError {
                field: "bitrate_kbps",
                value: self.bitrate_kbps.to_string(),
                allowed: "50..=50000 (kbit/s)",
            });
        }
        if !(self.fps > 0.0 && self.fps <= 120.0) {
            return Err(RangeError {
                field: "fps",
                value: self.fps.to_string(),
                allowed: "(0, 120] (frames per second)",
            });
        }
        if !(1..=3600).contains(&self.keyframe_interval) {
            return Err(RangeError {
                field: "keyframe_interval",
                value: self.keyframe_interval.to_string(),
                allowed: "1..=3600 (frames)",
            });
        }
        Ok(())
    }
}

/// One encoded frame: an access unit as Annex B, and whether it is an IDR (a client can start
/// decoding there).
#[derive(Clone, Debug)]
pub struct Encoded {
    /// The access unit: NAL units, each after a start code.
    pub data: Bytes,
    /// Whether it is an IDR (with its SPS and PPS before it).
    pub keyframe: bool,
}

/// Whether a `width` × `height` frame can be encoded: 4:2:0 needs an even size, OpenH264 one in
/// 16..=4096 px. The error names the side and the rule.
pub fn check_size(width: u32, height: u32) -> Result<(), String> {
    for (name, v) in [("width", width), ("height", height)] {
        if !(16..=4096).contains(&v) || v % 2 != 0 {
            return Err(format!("{name} = {v}: an H.264 4:2:0 frame needs an even size in 16..=4096 px"));
        }
    }
    Ok(())
}

/// Whether this build has the H.264 encoder (the `h264` feature).
pub const AVAILABLE: bool = cfg!(feature = "h264");

/// What a request for H.264 is told by a build without the encoder.
pub const UNAVAILABLE: &str = "this build has no H.264 encoder (built without the `h264` feature)";

/// An H.264 encoder for frames of one size (a build without the `h264` feature has none:
/// [`H264::new`] says so).
#[cfg(not(feature = "h264"))]
pub struct H264(std::convert::Infallible);

#[cfg(not(feature = "h264"))]
impl H264 {
    /// Always an error naming the missing feature.
    pub fn new(_width: u32, _height: u32, _config: &H264Config) -> Result<H264, String> {
        Err(UNAVAILABLE.into())
    }

    /// Never called: no encoder exists.
    pub fn request_idr(&mut self) {
        match self.0 {}
    }

    /// Never called: no encoder exists.
    pub fn encode_yuv420(&mut self, _planes: &[u8]) -> Result<Encoded, String> {
        match self.0 {}
    }

    /// Never called: no encoder exists.
    pub fn encode_rgb(&mut self, _rgb: &[u8]) -> Result<Encoded, String> {
        match self.0 {}
    }
}

/// An H.264 encoder for frames of one size.
#[cfg(feature = "h264")]
pub struct H264 {
    enc: Encoder,
    width: usize,
    height: usize,
    interval: u32,
    /// Frames since the last IDR (the next frame is an IDR when it reaches `interval`).
    since_idr: u32,
    idr_asked: bool,
    /// The RGB route's planes, kept between frames.
    planes: Vec<u8>,
}

#[cfg(feature = "h264")]
impl H264 {
    /// An encoder for `width` × `height` frames (each even, 16..=4096).
    pub fn new(width: u32, height: u32, config: &H264Config) -> Result<H264, String> {
        config.check().map_err(|e| e.to_string())?;
        check_size(width, height)?;
        let cfg = EncoderConfig::new()
            .bitrate(BitRate::from_bps(config.bitrate_kbps * 1000))
            .max_frame_rate(FrameRate::from_hz(config.fps))
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(RateControlMode::Bitrate)
            .profile(Profile::Baseline)
            .complexity(match config.effort {
                Effort::Low => Complexity::Low,
                Effort::Medium => Complexity::Medium,
                Effort::High => Complexity::High,
            })
            // Every frame is sent: a skipped frame would leave a client's picture older than
            // the capture it was announced for.
            .skip_frames(false)
            // IDRs are placed here (the interval and a joining client), not by the encoder's own
            // period.
            .intra_frame_period(IntraFramePeriod::from_num_frames(0))
            .num_threads(1)
            // The planes are JFIF's (libjpeg-turbo's conversion, which the JPEG path and
            // `mirrorview_restore::yuv420_from_rgb` share): BT.601 coefficients, full range.
            .vui(VuiConfig::bt601().full_range(true));
        let enc = Encoder::with_api_config(OpenH264API::from_source(), cfg)
            .map_err(|e| format!("the H.264 encoder did not start: {e}"))?;
        Ok(H264 {
            enc,
            width: width as usize,
            height: height as usize,
            interval: config.keyframe_interval,
            since_idr: 0,
            idr_asked: true,
            planes: Vec::new(),
        })
    }

    /// The next frame is an IDR (a client joined, or lost frames and waits to resume).
    pub fn request_idr(&mut self) {
        self.idr_asked = true;
    }

    /// Encodes YUV 4:2:0 planes, rows packed (Y `width·height`, then U and V `width/2 ·
    /// height/2` each: `mirrorview_restore::remap_yuv420`'s layout, full range).
    pub fn encode_yuv420(&mut self, planes: &[u8]) -> Result<Encoded, String> {
        let (w, h) = (self.width, self.height);
        let (ys, cs) = (w * h, (w / 2) * (h / 2));
        if planes.len() != ys + 2 * cs {
            return Err(format!(
                "{} bytes of YUV 4:2:0 planes for {w}×{h}: {} expected",
                planes.len(),
                ys + 2 * cs
            ));
        }
        let src = YUVSlices::new(
            (&planes[..ys], &planes[ys..ys + cs], &planes[ys + cs..]),
            (w, h),
            (w, w / 2, w / 2),
        );
        if self.idr_asked || self.since_idr >= self.interval {
            self.enc.force_intra_frame();
        }
        let bs = self.enc.encode(&src).map_err(|e| format!("H.264 encoding failed: {e}"))?;
        let out = Encoded { data: Bytes::from(bs.to_vec()), keyframe: bs.frame_type() == FrameType::IDR };
        if out.keyframe {
            self.since_idr = 1;
            self.idr_asked = false;
        } else {
            self.since_idr += 1;
        }
        Ok(out)
    }

    /// Encodes packed RGB8 (`width·3` bytes a row), converted to 4:2:0 planes as libjpeg-turbo
    /// converts it (`mirrorview_restore::yuv420_from_rgb`).
    pub fn encode_rgb(&mut self, rgb: &[u8]) -> Result<Encoded, String> {
        let (w, h) = (self.width, self.height);
        if rgb.len() != 3 * w * h {
            return Err(format!("{} bytes of RGB8 for {w}×{h}: {} expected", rgb.len(), 3 * w * h));
        }
        let mut planes = std::mem::take(&mut self.planes);
        planes.resize(w * h + 2 * (w / 2) * (h / 2), 0);
        mirrorview_restore::yuv420_from_rgb(rgb, w as u32, h as u32, &mut planes)
            .map_err(|e| e.to_string())?;
        let out = self.encode_yuv420(&planes);
        self.planes = planes;
        out
    }
}

/// The NAL unit types of an Annex B access unit, in order (for tests and for a client that
/// checks where it may start).
pub fn nal_types(annex_b: &[u8]) -> Vec<u8> {
    let mut types = Vec::new();
    let mut i = 0;
    while i + 3 <= annex_b.len() {
        // A start code is 00 00 01 (a 4-byte 00 00 00 01 ends in it).
        if annex_b[i] == 0 && annex_b[i + 1] == 0 && annex_b[i + 2] == 1 {
            if let Some(&b) = annex_b.get(i + 3) {
                types.push(b & 0x1f);
            }
            i += 3;
        } else {
            i += 1;
        }
    }
    types
}

#[cfg(all(test, feature = "h264"))]
mod tests {
    use super::*;

    const W: u32 = 320;
    const H: u32 = 240;

    fn config(interval: u32) -> H264Config {
        H264Config { bitrate_kbps: 2000, fps: 30.0, keyframe_interval: interval, effort: Effort::Medium }
    }

    /// A moving test picture as YUV 4:2:0 planes: a gradient and a bright square that moves
    /// 4 px a frame (so P-frames have motion to code).
    fn planes(k: usize) -> Vec<u8> {
        let (w, h) = (W as usize, H as usize);
        let mut p = vec![128u8; w * h + w * h / 2];
        for y in 0..h {
            for x in 0..w {
                let inside = (x + 300 - 4 * k % 300) % 300 < 40 && (60..120).contains(&y);
                p[y * w + x] = if inside { 235 } else { ((x + 2 * y) % 200) as u8 + 16 };
            }
        }
        p
    }

    /// The Y plane's PSNR of a decoded picture against the source (dB).
    fn psnr_y(decoded: &openh264::decoder::DecodedYUV<'_>, src: &[u8]) -> f64 {
        use openh264::formats::YUVSource;
        mirrorview_restore::accuracy::psnr_plane(
            decoded.y(),
            decoded.strides().0,
            src,
            W as usize,
            H as usize,
        )
    }

    /// The first frame is an IDR preceded by its SPS and PPS (NAL types 7, 8, 5); the frames
    /// after it are P-frames (type 1) and not key frames; every access unit decodes (OpenH264's
    /// decoder: a check of the planes' layout, not of the encoder) to the source within 30 dB
    /// PSNR — measured 40–45 dB at 2 Mbit/s on this picture.
    #[test]
    fn a_stream_starts_with_an_idr_that_carries_its_sps_and_pps() {
        let mut enc = H264::new(W, H, &config(300)).unwrap();
        let mut dec = openh264::decoder::Decoder::new().unwrap();
        for k in 0..10 {
            let src = planes(k);
            let out = enc.encode_yuv420(&src).unwrap();
            let types = nal_types(&out.data);
            if k == 0 {
                assert!(out.keyframe, "frame 0 is an IDR");
                assert_eq!(&types[..2], &[7, 8], "SPS and PPS first: {types:?}");
                assert!(types[2..].iter().all(|&t| t == 5), "then IDR slices: {types:?}");
            } else {
                assert!(!out.keyframe, "frame {k}");
                assert!(types.iter().all(|&t| t == 1), "frame {k}: P slices only: {types:?}");
            }
            let pic = dec.decode(&out.data).unwrap().expect("a picture per access unit");
            let db = psnr_y(&pic, &src);
            assert!(db > 30.0, "frame {k}: {db:.2} dB");
        }
    }

    /// An IDR every `keyframe_interval` frames, counted from the last IDR, and on request (the
    /// next frame), each with SPS and PPS.
    #[test]
    fn idrs_come_every_interval_and_when_asked() {
        let mut enc = H264::new(W, H, &config(5)).unwrap();
        let mut keys = Vec::new();
        for k in 0..16 {
            if k == 7 {
                enc.request_idr();
            }
            let out = enc.encode_yuv420(&planes(k)).unwrap();
            if out.keyframe {
                assert_eq!(&nal_types(&out.data)[..2], &[7, 8], "frame {k}");
                keys.push(k);
            }
        }
        assert_eq!(keys, [0, 5, 7, 12], "IDR frames");
    }

    /// RGB8 input is encoded as its 4:2:0 planes: a gray picture (R = G = B = Y, so the
    /// full-range conversion gives back Y and U = V = 128) gives the same access unit byte for
    /// byte as the planes themselves.
    #[test]
    fn rgb_input_is_encoded_like_its_planes() {
        let (w, h) = (W as usize, H as usize);
        let src = planes(3);
        let rgb: Vec<u8> = src[..w * h].iter().flat_map(|&y| [y, y, y]).collect();
        let mut a = H264::new(W, H, &config(300)).unwrap();
        let mut b = H264::new(W, H, &config(300)).unwrap();
        let ea = a.encode_yuv420(&src).unwrap();
        let eb = b.encode_rgb(&rgb).unwrap();
        assert!(ea.keyframe && eb.keyframe);
        assert_eq!(ea.data, eb.data, "the same bytes");
    }

    /// Sizes and settings out of range are refused by name, with the range; input of the
    /// wrong length too.
    #[test]
    fn bad_settings_and_input_are_refused_by_name() {
        let e = H264::new(321, H, &config(30)).err().unwrap();
        assert!(e.contains("width = 321") && e.contains("even"), "{e}");
        let e = H264::new(W, 8, &config(30)).err().unwrap();
        assert!(e.contains("height = 8") && e.contains("16..=4096"), "{e}");
        for (c, field) in [
            (H264Config { bitrate_kbps: 10, ..config(30) }, "bitrate_kbps = 10: allowed 50..=50000"),
            (H264Config { fps: 0.0, ..config(30) }, "fps = 0: allowed (0, 120]"),
            (H264Config { fps: f32::NAN, ..config(30) }, "fps = NaN"),
            (config(0), "keyframe_interval = 0: allowed 1..=3600"),
        ] {
            let e = H264::new(W, H, &c).err().unwrap();
            assert!(e.contains(field), "{e}");
        }
        let mut enc = H264::new(W, H, &config(30)).unwrap();
        let e = enc.encode_yuv420(&[0; 100]).err().unwrap();
        assert!(e.contains("100 bytes") && e.contains("115200 expected"), "{e}");
        let e = enc.encode_rgb(&[0; 100]).err().unwrap();
        assert!(e.contains("230400 expected"), "{e}");
    }

    #[test]
    fn efforts_are_read_by_name() {
        for e in [Effort::Low, Effort::Medium, Effort::High] {
            assert_eq!(Effort::parse(e.name()), Ok(e));
        }
        assert_eq!(Effort::parse("max").unwrap_err(), "effort \"max\": allowed low, medium, high");
    }

    #[test]
    fn nal_types_reads_three_and_four_byte_start_codes() {
        let au = [0, 0, 0, 1, 0x67, 9, 9, 0, 0, 1, 0x68, 9, 0, 0, 0, 1, 0x65, 1, 2, 3];
        assert_eq!(nal_types(&au), [7, 8, 5]);
        assert_eq!(nal_types(&[]), Vec::<u8>::new());
        assert_eq!(nal_types(&[0, 0, 1]), Vec::<u8>::new());
    }
}
