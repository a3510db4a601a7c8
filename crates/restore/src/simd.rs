//! AVX2 bilinear RGB8 (and fused YUYV → RGB8) from fixed-point cells, 8 output pixels per step
//! with 8-byte reads, one kernel body for both layouts. Selected at
//! run time (`is_x86_feature_detected!`); `fast::bilinear_rgb_row` (and through it the scalar
//! oracle) handles every other CPU, the tail and any group with a cell near the border. Also the
//! subsampled maps' per-row cell interpolation (`sub_row_range`), and the store and fill helpers
//! `simd_more.rs` shares.
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use crate::fast::bilinear_rgb_row as portable_row;
use crate::fast::bilinear_yuyv_row as portable_yuyv_row;
use crate::kernel::Taps;
use crate::map::SubMap;
#[cfg(target_arch = "x86_64")]
use crate::map::{FRAC_BITS, FRAC_ONE, INTERPOLATED, INVALID, ROUND_LIMIT};

/// Groups of 8 output pixels the AVX2 kernels computed with their vector arithmetic (not handed to the
/// portable path at a border), since start: lets tests see that the SIMD path really ran.
static AVX2_GROUPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// How many 8-pixel groups the AVX2 kernels have computed in this process (tests; one relaxed
/// add per row).
#[doc(hidden)]
pub fn avx2_groups_run() -> u64 {
    AVX2_GROUPS.load(std::sync::atomic::Ordering::Relaxed)
}

/// Whole batches of 8 interpolated cells `sub_row_range` wrote at once (tests: the fast path ran).
#[cfg(test)]
pub(crate) static SUB_BATCHES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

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

/// A subsampled map's fixed-point cells of output pixels `i0..i0 + xy.len()` of row `j`
/// (`SubMap::fixed_row_range`): AVX2 when available (8 interpolated cells per vector), else run by
/// run. The same cells either way (`map::interpolate_run_body`'s expressions, tested).
pub(crate) fn sub_row_range(m: &SubMap, i0: u32, j: u32, xy: &mut [[i16; 2]], frac: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        // SAFETY: AVX2 is present (checked just above).
        unsafe { sub_row_range_avx2(m, i0, j, xy, frac) };
        return;
    }
    m.fixed_row_range_portable(i0, j, xy, frac);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sub_row_range_avx2(m: &SubMap, i0: u32, j: u32, xy: &mut [[i16; 2]], frac: &mut [u16]) {
    let step = m.step;
    let (l, tj) = ((j / step) as usize, j % step);
    let nw = m.nodes_w as usize;
    let cells_w = nw - 1;
    let n = xy.len().min(frac.len());
    // The edges of 8 cells at a time (`SubMap::cell_edges` per lane, on the nodes' interleaved
    // (x, y) pairs: 4 cells per vector): left edge and step, in 1/32 px; and which cells stay
    // inside ±SAFE at both ends (then no pixel of theirs can leave the i16 range or reach the
    // rounding's limit, and the per-pixel checks are skipped).
    let inv = 1.0 / step as f32;
    let (ty, one, inv_v) =
        (_mm256_set1_ps(tj as f32 * inv), _mm256_set1_ps(FRAC_ONE as f32), _mm256_set1_ps(inv));
    let (steps, safe_v) = (_mm256_set1_ps(step as f32), _mm256_set1_ps(SAFE));
    let abs = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
    let mut left = [0f32; 16];
    let mut d = [0f32; 16];
    let mut safe = 0u32;
    let mut batch = usize::MAX;
    let iota = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let row_cells = &m.cells[l * cells_w..(l + 1) * cells_w];
    // Steps whose batches of 8 cells fill whole vectors (4: two cells per vector, a multiple of
    // 8: step / 8 vectors per cell), and the pixels of a batch.
    let (batch_step, whole) = (step == 4 || step % 8 == 0, 8 * step as usize);
    let mut i = 0usize;
    // The cell and the offset in it of pixel i0 + i: the first by division, the next ones by
    // counting (each run ends a cell).
    let (mut k, mut ti) = ((i0 / step) as usize, i0 % step);
    while i < n {
        let run = ((step - ti) as usize).min(n - i);
        let c = row_cells[k];
        if c != INTERPOLATED {
            let t = c as usize + (tj * step + ti) as usize;
            let (src_xy, src_f) = (&m.exact_xy[t..t + run], &m.exact_frac[t..t + run]);
            if run == 8 {
                // SAFETY: 8 cells (32 + 16 bytes) on both sides, bounds checked by the slices.
                unsafe {
                    let v = _mm256_loadu_si256(src_xy.as_ptr() as *const __m256i);
                    _mm256_storeu_si256(xy[i..i + 8].as_mut_ptr() as *mut __m256i, v);
                    let f = _mm_loadu_si128(src_f.as_ptr() as *const __m128i);
                    _mm_storeu_si128(frac[i..i + 8].as_mut_ptr() as *mut __m128i, f);
                }
            } else {
                for (o, v) in xy[i..i + run].iter_mut().zip(src_xy) {
                    *o = *v;
                }
                for (o, v) in frac[i..i + run].iter_mut().zip(src_f) {
                    *o = *v;
                }
            }
            i += run;
            (k, ti) = (k + 1, 0);
            continue;
        }
        if k / 8 != batch {
            batch = k / 8;
            let k0 = batch * 8;
            let base = l * nw + k0;
            if base + nw + 9 <= m.nodes.len() {
                let p = m.nodes.as_ptr() as *const f32;
                // SAFETY: nodes base .. base + 9 and base + nw .. base + nw + 9 are in bounds
                // (checked above); each load reads 4 nodes (8 floats).
                let ld = |at: usize| unsafe { _mm256_loadu_ps(p.add(2 * at)) };
                safe = 0;
                for h in 0..2 {
                    let at = base + 4 * h;
                    let (a, b, cc, dd) = (ld(at), ld(at + 1), ld(at + nw), ld(at + nw + 1));
                    let lv = _mm256_mul_ps(_mm256_add_ps(a, _mm256_mul_ps(_mm256_sub_ps(cc, a), ty)), one);
                    let rv = _mm256_mul_ps(_mm256_add_ps(b, _mm256_mul_ps(_mm256_sub_ps(dd, b), ty)), one);
                    let dv = _mm256_mul_ps(_mm256_sub_ps(rv, lv), inv_v);
                    let end = _mm256_add_ps(lv, _mm256_mul_ps(dv, steps));
                    let inside = _mm256_and_ps(
                        _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(lv, abs), safe_v),
                        _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(end, abs), safe_v),
                    );
                    // Both coordinates of a cell (lanes 2q, 2q + 1) inside: bit q (the pairs'
                    // ANDs at the even bits, then the even bits packed together).
                    let bits = _mm256_movemask_ps(inside) as u32;
                    let mut b = bits & (bits >> 1) & 0x55;
                    b = (b | (b >> 1)) & 0x33;
                    b = (b | (b >> 2)) & 0x0F;
                    safe |= b << (4 * h);
                    // SAFETY: 8 floats at 8·h of 16-float arrays.
                    unsafe {
                        _mm256_storeu_ps(left.as_mut_ptr().add(8 * h), lv);
                        _mm256_storeu_ps(d.as_mut_ptr().add(8 * h), dv);
                    }
                }
            } else {
                // The last cells of the map: node by node, with the per-pixel checks.
                safe = 0;
                for q in 0..8.min(cells_w - k0) {
                    let (lq, dq) = m.cell_edges(k0 + q, l, tj);
                    left[2 * q..2 * q + 2].copy_from_slice(&lq);
                    d[2 * q..2 * q + 2].copy_from_slice(&dq);
                }
            }
        }
        let q = k % 8;
        let lane = |a: &[f32; 16], c: usize| _mm256_set1_ps(a[2 * q + c]);
        let is_safe = safe & (1 << q) != 0;
        // A whole batch at once (the common case inside the mirror's image): 8 interpolated cells,
        // all inside ±SAFE, from the first pixel of the first, for the steps above. The same
        // expressions as below (`ti + t` is exactly `t` here), without the per-cell checks.
        if q == 0
            && ti == 0
            && safe == 0xFF
            && batch_step
            && i + whole <= n
            && k + 8 <= cells_w
            && row_cells[k..k + 8].iter().all(|&c| c == INTERPOLATED)
        {
            // SAFETY: i + 8·step ≤ n ≤ xy.len(), frac.len().
            unsafe { batch_cells(&left, &d, step, xy.as_mut_ptr().add(i), frac.as_mut_ptr().add(i)) };
            #[cfg(test)]
            SUB_BATCHES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            i += whole;
            k += 8;
            continue;
        }
        // Step 4: two neighbouring interpolated cells in one vector (lanes 0–3, 4–7).
        if step == 4 && ti == 0 && q < 7 && i + 8 <= n && k + 1 < cells_w && row_cells[k + 1] == INTERPOLATED
        {
            let (x, y) = pair_xy(&left, &d, q);
            let both_safe = is_safe && safe & (2 << q) != 0;
            // SAFETY: i + 8 ≤ n ≤ xy.len(), frac.len().
            unsafe { store_cells_x8(x, y, both_safe, xy.as_mut_ptr().add(i), frac.as_mut_ptr().add(i)) };
            i += 8;
            k += 2;
            continue;
        }
        // Whole vectors of 8 while they fit in the buffers: a vector may write cells past this
        // run, which the next runs overwrite (left to right); the last few go portable.
        let mut t = 0;
        while t < run && i + t + 8 <= n {
            let tv = _mm256_add_ps(_mm256_set1_ps((ti as usize + t) as f32), iota);
            let x = _mm256_add_ps(lane(&left, 0), _mm256_mul_ps(lane(&d, 0), tv));
            let y = _mm256_add_ps(lane(&left, 1), _mm256_mul_ps(lane(&d, 1), tv));
            // SAFETY: i + t + 8 ≤ n ≤ xy.len(), frac.len().
            unsafe {
                store_cells_x8(x, y, is_safe, xy.as_mut_ptr().add(i + t), frac.as_mut_ptr().add(i + t))
            };
            t += 8;
        }
        if t < run {
            let (lq, dq) = ([left[2 * q], left[2 * q + 1]], [d[2 * q], d[2 * q + 1]]);
            crate::map::interpolate_run_body(
                lq,
                dq,
                ti + t as u32,
                &mut xy[i + t..i + run],
                &mut frac[i + t..i + run],
            );
        }
        i += run;
        (k, ti) = (k + 1, 0);
    }
}

/// The `8 · step` cells of 8 interpolated map cells in a row, all inside ±SAFE, whose left edges
/// and steps (lanes `2q`, `2q + 1` of `left`, `d`) are given; `step` is 4 or a multiple of 8.
///
/// # Safety
/// AVX2 must be present; `xy` and `frac` must have room for `8 · step` cells.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn batch_cells(left: &[f32; 16], d: &[f32; 16], step: u32, xy: *mut [i16; 2], frac: *mut u16) {
    if step == 4 {
        for h in 0..4 {
            let (x, y) = pair_xy(left, d, 2 * h);
            // SAFETY: 8 cells at 8·h, inside the caller's 32.
            unsafe { store_cells_x8(x, y, true, xy.add(8 * h), frac.add(8 * h)) };
        }
        return;
    }
    let iota = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
    let s = step as usize;
    if s == 8 {
        // One vector per cell, t = 0..8: `iota` itself. The general loop below with step 8 (or
        // with t counted up from `iota`) measured ~10 % slower for the whole row's cells: its
        // run-time trip count keeps it rolled.
        for q in 0..8 {
            let (lx, ly) = (_mm256_set1_ps(left[2 * q]), _mm256_set1_ps(left[2 * q + 1]));
            let (dx, dy) = (_mm256_set1_ps(d[2 * q]), _mm256_set1_ps(d[2 * q + 1]));
            let (x, y) =
                (_mm256_add_ps(lx, _mm256_mul_ps(dx, iota)), _mm256_add_ps(ly, _mm256_mul_ps(dy, iota)));
            // SAFETY: 8 cells at q·8, inside the caller's 64.
            unsafe { store_cells_x8(x, y, true, xy.add(q * 8), frac.add(q * 8)) };
        }
        return;
    }
    for q in 0..8 {
        let (lx, ly) = (_mm256_set1_ps(left[2 * q]), _mm256_set1_ps(left[2 * q + 1]));
        let (dx, dy) = (_mm256_set1_ps(d[2 * q]), _mm256_set1_ps(d[2 * q + 1]));
        for t in (0..s).step_by(8) {
            let tv = _mm256_add_ps(_mm256_set1_ps(t as f32), iota);
            let (x, y) = (_mm256_add_ps(lx, _mm256_mul_ps(dx, tv)), _mm256_add_ps(ly, _mm256_mul_ps(dy, tv)));
            // SAFETY: 8 cells at q·step + t, inside the caller's 8·step.
            unsafe { store_cells_x8(x, y, true, xy.add(q * s + t), frac.add(q * s + t)) };
        }
    }
}

/// Step 4: the coordinates (1/32 px) of the 4 pixels of cell `q` (lanes 0–3) and of cell `q + 1`
/// (lanes 4–7) of a batch whose edges are `left`, `d`: `left + d·t`, t = 0..4.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn pair_xy(left: &[f32; 16], d: &[f32; 16], q: usize) -> (__m256, __m256) {
    let pair_t = _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0, 3.0);
    let two =
        |a: &[f32; 16], c: usize| _mm256_setr_m128(_mm_set1_ps(a[2 * q + c]), _mm_set1_ps(a[2 * q + 2 + c]));
    let x = _mm256_add_ps(two(left, 0), _mm256_mul_ps(two(d, 0), pair_t));
    let y = _mm256_add_ps(two(left, 1), _mm256_mul_ps(two(d, 1), pair_t));
    (x, y)
}

/// A cell whose edges both lie within ±SAFE (1/32 px) keeps every pixel's coordinate inside
/// ±32000 px (well inside the i16 range and the rounding's limit, with room for the few ulps of
/// `left + d·t`'s rounding).
#[cfg(target_arch = "x86_64")]
const SAFE: f32 = 32_000.0 * FRAC_ONE as f32;

/// The fixed-point cells of 8 pixels at coordinates `x`, `y` (1/32 px, already `left + d·t` as
/// `interpolate_run_body` computes them): rounded half to even (`cvtps_epi32`), split
/// into integer part and fraction; with `safe` unset, invalid where the rounding's limit or the
/// i16 range is passed (as `round_even_f32` and `cell_from_scaled`).
///
/// # Safety
/// AVX2 must be present; `xy` and `frac` must have room for 8 cells.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn store_cells_x8(x: __m256, y: __m256, safe: bool, xy: *mut [i16; 2], frac: *mut u16) {
    // cvtps_epi32 rounds half to even (the default rounding mode): what the magic-number add of
    // `round_even_f32` gives wherever that is used (|v| < ROUND_LIMIT); beyond, both are replaced.
    let (mut xs, mut ys) = (_mm256_cvtps_epi32(x), _mm256_cvtps_epi32(y));
    if !safe {
        // |v| ≥ the limit (or NaN) → i32::MIN, as round_even_f32.
        let (limit, abs) = (_mm256_set1_ps(ROUND_LIMIT), _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX)));
        let big = |v: __m256| _mm256_castps_si256(_mm256_cmp_ps::<_CMP_NLT_UQ>(_mm256_and_ps(v, abs), limit));
        xs = _mm256_blendv_epi8(xs, _mm256_set1_epi32(i32::MIN), big(x));
        ys = _mm256_blendv_epi8(ys, _mm256_set1_epi32(i32::MIN), big(y));
    }
    let (x0, y0) = (_mm256_srai_epi32(xs, FRAC_BITS as i32), _mm256_srai_epi32(ys, FRAC_BITS as i32));
    let mask = _mm256_set1_epi32(FRAC_ONE - 1);
    let mut f = _mm256_or_si256(
        _mm256_slli_epi32(_mm256_and_si256(ys, mask), FRAC_BITS as i32),
        _mm256_and_si256(xs, mask),
    );
    // x0 in the low 16 bits, y0 in the high: [i16; 2] in memory (ys << 11 holds y0's low 16 bits
    // in its high half).
    let mut cells = _mm256_blend_epi16::<0b1010_1010>(x0, _mm256_slli_epi32(ys, 16 - FRAC_BITS as i32));
    if !safe {
        // i16::try_from fails outside [−32768, 32767]: the cell is ([0, 0], INVALID).
        let (lo, hi) = (_mm256_set1_epi32(i32::from(i16::MIN)), _mm256_set1_epi32(i32::from(i16::MAX)));
        let out_of = |v: __m256i| _mm256_or_si256(_mm256_cmpgt_epi32(lo, v), _mm256_cmpgt_epi32(v, hi));
        let bad = _mm256_or_si256(out_of(x0), out_of(y0));
        cells = _mm256_andnot_si256(bad, cells);
        f = _mm256_blendv_epi8(f, _mm256_set1_epi32(i32::from(INVALID)), bad);
    }
    // 8 × u32 → 8 × u16 (all ≤ 0x8000): pack within lanes, then gather the two low quads.
    let f16 = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packus_epi32(f, f));
    // SAFETY: the caller gives room for 8 cells (32 bytes of xy, 16 of frac).
    unsafe {
        _mm256_storeu_si256(xy as *mut __m256i, cells);
        _mm_storeu_si128(frac as *mut __m128i, _mm256_castsi256_si128(f16));
    }
}

/// `store_cells_x8` (with its checks) over a run of any length (tests: the same cells as the portable body).
#[cfg(test)]
pub(crate) fn interpolate_run_x8(
    left: [f32; 2],
    d: [f32; 2],
    ti: u32,
    xy: &mut [[i16; 2]],
    frac: &mut [u16],
) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        let n = xy.len();
        let (mut bx, mut bf) = (vec![[0i16; 2]; n + 8], vec![0u16; n + 8]);
        let mut t = 0;
        while t < n {
            // SAFETY: AVX2 checked; the buffers have 8 spare cells past n.
            unsafe {
                let tv = _mm256_add_ps(
                    _mm256_set1_ps((ti as usize + t) as f32),
                    _mm256_setr_ps(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0),
                );
                let x = _mm256_add_ps(_mm256_set1_ps(left[0]), _mm256_mul_ps(_mm256_set1_ps(d[0]), tv));
                let y = _mm256_add_ps(_mm256_set1_ps(left[1]), _mm256_mul_ps(_mm256_set1_ps(d[1]), tv));
                store_cells_x8(x, y, false, bx.as_mut_ptr().add(t), bf.as_mut_ptr().add(t));
            }
            t += 8;
        }
        xy.copy_from_slice(&bx[..n]);
        frac.copy_from_slice(&bf[..n]);
        return;
    }
    crate::map::interpolate_run_body(left, d, ti, xy, frac);
}

/// Bilinear RGB8 row from fixed-point cells: AVX2 when available, else the portable path.
pub fn bilinear_rgb_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    bilinear_row::<false>(src, xy, frac, fill, out);
}

/// Fused bilinear YUYV → RGB8 row from fixed-point cells: AVX2 when available, else the
/// portable path. The same bytes as `fast::bilinear_yuyv_row` (and the oracle).
pub fn bilinear_yuyv_row(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    bilinear_row::<true>(src, xy, frac, fill, out);
}

/// The AVX2 kernel for the source layout `YUYV` (or RGB8) when this CPU has AVX2, else the
/// portable row.
fn bilinear_row<const YUYV: bool>(src: &Taps<3>, xy: &[[i16; 2]], frac: &[u16], fill: &[u8], out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if avx2_available() {
        // SAFETY: AVX2 is present (checked just above).
        unsafe { bilinear_row_avx2::<YUYV>(src, xy, frac, fill, out) };
        return;
    }
    if YUYV {
        portable_yuyv_row(src, xy, frac, fill, out);
    } else {
        portable_row(src, xy, frac, fill, out);
    }
}

/// The two AVX2 kernels' shared body, `YUYV` choosing the source layout (monomorphized: no
/// per-group branch survives).
///
/// Per group of 8 output pixels: one 8-byte read per row of taps, a byte shuffle to (left,
/// right) pairs, a horizontal pass with 5-bit weights (maddubs: u8 × i8 → i16, ≤ 255·32), a
/// vertical pass (madd: i16 × i16 → i32, ≤ 255·1024) — the oracle's Σ w_ij·p_ij with
/// w_ij = (32−fx | fx)(32−fy | fy), the same integers exactly. Then:
/// - RGB8: the qword holds the left and right tap (R G B R G B x x); + 512 >> 10, packed.
/// - YUYV: the qword starts at the left tap's pixel pair (Y0 U0 Y1 V0 Y2 U1 Y3 V1 holds both
///   taps' luma and chroma), the shuffle picks Y, U and V by the left tap's parity, and the Q10
///   sums are converted to RGB by `rgb_from_yuv_q10_x8` (`image::rgb_from_yuv_q10`'s f32
///   operations, the same bytes).
///
/// Groups with an invalid lane fill it; a group with a tap near the border, or whose reads would
/// end past the data, goes to the portable row (the oracle's bytes). The bounds are checked on
/// the stored cells as they are (one unsigned 16-bit compare against `TapBox`'s safe box; the
/// exact bound with the group's largest offset only near the data's end) and the read offsets
/// come from one madd of the cells: against the previous per-lane 32-bit compares, two
/// multiplies and a horizontal max per group (`mirrorview bench remap`, 720p panorama, one
/// thread, min of 100, alternated rounds): RGB8 1.73–1.75 → 1.37–1.38 ms, YUYV 2.30–2.32 →
/// 1.81–1.82 ms. A row stride over 32767 bytes (the madd's i16) takes the portable row.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bilinear_row_avx2<const YUYV: bool>(
    src: &Taps<3>,
    xy: &[[i16; 2]],
    frac: &[u16],
    fill: &[u8],
    out: &mut [u8],
) {
    let portable = if YUYV { portable_yuyv_row } else { portable_row };
    let n = xy.len().min(frac.len()).min(out.len() / 3);
    let (w, h, stride) = (src.w, src.h, src.stride);
    let data = src.data;
    let Some(b) = TapBox::of::<YUYV>(w, h, stride, data.len()) else {
        // No cell can take the vector path (a source too small, or a stride past i16).
        portable(src, &xy[..n], &frac[..n], fill, &mut out[..3 * n]);
        return;
    };
    // The byte offset of the left tap's read as one madd of the cells (x, y): 3·x + stride·y
    // (RGB8), 2·(x & !1) + stride·y (YUYV: its pixel pair).
    let (col_mask, mul) = if YUYV {
        (_mm256_set1_epi32(0xffff_fffe_u32 as i32), _mm256_set1_epi32((stride as i32) << 16 | 2))
    } else {
        (_mm256_set1_epi32(-1), _mm256_set1_epi32((stride as i32) << 16 | 3))
    };
    let (taps_lim, safe_lim) = (b.taps_lim(), b.safe_lim());
    // Every 8-byte read (at off and off + stride) must end inside `data`.
    let limit = data.len() as i64 - 8 - stride as i64;
    let zero = _mm256_setzero_si256();
    let one = _mm256_set1_epi32(1);
    let frac_mask = _mm256_set1_epi32(FRAC_ONE - 1);
    let frac_one = _mm256_set1_epi32(FRAC_ONE);
    let invalid = _mm256_set1_epi32(i32::from(INVALID));
    // The weights' product is in units of FRAC_ONE²: round and drop 2·FRAC_BITS bits.
    let round = _mm256_set1_epi32(1 << (2 * FRAC_BITS - 1));
    let low16 = _mm256_set1_epi64x(0xffff);
    // RGB8: qword R0 G0 B0 R1 G1 B1 · · → byte pairs (R0 R1)(G0 G1)(B0 B1)(0 0), per 8-byte half.
    let pairs = _mm256_setr_epi8(
        0, 3, 1, 4, 2, 5, -1, -1, 8, 11, 9, 12, 10, 13, -1, -1, //
        0, 3, 1, 4, 2, 5, -1, -1, 8, 11, 9, 12, 10, 13, -1, -1,
    );
    // RGB8: after the final pack each 128-bit lane holds 4 pixels as R G B 0: keep 12 RGB bytes.
    let compact = _mm256_setr_epi8(
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, //
        0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
    );
    // YUYV: even left tap: Y (b0, b2), U (b1, b1), V (b3, b3); odd: Y (b2, b4), U (b1, b5),
    // V (b3, b7).
    let even = _mm256_setr_epi8(
        0, 2, 1, 1, 3, 3, -1, -1, 8, 10, 9, 9, 11, 11, -1, -1, //
        0, 2, 1, 1, 3, 3, -1, -1, 8, 10, 9, 9, 11, 11, -1, -1,
    );
    let odd = _mm256_setr_epi8(
        2, 4, 1, 5, 3, 7, -1, -1, 10, 12, 9, 13, 11, 15, -1, -1, //
        2, 4, 1, 5, 3, 7, -1, -1, 10, 12, 9, 13, 11, 15, -1, -1,
    );
    // YUYV: R0..R3 G0..G3 B0..B3 (bytes, per lane) → R0 G0 B0 R1 G1 B1 ...
    let interleave = _mm256_setr_epi8(
        0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11, -1, -1, -1, -1, //
        0, 4, 8, 1, 5, 9, 2, 6, 10, 3, 7, 11, -1, -1, -1, -1,
    );
    // Read groups: A = pixels 0 1 4 5, B = 2 3 6 7, so that after packing, 128-bit lane 0 holds
    // pixels 0–3 and lane 1 pixels 4–7.
    let spread_a = _mm256_setr_epi32(0, 0, 1, 1, 4, 4, 5, 5);
    let spread_b = _mm256_setr_epi32(2, 2, 3, 3, 6, 6, 7, 7);
    // Vertical weights for madd after unpacklo/hi: lo = pixels (0 | 4) of a group, hi = (1 | 5).
    let wy_a_lo = _mm256_setr_epi32(0, 0, 0, 0, 4, 4, 4, 4);
    let wy_a_hi = _mm256_setr_epi32(1, 1, 1, 1, 5, 5, 5, 5);
    let wy_b_lo = _mm256_setr_epi32(2, 2, 2, 2, 6, 6, 6, 6);
    let wy_b_hi = _mm256_setr_epi32(3, 3, 3, 3, 7, 7, 7, 7);
    let mut i = 0;
    let mut simd_groups = 0u64;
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
        // Every cell, invalid ones included (they sample where they point and are filled after),
        // inside the box whose reads all end inside the data; else, near the data's end, the
        // exact bound: the taps inside the source and the group's largest read inside the data.
        let off = _mm256_madd_epi16(_mm256_and_si256(cells, col_mask), mul);
        let fits = (b.safe && all_inside(cells, safe_lim))
            || (all_inside(cells, taps_lim) && i64::from(hmax(off)) <= limit);
        if !fits {
            portable(src, &xy[i..i + 8], &frac[i..i + 8], fill, &mut out[3 * i..3 * i + 24]);
            i += 8;
            continue;
        }
        // The 16 reads as plain 8-byte loads at offsets read back from the stack: on this
        // generation of CPUs cheaper than four 4-element gathers (which the loads replace
        // element for element: same bytes, same lanes).
        let o = offsets(off);
        // SAFETY: every lane's offset is ≥ 0 and off + stride + 8 ≤ data.len() (checked above), so
        // the 8-byte reads at off and off + stride are in bounds.
        let (ta, tb, ba, bb) = unsafe {
            let top = data.as_ptr();
            let below = top.add(stride);
            (
                load_qwords(top, [o[0], o[1], o[4], o[5]]),
                load_qwords(top, [o[2], o[3], o[6], o[7]]),
                load_qwords(below, [o[0], o[1], o[4], o[5]]),
                load_qwords(below, [o[2], o[3], o[6], o[7]]),
            )
        };
        let (ctrl_a, ctrl_b) = if YUYV {
            // Per-qword shuffle by the left tap's parity (all bytes of an odd pixel's qword set).
            let parity = _mm256_cmpeq_epi32(_mm256_and_si256(cells, one), one);
            (
                _mm256_blendv_epi8(even, odd, _mm256_permutevar8x32_epi32(parity, spread_a)),
                _mm256_blendv_epi8(even, odd, _mm256_permutevar8x32_epi32(parity, spread_b)),
            )
        } else {
            (pairs, pairs)
        };
        let fx = _mm256_and_si256(f, frac_mask);
        let fy = _mm256_and_si256(_mm256_srli_epi32(f, FRAC_BITS as i32), frac_mask);
        // Horizontal byte weights (32−fx, fx) as one i16 per pixel, then ×3 channels + 0 per qword.
        let wx = _mm256_or_si256(_mm256_sub_epi32(frac_one, fx), _mm256_slli_epi32(fx, 8));
        let wx3 = |spread: __m256i| {
            let v = _mm256_and_si256(_mm256_permutevar8x32_epi32(wx, spread), low16);
            _mm256_or_si256(_mm256_or_si256(v, _mm256_slli_epi64(v, 16)), _mm256_slli_epi64(v, 32))
        };
        let (wxa, wxb) = (wx3(spread_a), wx3(spread_b));
        let ha_t = _mm256_maddubs_epi16(_mm256_shuffle_epi8(ta, ctrl_a), wxa);
        let ha_b = _mm256_maddubs_epi16(_mm256_shuffle_epi8(ba, ctrl_a), wxa);
        let hb_t = _mm256_maddubs_epi16(_mm256_shuffle_epi8(tb, ctrl_b), wxb);
        let hb_b = _mm256_maddubs_epi16(_mm256_shuffle_epi8(bb, ctrl_b), wxb);
        // Vertical i16 weights (32−fy, fy) as one i32 per pixel.
        let wy = _mm256_or_si256(_mm256_sub_epi32(frac_one, fy), _mm256_slli_epi32(fy, 16));
        // The weighted sums [c0, c1, c2, 0] of pixels (lo, hi) per 128-bit lane.
        let vert = |t: __m256i, b: __m256i, wlo: __m256i, whi: __m256i| {
            (
                _mm256_madd_epi16(_mm256_unpacklo_epi16(t, b), _mm256_permutevar8x32_epi32(wy, wlo)),
                _mm256_madd_epi16(_mm256_unpackhi_epi16(t, b), _mm256_permutevar8x32_epi32(wy, whi)),
            )
        };
        // Per 128-bit lane: group A → pixels (0, 1) and (4, 5); group B → (2, 3) and (6, 7).
        let (p0, p1) = vert(ha_t, ha_b, wy_a_lo, wy_a_hi);
        let (p2, p3) = vert(hb_t, hb_b, wy_b_lo, wy_b_hi);
        let bytes = if YUYV {
            // Transpose each lane's four [Y U V 0] into Y, U, V vectors (pixels 0–3 | 4–7).
            let (a, b) = (_mm256_unpacklo_epi32(p0, p1), _mm256_unpackhi_epi32(p0, p1));
            let (c, d) = (_mm256_unpacklo_epi32(p2, p3), _mm256_unpackhi_epi32(p2, p3));
            let (yv, uv, vv) =
                (_mm256_unpacklo_epi64(a, c), _mm256_unpackhi_epi64(a, c), _mm256_unpacklo_epi64(b, d));
            let (r, g, bl) = rgb_from_yuv_q10_x8(yv, uv, vv);
            let rg = _mm256_packus_epi32(r, g);
            let b0 = _mm256_packus_epi32(bl, zero);
            _mm256_shuffle_epi8(_mm256_packus_epi16(rg, b0), interleave)
        } else {
            let q = |v: __m256i| _mm256_srli_epi32(_mm256_add_epi32(v, round), 2 * FRAC_BITS as i32);
            let va = _mm256_packus_epi32(q(p0), q(p1));
            let vb = _mm256_packus_epi32(q(p2), q(p3));
            // packus16 puts va's pixels (0, 1 | 4, 5) then vb's (2, 3 | 6, 7) in each lane: lane 0
            // is pixels 0–3, lane 1 pixels 4–7.
            _mm256_shuffle_epi8(_mm256_packus_epi16(va, vb), compact)
        };
        // SAFETY: i + 8 ≤ n ≤ out.len() / 3.
        unsafe { store_rgb_x8(out, 3 * i, bytes) };
        fill_lanes(&mut out[3 * i..3 * i + 24], inv_bits, fill);
        i += 8;
        simd_groups += 1;
    }
    if i < n {
        portable(src, &xy[i..n], &frac[i..n], fill, &mut out[3 * i..3 * n]);
    }
    count_groups(simd_groups);
}

/// Where `bilinear_row_avx2` may take a group's left-top taps `(x, y)` as stored cells: inside
/// the source's taps box `[0, w − 2] × [0, h − 2]`, and for the group's 8-byte reads (at the tap's
/// byte offset and the same in the row below) to end inside the data, either inside the safe box
/// `[0, w − 2] × [0, safe_y]`, whose every read does (one compare; an unpadded last row leaves
/// its row pair out), or with the group's largest offset checked.
#[cfg(target_arch = "x86_64")]
struct TapBox {
    x: u16,
    y: u16,
    safe_y: u16,
    /// The safe box is not empty.
    safe: bool,
}

#[cfg(target_arch = "x86_64")]
impl TapBox {
    /// `None` when no tap fits (a source under 2 × 2) or when `stride` or a coordinate would not
    /// fit the kernel's i16 arithmetic (a stride over 32767 bytes, a source over 32769 pixels).
    fn of<const YUYV: bool>(w: i32, h: i32, stride: usize, len: usize) -> Option<TapBox> {
        let x = u16::try_from(i64::from(w) - 2).ok().filter(|&x| x <= i16::MAX as u16)?;
        let y = u16::try_from(i64::from(h) - 2).ok().filter(|&y| y <= i16::MAX as u16)?;
        let stride = i64::try_from(stride).ok().filter(|&s| s > 0 && s <= i64::from(i16::MAX))?;
        let x64 = i64::from(x);
        let col = if YUYV { 2 * (x64 & !1) } else { 3 * x64 };
        // The largest y·stride whose read at column x ends inside the data.
        let room = i64::try_from(len).ok()? - 8 - stride - col;
        let safe_y = if room < 0 { 0 } else { (room / stride).min(i64::from(y)) as u16 };
        Some(TapBox { x, y, safe_y, safe: room >= 0 })
    }

    /// `[0, x] × [0, y]` as the (x, y) i16 pair of every 32-bit lane, for `all_inside`.
    #[target_feature(enable = "avx2")]
    fn taps_lim(&self) -> __m256i {
        _mm256_set1_epi32(i32::from(self.y) << 16 | i32::from(self.x))
    }

    /// `[0, x] × [0, safe_y]`, the same way.
    #[target_feature(enable = "avx2")]
    fn safe_lim(&self) -> __m256i {
        _mm256_set1_epi32(i32::from(self.safe_y) << 16 | i32::from(self.x))
    }
}

/// Every i16 coordinate of `cells` in `[0, lim]` (the lanes of `lim` at most `i16::MAX`): one
/// unsigned compare, a negative coordinate being a large unsigned one.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn all_inside(cells: __m256i, lim: __m256i) -> bool {
    _mm256_movemask_epi8(_mm256_cmpeq_epi16(_mm256_min_epu16(cells, lim), cells)) == -1
}

/// The 8-byte reads at `p + o[k]` as the four qwords of a vector (k = 0, 1 in the low 128-bit
/// lane, 2, 3 in the high one): what `_mm256_i32gather_epi64` gives for these offsets.
///
/// # Safety
/// AVX2 must be present and every read in bounds.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn load_qwords(p: *const u8, o: [usize; 4]) -> __m256i {
    // SAFETY: the caller guarantees the four 8-byte reads are in bounds.
    unsafe {
        let half = |a: usize, b: usize| {
            let lo = _mm_castsi128_pd(_mm_loadl_epi64(p.add(a) as *const __m128i));
            _mm_castpd_si128(_mm_loadh_pd(lo, p.add(b) as *const f64))
        };
        _mm256_inserti128_si256::<1>(_mm256_castsi128_si256(half(o[0], o[1])), half(o[2], o[3]))
    }
}

/// Stores 8 RGB pixels held as 12 bytes at the start of each 128-bit lane of `bytes` (pixels 0–3,
/// then 4–7) at `out[at..at + 24]`.
///
/// # Safety
/// AVX2 must be present and `at + 24 ≤ out.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn store_rgb_x8(out: &mut [u8], at: usize, bytes: __m256i) {
    let (l0, l1) = (_mm256_castsi256_si128(bytes), _mm256_extracti128_si256(bytes, 1));
    if at + 28 <= out.len() {
        // SAFETY: at + 28 ≤ out.len(): the 16-byte stores at `at` and `at + 12` are in bounds. The
        // first store's last 4 bytes are overwritten by the second, whose last 4 are overwritten
        // by the next group (or lie past this row's end, still inside `out`).
        unsafe {
            let p = out.as_mut_ptr().add(at);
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
        out[at..at + 12].copy_from_slice(&tmp[..12]);
        out[at + 12..at + 24].copy_from_slice(&tmp[16..28]);
    }
}

/// The lanes of `v` (byte offsets, all ≥ 0) as `usize`, for plain loads at each.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn offsets(v: __m256i) -> [usize; 8] {
    let mut o = [0i32; 8];
    // SAFETY: `o` has 8 lanes.
    unsafe { _mm256_storeu_si256(o.as_mut_ptr() as *mut __m256i, v) };
    o.map(|v| v as usize)
}

/// The largest lane of `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(crate) fn hmax(v: __m256i) -> i32 {
    let m = _mm256_max_epi32(v, _mm256_permute2x128_si256(v, v, 1));
    let m = _mm256_max_epi32(m, _mm256_shuffle_epi32(m, 0b01_00_11_10));
    let m = _mm256_max_epi32(m, _mm256_shuffle_epi32(m, 0b10_11_00_01));
    _mm256_cvtsi256_si32(m)
}

/// Writes the fill colour over the pixels of an 8-pixel RGB group whose bit is set in `lanes`.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn fill_lanes(group: &mut [u8], lanes: i32, fill: &[u8]) {
    if lanes != 0 {
        for (k, px) in group.chunks_exact_mut(3).enumerate() {
            if lanes & (1 << k) != 0 {
                px.copy_from_slice(&fill[..3]);
            }
        }
    }
}

/// Counts `groups` 8-pixel groups computed by an AVX2 kernel (see [`avx2_groups_run`]).
#[cfg(target_arch = "x86_64")]
pub(crate) fn count_groups(groups: u64) {
    AVX2_GROUPS.fetch_add(groups, std::sync::atomic::Ordering::Relaxed);
}

/// `rgb_from_yuv_q10` for 8 pixels in 32-bit lanes: the same f32 operations in the same order,
/// rounded half to even by `cvtps_epi32` (the default rounding mode), so the same values —
/// except that they are not clamped: the caller's unsigned saturating packs (i32 → u16 → u8)
/// clamp them to [0, 255], as `rgb_from_yuv_q10` does (every value lies in [−300, 600]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rgb_from_yuv_q10_x8(y: __m256i, u: __m256i, v: __m256i) -> (__m256i, __m256i, __m256i) {
    use crate::image::{Q10_KUB, Q10_KUG, Q10_KVG, Q10_KVR, Q10_KY};
    let c = _mm256_set1_ps;
    let (mul, add) = (_mm256_mul_ps, _mm256_add_ps);
    let yy = _mm256_max_epi32(_mm256_sub_epi32(y, _mm256_set1_epi32(16 << 10)), _mm256_setzero_si256());
    let yf = _mm256_cvtepi32_ps(yy);
    let uf = _mm256_cvtepi32_ps(_mm256_sub_epi32(u, _mm256_set1_epi32(128 << 10)));
    let vf = _mm256_cvtepi32_ps(_mm256_sub_epi32(v, _mm256_set1_epi32(128 << 10)));
    let ry = mul(yf, c(Q10_KY));
    let r = add(ry, mul(vf, c(Q10_KVR)));
    let g = add(add(ry, mul(vf, c(Q10_KVG))), mul(uf, c(Q10_KUG)));
    let b = add(ry, mul(uf, c(Q10_KUB)));
    (_mm256_cvtps_epi32(r), _mm256_cvtps_epi32(g), _mm256_cvtps_epi32(b))
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::image::{rgb_from_yuv_q10, rgb_from_yuv_scaled};

    /// `TapBox` against a brute force over every tap of small sources: a tap is in the taps box
    /// iff its 2 × 2 neighbourhood is inside the source; every tap of the safe box reads (8
    /// bytes at its offset and one row below) inside the data, and the safe box reaches the
    /// last such row — for tight and padded strides, data ending at the last pixel or a few
    /// bytes later, and sizes down to the degenerate ones (no box).
    #[test]
    fn tap_box_holds_exactly_the_reads_inside_the_data() {
        for yuyv in [false, true] {
            let bpp = if yuyv { 2 } else { 3 };
            for (w, h) in [(0, 0), (1, 5), (5, 1), (2, 2), (3, 2), (2, 3), (4, 4), (16, 9), (40, 3)] {
                for pad_row in [0usize, 1, 7] {
                    let stride = bpp * w + pad_row;
                    for extra in [0usize, 1, 2, 5, 8] {
                        let len = if h == 0 { 0 } else { stride * (h - 1) + bpp * w + extra };
                        let b = if yuyv {
                            TapBox::of::<true>(w as i32, h as i32, stride, len)
                        } else {
                            TapBox::of::<false>(w as i32, h as i32, stride, len)
                        };
                        let off = |x: usize, y: usize| y * stride + if yuyv { 2 * (x & !1) } else { 3 * x };
                        let fits = |x: usize, y: usize| off(x, y) + stride + 8 <= len;
                        let case = format!("yuyv {yuyv} {w}x{h} stride {stride} len {len}");
                        if w < 2 || h < 2 || stride == 0 {
                            assert!(b.is_none(), "{case}: a box");
                            continue;
                        }
                        let b = b.unwrap_or_else(|| panic!("{case}: no box"));
                        assert_eq!((usize::from(b.x), usize::from(b.y)), (w - 2, h - 2), "{case}");
                        // The last row every tap of which reads inside the data.
                        let last = (0..=h - 2).rev().find(|&y| (0..=w - 2).all(|x| fits(x, y)));
                        assert_eq!(b.safe, last.is_some(), "{case}: safe");
                        if let Some(last) = last {
                            assert_eq!(usize::from(b.safe_y), last, "{case}: safe_y");
                            // Rows are monotone: every row above reads inside too.
                            assert!((0..=last).all(|y| (0..=w - 2).all(|x| fits(x, y))), "{case}");
                        }
                    }
                }
            }
        }
        // A stride or a size past the i16 arithmetic: no box (the portable row takes it).
        assert!(TapBox::of::<false>(100, 100, 32768, 32768 * 100).is_none());
        assert!(TapBox::of::<false>(32770, 2, 98310, 98310 * 2).is_none());
        assert!(TapBox::of::<false>(100, 32770, 300, 300 * 32770).is_none());
        assert!(TapBox::of::<false>(100, 100, 32767, 32767 * 100).is_some());
    }

    /// The Q10 range's test grid: steps coprime to 1024 (every low-bit pattern occurs) plus both
    /// ends of each axis and the offsets' neighbours.
    fn axis() -> Vec<i32> {
        let top = 255 * 1024;
        let mut axis: Vec<i32> = (0..=top).step_by(1021).collect();
        axis.extend([1, 511, 512, 513, 16 * 1024 - 1, 16 * 1024, 128 * 1024, top - 1, top]);
        axis
    }

    /// The AVX2 conversion (after the packs' clamp) equals the scalar one over the grid.
    #[test]
    fn q10_conversion_x8_equals_the_scalar_one() {
        if !avx2_available() {
            return;
        }
        let axis = axis();
        let mut checked = 0u64;
        for &y in &axis {
            for &u in &axis {
                for v in axis.chunks(8) {
                    let mut vs = [0i32; 8];
                    vs[..v.len()].copy_from_slice(v);
                    // SAFETY: AVX2 checked above; 8-lane loads/stores of local arrays.
                    let (r, g, b) = unsafe {
                        let (r, g, b) = rgb_from_yuv_q10_x8(
                            _mm256_set1_epi32(y),
                            _mm256_set1_epi32(u),
                            _mm256_loadu_si256(vs.as_ptr() as *const __m256i),
                        );
                        let mut o = [[0i32; 8]; 3];
                        _mm256_storeu_si256(o[0].as_mut_ptr() as *mut __m256i, r);
                        _mm256_storeu_si256(o[1].as_mut_ptr() as *mut __m256i, g);
                        _mm256_storeu_si256(o[2].as_mut_ptr() as *mut __m256i, b);
                        (o[0], o[1], o[2])
                    };
                    for k in 0..v.len() {
                        let lanes = [r[k], g[k], b[k]];
                        assert!(lanes.iter().all(|c| (-300..=600).contains(c)), "{lanes:?}");
                        let want = rgb_from_yuv_q10(y, u, vs[k]);
                        assert_eq!(lanes.map(|c| c.clamp(0, 255) as u8), want, "y {y} u {u} v {}", vs[k]);
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 200_000, "{checked}");
    }

    /// Against the exact value (64-bit integers, independent of f32): equal except at near-ties,
    /// where the two differ by 1 and the exact value lies within 2·10^-4 of a half (the f32
    /// sum's error is below 10^-4 LSB: ≤ 4 roundings of at most half an ulp of 600, 3·10^-5).
    #[test]
    fn q10_conversion_is_exact_but_at_near_ties() {
        // Per channel, the coefficients of (Y, U, V).
        let [cy, cvr, cvg, cug, cub] = crate::image::YUV_RGB_Q20.map(i64::from);
        let c = [[cy, 0, cvr], [cy, cug, cvg], [cy, cub, 0]];
        let axis = axis();
        let (mut checked, mut ties) = (0u64, 0u64);
        for &y in &axis {
            for &u in &axis {
                // Every third v: 6·10^6 triples (the f32 error does not depend on v's low bits
                // more than on y's or u's, which are all taken).
                for &v in axis.iter().step_by(3) {
                    let got = rgb_from_yuv_q10(y, u, v);
                    let want = rgb_from_yuv_scaled(y, u, v, 10);
                    let x = [
                        i64::from((y - (16 << 10)).max(0)),
                        i64::from(u - (128 << 10)),
                        i64::from(v - (128 << 10)),
                    ];
                    for ch in 0..3 {
                        checked += 1;
                        if got[ch] == want[ch] {
                            continue;
                        }
                        let s: i64 = (0..3).map(|k| c[ch][k] * x[k]).sum();
                        // Distance of s / 2^30 from the nearest half-integer, in LSB.
                        let frac = s.rem_euclid(1 << 30) as f64 / (1u64 << 30) as f64;
                        let off = (frac - 0.5).abs();
                        assert!(
                            (i32::from(got[ch]) - i32::from(want[ch])).abs() == 1 && off < 2e-4,
                            "y {y} u {u} v {v} channel {ch}: {} vs exact {} ({off:.2e} from a half)",
                            got[ch],
                            want[ch]
                        );
                        ties += 1;
                    }
                }
            }
        }
        assert!(checked > 4_000_000, "{checked}");
        assert!(ties * 10_000 < checked, "{ties} near-ties in {checked}");
    }
}
