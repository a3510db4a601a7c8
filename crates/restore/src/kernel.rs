//! Per-pixel sampling kernels: nearest, bilinear, bicubic; from fixed-point cells or `f32`
//! coordinates; RGB8, GRAY8 and YUYV sources. These scalar kernels are the oracle for every fast
//! path (`fast.rs`, `simd.rs`), which must match them exactly.
//!
//! Border: a tap outside the source takes the fill colour (OpenCV's `BORDER_CONSTANT`); an invalid
//! map cell writes the fill colour. Channel values are carried in Q10 fixed point (`× 1024`) until
//! the output is written, so a YUYV source is interpolated in YUV and converted once per output
//! pixel (the fused path). From fixed-point cells the weights are integer tables of the 32 × 32
//! fraction pairs (bilinear Q10 `BILINEAR_W`, bicubic Q14 `BICUBIC_W`), so those sums are exact
//! in any order; from `f32` coordinates they are `f32`, computed per pixel.

use crate::image::{rgb_from_yuv_q10, PixelFormat};
use crate::map::{FRAC_BITS, INVALID};

/// Interpolation kernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Interp {
    /// Nearest source pixel.
    Nearest,
    /// Bilinear (2×2 taps).
    Bilinear,
    /// Bicubic (4×4 taps, Keys' kernel with a = −0.75 as OpenCV).
    Bicubic,
}

impl std::str::FromStr for Interp {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nearest" => Ok(Interp::Nearest),
            "bilinear" => Ok(Interp::Bilinear),
            "bicubic" => Ok(Interp::Bicubic),
            _ => Err(format!("interpolation {s:?}: must be nearest, bilinear or bicubic")),
        }
    }
}

/// Keys' cubic convolution coefficient (OpenCV's `INTER_CUBIC`).
const CUBIC_A: f32 = -0.75;

/// The four 1-D bicubic weights for fractional offset `t ∈ [0, 1)`.
#[inline]
pub fn cubic_weights(t: f32) -> [f32; 4] {
    let a = CUBIC_A;
    let w0 = ((a * (t + 1.0) - 5.0 * a) * (t + 1.0) + 8.0 * a) * (t + 1.0) - 4.0 * a;
    let w1 = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0;
    let w2 = ((a + 2.0) * (1.0 - t) - (a + 3.0)) * (1.0 - t) * (1.0 - t) + 1.0;
    [w0, w1, w2, 1.0 - w0 - w1 - w2]
}

/// Keys' four weights (`a = −0.75`) at `t ∈ [0, 1)` in `f64`: the expressions of
/// [`cubic_weights`], for the fixed-point table below.
const fn keys_f64(t: f64) -> [f64; 4] {
    let a = CUBIC_A as f64;
    let (t1, s) = (t + 1.0, 1.0 - t);
    let w0 = ((a * t1 - 5.0 * a) * t1 + 8.0 * a) * t1 - 4.0 * a;
    let w1 = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0;
    let w2 = ((a + 2.0) * s - (a + 3.0)) * s * s + 1.0;
    [w0, w1, w2, 1.0 - w0 - w1 - w2]
}

/// The fixed-point bicubic weights' scale: Q14 (`2^14` = one).
pub const BICUBIC_ONE: i32 = 1 << 14;

/// Bicubic weights from fixed-point cells, in Q14, of fraction index `fy·32 + fx`: entry
/// `4·j + i` weighs tap `(x0 − 1 + i, y0 − 1 + j)`. Each is `wy_j · wx_i · 2^14` (Keys' weights
/// at `fx / 32`, `fy / 32`, in `f64`) rounded half away from zero; the largest of the 16 then
/// takes the rounding's remainder so that they sum to exactly `2^14` (a flat source stays flat).
/// Rounding moves a weight by at most ½ (plus the remainder, at most 8 in a table entry, checked
/// in the tests), so a sum moves by at most 255 · (16 · ½ + 8) / 2^14 < 0.25 of an output level
/// from the exact product of the `f64` weights. The weights are products of 1-D weights at most
/// 1, so each fits an `i16` (the largest is `2^14`, at fraction 0).
pub static BICUBIC_W: [[i16; 16]; 1024] = {
    let mut t = [[0i16; 16]; 1024];
    let mut f = 0;
    while f < 1024 {
        let wx = keys_f64((f & 31) as f64 / 32.0);
        let wy = keys_f64((f >> 5) as f64 / 32.0);
        let (mut sum, mut big) = (0i32, 0usize);
        let mut k = 0;
        while k < 16 {
            let v = wy[k / 4] * wx[k % 4] * BICUBIC_ONE as f64;
            let q = if v >= 0.0 { (v + 0.5) as i32 } else { -((0.5 - v) as i32) };
            t[f][k] = q as i16;
            sum += q;
            if q > t[f][big] as i32 {
                big = k;
            }
            k += 1;
        }
        t[f][big] += (BICUBIC_ONE - sum) as i16;
        f += 1;
    }
    t
};

/// Bilinear weights `[w00, w01, w10, w11]` (sum 1024) of fraction index `fy·32 + fx`.
pub(crate) static BILINEAR_W: [[u32; 4]; 1024] = {
    let mut t = [[0u32; 4]; 1024];
    let mut i = 0;
    while i < 1024 {
        let (fx, fy) = ((i & 31) as u32, (i >> 5) as u32);
        t[i] = [(32 - fx) * (32 - fy), fx * (32 - fy), (32 - fx) * fy, fx * fy];
        i += 1;
    }
    t
};

/// A source image as the kernels see it: `C` channels per tap (RGB: 3, gray: 1, YUYV: Y U V).
#[derive(Clone, Copy)]
pub struct Taps<'a, const C: usize> {
    pub(crate) data: &'a [u8],
    pub(crate) stride: usize,
    pub(crate) w: i32,
    pub(crate) h: i32,
    pub(crate) format: PixelFormat,
    /// Channel values of the fill colour (YUV for a YUYV source).
    pub(crate) border: [u8; C],
}

impl<'a, const C: usize> Taps<'a, C> {
    /// The kernels' view of `src`, with `border` as the channel values outside it.
    pub(crate) fn of(src: &crate::image::ImageRef<'a>, border: [u8; C]) -> Self {
        Taps {
            data: src.data,
            stride: src.stride,
            w: src.width as i32,
            h: src.height as i32,
            format: src.format,
            border,
        }
    }

    /// Channel values at integer `(x, y)`, the border outside the image.
    #[inline]
    pub fn tap(&self, x: i32, y: i32) -> [i32; C] {
        if x < 0 || y < 0 || x >= self.w || y >= self.h {
            return self.border.map(i32::from);
        }
        let row = y as usize * self.stride;
        let mut out = [0i32; C];
        match self.format {
            PixelFormat::Rgb8 | PixelFormat::Gray8 => {
                let p = row + x as usize * C;
                for (c, o) in out.iter_mut().enumerate() {
                    *o = i32::from(self.data[p + c]);
                }
            }
            PixelFormat::Yuyv => {
                let pair = row + (x as usize & !1) * 2;
                out[0] = i32::from(self.data[row + x as usize * 2]);
                if C == 3 {
                    out[1] = i32::from(self.data[pair + 1]);
                    out[2] = i32::from(self.data[pair + 3]);
                }
            }
        }
        out
    }
}

/// Writes Q10 channel values as output bytes: clamped for RGB/gray, converted for a YUYV source.
#[inline]
pub fn write_q10<const C: usize>(q: [i32; C], format: PixelFormat, out: &mut [u8]) {
    if format == PixelFormat::Yuyv && C == 3 {
        out[..3].copy_from_slice(&rgb_from_yuv_q10(q[0], q[1], q[2]));
    } else {
        for (o, v) in out.iter_mut().zip(q) {
            *o = ((v + 512) >> 10).clamp(0, 255) as u8;
        }
    }
}

/// Samples one fixed-point cell (`xy`, `frac` as in `FixedMap`); `None` for an invalid cell.
#[inline]
pub fn sample_fixed<const C: usize>(
    src: &Taps<C>,
    interp: Interp,
    xy: [i16; 2],
    frac: u16,
) -> Option<[i32; C]> {
    if frac & INVALID != 0 {
        return None;
    }
    let (x0, y0) = (i32::from(xy[0]), i32::from(xy[1]));
    let (fx, fy) = (frac & 31, (frac >> FRAC_BITS) & 31);
    Some(match interp {
        Interp::Nearest => {
            let t = src.tap(x0 + i32::from(fx >= 16), y0 + i32::from(fy >= 16));
            t.map(|v| v << 10)
        }
        Interp::Bilinear => {
            let w = BILINEAR_W[usize::from(frac & 1023)].map(|v| v as i32);
            let (a, b) = (src.tap(x0, y0), src.tap(x0 + 1, y0));
            let (c, d) = (src.tap(x0, y0 + 1), src.tap(x0 + 1, y0 + 1));
            std::array::from_fn(|k| a[k] * w[0] + b[k] * w[1] + c[k] * w[2] + d[k] * w[3])
        }
        Interp::Bicubic => {
            // Q14 sums; `>> 4` (a floor) to Q10 keeps the rounding exact: `write_q10`'s
            // `(⌊s / 16⌋ + 512) >> 10` is `⌊(s + 2^13) / 2^14⌋`, the sum rounded half up.
            let w = &BICUBIC_W[usize::from(frac & 1023)];
            let mut acc = [0i32; C];
            for (k, &wk) in w.iter().enumerate() {
                let t = src.tap(x0 - 1 + (k % 4) as i32, y0 - 1 + (k / 4) as i32);
                for c in 0..C {
                    acc[c] += i32::from(wk) * t[c];
                }
            }
            acc.map(|v| v >> 4)
        }
    })
}

/// Samples at an `f32` coordinate (`FloatMap`); `None` for the invalid marker (−1, −1).
#[inline]
pub fn sample_float<const C: usize>(src: &Taps<C>, interp: Interp, x: f32, y: f32) -> Option<[i32; C]> {
    if x == -1.0 && y == -1.0 {
        return None;
    }
    // Coordinates far outside the image (no map produces them) sample the border.
    let (x, y) = (x.clamp(-4.0, src.w as f32 + 4.0), y.clamp(-4.0, src.h as f32 + 4.0));
    Some(match interp {
        Interp::Nearest => src.tap(x.round() as i32, y.round() as i32).map(|v| v << 10),
        Interp::Bilinear => {
            let (xf, yf) = (x.floor(), y.floor());
            let (x0, y0) = (xf as i32, yf as i32);
            let (tx, ty) = (x - xf, y - yf);
            let (a, b) = (src.tap(x0, y0), src.tap(x0 + 1, y0));
            let (c, d) = (src.tap(x0, y0 + 1), src.tap(x0 + 1, y0 + 1));
            std::array::from_fn(|k| {
                let top = a[k] as f32 + (b[k] - a[k]) as f32 * tx;
                let bot = c[k] as f32 + (d[k] - c[k]) as f32 * tx;
                ((top + (bot - top) * ty) * 1024.0).round() as i32
            })
        }
        Interp::Bicubic => {
            let (xf, yf) = (x.floor(), y.floor());
            bicubic(src, xf as i32, yf as i32, x - xf, y - yf)
        }
    })
}

#[inline]
fn bicubic<const C: usize>(src: &Taps<C>, x0: i32, y0: i32, tx: f32, ty: f32) -> [i32; C] {
    let (wx, wy) = (cubic_weights(tx), cubic_weights(ty));
    let mut acc = [0f32; C];
    for (j, wyj) in wy.iter().enumerate() {
        let mut row = [0f32; C];
        for (i, wxi) in wx.iter().enumerate() {
            let t = src.tap(x0 - 1 + i as i32, y0 - 1 + j as i32);
            for k in 0..C {
                row[k] += wxi * t[k] as f32;
            }
        }
        for k in 0..C {
            acc[k] += wyj * row[k];
        }
    }
    acc.map(|v| (v * 1024.0).round() as i32)
}

/// The scalar row kernel over fixed-point cells: the oracle.
pub fn row_fixed<const C: usize>(
    src: &Taps<C>,
    interp: Interp,
    xy: &[[i16; 2]],
    frac: &[u16],
    fill: &[u8],
    out: &mut [u8],
) {
    let bpp = out_bpp(src.format, C);
    for ((cell, &f), px) in xy.iter().zip(frac).zip(out.chunks_exact_mut(bpp)) {
        match sample_fixed(src, interp, *cell, f) {
            Some(q) => write_q10(q, src.format, px),
            None => px.copy_from_slice(&fill[..bpp]),
        }
    }
}

/// The scalar row kernel over `f32` coordinates.
pub fn row_float<const C: usize>(
    src: &Taps<C>,
    interp: Interp,
    map_x: &[f32],
    map_y: &[f32],
    fill: &[u8],
    out: &mut [u8],
) {
    let bpp = out_bpp(src.format, C);
    for ((&x, &y), px) in map_x.iter().zip(map_y).zip(out.chunks_exact_mut(bpp)) {
        match sample_float(src, interp, x, y) {
            Some(q) => write_q10(q, src.format, px),
            None => px.copy_from_slice(&fill[..bpp]),
        }
    }
}

/// Output bytes per pixel: RGB for YUYV and RGB sources, one for gray.
#[inline]
pub fn out_bpp(format: PixelFormat, channels: usize) -> usize {
    match format {
        PixelFormat::Yuyv => 3,
        _ => channels,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubic_weights_sum_to_one_and_interpolate() {
        for i in 0..32 {
            let w = cubic_weights(i as f32 / 32.0);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        assert_eq!(cubic_weights(0.0), [0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn bilinear_weights_sum_to_1024() {
        assert!(BILINEAR_W.iter().all(|w| w.iter().sum::<u32>() == 1024));
    }
}
