//! The AVX2 kernels beyond `simd.rs`'s bilinear from fixed-point maps, for RGB8 sources, 8
//! output pixels per step (one pixel per 32-bit lane; 4 bytes read per nearest tap, 8 per row
//! of bilinear's 2 taps, 16 per row of bicubic's 4): nearest, bilinear and bicubic from `f32`
//! maps; nearest and bicubic from fixed-point maps. Every kernel stores the group's 8 offsets
//! once and reads its 1, 4 or 16 taps with plain loads, not gathers
//! (measured faster on this AMD Zen 3: f32 bicubic 17 → 8.4 ms, fixed bicubic 13 → 8.1 ms, f32
//! bilinear 6.4 → 4.3 ms at 720p, one thread, the machine loaded; nearest, measured later on the
//! idle machine, alternated, min of 5: f32 1.017 → 0.972 ms, fixed 0.919 → 0.881, sub4 1.647 →
//! 1.621). Rounding half away from zero as one add and a truncation (`round_half_away`), and
//! f32 nearest's single unsigned bounds compare per axis: f32 nearest 1.073 → 1.006 ms, bilinear
//! 3.28 → 3.06, bicubic 7.26 → 7.11 (same measure, min of 6). Bicubic reads each row of 4
//! taps as one 16-byte load per pixel, spread and transposed into the same lanes
//! (`Src::load_row4`): fixed 7.28 → 6.38 ms, f32 7.14 → 6.61; f32 bilinear each row of 2 as
//! one 8-byte load (`Src::load_row2`): 3.27 → 3.01. Fixed-point bicubic later moved to integer
//! Q14 weights per fraction pair (`kernel::BICUBIC_W`, the oracle's too), one pixel per vector
//! with `pshufb` + `madd` (`bicubic_fixed_row_avx2`): 6.2–6.4 → 3.6–3.9 ms, 2.4–2.7× bilinear.
//!
//! The float kernels' lanes do the oracle's (`kernel.rs`) operations in the oracle's order —
//! separate multiplies and adds (no fused multiply-add), the same floor, the same
//! round-half-away-from-zero, the same clamp — and the integer kernels its integer sums (exact in
//! any order), so the bytes are the oracle's exactly (tested against it). A group with a
//! cell whose taps are not all inside the source, or whose reads would end past the data, goes to
//! the portable row. Selected at run time; `fast.rs` (and through it the oracle) handles every
//! other CPU and the tail. Groups computed here count in `simd::avx2_groups_run`.
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use crate::fast;
use crate::kernel::Taps;
#[cfg(target_arch = "x86_64")]
use crate::kernel::BICUBIC_W;
#[cfg(target_arch = "x86_64")]
use crate::map::{FRAC_BITS, FRAC_ONE, INVALID};
#[cfg(target_arch = "x86_64")]
use crate::simd::{avx2_available, count_groups, fill_lanes, hmax, offsets, store_rgb_x8};

/// RGB8 row from `f32` coordinates with kernel `I` ([`NEAREST`], [`BILINEAR`], [`BICUBIC`]):
/// AVX2 when available, else the portable row (bilinear) or the oracle.
pub fn float_row<const I: u8>(src: &Taps<3>, map_x: &[f32], map_y: &[f32], fill: &[u8], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        // SAFETY: AVX2 is present (checked just above).
        unsafe { float_row_avx2::<I>(src, map_x, map_y, fill, out) };
        return;
    }
    fast_float::<I>(src, map_x, map_y, fill, out);
}

/// Nearest RGB8 row from fixed-point cells: AVX2 when available, else the portable row.
pub fn nearest_fixed_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        // SAFETY: AVX2 is present (checked just above).
        unsafe { nearest_fixed_row_avx2(src, xy, frac, fill, out) };
        return;
    }
    fast::nearest_row::<3>(src, xy, frac, fill, out);
}

/// Bicubic RGB8 row from fixed-point cells: AVX2 when available, else the portable row.
pub fn bicubic_fixed_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        // SAFETY: AVX2 is present (checked just above).
        unsafe { bicubic_fixed_row_avx2(src, xy, frac, fill, out) };
        return;
    }
    fast::bicubic_row::<3>(src, xy, frac, fill, out);
}

/// Kernel `I` of [`float_row`]: nearest.
pub const NEAREST: u8 = 0;
/// Bilinear.
pub const BILINEAR: u8 = 1;
/// Bicubic.
pub const BICUBIC: u8 = 2;

/// Per-row constants of an RGB8 source.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Src {
    base: *const i32,
    /// The largest byte offset a 4-byte read may start at.
    last: i32,
    /// The 4-byte read at any pixel of the source stays inside the data (a byte or more follows
    /// the last pixel): a single-tap kernel needs no per-group bound.
    roomy: bool,
    stride: __m256i,
    /// The row stride in bytes.
    stride_bytes: usize,
    three: __m256i,
    w: i32,
    h: i32,
}

#[cfg(target_arch = "x86_64")]
impl Src {
    #[target_feature(enable = "avx2")]
    fn of(src: &Taps<3>) -> Self {
        Src {
            base: src.data.as_ptr() as *const i32,
            last: (src.data.len() as i64 - 4).clamp(-1, i64::from(i32::MAX)) as i32,
            roomy: src.w > 0
                && src.h > 0
                && src.data.len() > (src.h as usize - 1) * src.stride + 3 * src.w as usize,
            stride: _mm256_set1_epi32(src.stride as i32),
            stride_bytes: src.stride,
            three: _mm256_set1_epi32(3),
            w: src.w,
            h: src.h,
        }
    }

    /// Byte offsets of pixels `(x, y)`.
    #[target_feature(enable = "avx2")]
    fn offset(&self, x: __m256i, y: __m256i) -> __m256i {
        _mm256_add_epi32(_mm256_mullo_epi32(y, self.stride), _mm256_mullo_epi32(x, self.three))
    }

    /// The 4 bytes at each `o[k] + delta` (R G B and the next byte), as plain loads: what
    /// `_mm256_i32gather_epi32` reads for those offsets, cheaper on this generation of CPUs (module
    /// docs).
    ///
    /// # Safety
    /// AVX2 must be present and every `o[k] + delta` in `0..=self.last`.
    #[target_feature(enable = "avx2")]
    unsafe fn load8(&self, o: &[usize; 8], delta: usize) -> __m256i {
        let p = self.base as *const u8;
        // SAFETY: the caller keeps every read within the data (4-byte reads).
        let at = |k: usize| unsafe { (p.add(o[k] + delta) as *const i32).read_unaligned() };
        _mm256_setr_epi32(at(0), at(1), at(2), at(3), at(4), at(5), at(6), at(7))
    }

    /// `[load8(o, delta), load8(o, delta + 3)]` — two neighbouring RGB taps of each of 8 pixels —
    /// from one 8-byte read per pixel instead of two 4-byte ones: pixels (0, 1 | 4, 5) and
    /// (2, 3 | 6, 7) as qwords, a byte shuffle spreading each qword into its two taps' dwords,
    /// then the even and the odd dwords of both. The same lanes, bit for bit.
    ///
    /// # Safety
    /// AVX2 must be present and every `o[k] + delta + 8` at most the data's length.
    #[target_feature(enable = "avx2")]
    unsafe fn load_row2(&self, o: &[usize; 8], delta: usize) -> [__m256i; 2] {
        let p = self.base as *const u8;
        // SAFETY: the caller keeps every 8-byte read within the data.
        let (a, b) = unsafe {
            let p = p.add(delta);
            (
                crate::simd::load_qwords(p, [o[0], o[1], o[4], o[5]]),
                crate::simd::load_qwords(p, [o[2], o[3], o[6], o[7]]),
            )
        };
        let spread = _mm256_setr_epi8(
            0, 1, 2, 3, 3, 4, 5, 6, 8, 9, 10, 11, 11, 12, 13, 14, //
            0, 1, 2, 3, 3, 4, 5, 6, 8, 9, 10, 11, 11, 12, 13, 14,
        );
        let (a, b) = (
            _mm256_castsi256_ps(_mm256_shuffle_epi8(a, spread)),
            _mm256_castsi256_ps(_mm256_shuffle_epi8(b, spread)),
        );
        // Per 128-bit lane: a = [p0t0 p0t1 p1t0 p1t1], b = [p2t0 p2t1 p3t0 p3t1].
        [
            _mm256_castps_si256(_mm256_shuffle_ps::<0b10_00_10_00>(a, b)),
            _mm256_castps_si256(_mm256_shuffle_ps::<0b11_01_11_01>(a, b)),
        ]
    }

    /// `[load8(o, delta + 3·c) for c in 0..4]` — a row of 4 RGB taps of each of 8 pixels — from
    /// one 16-byte read per pixel instead of four 4-byte ones: pixels k and k + 4 share a vector,
    /// a byte shuffle spreads each pixel's 12 bytes into its 4 taps' dwords (each tap's R G B and
    /// the next byte, as `load8` reads them), and a 4×4 dword transpose per 128-bit lane puts
    /// tap c of pixels 0–3 | 4–7 into vector c. The same lanes, bit for bit.
    ///
    /// # Safety
    /// AVX2 must be present and every `o[k] + delta + 16` at most the data's length.
    #[target_feature(enable = "avx2")]
    unsafe fn load_row4(&self, o: &[usize; 8], delta: usize) -> [__m256i; 4] {
        let p = self.base as *const u8;
        // SAFETY: the caller keeps every 16-byte read within the data.
        let ld = |k: usize| unsafe { _mm_loadu_si128(p.add(o[k] + delta) as *const __m128i) };
        let spread = _mm256_setr_epi8(
            0, 1, 2, 3, 3, 4, 5, 6, 6, 7, 8, 9, 9, 10, 11, 12, //
            0, 1, 2, 3, 3, 4, 5, 6, 6, 7, 8, 9, 9, 10, 11, 12,
        );
        // a_k: lane 0 = pixel k's taps 0..4, lane 1 = pixel k + 4's.
        let a = |k: usize| _mm256_shuffle_epi8(_mm256_set_m128i(ld(k + 4), ld(k)), spread);
        let (a0, a1, a2, a3) = (a(0), a(1), a(2), a(3));
        let (t0, t1) = (_mm256_unpacklo_epi32(a0, a1), _mm256_unpackhi_epi32(a0, a1));
        let (t2, t3) = (_mm256_unpacklo_epi32(a2, a3), _mm256_unpackhi_epi32(a2, a3));
        [
            _mm256_unpacklo_epi64(t0, t2),
            _mm256_unpackhi_epi64(t0, t2),
            _mm256_unpacklo_epi64(t1, t3),
            _mm256_unpackhi_epi64(t1, t3),
        ]
    }
}

/// Any lane of `v` outside `lo..=hi`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn outside(v: __m256i, lo: i32, hi: i32) -> __m256i {
    _mm256_or_si256(
        _mm256_cmpgt_epi32(_mm256_set1_epi32(lo), v),
        _mm256_cmpgt_epi32(v, _mm256_set1_epi32(hi)),
    )
}

/// The lanes of `v` inside `0..=hi` (`hi ≥ 0`), all bits set: one unsigned compare (a negative
/// lane is a large unsigned one).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn inside_u(v: __m256i, hi: i32) -> __m256i {
    _mm256_cmpeq_epi32(_mm256_min_epu32(v, _mm256_set1_epi32(hi)), v)
}

/// Channel `k` (0 R, 1 G, 2 B) of gathered RGB taps, as `f32`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn channel<const K: i32>(t: __m256i) -> __m256 {
    let v = match K {
        0 => _mm256_and_si256(t, _mm256_set1_epi32(0xff)),
        1 => _mm256_and_si256(_mm256_srli_epi32(t, 8), _mm256_set1_epi32(0xff)),
        _ => _mm256_and_si256(_mm256_srli_epi32(t, 16), _mm256_set1_epi32(0xff)),
    };
    _mm256_cvtepi32_ps(v)
}

/// The float just below one half (`0.5f32.next_down()`).
#[cfg(target_arch = "x86_64")]
const HALF_DOWN: f32 = f32::from_bits(0x3EFF_FFFF);

/// `f32::round` (half away from zero) of each lane, as `i32`: `v + copysign(0.5⁻, v)` (0.5⁻ the
/// float just below one half), truncated toward zero. With 0.5 itself the addition would round
/// 0.49999997 + 0.5 up to 1.0; with 0.5⁻ it cannot carry a value below a half past the next
/// integer, and a half or more still reaches it. Equal to `f32::round` for every finite `v` below
/// 2³¹ in magnitude: checked once over all 2.6·10⁹ such floats (33 s, too long for the suite)
/// and tested at and around the halves and integers in `round_half_away_equals_f32_round`;
/// beyond that range and for NaN the conversion gives `i32::MIN`, as before.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn round_half_away(v: __m256) -> __m256i {
    let sign = _mm256_and_ps(v, _mm256_set1_ps(-0.0));
    _mm256_cvttps_epi32(_mm256_add_ps(v, _mm256_or_ps(sign, _mm256_set1_ps(HALF_DOWN))))
}

/// `write_q10` for RGB: `clamp((q + 512) >> 10, 0, 255)` of three channels, as 8 pixels' 24
/// bytes (12 at the start of each 128-bit lane), ready for `store_rgb_x8`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pack_q10(r: __m256i, g: __m256i, b: __m256i) -> __m256i {
    let half = _mm256_set1_epi32(512);
    let q = |v: __m256i| _mm256_srai_epi32(_mm256_add_epi32(v, half), 10);
    // packus saturates: below 0 → 0 (i32 → u16), above 255 → 255 (i16 → u8): the clamp.
    let rg = _mm256_packus_epi32(q(r), q(g));
    let b0 = _mm256_packus_epi32(q(b), _mm256_setzero_si256());
    // Per lane: R0..R3 G0..G3 B0..B3 0… → R0 G0 B0 R1 G1 B1 …
    let interleave = _mm256_setr_epi8(
        0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11, -1, -1, -1, -1, //
        0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11, -1, -1, -1, -1,
    );
    _mm256_shuffle_epi8(_mm256_packus_epi16(rg, b0), interleave)
}

/// The four bicubic weights of fraction `t` per lane: `kernel::cubic_weights`'s expressions in
/// its order.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn cubic_weights_x8(t: __m256) -> [__m256; 4] {
    let c = _mm256_set1_ps;
    let (mul, add, sub) = (_mm256_mul_ps, _mm256_add_ps, _mm256_sub_ps);
    let a = -0.75f32;
    let one = c(1.0);
    let t1 = add(t, one);
    let w0 = sub(mul(add(mul(sub(mul(c(a), t1), c(5.0 * a)), t1), c(8.0 * a)), t1), c(4.0 * a));
    let w1 = add(mul(mul(sub(mul(c(a + 2.0), t), c(a + 3.0)), t), t), one);
    let s = sub(one, t);
    let w2 = add(mul(mul(sub(mul(c(a + 2.0), s), c(a + 3.0)), s), s), one);
    let w3 = sub(sub(sub(one, w0), w1), w2);
    [w0, w1, w2, w3]
}

/// Bicubic Q10 sums of 8 pixels whose 4×4 taps start at byte offsets `base` (all inside), with
/// weights `wx`, `wy`: the oracle's row-then-column `f32` accumulation.
///
/// # Safety
/// AVX2 must be present; each row of taps' 16-byte read (`Src::load_row4`) must be inside the
/// data: `base + 3·stride + 16` at most its length, for every lane.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bicubic_x8(s: &Src, base: __m256i, wx: &[__m256; 4], wy: &[__m256; 4]) -> [__m256i; 3] {
    let (mul, add) = (_mm256_mul_ps, _mm256_add_ps);
    let mut acc = [_mm256_setzero_ps(); 3];
    let o = offsets(base);
    for (j, wyj) in wy.iter().enumerate() {
        let mut row = [_mm256_setzero_ps(); 3];
        // SAFETY: the caller keeps every row's 16-byte reads inside the data.
        let taps = unsafe { s.load_row4(&o, j * s.stride_bytes) };
        for (i, wxi) in wx.iter().enumerate() {
            let t = taps[i];
            let px = [channel::<0>(t), channel::<1>(t), channel::<2>(t)];
            for k in 0..3 {
                // 0 + w·t is w·t exactly: starting from the first product is the oracle's sum.
                row[k] = if i == 0 { mul(*wxi, px[k]) } else { add(row[k], mul(*wxi, px[k])) };
            }
        }
        for k in 0..3 {
            acc[k] = if j == 0 { mul(*wyj, row[k]) } else { add(acc[k], mul(*wyj, row[k])) };
        }
    }
    let q10 = _mm256_set1_ps(1024.0);
    acc.map(|v| round_half_away(mul(v, q10)))
}

/// The `f32`-map kernels' shared body, `I` choosing nearest, bilinear or bicubic.
///
/// Per group: the invalid marker (−1, −1) → the fill; the oracle's clamp of the coordinates to
/// [−4, size + 4]; then
/// - nearest: round half away; a tap outside the source is the border (the fill colour);
/// - bilinear: floor and fraction; `a + (b − a)·tx` per row, then the rows by `ty`;
/// - bicubic: floor and fraction, Keys' weights, the 4×4 accumulation.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn float_row_avx2<const I: u8>(
    src: &Taps<3>,
    map_x: &[f32],
    map_y: &[f32],
    fill: &[u8],
    out: &mut [u8],
) {
    let n = map_x.len().min(map_y.len()).min(out.len() / 3);
    let s = Src::of(src);
    let (w, h) = (s.w, s.h);
    if w <= 0 || h <= 0 {
        // No pixel to take (`inside_u` needs a non-empty range): the portable row fills.
        fast_float::<I>(src, map_x, map_y, fill, out);
        return;
    }
    let minus_one = _mm256_set1_ps(-1.0);
    let (lo, hx, hy) = (_mm256_set1_ps(-4.0), _mm256_set1_ps(w as f32 + 4.0), _mm256_set1_ps(h as f32 + 4.0));
    let fill_px = i32::from_le_bytes([fill[0], fill[1], fill[2], 0]);
    let fill_v = _mm256_set1_epi32(fill_px);
    let compact = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, //
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
    );
    let mut i = 0;
    let mut groups = 0u64;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n ≤ map_x.len(), map_y.len(): two 32-byte loads in bounds.
        let (x, y) =
            unsafe { (_mm256_loadu_ps(map_x.as_ptr().add(i)), _mm256_loadu_ps(map_y.as_ptr().add(i))) };
        let group = 3 * i..3 * i + 24;
        if I == NEAREST {
            // No clamp: beyond [−4, size + 4] the oracle's clamp only keeps the tap outside, and
            // so does the conversion here (a coordinate past the i32 range converts to i32::MIN).
            let (ix, iy) = (round_half_away(x), round_half_away(y));
            // A lane outside the source takes the fill colour (the border is the fill), and so
            // does an invalid one: its (−1, −1) rounds to (−1, −1), outside.
            let inside = _mm256_and_si256(inside_u(ix, w - 1), inside_u(iy, h - 1));
            let in_bits = _mm256_movemask_ps(_mm256_castsi256_ps(inside));
            if in_bits == 0 {
                fill_lanes(&mut out[group], 0xff, fill);
                i += 8;
                continue;
            }
            let off = _mm256_and_si256(inside, s.offset(ix, iy));
            if !s.roomy && hmax(off) > s.last {
                fast_float::<I>(src, &map_x[i..i + 8], &map_y[i..i + 8], fill, &mut out[group]);
                i += 8;
                continue;
            }
            // SAFETY: every offset is in 0..=last (lanes outside read offset 0, then take the
            // fill).
            let t = unsafe { s.load8(&offsets(off), 0) };
            let bytes = _mm256_shuffle_epi8(_mm256_blendv_epi8(fill_v, t, inside), compact);
            // SAFETY: i + 8 ≤ n ≤ out.len() / 3.
            unsafe { store_rgb_x8(out, 3 * i, bytes) };
            i += 8;
            groups += 1;
            continue;
        }
        let inv = _mm256_and_ps(
            _mm256_cmp_ps::<_CMP_EQ_OQ>(x, minus_one),
            _mm256_cmp_ps::<_CMP_EQ_OQ>(y, minus_one),
        );
        let inv_bits = _mm256_movemask_ps(inv);
        if inv_bits == 0xff {
            fill_lanes(&mut out[group], 0xff, fill);
            i += 8;
            continue;
        }
        let inv = _mm256_castps_si256(inv);
        let bytes = {
            // f32::clamp(lo, hi) of a non-NaN value (maps never hold NaN).
            let x = _mm256_min_ps(_mm256_max_ps(x, lo), hx);
            let y = _mm256_min_ps(_mm256_max_ps(y, lo), hy);
            let (xf, yf) = (_mm256_floor_ps(x), _mm256_floor_ps(y));
            // The taps' extent around (x0, y0): bilinear 0..=1, bicubic −1..=2.
            let (before, after) = if I == BILINEAR { (0, 1) } else { (1, 2) };
            // Invalid lanes sample (before, before), inside any source the kernel takes, and are
            // filled after.
            let inside = _mm256_set1_epi32(before);
            let (x0, y0) = (
                _mm256_blendv_epi8(_mm256_cvttps_epi32(xf), inside, inv),
                _mm256_blendv_epi8(_mm256_cvttps_epi32(yf), inside, inv),
            );
            let (tx, ty) = (_mm256_sub_ps(x, xf), _mm256_sub_ps(y, yf));
            let bad = _mm256_or_si256(outside(x0, before, w - 1 - after), outside(y0, before, h - 1 - after));
            if _mm256_movemask_epi8(bad) != 0 {
                fast_float::<I>(src, &map_x[i..i + 8], &map_y[i..i + 8], fill, &mut out[group]);
                i += 8;
                continue;
            }
            let first = s.offset(
                _mm256_sub_epi32(x0, _mm256_set1_epi32(before)),
                _mm256_sub_epi32(y0, _mm256_set1_epi32(before)),
            );
            // Past the last tap's 4-byte read (which `last` bounds), the row reads go further:
            // bilinear's 8-byte one by 1 byte, bicubic's 16-byte one by 3.
            let tail = if I == BILINEAR { 1 } else { 3 };
            let last = hmax(first) as i64 + (before + after) as i64 * (src.stride as i64 + 3) + tail;
            if last > i64::from(s.last) {
                fast_float::<I>(src, &map_x[i..i + 8], &map_y[i..i + 8], fill, &mut out[group]);
                i += 8;
                continue;
            }
            let [r, g, b] = if I == BILINEAR {
                // SAFETY: every tap is inside the source and every read ends inside the data.
                unsafe { bilinear_x8(&s, first, tx, ty) }
            } else {
                let (wx, wy) = (cubic_weights_x8(tx), cubic_weights_x8(ty));
                // SAFETY: as above, for the 4×4 taps.
                unsafe { bicubic_x8(&s, first, &wx, &wy) }
            };
            pack_q10(r, g, b)
        };
        // SAFETY: i + 8 ≤ n ≤ out.len() / 3.
        unsafe { store_rgb_x8(out, 3 * i, bytes) };
        fill_lanes(&mut out[group], inv_bits, fill);
        i += 8;
        groups += 1;
    }
    if i < n {
        fast_float::<I>(src, &map_x[i..n], &map_y[i..n], fill, &mut out[3 * i..3 * n]);
    }
    count_groups(groups);
}

/// The portable row of kernel `I` for `f32` maps.
fn fast_float<const I: u8>(src: &Taps<3>, map_x: &[f32], map_y: &[f32], fill: &[u8], out: &mut [u8]) {
    match I {
        BILINEAR => fast::bilinear_float_row::<3>(src, map_x, map_y, fill, out),
        NEAREST => crate::kernel::row_float(src, crate::Interp::Nearest, map_x, map_y, fill, out),
        _ => crate::kernel::row_float(src, crate::Interp::Bicubic, map_x, map_y, fill, out),
    }
}

/// Bilinear Q10 sums of 8 pixels with top-left taps at byte offsets `off`: per channel
/// `top = a + (b − a)·tx`, `bot = c + (d − c)·tx`, `round((top + (bot − top)·ty)·1024)`.
///
/// # Safety
/// AVX2 must be present; the 8-byte reads at `off` and `off + stride` must be inside the data.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bilinear_x8(s: &Src, off: __m256i, tx: __m256, ty: __m256) -> [__m256i; 3] {
    let (o, st) = (offsets(off), s.stride_bytes);
    // SAFETY: the caller keeps the two rows' 8-byte reads inside the data.
    let ([a, b], [c, d]) = unsafe { (s.load_row2(&o, 0), s.load_row2(&o, st)) };
    let (mul, add, sub) = (_mm256_mul_ps, _mm256_add_ps, _mm256_sub_ps);
    let q10 = _mm256_set1_ps(1024.0);
    let lerp = |p: __m256, q: __m256, t: __m256| add(p, mul(sub(q, p), t));
    let one = |pa: __m256, pb: __m256, pc: __m256, pd: __m256| {
        // (b − a) as f32 of integers is exact either way: the oracle's i32 difference converted.
        let top = lerp(pa, pb, tx);
        let bot = lerp(pc, pd, tx);
        round_half_away(mul(add(top, mul(sub(bot, top), ty)), q10))
    };
    [
        one(channel::<0>(a), channel::<0>(b), channel::<0>(c), channel::<0>(d)),
        one(channel::<1>(a), channel::<1>(b), channel::<1>(c), channel::<1>(d)),
        one(channel::<2>(a), channel::<2>(b), channel::<2>(c), channel::<2>(d)),
    ]
}

/// [`BICUBIC_W`] laid out for [`bicubic_fixed_row_avx2`]: per fraction index four vectors of 16
/// `i16`, each lane one row of taps (vectors 0, 1: rows 0 | 1; vectors 2, 3: rows 2 | 3). A row's
/// first vector pairs taps 0, 1 of each channel — `(w₀, w₁)` three times, then `(0, 0)` — and its
/// second taps 2, 3, matching the words `pshufb` makes of the row's 12 bytes (`R₀ R₁ G₀ G₁ B₀ B₁ 0
/// 0` and `R₂ R₃ G₂ G₃ B₂ B₃ 0 0`), so one `madd` per half-row gives a row's R, G, B partial sums.
#[cfg(target_arch = "x86_64")]
#[repr(C, align(32))]
struct LaneWeights([[i16; 64]; 1024]);

#[cfg(target_arch = "x86_64")]
static BICUBIC_LANES: LaneWeights = {
    let mut t = [[0i16; 64]; 1024];
    let mut f = 0;
    while f < 1024 {
        let mut e = 0;
        while e < 64 {
            let (v, lane, m) = (e / 16, (e / 8) % 2, e % 8);
            let row = (v / 2) * 2 + lane;
            let tap = (v % 2) * 2 + m % 2;
            t[f][e] = if m < 6 { BICUBIC_W[f][row * 4 + tap] } else { 0 };
            e += 1;
        }
        f += 1;
    }
    LaneWeights(t)
};

/// Bicubic from fixed-point cells, the oracle's integer Q14 sums ([`BICUBIC_W`]) one pixel per
/// 256-bit vector: two rows of taps per vector (one 16-byte read per row), spread into 16-bit
/// channel pairs by `pshufb`, four `madd`s against the pixel's four weight vectors
/// ([`BICUBIC_LANES`]), then 8 pixels' R G B sums packed together. Integer sums do not depend on
/// the order, so the bytes are the oracle's.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bicubic_fixed_row_avx2(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    let n = xy.len().min(frac.len()).min(out.len() / 3);
    let s = Src::of(src);
    let (w, h) = (s.w, s.h);
    let invalid = _mm256_set1_epi32(i32::from(INVALID));
    let one = _mm256_set1_epi32(1);
    let z = -1i8;
    // Words R₀ R₁ G₀ G₁ B₀ B₁ 0 0 and R₂ R₃ G₂ G₃ B₂ B₃ 0 0 of a row's 12 bytes (R G B per tap).
    let lo = _mm256_setr_epi8(
        0, z, 3, z, 1, z, 4, z, 2, z, 5, z, z, z, z, z, //
        0, z, 3, z, 1, z, 4, z, 2, z, 5, z, z, z, z, z,
    );
    let hi = _mm256_setr_epi8(
        6, z, 9, z, 7, z, 10, z, 8, z, 11, z, z, z, z, z, //
        6, z, 9, z, 7, z, 10, z, 8, z, 11, z, z, z, z, z,
    );
    // Per lane: pixels' R G B 0 bytes → R G B of 4 pixels in the lane's first 12 bytes.
    let squeeze = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, z, z, z, z, //
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, z, z, z, z,
    );
    let half = _mm256_set1_epi32(1 << 13);
    let table = &BICUBIC_LANES.0;
    let data = src.data.as_ptr();
    let stride = src.stride;
    let mut i = 0;
    let mut groups = 0u64;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n ≤ xy.len(), frac.len(): 32- and 16-byte loads in bounds.
        let cells = unsafe { _mm256_loadu_si256(xy.as_ptr().add(i) as *const __m256i) };
        let f = unsafe { _mm256_cvtepu16_epi32(_mm_loadu_si128(frac.as_ptr().add(i) as *const __m128i)) };
        let inv = _mm256_cmpeq_epi32(_mm256_and_si256(f, invalid), invalid);
        let inv_bits = _mm256_movemask_ps(_mm256_castsi256_ps(inv));
        let group = 3 * i..3 * i + 24;
        if inv_bits == 0xff {
            fill_lanes(&mut out[group], 0xff, fill);
            i += 8;
            continue;
        }
        // Invalid lanes sample (1, 1) (inside any source this kernel takes) and are filled after.
        let x0 = _mm256_blendv_epi8(_mm256_srai_epi32(_mm256_slli_epi32(cells, 16), 16), one, inv);
        let y0 = _mm256_blendv_epi8(_mm256_srai_epi32(cells, 16), one, inv);
        let bad = _mm256_or_si256(outside(x0, 1, w - 3), outside(y0, 1, h - 3));
        if _mm256_movemask_epi8(bad) != 0 {
            fast::bicubic_row::<3>(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[group]);
            i += 8;
            continue;
        }
        let first = s.offset(_mm256_sub_epi32(x0, one), _mm256_sub_epi32(y0, one));
        // Each row's 16-byte read must end inside the data.
        if hmax(first) as i64 + 3 * stride as i64 + 12 > i64::from(s.last) {
            fast::bicubic_row::<3>(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[group]);
            i += 8;
            continue;
        }
        let o = offsets(first);
        // The Q14 sums of pixel k: lanes rows 0 + 2 | 1 + 3, each R G B 0.
        let pixel = |k: usize| {
            let wt = &table[usize::from(frac[i + k] & 1023)];
            // SAFETY: rows 0–3 of the taps start at o[k] + j·stride, and the check above keeps each
            // 16-byte read inside the data; `wt` is 32-byte aligned (`LaneWeights`), 4 vectors.
            unsafe {
                let p = data.add(o[k]);
                let t01 = _mm256_loadu2_m128i(p.add(stride) as *const __m128i, p as *const __m128i);
                let t23 = _mm256_loadu2_m128i(
                    p.add(3 * stride) as *const __m128i,
                    p.add(2 * stride) as *const __m128i,
                );
                let wv = wt.as_ptr() as *const __m256i;
                let a = _mm256_add_epi32(
                    _mm256_madd_epi16(_mm256_shuffle_epi8(t01, lo), _mm256_load_si256(wv)),
                    _mm256_madd_epi16(_mm256_shuffle_epi8(t01, hi), _mm256_load_si256(wv.add(1))),
                );
                let b = _mm256_add_epi32(
                    _mm256_madd_epi16(_mm256_shuffle_epi8(t23, lo), _mm256_load_si256(wv.add(2))),
                    _mm256_madd_epi16(_mm256_shuffle_epi8(t23, hi), _mm256_load_si256(wv.add(3))),
                );
                _mm256_add_epi32(a, b)
            }
        };
        // Pixels k and k + 4 into one vector (lane 0 | lane 1), both lanes of each summed; then
        // `write_q10`'s rounding: (s + 2^13) >> 14, saturated to 0..=255 by the packs.
        let pair = |k: usize| {
            let (a, b) = (pixel(k), pixel(k + 4));
            let s = _mm256_add_epi32(
                _mm256_permute2x128_si256(a, b, 0x20),
                _mm256_permute2x128_si256(a, b, 0x31),
            );
            _mm256_srai_epi32(_mm256_add_epi32(s, half), 14)
        };
        let (p0, p1, p2, p3) = (pair(0), pair(1), pair(2), pair(3));
        let bytes = _mm256_packus_epi16(_mm256_packs_epi32(p0, p1), _mm256_packs_epi32(p2, p3));
        // SAFETY: i + 8 ≤ n ≤ out.len() / 3.
        unsafe { store_rgb_x8(out, 3 * i, _mm256_shuffle_epi8(bytes, squeeze)) };
        fill_lanes(&mut out[group], inv_bits, fill);
        i += 8;
        groups += 1;
    }
    if i < n {
        fast::bicubic_row::<3>(src, &xy[i..n], &frac[i..n], fill, &mut out[3 * i..3 * n]);
    }
    count_groups(groups);
}

/// Nearest from fixed-point cells: the tap is the cell's integer part plus one where its fraction
/// reaches half a pixel (the oracle's `fx ≥ 16`); a tap outside the source, or an invalid cell,
/// takes the fill colour (the border is the fill).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn nearest_fixed_row_avx2(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    let n = xy.len().min(frac.len()).min(out.len() / 3);
    let s = Src::of(src);
    let (w, h) = (s.w, s.h);
    let invalid = _mm256_set1_epi32(i32::from(INVALID));
    let mask = _mm256_set1_epi32(FRAC_ONE - 1);
    let below_half = _mm256_set1_epi32(FRAC_ONE / 2 - 1);
    let fill_v = _mm256_set1_epi32(i32::from_le_bytes([fill[0], fill[1], fill[2], 0]));
    let compact = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, //
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
    );
    let mut i = 0;
    let mut groups = 0u64;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n ≤ xy.len(), frac.len(): 32- and 16-byte loads in bounds.
        let cells = unsafe { _mm256_loadu_si256(xy.as_ptr().add(i) as *const __m256i) };
        let f = unsafe { _mm256_cvtepu16_epi32(_mm_loadu_si128(frac.as_ptr().add(i) as *const __m128i)) };
        let inv = _mm256_cmpeq_epi32(_mm256_and_si256(f, invalid), invalid);
        // + 1 where the fraction is ≥ half: the compare's −1 subtracted.
        let up_x = _mm256_cmpgt_epi32(_mm256_and_si256(f, mask), below_half);
        let up_y =
            _mm256_cmpgt_epi32(_mm256_and_si256(_mm256_srli_epi32(f, FRAC_BITS as i32), mask), below_half);
        let x = _mm256_sub_epi32(_mm256_srai_epi32(_mm256_slli_epi32(cells, 16), 16), up_x);
        let y = _mm256_sub_epi32(_mm256_srai_epi32(cells, 16), up_y);
        let skip = _mm256_or_si256(inv, _mm256_or_si256(outside(x, 0, w - 1), outside(y, 0, h - 1)));
        let off = _mm256_andnot_si256(skip, s.offset(x, y));
        if !s.roomy && hmax(off) > s.last {
            fast::nearest_row::<3>(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[3 * i..3 * i + 24]);
            i += 8;
            continue;
        }
        // SAFETY: every offset is in 0..=last (skipped lanes read offset 0, then take the fill).
        let t = unsafe { s.load8(&offsets(off), 0) };
        let bytes = _mm256_shuffle_epi8(_mm256_blendv_epi8(t, fill_v, skip), compact);
        // SAFETY: i + 8 ≤ n ≤ out.len() / 3.
        unsafe { store_rgb_x8(out, 3 * i, bytes) };
        i += 8;
        groups += 1;
    }
    if i < n {
        fast::nearest_row::<3>(src, &xy[i..n], &frac[i..n], fill, &mut out[3 * i..3 * n]);
    }
    count_groups(groups);
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::image::PixelFormat;

    /// What `round_half_away` must give: `f32::round` as `i32` inside the i32 range, `i32::MIN`
    /// (the conversion's "integer indefinite") for NaN and beyond it.
    fn expected(v: f32) -> i32 {
        if v.is_nan() || v.abs() >= 2_147_483_648.0 {
            i32::MIN
        } else {
            v.round() as i32
        }
    }

    /// The add-and-truncate rounding equals `f32::round` at and around every half and every
    /// integer of several ranges (small, near 2²² … 2²⁴ where the float's step reaches ½ and 1,
    /// near 2³¹), at the specials, and on a million random bit patterns of both signs.
    #[test]
    fn round_half_away_equals_f32_round() {
        assert!(avx2_available(), "this test needs an AVX2 CPU (the project's CI machines have one)");
        let mut xs = vec![0.0f32, -0.0, HALF_DOWN, -HALF_DOWN, f32::INFINITY, f32::NEG_INFINITY, f32::NAN];
        xs.extend([f32::MIN_POSITIVE, -f32::MIN_POSITIVE, f32::from_bits(1), f32::MAX, f32::MIN]);
        let mut around = |c: f32| {
            let (mut up, mut down) = (c, c);
            for _ in 0..4 {
                xs.extend([up, down, -up, -down]);
                (up, down) = (up.next_up(), down.next_down());
            }
        };
        let starts =
            [0.0f64, 4_194_304.0 - 40.0, 8_388_608.0 - 40.0, 16_777_216.0 - 40.0, 2_147_483_648.0 - 2000.0];
        for s in starts {
            for k in 0..400 {
                let base = s + f64::from(k);
                around(base as f32);
                around((base + 0.5) as f32);
            }
        }
        // A million random floats (xorshift), all exponents.
        let mut r = 0x2545_F491_4F6C_DD1Du64;
        for _ in 0..1_000_000 {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            xs.push(f32::from_bits(r as u32));
        }
        while xs.len() % 8 != 0 {
            xs.push(0.5);
        }
        let mut wrong = 0;
        for chunk in xs.chunks_exact(8) {
            let mut got = [0i32; 8];
            // SAFETY: AVX2 asserted above; 8 floats in, 8 lanes out.
            unsafe {
                let v = _mm256_loadu_ps(chunk.as_ptr());
                _mm256_storeu_si256(got.as_mut_ptr() as *mut __m256i, round_half_away(v));
            }
            for (&v, &g) in chunk.iter().zip(&got) {
                if g != expected(v) {
                    wrong += 1;
                    eprintln!("round_half_away({v:e}) = {g}, f32::round gives {}", expected(v));
                }
            }
        }
        assert_eq!(wrong, 0, "of {} values", xs.len());
    }

    /// An empty source (width or height 0) gives the fill everywhere on the AVX2 path, as the
    /// oracle does: nothing is read.
    #[test]
    fn nearest_from_an_empty_source_is_the_fill() {
        let data = [7u8; 64];
        let fill = [1u8, 2, 3];
        let (xs, ys): (Vec<f32>, Vec<f32>) = (0..40).map(|k| (k as f32 * 0.25, 0.0)).unzip();
        for (w, h) in [(0, 4), (4, 0), (0, 0)] {
            let taps = Taps { data: &data, stride: 12, w, h, format: PixelFormat::Rgb8, border: [1, 2, 3] };
            let mut ours = vec![0u8; 3 * xs.len()];
            let mut oracle = vec![0u8; 3 * xs.len()];
            float_row::<NEAREST>(&taps, &xs, &ys, &fill, &mut ours);
            crate::kernel::row_float(&taps, crate::Interp::Nearest, &xs, &ys, &fill, &mut oracle);
            assert_eq!(ours, oracle, "{w}×{h}");
            assert!(ours.chunks_exact(3).all(|p| p == fill), "{w}×{h}");
        }
    }
}
