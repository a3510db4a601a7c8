//! AVX2 bilinear RGB8 from fixed-point cells, 8 output pixels per step with gathers. Selected at
//! run time (`is_x86_feature_detected!`); `fast::bilinear_rgb_row` (and through it the scalar
//! oracle) handles every other CPU, the tail and any group with a cell near the border.
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use crate::fast::bilinear_rgb_row as portable_row;
use crate::kernel::Taps;

/// `true` when this CPU runs the AVX2 path.
pub fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Bilinear RGB8 row from fixed-point cells: AVX2 when available, else the portable path.
pub fn bilinear_rgb_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        // SAFETY: AVX2 is present (checked just above).
        unsafe { bilinear_rgb_row_avx2(src, xy, frac, fill, out) };
        return;
    }
    portable_row(src, xy, frac, fill, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bilinear_rgb_row_avx2(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    let n = xy.len().min(frac.len()).min(out.len() / 3);
    let (w, h, stride) = (src.w, src.h, src.stride);
    let data = src.data;
    // A group is gathered only if every tap and every 4-byte read lies inside `data`.
    let limit = data.len() as i64 - 4;
    let mut i = 0;
    let stride_v = _mm256_set1_epi32(stride as i32);
    let three = _mm256_set1_epi32(3);
    let wmax = _mm256_set1_epi32(w - 2);
    let hmax = _mm256_set1_epi32(h - 2);
    let zero = _mm256_setzero_si256();
    let c31 = _mm256_set1_epi32(31);
    let c32 = _mm256_set1_epi32(32);
    let cff = _mm256_set1_epi32(0xff);
    let round = _mm256_set1_epi32(512);
    let invalid = _mm256_set1_epi32(0x8000);
    let base = data.as_ptr() as *const i32;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n ≤ xy.len(), frac.len(): the 32- and 16-byte loads are in bounds
        // (unaligned loads).
        let cells = unsafe { _mm256_loadu_si256(xy.as_ptr().add(i) as *const __m256i) };
        let f = unsafe { _mm256_cvtepu16_epi32(_mm_loadu_si128(frac.as_ptr().add(i) as *const __m128i)) };
        let x0 = _mm256_srai_epi32(_mm256_slli_epi32(cells, 16), 16);
        let y0 = _mm256_srai_epi32(cells, 16);
        let off = _mm256_add_epi32(_mm256_mullo_epi32(y0, stride_v), _mm256_mullo_epi32(x0, three));
        // Inside: 0 ≤ x0 ≤ w − 2, 0 ≤ y0 ≤ h − 2, valid flag clear.
        let bad = _mm256_or_si256(
            _mm256_or_si256(_mm256_cmpgt_epi32(zero, x0), _mm256_cmpgt_epi32(x0, wmax)),
            _mm256_or_si256(
                _mm256_or_si256(_mm256_cmpgt_epi32(zero, y0), _mm256_cmpgt_epi32(y0, hmax)),
                _mm256_cmpeq_epi32(_mm256_and_si256(f, invalid), invalid),
            ),
        );
        let mut offs = [0i32; 8];
        // SAFETY: offs has 8 i32 lanes.
        unsafe { _mm256_storeu_si256(offs.as_mut_ptr() as *mut __m256i, off) };
        let max_off = offs.iter().map(|&o| i64::from(o)).max().unwrap_or(i64::MAX);
        if _mm256_movemask_epi8(bad) != 0 || max_off + stride as i64 + 3 > limit {
            portable_row(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[3 * i..3 * i + 24]);
            i += 8;
            continue;
        }
        // SAFETY: every lane has 0 ≤ off and off + stride + 3 + 4 ≤ data.len() (checked above), so
        // the four 4-byte gathers at off, off + 3, off + stride, off + stride + 3 are in bounds.
        let (tl, tr, bl, br) = unsafe {
            let b = base as *const u8;
            (
                _mm256_i32gather_epi32::<1>(base, off),
                _mm256_i32gather_epi32::<1>(b.add(3) as *const i32, off),
                _mm256_i32gather_epi32::<1>(b.add(stride) as *const i32, off),
                _mm256_i32gather_epi32::<1>(b.add(stride + 3) as *const i32, off),
            )
        };
        let fx = _mm256_and_si256(f, c31);
        let fy = _mm256_and_si256(_mm256_srli_epi32(f, 5), c31);
        let (gx, gy) = (_mm256_sub_epi32(c32, fx), _mm256_sub_epi32(c32, fy));
        // Pair weights in 16-bit halves for madd: (w00, w01) and (w10, w11).
        let w_top =
            _mm256_or_si256(_mm256_mullo_epi16(gx, gy), _mm256_slli_epi32(_mm256_mullo_epi16(fx, gy), 16));
        let w_bot =
            _mm256_or_si256(_mm256_mullo_epi16(gx, fy), _mm256_slli_epi32(_mm256_mullo_epi16(fx, fy), 16));
        let mut res = _mm256_setzero_si256();
        for c in 0..3 {
            let sh = _mm_cvtsi32_si128(8 * c);
            let ch = |v: __m256i| _mm256_and_si256(_mm256_srl_epi32(v, sh), cff);
            let top = _mm256_or_si256(ch(tl), _mm256_slli_epi32(ch(tr), 16));
            let bot = _mm256_or_si256(ch(bl), _mm256_slli_epi32(ch(br), 16));
            let acc = _mm256_add_epi32(
                _mm256_add_epi32(_mm256_madd_epi16(top, w_top), _mm256_madd_epi16(bot, w_bot)),
                round,
            );
            let v = _mm256_srli_epi32(acc, 10);
            res = _mm256_or_si256(res, _mm256_sll_epi32(v, sh));
        }
        let mut px = [0u32; 8];
        // SAFETY: px has 8 u32 lanes.
        unsafe { _mm256_storeu_si256(px.as_mut_ptr() as *mut __m256i, res) };
        for (k, p) in px.iter().enumerate() {
            out[3 * (i + k)..3 * (i + k) + 3].copy_from_slice(&p.to_le_bytes()[..3]);
        }
        i += 8;
    }
    if i < n {
        portable_row(src, &xy[i..n], &frac[i..n], fill, &mut out[3 * i..3 * n]);
    }
}
