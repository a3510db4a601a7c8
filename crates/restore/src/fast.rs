//! Portable fast paths for the kernels, checked against the scalar oracle in `kernel.rs` bit for
//! bit: the same arithmetic in the same order (integer sums, where the oracle's are integer, in
//! any order), taps read directly instead of through the border-checking `Taps::tap`. A cell whose
//! taps are not all inside the source (or that is invalid) goes through the oracle.

use crate::image::rgb_from_yuv_q10;
use crate::kernel::{row_fixed, row_float, write_q10, Interp, Taps, BICUBIC_W, BILINEAR_W};
use crate::map::{FRAC_BITS, FRAC_ONE, INVALID};

/// Spreads packed `R G B x` bytes into three 21-bit lanes of a `u64` (bits 0, 21, 42), so one
/// multiply weighs all channels: 255 × 1024 + 512 < 2²¹, no lane overflows.
#[inline]
fn spread(p: u32) -> u64 {
    let p = u64::from(p);
    (p & 0xff) | ((p & 0xff00) << 13) | ((p & 0xff_0000) << 26)
}

const ROUND3: u64 = 512 | (512 << 21) | (512 << 42);

#[inline]
fn load4(data: &[u8], p: usize) -> u32 {
    let b: [u8; 4] = [data[p], data[p + 1], data[p + 2], data[p + 3]];
    u32::from_le_bytes(b)
}

/// `true` when the 2×2 taps of `(x0, y0)` lie inside a `w × h` source and a 4-byte read at the
/// bottom-right tap stays inside the buffer.
#[inline]
fn inner(x0: i32, y0: i32, w: i32, h: i32) -> bool {
    (x0 as u32) < (w - 1) as u32 && (y0 as u32) < (h - 1) as u32
}

/// Bilinear RGB8 row from fixed-point cells, SWAR (one 64-bit multiply per tap for all channels).
pub fn bilinear_rgb_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    let (w, h, stride, data) = (src.w, src.h, src.stride, src.data);
    for (i, ((cell, &f), px)) in xy.iter().zip(frac).zip(out.chunks_exact_mut(3)).enumerate() {
        let (x0, y0) = (i32::from(cell[0]), i32::from(cell[1]));
        if f & INVALID != 0 || !inner(x0, y0, w, h) {
            row_fixed(src, Interp::Bilinear, &xy[i..=i], &frac[i..=i], fill, px);
            continue;
        }
        let p = y0 as usize * stride + x0 as usize * 3;
        if p + stride + 7 > data.len() {
            // The 4-byte reads of the last pixel would pass the buffer's end.
            row_fixed(src, Interp::Bilinear, &xy[i..=i], &frac[i..=i], fill, px);
            continue;
        }
        let wt = BILINEAR_W[usize::from(f & 1023)];
        let acc = spread(load4(data, p)) * u64::from(wt[0])
            + spread(load4(data, p + 3)) * u64::from(wt[1])
            + spread(load4(data, p + stride)) * u64::from(wt[2])
            + spread(load4(data, p + stride + 3)) * u64::from(wt[3])
            + ROUND3;
        px[0] = (acc >> 10) as u8;
        px[1] = (acc >> 31) as u8;
        px[2] = (acc >> 52) as u8;
    }
}

/// Bilinear GRAY8 row from fixed-point cells.
pub fn bilinear_gray_row(src: &Taps<1>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    let (w, h, stride, data) = (src.w, src.h, src.stride, src.data);
    for (i, ((cell, &f), px)) in xy.iter().zip(frac).zip(out.iter_mut()).enumerate() {
        let (x0, y0) = (i32::from(cell[0]), i32::from(cell[1]));
        if f & INVALID != 0 || !inner(x0, y0, w, h) {
            row_fixed(src, Interp::Bilinear, &xy[i..=i], &frac[i..=i], fill, std::slice::from_mut(px));
            continue;
        }
        let p = y0 as usize * stride + x0 as usize;
        let wt = BILINEAR_W[usize::from(f & 1023)];
        let acc = u32::from(data[p]) * wt[0]
            + u32::from(data[p + 1]) * wt[1]
            + u32::from(data[p + stride]) * wt[2]
            + u32::from(data[p + stride + 1]) * wt[3];
        *px = ((acc + 512) >> 10) as u8;
    }
}

/// Fused bilinear YUYV → RGB8 row: Y, U and V interpolated at the 2×2 taps (each tap's chroma
/// from its own pixel pair, as `cvtColor` assigns it), converted once per output pixel.
pub fn bilinear_yuyv_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    let (w, h, stride, data) = (src.w, src.h, src.stride, src.data);
    for (i, ((cell, &f), px)) in xy.iter().zip(frac).zip(out.chunks_exact_mut(3)).enumerate() {
        let (x0, y0) = (i32::from(cell[0]), i32::from(cell[1]));
        if f & INVALID != 0 || !inner(x0, y0, w, h) {
            row_fixed(src, Interp::Bilinear, &xy[i..=i], &frac[i..=i], fill, px);
            continue;
        }
        let wt = BILINEAR_W[usize::from(f & 1023)];
        let (x0, y0) = (x0 as usize, y0 as usize);
        let mut q = [0u32; 3];
        for (k, (dx, dy)) in [(0, 0), (1, 0), (0, 1), (1, 1)].into_iter().enumerate() {
            let row = (y0 + dy) * stride;
            let x = x0 + dx;
            let pair = row + (x & !1) * 2;
            q[0] += u32::from(data[row + 2 * x]) * wt[k];
            q[1] += u32::from(data[pair + 1]) * wt[k];
            q[2] += u32::from(data[pair + 3]) * wt[k];
        }
        px.copy_from_slice(&rgb_from_yuv_q10(q[0] as i32, q[1] as i32, q[2] as i32));
    }
}

/// Unused-bit guard: the fraction index has 10 bits below the invalid flag.
const _: () = assert!(FRAC_BITS == 5 && INVALID == 0x8000);

/// One coordinate's fraction in a fixed-point cell's `frac` (the low [`FRAC_BITS`] bits).
const FRAC_MASK: u16 = (FRAC_ONE - 1) as u16;
/// Half a pixel in fractional steps: nearest rounds up from here.
const FRAC_HALF: u16 = (FRAC_ONE / 2) as u16;

/// Nearest from fixed-point cells (RGB8 or GRAY8 sources): a copy per interior pixel.
pub fn nearest_row<const C: usize>(
    src: &Taps<C>,
    xy: &[[i16; 2]],
    frac: &[u16],
    fill: &[u8],
    out: &mut [u8],
) {
    let (w, h, stride, data) = (src.w, src.h, src.stride, src.data);
    for (i, ((cell, &f), px)) in xy.iter().zip(frac).zip(out.chunks_exact_mut(C)).enumerate() {
        let x = i32::from(cell[0]) + i32::from(f & FRAC_MASK >= FRAC_HALF);
        let y = i32::from(cell[1]) + i32::from((f >> FRAC_BITS) & FRAC_MASK >= FRAC_HALF);
        if f & INVALID != 0 || (x as u32) >= w as u32 || (y as u32) >= h as u32 {
            row_fixed(src, Interp::Nearest, &xy[i..=i], &frac[i..=i], fill, px);
            continue;
        }
        let p = y as usize * stride + x as usize * C;
        px.copy_from_slice(&data[p..p + C]);
    }
}

/// Bicubic from fixed-point cells (RGB8 or GRAY8 sources): the oracle's Q14 sums over
/// [`BICUBIC_W`] (integer, so any order gives the same bytes), with the 4×4 taps read directly for
/// interior pixels.
pub fn bicubic_row<const C: usize>(
    src: &Taps<C>,
    xy: &[[i16; 2]],
    frac: &[u16],
    fill: &[u8],
    out: &mut [u8],
) {
    let (w, h, stride, data) = (src.w, src.h, src.stride, src.data);
    for (i, ((cell, &f), px)) in xy.iter().zip(frac).zip(out.chunks_exact_mut(C)).enumerate() {
        let (x0, y0) = (i32::from(cell[0]), i32::from(cell[1]));
        if f & INVALID != 0 || x0 < 1 || y0 < 1 || x0 + 2 >= w || y0 + 2 >= h {
            row_fixed(src, Interp::Bicubic, &xy[i..=i], &frac[i..=i], fill, px);
            continue;
        }
        let wt = &BICUBIC_W[usize::from(f & 1023)];
        let base = (y0 - 1) as usize * stride + (x0 - 1) as usize * C;
        let mut acc = [0i32; C];
        for (j, wj) in wt.chunks_exact(4).enumerate() {
            let r = &data[base + j * stride..base + j * stride + 4 * C];
            for (t, &wi) in r.chunks_exact(C).zip(wj) {
                for k in 0..C {
                    acc[k] += i32::from(wi) * i32::from(t[k]);
                }
            }
        }
        write_q10(acc.map(|v| v >> 4), src.format, px);
    }
}

/// Bilinear from `f32` coordinates (RGB8 or GRAY8 sources): the oracle's arithmetic, interior
/// taps read directly.
pub fn bilinear_float_row<const C: usize>(
    src: &Taps<C>,
    map_x: &[f32],
    map_y: &[f32],
    fill: &[u8],
    out: &mut [u8],
) {
    let (w, h, stride, data) = (src.w, src.h, src.stride, src.data);
    for (i, ((&x, &y), px)) in map_x.iter().zip(map_y).zip(out.chunks_exact_mut(C)).enumerate() {
        let (xf, yf) = (x.floor(), y.floor());
        let (x0, y0) = (xf as i32, yf as i32);
        if (x == -1.0 && y == -1.0) || !inner(x0, y0, w, h) {
            row_float(src, Interp::Bilinear, &map_x[i..=i], &map_y[i..=i], fill, px);
            continue;
        }
        let (tx, ty) = (x - xf, y - yf);
        let p = y0 as usize * stride + x0 as usize * C;
        let q: [i32; C] = std::array::from_fn(|k| {
            let (a, b) = (i32::from(data[p + k]), i32::from(data[p + C + k]));
            let (c, d) = (i32::from(data[p + stride + k]), i32::from(data[p + stride + C + k]));
            let top = a as f32 + (b - a) as f32 * tx;
            let bot = c as f32 + (d - c) as f32 * tx;
            ((top + (bot - top) * ty) * 1024.0).round() as i32
        });
        write_q10(q, src.format, px);
    }
}
