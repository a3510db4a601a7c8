//! Remap tables: for every output pixel the source pixel coordinate, from the exact forward model
//! in `f64`, stored compactly.
//!
//! Conventions: source pixel centres at integer coordinates (OpenCV); an invalid pixel (the mirror
//! does not see that direction, or it falls outside the lens circle or off the sensor) is `-1` in
//! both coordinates of a [`FloatMap`], as in OpenCV's `remap` (a sample at −1 takes the fill
//! colour entirely) and is flagged in a [`FixedMap`]. No NaN or infinity ever reaches a map.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use mirrorview_optics::{Rig, Section, Solved, Warm};
use rayon::prelude::*;

use crate::frame::Mount;
use crate::view::{Prepared, View};

/// Fractional bits of fixed-point coordinates (OpenCV's `INTER_BITS`).
pub const FRAC_BITS: u32 = 5;
/// Fractional steps per pixel, `2^FRAC_BITS`.
pub const FRAC_ONE: i32 = 1 << FRAC_BITS;
/// Flag in [`FixedMap::frac`] marking an invalid pixel.
pub const INVALID: u16 = 0x8000;
/// Rows per parallel task when building maps.
const ROWS_PER_TASK: usize = 8;

/// The exact source (camera) pixel of output pixel `(i, j)`: the forward model of what it looks at, or
/// `None` where the mirror does not see it (or, for a real unit, where the forward solve did not
/// converge).
#[inline]
pub fn exact_source_pixel(rig: &Rig, view: &Prepared, i: u32, j: u32) -> Option<[f64; 2]> {
    exact_hit(rig, view, i, j, &mut Warm::default()).pixel()
}

/// Exact source coordinate and the mirror section that reflects it; `warm` carries a real unit's
/// solver state along a row (nothing for the nominal rig's closed forms).
#[inline(always)]
fn exact_hit(rig: &Rig, view: &Prepared, i: u32, j: u32, warm: &mut Warm) -> Solved {
    rig.solve_target(view.target(i, j), warm)
}

/// Output size and the source size a map was built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapGeometry {
    /// Output width.
    pub width: u32,
    /// Output height.
    pub height: u32,
    /// Source (camera) width the coordinates refer to.
    pub src_width: u32,
    /// Source height.
    pub src_height: u32,
}

/// `f32` source coordinates per output pixel, OpenCV's `map_x`/`map_y` layout (row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct FloatMap {
    /// Sizes.
    pub geometry: MapGeometry,
    /// Source column per output pixel; −1 where invalid.
    pub map_x: Vec<f32>,
    /// Source row per output pixel; −1 where invalid.
    pub map_y: Vec<f32>,
}

/// Fixed-point source coordinates: integer part and 5 fractional bits, as OpenCV's
/// `convertMaps(..., CV_16SC2)`: `xy` holds `(x >> 5, y >> 5)` and `frac` holds
/// `(y & 31) << 5 | (x & 31)` of `round(32·x)`, `round(32·y)`; [`INVALID`] flags invalid pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct FixedMap {
    /// Sizes.
    pub geometry: MapGeometry,
    /// Integer parts (top-left tap) per output pixel.
    pub xy: Vec<[i16; 2]>,
    /// Fractional index `fy·32 + fx`, or [`INVALID`].
    pub frac: Vec<u16>,
}

/// A subsampled map: exact coordinates at nodes every `step` output pixels, bilinearly
/// interpolated on the fly inside each `step × step` cell whose four nodes see the world through
/// the same mirror section. Every other cell — across the seam, where the image's row spacing has a
/// kink (the cylinder and the bowl image the seam at different scales), or at the edge of what the
/// mirror sees — is stored exactly, pixel by pixel, so validity is exact and the seam is sharp.
#[derive(Clone, Debug, PartialEq)]
pub struct SubMap {
    /// Sizes.
    pub geometry: MapGeometry,
    /// Node spacing in output pixels.
    pub step: u32,
    /// Nodes per row, `(width − 1)/step + 2`: always a node right of (and below) every pixel.
    pub nodes_w: u32,
    /// Node rows.
    pub nodes_h: u32,
    /// Node coordinates `(x, y)`, meaningful in interpolated cells.
    pub nodes: Vec<[f32; 2]>,
    /// Per cell (`(nodes_w − 1) × (nodes_h − 1)`): [`INTERPOLATED`] or the offset of its exact
    /// cells in `exact_xy` / `exact_frac` (`step²` entries, row-major within the cell).
    pub cells: Vec<u32>,
    /// Exact fixed-point cells of the stored cells (see [`FixedMap`]).
    pub exact_xy: Vec<[i16; 2]>,
    /// Fractions / [`INVALID`] of the stored cells.
    pub exact_frac: Vec<u16>,
}

/// Marks an interpolated cell of a [`SubMap`].
pub const INTERPOLATED: u32 = u32::MAX;

/// Everything needed to build maps for one view.
#[derive(Clone, Debug)]
pub struct MapBuilder<'a> {
    rig: &'a Rig,
    prepared: Prepared,
    geometry: MapGeometry,
    /// Output pixels whose forward solve did not converge in the maps built so far (a real unit's
    /// rig only): stored invalid, never a guessed coordinate.
    not_converged: Arc<AtomicU64>,
}

impl<'a> MapBuilder<'a> {
    /// Prepares `view` (in its frame, through `mount`) for the camera of `rig`.
    pub fn new(rig: &'a Rig, view: &View, mount: &Mount) -> Self {
        let cam = rig.camera();
        MapBuilder {
            rig,
            prepared: view.prepare(mount),
            geometry: MapGeometry {
                width: view.width,
                height: view.height,
                src_width: cam.width(),
                src_height: cam.height(),
            },
            not_converged: Arc::new(AtomicU64::new(0)),
        }
    }

    /// Output pixels left invalid because the real unit's forward solve did not converge, over the
    /// maps this builder built (0 for the nominal rig, whose forward model is closed-form).
    pub fn not_converged(&self) -> u64 {
        self.not_converged.load(Ordering::Relaxed)
    }

    /// One output pixel's coordinate with a row's solver state, counting non-convergence.
    /// Inlined into the row loops: returned through memory, the small enums cost a
    /// store-forwarding stall per pixel (a tenth of a real unit's map build, measured).
    #[inline(always)]
    fn solve(&self, i: u32, j: u32, warm: &mut Warm) -> Option<(Section, [f64; 2])> {
        match exact_hit(self.rig, &self.prepared, i, j, warm) {
            Solved::Pixel(s, px) => Some((s, px)),
            Solved::Unseen => None,
            Solved::NotConverged => {
                self.not_converged.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// Output and source sizes.
    pub fn geometry(&self) -> MapGeometry {
        self.geometry
    }

    /// The prepared view (per-pixel targets).
    pub fn prepared(&self) -> &Prepared {
        &self.prepared
    }

    /// Exact coordinate of one output pixel.
    pub fn exact(&self, i: u32, j: u32) -> Option<[f64; 2]> {
        self.solve(i, j, &mut Warm::default()).map(|(_, px)| px)
    }

    /// Fills two per-pixel arrays row by row in parallel: `f(i, j, warm)` gives both values,
    /// `warm` starting afresh at each row.
    fn fill2<A: Send + Copy, B: Send + Copy>(
        &self,
        a: A,
        b: B,
        f: impl Fn(u32, u32, &mut Warm) -> (A, B) + Sync,
    ) -> (Vec<A>, Vec<B>) {
        let w = self.geometry.width as usize;
        let n = w * self.geometry.height as usize;
        let (mut va, mut vb) = (vec![a; n], vec![b; n]);
        let per_task = w * ROWS_PER_TASK;
        va.par_chunks_mut(per_task).zip(vb.par_chunks_mut(per_task)).enumerate().for_each(
            |(task, (ca, cb))| {
                for (r, (ra, rb)) in ca.chunks_mut(w).zip(cb.chunks_mut(w)).enumerate() {
                    let j = (task * ROWS_PER_TASK + r) as u32;
                    let mut warm = Warm::default();
                    for (i, (pa, pb)) in ra.iter_mut().zip(rb.iter_mut()).enumerate() {
                        (*pa, *pb) = f(i as u32, j, &mut warm);
                    }
                }
            },
        );
        (va, vb)
    }

    /// Builds the `f32` map (in parallel over rows).
    pub fn float_map(&self) -> FloatMap {
        let (map_x, map_y) = self.fill2(0f32, 0f32, |i, j, warm| match self.solve(i, j, warm) {
            Some((_, [u, v])) => (u as f32, v as f32),
            None => (-1.0, -1.0),
        });
        FloatMap { geometry: self.geometry, map_x, map_y }
    }

    /// Builds the fixed-point map straight from the `f64` coordinates (in parallel over rows).
    pub fn fixed_map(&self) -> FixedMap {
        let (xy, frac) = self.fill2([0i16; 2], INVALID, |i, j, warm| match self.solve(i, j, warm) {
            Some((_, [u, v])) => fixed_cell(u, v),
            None => ([0, 0], INVALID),
        });
        FixedMap { geometry: self.geometry, xy, frac }
    }

    /// Builds a subsampled map with nodes every `step` output pixels (`step ≥ 1`).
    pub fn sub_map(&self, step: u32) -> SubMap {
        let step = step.max(1);
        let g = self.geometry;
        let nodes_w = (g.width - 1) / step + 2;
        let nodes_h = (g.height - 1) / step + 2;
        // Nodes past the output's edge are still evaluated on the view's own parametrisation.
        let mut nodes = vec![None; (nodes_w * nodes_h) as usize];
        nodes.par_chunks_mut(nodes_w as usize).enumerate().for_each(|(l, row)| {
            let mut warm = Warm::default();
            for (k, node) in row.iter_mut().enumerate() {
                *node = self.solve(k as u32 * step, l as u32 * step, &mut warm);
            }
        });
        let cells_w = (nodes_w - 1) as usize;
        let n_cells = cells_w * (nodes_h - 1) as usize;
        let nw = nodes_w as usize;
        let uniform = |c: usize| {
            let (k, l) = (c % cells_w, c / cells_w);
            let corners = [
                nodes[l * nw + k],
                nodes[l * nw + k + 1],
                nodes[(l + 1) * nw + k],
                nodes[(l + 1) * nw + k + 1],
            ];
            match corners[0] {
                Some((s0, _)) => corners.iter().all(|n| matches!(n, Some((s, _)) if *s == s0)),
                None => false,
            }
        };
        let stored: Vec<usize> = (0..n_cells).filter(|&c| !uniform(c)).collect();
        let per_cell = (step * step) as usize;
        let mut exact_xy = vec![[0i16; 2]; stored.len() * per_cell];
        let mut exact_frac = vec![INVALID; stored.len() * per_cell];
        exact_xy
            .par_chunks_mut(per_cell)
            .zip(exact_frac.par_chunks_mut(per_cell))
            .zip(stored.par_iter())
            .for_each(|((xy, frac), &c)| {
                let (k, l) = ((c % cells_w) as u32, (c / cells_w) as u32);
                for (t, (cxy, cf)) in xy.iter_mut().zip(frac.iter_mut()).enumerate() {
                    let (i, j) = (k * step + t as u32 % step, l * step + t as u32 / step);
                    if i < g.width && j < g.height {
                        (*cxy, *cf) = match self.exact(i, j) {
                            Some([u, v]) => fixed_cell(u, v),
                            None => ([0, 0], INVALID),
                        };
                    }
                }
            });
        let mut cells = vec![INTERPOLATED; n_cells];
        for (n, &c) in stored.iter().enumerate() {
            cells[c] = (n * per_cell) as u32;
        }
        let nodes =
            nodes.into_iter().map(|n| n.map_or([0.0, 0.0], |(_, [u, v])| [u as f32, v as f32])).collect();
        SubMap { geometry: g, step, nodes_w, nodes_h, nodes, cells, exact_xy, exact_frac }
    }
}

/// Fixed-point cell of a coordinate: `X = round(32·u)` (ties to even, as OpenCV's `cvRound`),
/// integer part `X >> 5`, fraction `X & 31`.
#[inline]
pub fn fixed_cell(u: f64, v: f64) -> ([i16; 2], u16) {
    cell_from_scaled(round_even(u * f64::from(FRAC_ONE)), round_even(v * f64::from(FRAC_ONE)))
}

/// Round half to even of an `f32` in 1/32 px (`|x| < 2^22`, i.e. within ±131072 px) by the
/// 1.5·2^23 trick; outside that, `i32::MIN` (an invalid cell).
#[inline]
fn round_even_f32(x: f32) -> i32 {
    const MAGIC: f32 = ROUND_MAGIC;
    // x + MAGIC lies in [2^23, 2^24), where the float's mantissa is the integer itself: its bits
    // less MAGIC's are the rounded x — no float → int conversion (whose saturating `as` kept the
    // subsampled map's interpolation from vectorizing: half its time, by perf).
    let r = (x + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32;
    if x.abs() < ROUND_LIMIT {
        r
    } else {
        i32::MIN
    }
}

/// 1.5 · 2^23: `x + ROUND_MAGIC` holds round-half-even(x) in its mantissa for |x| < 2^22.
pub(crate) const ROUND_MAGIC: f32 = 12_582_912.0;
/// Beyond this magnitude `round_even_f32` gives `i32::MIN` (far outside any map).
pub(crate) const ROUND_LIMIT: f32 = 4_000_000.0;

/// The cells of one run inside an interpolated map cell: the pixel `ti + t` of the run at
/// `left + d·(ti + t)` (scaled by 32), rounded half to even. Branch-free so that the compiler
/// vectorizes it; `simd::sub_row_range` does the same per lane with AVX2, chosen at run time (the
/// same expressions, so the same cells: IEEE arithmetic in the same order, no contraction, and
/// the same rounding by its own instruction).
#[inline(always)]
pub(crate) fn interpolate_run_body(
    left: [f32; 2],
    d: [f32; 2],
    ti: u32,
    xy: &mut [[i16; 2]],
    frac: &mut [u16],
) {
    for (t, (cxy, cf)) in xy.iter_mut().zip(frac.iter_mut()).enumerate() {
        let tt = (ti as i32 + t as i32) as f32;
        let (xs, ys) = (round_even_f32(left[0] + d[0] * tt), round_even_f32(left[1] + d[1] * tt));
        (*cxy, *cf) = cell_from_scaled(xs, ys);
    }
}

/// Fixed-point cell from coordinates already scaled by 32 and rounded.
#[inline]
fn cell_from_scaled(xs: i32, ys: i32) -> ([i16; 2], u16) {
    let (x0, y0) = (xs >> FRAC_BITS, ys >> FRAC_BITS);
    let (fx, fy) = (xs & (FRAC_ONE - 1), ys & (FRAC_ONE - 1));
    match (i16::try_from(x0), i16::try_from(y0)) {
        (Ok(x0), Ok(y0)) => ([x0, y0], ((fy << FRAC_BITS) | fx) as u16),
        _ => ([0, 0], INVALID),
    }
}

/// Round half to even for `|x| < 2^51` by the 1.5·2^52 trick (what `round_ties_even` computes,
/// without the libm call it becomes on baseline x86-64); values outside give `i32::MIN`.
#[inline]
fn round_even(x: f64) -> i32 {
    const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 · 2^52
    if x.abs() < 1e9 {
        ((x + MAGIC) - MAGIC) as i32
    } else {
        i32::MIN
    }
}

impl FloatMap {
    /// Number of valid output pixels.
    pub fn valid_count(&self) -> usize {
        self.map_x.iter().filter(|&&x| x >= 0.0).count()
    }

    /// Converts to a fixed-point map (`round(32·x)` of the stored `f32`, as `cv2.convertMaps`).
    pub fn to_fixed(&self) -> FixedMap {
        let (xy, frac) = self
            .map_x
            .iter()
            .zip(&self.map_y)
            .map(|(&x, &y)| {
                if x == -1.0 && y == -1.0 {
                    ([0, 0], INVALID)
                } else {
                    fixed_cell(f64::from(x), f64::from(y))
                }
            })
            .unzip();
        FixedMap { geometry: self.geometry, xy, frac }
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        8 * self.map_x.len()
    }
}

impl FixedMap {
    /// Bytes held.
    pub fn bytes(&self) -> usize {
        6 * self.frac.len()
    }

    /// The coordinate a cell stands for, `(x0 + fx/32, y0 + fy/32)`; `None` if invalid.
    pub fn coord(&self, idx: usize) -> Option<[f64; 2]> {
        let f = self.frac[idx];
        if f & INVALID != 0 {
            return None;
        }
        let [x0, y0] = self.xy[idx];
        let one = f64::from(FRAC_ONE);
        Some([
            f64::from(x0) + f64::from(f & 31) / one,
            f64::from(y0) + f64::from((f >> FRAC_BITS) & 31) / one,
        ])
    }
}

impl SubMap {
    /// Bytes held (nodes, cell table, stored cells).
    pub fn bytes(&self) -> usize {
        8 * self.nodes.len() + 4 * self.cells.len() + 6 * self.exact_frac.len()
    }

    /// Fixed-point cell of output pixel `(i, j)`: interpolated, or stored exactly. The same
    /// arithmetic as [`Self::fixed_row_range`], pixel by pixel.
    #[inline]
    pub fn cell(&self, i: u32, j: u32) -> ([i16; 2], u16) {
        let mut xy = [[0i16; 2]];
        let mut frac = [0u16];
        self.fixed_row_range(i, j, &mut xy, &mut frac);
        (xy[0], frac[0])
    }

    /// Edges of cell `(k, l)` at row offset `tj`, in 1/32 px: left `(x, y)` and the step per
    /// output pixel along the row.
    #[inline(always)]
    pub(crate) fn cell_edges(&self, k: usize, l: usize, tj: u32) -> ([f32; 2], [f32; 2]) {
        let nw = self.nodes_w as usize;
        let base = l * nw + k;
        let (a, b, c, d) =
            (self.nodes[base], self.nodes[base + 1], self.nodes[base + nw], self.nodes[base + nw + 1]);
        let inv = 1.0 / self.step as f32;
        let ty = tj as f32 * inv;
        let one = FRAC_ONE as f32;
        let left = [(a[0] + (c[0] - a[0]) * ty) * one, (a[1] + (c[1] - a[1]) * ty) * one];
        let right = [(b[0] + (d[0] - b[0]) * ty) * one, (b[1] + (d[1] - b[1]) * ty) * one];
        (left, [(right[0] - left[0]) * inv, (right[1] - left[1]) * inv])
    }
    /// The coordinate of output pixel `(i, j)` this map stands for; `None` where invalid.
    pub fn coord(&self, i: u32, j: u32) -> Option<[f64; 2]> {
        let (xy, f) = self.cell(i, j);
        let one = f64::from(FRAC_ONE);
        (f & INVALID == 0).then(|| {
            [
                f64::from(xy[0]) + f64::from(f & 31) / one,
                f64::from(xy[1]) + f64::from((f >> FRAC_BITS) & 31) / one,
            ]
        })
    }

    /// Fixed-point cells of output pixels `i0..i0 + xy.len()` of row `j` (the per-frame path:
    /// into the caller's buffers, no allocation; column before row, as [`Self::cell`]).
    /// Interpolated cells: the cell's left and right edges at this row, then `x = left + t·step_x`
    /// per pixel in 1/32 px, rounded to nearest.
    pub fn fixed_row_range(&self, i0: u32, j: u32, xy: &mut [[i16; 2]], frac: &mut [u16]) {
        crate::simd::sub_row_range(self, i0, j, xy, frac);
    }

    /// [`Self::fixed_row_range`] run by run, the interpolated runs by `interpolate_run_body`:
    /// the portable form (and the reference of the AVX2 one).
    pub(crate) fn fixed_row_range_portable(&self, i0: u32, j: u32, xy: &mut [[i16; 2]], frac: &mut [u16]) {
        let step = self.step;
        let (l, tj) = ((j / step) as usize, j % step);
        let cells_w = self.nodes_w as usize - 1;
        let n = xy.len().min(frac.len());
        let mut i = 0usize;
        while i < n {
            let col = i0 + i as u32;
            let (k, ti) = ((col / step) as usize, col % step);
            let run = ((step - ti) as usize).min(n - i);
            let c = self.cells[l * cells_w + k];
            if c != INTERPOLATED {
                let t = c as usize + (tj * step + ti) as usize;
                xy[i..i + run].copy_from_slice(&self.exact_xy[t..t + run]);
                frac[i..i + run].copy_from_slice(&self.exact_frac[t..t + run]);
            } else {
                let (left, d) = self.cell_edges(k, l, tj);
                interpolate_run_body(left, d, ti, &mut xy[i..i + run], &mut frac[i..i + run]);
            }
            i += run;
        }
    }
}

#[cfg(test)]
mod interpolation_tests {
    use super::*;

    /// The old formula, for reference: the conversion through `as i32`.
    fn round_even_f32_reference(x: f32) -> i32 {
        const MAGIC: f32 = 12_582_912.0;
        if x.abs() < 4_000_000.0 {
            ((x + MAGIC) - MAGIC) as i32
        } else {
            i32::MIN
        }
    }

    /// The bit trick gives the same integer as the conversion: ties to even, both signs, the
    /// range's ends and beyond it, and a dense sweep.
    #[test]
    fn round_even_by_bits_equals_the_conversion() {
        let mut xs: Vec<f32> = vec![0.0, -0.0, 0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 3_999_999.5, -3_999_999.5];
        xs.extend([
            4_000_000.0,
            -4_000_000.0,
            1e9,
            -1e9,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.5f32.next_down(),
        ]);
        let mut v = -70_000.0f32;
        while v < 70_000.0 {
            xs.push(v);
            v += 0.173;
        }
        for x in xs {
            assert_eq!(round_even_f32(x), round_even_f32_reference(x), "{x:e}");
        }
    }

    /// The AVX2-compiled run (chosen at run time) equals the portable body on random runs.
    #[test]
    fn the_interpolated_run_is_the_same_on_every_path() {
        let mut seed = 0x9E37_79B9_7F4A_7C15u64;
        let mut invalid = 0;
        let mut unit = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f32 / (1u64 << 53) as f32
        };
        for it in 0..3000 {
            // Two in three inside any source; the rest out to ±8·10⁶ (1/32 px): past the i16
            // range (±32768 px) and past the rounding's limit, where cells turn invalid.
            let span = if it % 3 == 2 { 16e6 } else { 60_000.0 };
            let left = [unit() * span - span / 6.0, unit() * span * 0.7 - span / 12.0];
            let d = [unit() * 64.0 - 32.0, unit() * 64.0 - 32.0];
            let ti = (unit() * 8.0) as u32;
            let n = 1 + (unit() * 23.0) as usize;
            let (mut a, mut fa) = (vec![[0i16; 2]; n], vec![0u16; n]);
            let (mut b, mut fb) = (vec![[0i16; 2]; n], vec![0u16; n]);
            interpolate_run_body(left, d, ti, &mut a, &mut fa);
            crate::simd::interpolate_run_x8(left, d, ti, &mut b, &mut fb);
            invalid += fa.iter().filter(|&&f| f == INVALID).count();
            assert!(a == b && fa == fb, "left {left:?} d {d:?} ti {ti} n {n}");
            // And each cell is the reference formula's.
            for (t, (c, f)) in a.iter().zip(&fa).enumerate() {
                let tt = (ti as usize + t) as f32;
                let want = cell_from_scaled(
                    round_even_f32_reference(left[0] + d[0] * tt),
                    round_even_f32_reference(left[1] + d[1] * tt),
                );
                assert_eq!((*c, *f), want);
            }
        }
        assert!(invalid > 1000, "the out-of-range branch was tried {invalid} times");
    }

    /// Exact halves (ties) and their neighbours, near 0, near the i16 edge and near the rounding's
    /// limit: the AVX2 run (its own rounding instruction) rounds them to even as the portable body.
    #[test]
    fn the_interpolated_run_rounds_ties_like_the_portable_body() {
        let mut lefts = Vec::new();
        for base in [0.0f32, 7.0, -7.0, 1_048_575.0, -1_048_577.0, 3_999_990.0, -3_999_990.0] {
            for k in 0..6 {
                let v = base + k as f32 + 0.5;
                lefts.extend([v, v.next_up(), v.next_down()]);
            }
        }
        for &lx in &lefts {
            for &ly in lefts.iter().step_by(5) {
                for d in [[0.0, 0.0], [1.0, -1.0], [0.5, 0.25]] {
                    let n = 17;
                    let (mut a, mut fa) = (vec![[0i16; 2]; n], vec![0u16; n]);
                    let (mut b, mut fb) = (vec![[0i16; 2]; n], vec![0u16; n]);
                    interpolate_run_body([lx, ly], d, 0, &mut a, &mut fa);
                    crate::simd::interpolate_run_x8([lx, ly], d, 0, &mut b, &mut fb);
                    assert!(a == b && fa == fb, "left ({lx}, {ly}) d {d:?}");
                }
            }
        }
    }

    /// A subsampled map's rows, whole and in odd chunks at odd starts, are the same cells on the
    /// AVX2 path (chosen at run time) as run by run — on a real view with stored cells at its
    /// edge and the seam, for steps 4, 8, 16, 32 and 5; with AVX2, whole batches of 8 cells
    /// took the batch path for each of the steps it serves (4 and multiples of 8).
    #[test]
    fn sub_map_rows_are_the_same_on_every_path() {
        let cfg: crate::Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
        let r = cfg.build().unwrap();
        let b = r.builder("panorama").unwrap();
        let w = b.geometry().width as usize;
        for step in [4, 5, 8, 16, 32] {
            let m = b.sub_map(step);
            let batches = crate::simd::SUB_BATCHES.load(std::sync::atomic::Ordering::Relaxed);
            let (mut stored, mut interpolated) = (0, 0);
            for j in (0..m.geometry.height).step_by(7) {
                for (i0, n) in [(0, w), (3, w - 3), (13, 29), (w - 9, 9), (1, 1)] {
                    let (mut a, mut fa) = (vec![[0i16; 2]; n], vec![0u16; n]);
                    let (mut c, mut fc) = (vec![[0i16; 2]; n], vec![0u16; n]);
                    m.fixed_row_range(i0 as u32, j, &mut a, &mut fa);
                    m.fixed_row_range_portable(i0 as u32, j, &mut c, &mut fc);
                    assert!(a == c && fa == fc, "step {step} row {j} from {i0}, {n} cells");
                }
                let l = (j / step) as usize;
                for k in 0..m.nodes_w as usize - 1 {
                    if m.cells[l * (m.nodes_w as usize - 1) + k] == INTERPOLATED {
                        interpolated += 1;
                    } else {
                        stored += 1;
                    }
                }
            }
            assert!(
                stored > 0 && interpolated > stored,
                "step {step}: {stored} stored, {interpolated} interpolated"
            );
            let batched = crate::simd::SUB_BATCHES.load(std::sync::atomic::Ordering::Relaxed) > batches;
            if crate::simd::avx2_available() && step != 5 {
                assert!(batched, "step {step}: no whole batch of cells");
            }
        }
    }
}
