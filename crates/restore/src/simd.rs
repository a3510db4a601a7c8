//! AVX2 bilinear RGB8 from fixed-point cells, 8 output pixels per step with 8-byte gathers. Selected at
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
    // Per group of 8 output pixels: one 8-byte gather per row of taps (a qword holds the left and
    // right tap, R G B R G B x x), a horizontal pass with 5-bit weights (maddubs: u8 × i8 → i16,
    // ≤ 255·32), a vertical pass (madd: i16 × i16 → i32, ≤ 255·1024), + 512 >> 10. This is the
    // oracle's Σ w_ij·p_ij with w_ij = (32−fx | fx)(32−fy | fy), the same integers exactly.
    let n = xy.len().min(frac.len()).min(out.len() / 3);
    let (w, h, stride) = (src.w, src.h, src.stride);
    let data = src.data;
    // Every 8-byte read (at off and off + stride) must end inside `data`.
    let limit = data.len() as i64 - 8 - stride as i64;
    let base = data.as_ptr() as *const i64;
    let stride_v = _mm256_set1_epi32(stride as i32);
    let three = _mm256_set1_epi32(3);
    let wmax = _mm256_set1_epi32(w - 2);
    let hmax = _mm256_set1_epi32(h - 2);
    let zero = _mm256_setzero_si256();
    let c31 = _mm256_set1_epi32(31);
    let c32 = _mm256_set1_epi32(32);
    let invalid = _mm256_set1_epi32(0x8000);
    let round = _mm256_set1_epi32(512);
    let low16 = _mm256_set1_epi64x(0xffff);
    // Qword R0 G0 B0 R1 G1 B1 · · → byte pairs (R0 R1)(G0 G1)(B0 B1)(0 0), per 8-byte half.
    let pairs = _mm256_setr_epi8(
        0, 3, 1, 4, 2, 5, -1, -1, 8, 11, 9, 12, 10, 13, -1, -1, //
        0, 3, 1, 4, 2, 5, -1, -1, 8, 11, 9, 12, 10, 13, -1, -1,
    );
    // After the final pack each 128-bit lane holds 4 pixels as R G B 0: keep 12 RGB bytes.
    let compact = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, //
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
    );
    // Gather groups: A = pixels 0 1 4 5, B = 2 3 6 7, so that after packing, 128-bit lane 0 holds
    // pixels 0–3 and lane 1 pixels 4–7.
    let order = _mm256_setr_epi32(0, 1, 4, 5, 2, 3, 6, 7);
    let spread_a = _mm256_setr_epi32(0, 0, 1, 1, 4, 4, 5, 5);
    let spread_b = _mm256_setr_epi32(2, 2, 3, 3, 6, 6, 7, 7);
    // Vertical weights for madd after unpacklo/hi: lo = pixels (0 | 4) of a group, hi = (1 | 5).
    let wy_a_lo = _mm256_setr_epi32(0, 0, 0, 0, 4, 4, 4, 4);
    let wy_a_hi = _mm256_setr_epi32(1, 1, 1, 1, 5, 5, 5, 5);
    let wy_b_lo = _mm256_setr_epi32(2, 2, 2, 2, 6, 6, 6, 6);
    let wy_b_hi = _mm256_setr_epi32(3, 3, 3, 3, 7, 7, 7, 7);
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n ≤ xy.len(), frac.len(): the 32- and 16-byte unaligned loads are in
        // bounds.
        let cells = unsafe { _mm256_loadu_si256(xy.as_ptr().add(i) as *const __m256i) };
        let f = unsafe { _mm256_cvtepu16_epi32(_mm_loadu_si128(frac.as_ptr().add(i) as *const __m128i)) };
        // Invalid lanes (the mirror does not see them) sample (0, 0) and are overwritten with the
        // fill colour at the end; a group of only invalid lanes is filled directly.
        let inv = _mm256_cmpeq_epi32(_mm256_and_si256(f, invalid), invalid);
        let inv_bits = _mm256_movemask_ps(_mm256_castsi256_ps(inv));
        if inv_bits == 0xff {
            for px in out[3 * i..3 * i + 24].chunks_exact_mut(3) {
                px.copy_from_slice(&fill[..3]);
            }
            i += 8;
            continue;
        }
        let x0 = _mm256_andnot_si256(inv, _mm256_srai_epi32(_mm256_slli_epi32(cells, 16), 16));
        let y0 = _mm256_andnot_si256(inv, _mm256_srai_epi32(cells, 16));
        let bad = _mm256_or_si256(
            _mm256_or_si256(_mm256_cmpgt_epi32(zero, x0), _mm256_cmpgt_epi32(x0, wmax)),
            _mm256_or_si256(_mm256_cmpgt_epi32(zero, y0), _mm256_cmpgt_epi32(y0, hmax)),
        );
        if _mm256_movemask_epi8(bad) != 0 {
            portable_row(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[3 * i..3 * i + 24]);
            i += 8;
            continue;
        }
        let off = _mm256_add_epi32(_mm256_mullo_epi32(y0, stride_v), _mm256_mullo_epi32(x0, three));
        // The largest offset of the group bounds every read (all lanes are ≥ 0 here).
        let m = _mm256_max_epi32(off, _mm256_permute2x128_si256(off, off, 1));
        let m = _mm256_max_epi32(m, _mm256_shuffle_epi32(m, 0b01_00_11_10));
        let m = _mm256_max_epi32(m, _mm256_shuffle_epi32(m, 0b10_11_00_01));
        if i64::from(_mm256_cvtsi256_si32(m)) > limit {
            portable_row(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[3 * i..3 * i + 24]);
            i += 8;
            continue;
        }
        let offo = _mm256_permutevar8x32_epi32(off, order);
        let (oa, ob) = (_mm256_castsi256_si128(offo), _mm256_extracti128_si256(offo, 1));
        // SAFETY: every lane's offset is ≥ 0 and off + stride + 8 ≤ data.len() (checked above), so
        // the 8-byte reads at off and off + stride are in bounds.
        let (ta, tb, ba, bb) = unsafe {
            let below = (data.as_ptr().add(stride)) as *const i64;
            (
                _mm256_i32gather_epi64::<1>(base, oa),
                _mm256_i32gather_epi64::<1>(base, ob),
                _mm256_i32gather_epi64::<1>(below, oa),
                _mm256_i32gather_epi64::<1>(below, ob),
            )
        };
        let fx = _mm256_and_si256(f, c31);
        let fy = _mm256_and_si256(_mm256_srli_epi32(f, 5), c31);
        // Horizontal byte weights (32−fx, fx) as one i16 per pixel, then ×3 channels + 0 per qword.
        let wx = _mm256_or_si256(_mm256_sub_epi32(c32, fx), _mm256_slli_epi32(fx, 8));
        let wx3 = |spread: __m256i| {
            let v = _mm256_and_si256(_mm256_permutevar8x32_epi32(wx, spread), low16);
            _mm256_or_si256(_mm256_or_si256(v, _mm256_slli_epi64(v, 16)), _mm256_slli_epi64(v, 32))
        };
        let (wxa, wxb) = (wx3(spread_a), wx3(spread_b));
        let ha_t = _mm256_maddubs_epi16(_mm256_shuffle_epi8(ta, pairs), wxa);
        let ha_b = _mm256_maddubs_epi16(_mm256_shuffle_epi8(ba, pairs), wxa);
        let hb_t = _mm256_maddubs_epi16(_mm256_shuffle_epi8(tb, pairs), wxb);
        let hb_b = _mm256_maddubs_epi16(_mm256_shuffle_epi8(bb, pairs), wxb);
        // Vertical i16 weights (32−fy, fy) as one i32 per pixel.
        let wy = _mm256_or_si256(_mm256_sub_epi32(c32, fy), _mm256_slli_epi32(fy, 16));
        let vert = |t: __m256i, b: __m256i, wlo: __m256i, whi: __m256i| {
            let lo = _mm256_madd_epi16(_mm256_unpacklo_epi16(t, b), _mm256_permutevar8x32_epi32(wy, wlo));
            let hi = _mm256_madd_epi16(_mm256_unpackhi_epi16(t, b), _mm256_permutevar8x32_epi32(wy, whi));
            let lo = _mm256_srli_epi32(_mm256_add_epi32(lo, round), 10);
            let hi = _mm256_srli_epi32(_mm256_add_epi32(hi, round), 10);
            _mm256_packus_epi32(lo, hi)
        };
        // Per 128-bit lane: group A → pixels (0, 1) and (4, 5); group B → (2, 3) and (6, 7).
        let va = vert(ha_t, ha_b, wy_a_lo, wy_a_hi);
        let vb = vert(hb_t, hb_b, wy_b_lo, wy_b_hi);
        let bytes = _mm256_shuffle_epi8(_mm256_packus_epi16(va, vb), compact);
        // packus16 puts va's pixels (0, 1 | 4, 5) then vb's (2, 3 | 6, 7) in each lane: lane 0 is
        // pixels 0–3, lane 1 pixels 4–7.
        let (l0, l1) = (_mm256_castsi256_si128(bytes), _mm256_extracti128_si256(bytes, 1));
        if 3 * i + 28 <= out.len() {
            // SAFETY: 3i + 28 ≤ out.len(): the 16-byte stores at 3i and 3i + 12 are in bounds. The
            // first store's last 4 bytes are overwritten by the second, whose last 4 are
            // overwritten by the next group (or lie past this row's end, still inside `out`).
            unsafe {
                let p = out.as_mut_ptr().add(3 * i);
                _mm_storeu_si128(p as *mut __m128i, l0);
                _mm_storeu_si128(p.add(12) as *mut __m128i, l1);
            }
        } else {
            let mut tmp = [0u8; 32];
            // SAFETY: tmp has 32 bytes; two 16-byte stores.
            unsafe {
                _mm_storeu_si128(tmp.as_mut_ptr() as *mut __m128i, l0);
                _mm_storeu_si128(tmp.as_mut_ptr().add(16) as *mut __m128i, l1);
            }
            out[3 * i..3 * i + 12].copy_from_slice(&tmp[..12]);
            out[3 * i + 12..3 * i + 24].copy_from_slice(&tmp[16..28]);
        }
        let dst = &mut out[3 * i..3 * i + 24];
        if inv_bits != 0 {
            for (k, px) in dst.chunks_exact_mut(3).enumerate() {
                if inv_bits & (1 << k) != 0 {
                    px.copy_from_slice(&fill[..3]);
                }
            }
        }
        i += 8;
    }
    if i < n {
        portable_row(src, &xy[i..n], &frac[i..n], fill, &mut out[3 * i..3 * n]);
    }
}
