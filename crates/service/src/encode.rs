//! Encoding published frames: JPEG with one libjpeg-turbo compressor per worker thread, the
//! frame message of a view, and the no-signal frames (rendered and encoded once per view and
//! signal).

use std::collections::HashMap;

use bytes::Bytes;

use crate::proto;
use crate::stats::reason_code;
use crate::streams::Key;

thread_local! {
    /// One libjpeg-turbo compressor per worker thread, reused frame after frame.
    static COMPRESSOR: std::cell::RefCell<Option<turbojpeg::Compressor>> = const { std::cell::RefCell::new(None) };
}

/// JPEG (4:2:0) of packed RGB8 with the calling thread's compressor.
pub(crate) fn encode_jpeg(rgb: &[u8], w: u32, h: u32, quality: u32) -> Result<Bytes, turbojpeg::Error> {
    with_compressor(quality, |comp| {
        let image = turbojpeg::Image {
            pixels: rgb,
            width: w as usize,
            pitch: 3 * w as usize,
            height: h as usize,
            format: turbojpeg::PixelFormat::RGB,
        };
        comp.compress_to_vec(image)
    })
}

/// JPEG (4:2:0) of YUV 4:2:0 planes (TurboJPEG's layout, rows aligned to 1 byte, as
/// `mirrorview_restore::remap_yuv420` writes them) with the calling thread's compressor: the
/// bytes `encode_jpeg` gives for the RGB8 image the planes were computed from, when the width is
/// a multiple of 16.
pub(crate) fn encode_jpeg_yuv420(
    planes: &[u8],
    w: u32,
    h: u32,
    quality: u32,
) -> Result<Bytes, turbojpeg::Error> {
    with_compressor(quality, |comp| {
        let image = turbojpeg::YuvImage {
            pixels: planes,
            width: w as usize,
            align: 1,
            height: h as usize,
            subsamp: turbojpeg::Subsamp::Sub2x2,
        };
        comp.compress_yuv_to_vec(image)
    })
}

/// Runs `f` with the calling thread's compressor set to `quality` and 4:2:0.
fn with_compressor(
    quality: u32,
    f: impl FnOnce(&mut turbojpeg::Compressor) -> Result<Vec<u8>, turbojpeg::Error>,
) -> Result<Bytes, turbojpeg::Error> {
    COMPRESSOR.with(|c| {
        let mut c = c.borrow_mut();
        if c.is_none() {
            *c = Some(turbojpeg::Compressor::new()?);
        }
        let Some(comp) = c.as_mut() else { unreachable!("set above") };
        comp.set_quality(quality as i32)?;
        comp.set_subsamp(turbojpeg::Subsamp::Sub2x2)?;
        Ok(Bytes::from(f(comp)?))
    })
}

/// A published frame of `name` for `key` (sequence, times and latency left for the caller).
pub(crate) fn frame_of(
    key: &Key,
    name: &str,
    reason: &str,
    (w, h): (u32, u32),
    data: Bytes,
    signal: proto::Signal,
) -> proto::Frame {
    let reason = if key.view == "auto" { reason } else { "fixed" };
    proto::Frame {
        view: name.to_owned(),
        reason: reason.into(),
        reason_code: reason_code(reason) as i32,
        width: w,
        height: h,
        encoding: key.encoding as i32,
        jpeg_quality: if key.encoding == proto::Encoding::Jpeg { key.quality } else { 0 },
        data,
        signal: signal as i32,
        // Each JPEG or RGB8 frame stands alone; an H.264 caller says which are IDRs.
        keyframe: key.encoding != proto::Encoding::H264,
        ..Default::default()
    }
}

/// The no-signal frames of each (view, signal), rendered and encoded once.
#[derive(Default)]
pub(crate) struct NoSignalFrames {
    rgb: HashMap<(String, i32), Vec<u8>>,
    encoded: HashMap<(String, i32, proto::Encoding, u32), Bytes>,
}

impl NoSignalFrames {
    /// The no-signal picture of `view` (`w`×`h`) for `signal`, RGB8 (rendered once).
    pub fn rgb(&mut self, view: &str, signal: proto::Signal, w: u32, h: u32) -> &[u8] {
        let why = match signal {
            proto::Signal::NoCamera => "NO CAMERA",
            proto::Signal::Lost => "CAMERA LOST",
            proto::Signal::Stalled => "CAMERA STALLED",
            proto::Signal::Frozen => "FROZEN IMAGE",
            _ => "",
        };
        self.rgb.entry((view.to_owned(), signal as i32)).or_insert_with(|| crate::nosignal::render(w, h, why))
    }

    /// The no-signal frame of `view` for `signal` in `key`'s encoding, JPEG or RGB8 (encoded
    /// once; H.264 goes through the key's own encoder instead).
    pub fn get(&mut self, view: &str, signal: proto::Signal, key: &Key, w: u32, h: u32) -> Option<Bytes> {
        let id = (view.to_owned(), signal as i32, key.encoding, key.quality);
        if let Some(b) = self.encoded.get(&id) {
            return Some(b.clone());
        }
        let rgb = self.rgb(view, signal, w, h);
        let data = match key.encoding {
            proto::Encoding::Rgb8 => Bytes::copy_from_slice(rgb),
            proto::Encoding::H264 => return None,
            _ => encode_jpeg(rgb, w, h, key.quality).ok()?,
        };
        self.encoded.insert(id, data.clone());
        Some(data)
    }
}
