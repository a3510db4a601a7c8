//! Image buffers the kernels read and write: 8-bit RGB, 8-bit gray, and YUYV 4:2:2 (the camera's
//! native format), with a row stride so a V4L2 buffer can be used in place.

use crate::error::{Error, Result};

/// Pixel layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelFormat {
    /// 3 bytes per pixel, R G B.
    Rgb8,
    /// 1 byte per pixel.
    Gray8,
    /// 2 bytes per pixel, pairs `Y0 U Y1 V` share their chroma (the width must be even).
    Yuyv,
}

impl PixelFormat {
    /// Bytes per pixel.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 => 3,
            PixelFormat::Gray8 => 1,
            PixelFormat::Yuyv => 2,
        }
    }
}

pub(crate) fn check(width: u32, height: u32, stride: usize, format: PixelFormat, len: usize) -> Result<()> {
    let row = width as usize * format.bytes_per_pixel();
    if width == 0 || height == 0 {
        return Err(Error::BadImage { what: format!("size {width}x{height} must be at least 1x1") });
    }
    if format == PixelFormat::Yuyv && width % 2 != 0 {
        return Err(Error::BadImage { what: format!("YUYV width {width} must be even") });
    }
    if stride < row {
        return Err(Error::BadImage { what: format!("stride {stride} < {row} bytes per row") });
    }
    let need = stride * (height as usize - 1) + row;
    if len < need {
        return Err(Error::BadImage {
            what: format!(
                "{len} bytes for a {width}x{height} {format:?} image with stride {stride}; need {need}"
            ),
        });
    }
    Ok(())
}

/// A borrowed, read-only image.
#[derive(Clone, Copy, Debug)]
pub struct ImageRef<'a> {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: usize,
    /// Layout.
    pub format: PixelFormat,
    /// The bytes.
    pub data: &'a [u8],
}

impl<'a> ImageRef<'a> {
    /// Checks sizes against the buffer (stride ≥ row bytes, enough bytes, even YUYV width).
    pub fn new(width: u32, height: u32, stride: usize, format: PixelFormat, data: &'a [u8]) -> Result<Self> {
        check(width, height, stride, format, data.len())?;
        Ok(ImageRef { width, height, stride, format, data })
    }

    /// A tightly packed image (`stride = width · bytes per pixel`).
    pub fn packed(width: u32, height: u32, format: PixelFormat, data: &'a [u8]) -> Result<Self> {
        Self::new(width, height, width as usize * format.bytes_per_pixel(), format, data)
    }
}

/// A borrowed, writable image (RGB8 or GRAY8).
#[derive(Debug)]
pub struct ImageMut<'a> {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Bytes from one row to the next.
    pub stride: usize,
    /// Layout.
    pub format: PixelFormat,
    /// The bytes.
    pub data: &'a mut [u8],
}

impl<'a> ImageMut<'a> {
    /// Checks sizes against the buffer; YUYV is not an output format.
    pub fn new(
        width: u32,
        height: u32,
        stride: usize,
        format: PixelFormat,
        data: &'a mut [u8],
    ) -> Result<Self> {
        if format == PixelFormat::Yuyv {
            return Err(Error::BadImage { what: "YUYV is an input format; write RGB8 or GRAY8".into() });
        }
        check(width, height, stride, format, data.len())?;
        Ok(ImageMut { width, height, stride, format, data })
    }

    /// A tightly packed image.
    pub fn packed(width: u32, height: u32, format: PixelFormat, data: &'a mut [u8]) -> Result<Self> {
        Self::new(width, height, width as usize * format.bytes_per_pixel(), format, data)
    }
}

/// OpenCV's `COLOR_YUV2RGB_YUYV` coefficients in 20-bit fixed point (round(c · 2^20) of 1.164,
/// 1.596, −0.813, −0.391, 2.018): Y→RGB, V→R, V→G, U→G, U→B.
pub(crate) const YUV_RGB_Q20: [i32; 5] = [1_220_542, 1_673_527, -852_492, -409_993, 2_116_026];

/// BT.601 limited-range YUV → RGB in 20-bit fixed point ([`YUV_RGB_Q20`]). Inputs scaled by
/// `2^in_bits`.
#[inline]
pub fn rgb_from_yuv_scaled(y: i32, u: i32, v: i32, in_bits: u32) -> [u8; 3] {
    let [cy, cvr, cvg, cug, cub] = YUV_RGB_Q20.map(i64::from);
    let one = 1i64 << in_bits;
    let yy = (i64::from(y) - 16 * one).max(0) * cy;
    let (uu, vv) = (i64::from(u) - 128 * one, i64::from(v) - 128 * one);
    let shift = 20 + in_bits;
    let half = 1i64 << (shift - 1);
    let c = |x: i64| ((x + half) >> shift).clamp(0, 255) as u8;
    [c(yy + cvr * vv), c(yy + cvg * vv + cug * uu), c(yy + cub * uu)]
}

/// The fused YUYV kernels' conversion: interpolated BT.601 limited-range YUV in Q10 (scaled by
/// 2^10, as the bilinear and bicubic sums leave it) → RGB8, with `rgb_from_yuv_scaled`'s
/// coefficients (each `c / 2^30` exactly, as an f32) in single precision: these f32 operations
/// in this order, rounded half to even, then clamped. The AVX2 kernels compute the same
/// operations (8 pixels at a time), so they give the same bytes.
///
/// Against the exact rational value of the coefficients' sum (what `rgb_from_yuv_scaled(y, u, v,
/// 10)` rounds half up in 64-bit integers), f32 errs by < 2·10^-4 of an LSB over the whole Q10
/// range: the two differ only at near-ties (the exact value within 2·10^-4 of a half), by 1
/// (tested over a grid of the range against the integer version).
#[inline]
pub fn rgb_from_yuv_q10(y: i32, u: i32, v: i32) -> [u8; 3] {
    let yf = (y - (16 << 10)).max(0) as f32;
    let (uf, vf) = ((u - (128 << 10)) as f32, (v - (128 << 10)) as f32);
    let ry = yf * Q10_KY;
    let r = ry + vf * Q10_KVR;
    let g = (ry + vf * Q10_KVG) + uf * Q10_KUG;
    let b = ry + uf * Q10_KUB;
    [r, g, b].map(|c| c.round_ties_even().clamp(0.0, 255.0) as u8)
}

/// `YUV_RGB_Q20` over 2^30 (20 fraction bits + 10 input bits): exact in f32 (each coefficient has
/// ≤ 22 significant bits; dividing by a power of two is exact).
const fn q10_k(i: usize) -> f32 {
    YUV_RGB_Q20[i] as f32 / (1u32 << 30) as f32
}
pub(crate) const Q10_KY: f32 = q10_k(0);
pub(crate) const Q10_KVR: f32 = q10_k(1);
pub(crate) const Q10_KVG: f32 = q10_k(2);
pub(crate) const Q10_KUG: f32 = q10_k(3);
pub(crate) const Q10_KUB: f32 = q10_k(4);

/// Converts a whole YUYV frame to RGB8 (the reference the fused path is checked against, and
/// what OpenCV's `cvtColor(COLOR_YUV2RGB_YUYV)` computes).
pub fn rgb_from_yuyv(src: &ImageRef, dst: &mut ImageMut) -> Result<()> {
    if src.format != PixelFormat::Yuyv || dst.format != PixelFormat::Rgb8 {
        return Err(Error::BadImage {
            what: "rgb_from_yuyv needs a YUYV source and an RGB8 destination".into(),
        });
    }
    if (src.width, src.height) != (dst.width, dst.height) {
        return Err(Error::BadImage {
            what: format!("sizes differ: {}x{} → {}x{}", src.width, src.height, dst.width, dst.height),
        });
    }
    let w = src.width as usize;
    for j in 0..src.height as usize {
        let s = &src.data[j * src.stride..j * src.stride + 2 * w];
        let d = &mut dst.data[j * dst.stride..j * dst.stride + 3 * w];
        for (quad, out) in s.chunks_exact(4).zip(d.chunks_exact_mut(6)) {
            let (u, v) = (i32::from(quad[1]), i32::from(quad[3]));
            out[..3].copy_from_slice(&rgb_from_yuv_scaled(i32::from(quad[0]), u, v, 0));
            out[3..].copy_from_slice(&rgb_from_yuv_scaled(i32::from(quad[2]), u, v, 0));
        }
    }
    Ok(())
}

/// BT.601 limited-range RGB → YUV (for fill colours of YUYV sources).
pub fn yuv_from_rgb(rgb: [u8; 3]) -> [u8; 3] {
    let [r, g, b] = rgb.map(f64::from);
    let y = 16.0 + 0.256_788 * r + 0.504_129 * g + 0.097_906 * b;
    let u = 128.0 - 0.148_223 * r - 0.290_993 * g + 0.439_216 * b;
    let v = 128.0 + 0.439_216 * r - 0.367_788 * g - 0.071_427 * b;
    [y, u, v].map(|c| c.round().clamp(0.0, 255.0) as u8)
}

/// Packs RGB8 rows into YUYV (BT.601 limited range; each pair's chroma is the rounded mean of its
/// two pixels'), e.g. to feed the YUYV paths from an RGB test image. `width` must be even.
pub fn yuyv_from_rgb(rgb: &[u8], width: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(rgb.len() / 3 * 2);
    for row in rgb.chunks_exact(3 * width) {
        for pair in row.chunks_exact(6) {
            let a = yuv_from_rgb([pair[0], pair[1], pair[2]]);
            let b = yuv_from_rgb([pair[3], pair[4], pair[5]]);
            let avg = |x: u8, y: u8| (u16::from(x) + u16::from(y)).div_ceil(2) as u8;
            out.extend_from_slice(&[a[0], avg(a[1], b[1]), b[0], avg(a[2], b[2])]);
        }
    }
    out
}
