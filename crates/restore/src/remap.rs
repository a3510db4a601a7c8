//! Remapping a source frame through a map into an output view, in parallel over output rows.
//!
//! Formats: RGB8 → RGB8, GRAY8 → GRAY8, and YUYV → RGB8 fused (a crop never converts the whole
//! source frame: only the taps it reads). Kernels: nearest, bilinear, bicubic, from an `f32`, a
//! fixed-point or a subsampled map. AVX2 (chosen at run time): bilinear from fixed and subsampled
//! maps in `simd.rs` (RGB8 and YUYV), every other kernel × map kind for RGB8 in `simd_more.rs`;
//! portable fast paths in `fast.rs`; every fast path's oracle, and what has no fast path, in
//! `kernel.rs`. The per-frame path allocates nothing.

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::image::{yuv_from_rgb, ImageMut, ImageRef, PixelFormat};
use crate::kernel::{row_fixed, row_float, Interp, Taps};
use crate::map::{FixedMap, FloatMap, MapGeometry, SubMap};
use crate::{fast, simd, simd_more};

/// Output rows per parallel task.
const ROWS_PER_TASK: usize = 4;
/// Below this many output pixels the work stays on the calling thread.
const PARALLEL_MIN_PIXELS: usize = 32 * 1024;
/// Cells interpolated at a time from a subsampled map (6 KiB: L1-resident with the output row;
/// fewer calls, each with its setup, than 256 at a time).
const SUB_CHUNK: usize = 1024;

thread_local! {
    /// Each thread's buffers for one chunk of a subsampled map's cells: allocated once, never
    /// cleared (every cell a kernel reads was written for its row just before), so no 6 KiB
    /// memset per output row.
    static SUB_CELLS: std::cell::RefCell<(Vec<[i16; 2]>, Vec<u16>)> =
        std::cell::RefCell::new((vec![[0; 2]; SUB_CHUNK], vec![0; SUB_CHUNK]));
}

/// A map of any kind.
#[derive(Clone, Copy, Debug)]
pub enum MapRef<'a> {
    /// `f32` coordinates, sampled with exact `f32` weights.
    Float(&'a FloatMap),
    /// Fixed-point coordinates (5 fractional bits).
    Fixed(&'a FixedMap),
    /// Subsampled nodes, interpolated per row into fixed-point cells.
    Sub(&'a SubMap),
}

impl MapRef<'_> {
    /// Sizes.
    pub fn geometry(&self) -> MapGeometry {
        match self {
            MapRef::Float(m) => m.geometry,
            MapRef::Fixed(m) => m.geometry,
            MapRef::Sub(m) => m.geometry,
        }
    }

    /// Checks that the map's arrays hold what its geometry says (their fields are public, so a
    /// map assembled by hand may not): one entry per output pixel, and for a subsampled map
    /// its node grid and cell table at their sizes for its step.
    fn check_storage(&self) -> Result<()> {
        let g = self.geometry();
        let n = g.width as usize * g.height as usize;
        let bad = |what: String| Err(Error::BadImage { what: format!("map: {what}") });
        let lens = |name: &str, a: usize, b: usize| {
            if a == n && b == n {
                Ok(())
            } else {
                bad(format!("{name} hold {a} and {b} entries; a {}x{} map needs {n}", g.width, g.height))
            }
        };
        match self {
            MapRef::Float(m) => lens("map_x and map_y", m.map_x.len(), m.map_y.len()),
            MapRef::Fixed(m) => lens("xy and frac", m.xy.len(), m.frac.len()),
            MapRef::Sub(m) => {
                if m.step == 0 {
                    return bad("step = 0: must be at least 1".into());
                }
                let nw = g.width.saturating_sub(1) / m.step + 2;
                let nh = g.height.saturating_sub(1) / m.step + 2;
                let (nodes, cells) = (nw as usize * nh as usize, (nw as usize - 1) * (nh as usize - 1));
                if (m.nodes_w, m.nodes_h) != (nw, nh) || m.nodes.len() != nodes || m.cells.len() != cells {
                    return bad(format!(
                        "{}x{} nodes ({} stored) and {} cells for a {}x{} map at step {}; it needs {nw}x{nh}, {cells} cells",
                        m.nodes_w,
                        m.nodes_h,
                        m.nodes.len(),
                        m.cells.len(),
                        g.width,
                        g.height,
                        m.step
                    ));
                }
                let per = m.step as usize * m.step as usize;
                let stored = m.cells.iter().filter(|&&c| c != crate::map::INTERPOLATED);
                if m.exact_xy.len() != m.exact_frac.len()
                    || stored.clone().any(|&c| c as usize + per > m.exact_xy.len())
                {
                    return bad(format!(
                        "a stored cell's {per} exact entries lie past exact_xy ({}) or exact_frac ({})",
                        m.exact_xy.len(),
                        m.exact_frac.len()
                    ));
                }
                Ok(())
            }
        }
    }
}

/// Which row kernel to use; `Scalar` forces the oracle (tests, benchmarks).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path {
    /// The fastest available (SIMD where the CPU has it).
    Best,
    /// The portable fast path (no SIMD).
    Portable,
    /// The scalar oracle.
    Scalar,
}

/// Remaps packed RGB8 `rgb` (`width × height`) through `map` into a new packed RGB8 image of the
/// map's output size: the one-shot form for tools and tests (a running service reuses buffers).
pub fn remap_rgb(
    rgb: &[u8],
    width: u32,
    height: u32,
    map: MapRef,
    interp: Interp,
    fill: [u8; 3],
) -> Result<Vec<u8>> {
    let g = map.geometry();
    let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
    let src = ImageRef::packed(width, height, PixelFormat::Rgb8, rgb)?;
    remap(&src, map, interp, fill, &mut ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out)?)?;
    Ok(out)
}

/// Remaps `src` through `map` into `dst` with the fill colour `fill` (RGB; its gray level is the
/// red channel for GRAY8). Runs on the current rayon pool (install one to limit threads).
pub fn remap(src: &ImageRef, map: MapRef, interp: Interp, fill: [u8; 3], dst: &mut ImageMut) -> Result<()> {
    remap_with(src, map, interp, fill, dst, Path::Best)
}

/// [`remap`] with an explicit kernel choice.
pub fn remap_with(
    src: &ImageRef,
    map: MapRef,
    interp: Interp,
    fill: [u8; 3],
    dst: &mut ImageMut,
    path: Path,
) -> Result<()> {
    check_source(src, map)?;
    crate::image::check(dst.width, dst.height, dst.stride, dst.format, dst.data.len())?;
    let g = map.geometry();
    if (g.width, g.height) != (dst.width, dst.height) {
        return Err(Error::BadImage {
            what: format!(
                "output {}x{} does not match the map's {}x{}",
                dst.width, dst.height, g.width, g.height
            ),
        });
    }
    match (src.format, dst.format) {
        (PixelFormat::Rgb8 | PixelFormat::Yuyv, PixelFormat::Rgb8) => {
            run(&Rows::rgb(src, map, interp, fill, path), dst)
        }
        (PixelFormat::Gray8, PixelFormat::Gray8) => {
            let rows = Rows {
                taps: Taps::<1>::of(src, [fill[0]]),
                map,
                fill,
                row_fn: gray_row_fn(interp, path),
                float_fn: gray_float_fn(interp, path),
            };
            run(&rows, dst)
        }
        (s, d) => Err(Error::BadImage {
            what: format!("cannot remap {s:?} into {d:?} (RGB8→RGB8, YUYV→RGB8, GRAY8→GRAY8)"),
        }),
    }
}

/// Checks that `src` is a consistent image (its fields are public: an `ImageRef` assembled by
/// hand may have a stride shorter than a row or fewer bytes than its rows need), that `map`'s
/// arrays hold what its geometry says, and that `map` was built for `src`'s size.
pub(crate) fn check_source(src: &ImageRef, map: MapRef) -> Result<()> {
    crate::image::check(src.width, src.height, src.stride, src.format, src.data.len())?;
    map.check_storage()?;
    let g = map.geometry();
    if (g.src_width, g.src_height) != (src.width, src.height) {
        return Err(Error::SourceSize {
            map_w: g.src_width,
            map_h: g.src_height,
            src_w: src.width,
            src_h: src.height,
        });
    }
    Ok(())
}

/// One source, one map and the row kernels chosen for them: writes any output row on demand.
pub(crate) struct Rows<'a, const C: usize> {
    taps: Taps<'a, C>,
    map: MapRef<'a>,
    /// The output's fill colour (its first `C` channels are used).
    fill: [u8; 3],
    row_fn: RowFn<C>,
    float_fn: FloatRowFn<C>,
}

impl<'a> Rows<'a, 3> {
    /// Rows of RGB8 output from an RGB8 or a YUYV source (the caller has checked the format).
    pub(crate) fn rgb(
        src: &ImageRef<'a>,
        map: MapRef<'a>,
        interp: Interp,
        fill: [u8; 3],
        path: Path,
    ) -> Self {
        if src.format == PixelFormat::Yuyv {
            Rows {
                taps: Taps::<3>::of(src, yuv_from_rgb(fill)),
                map,
                fill,
                row_fn: yuyv_row_fn(interp, path),
                float_fn: float_oracle_fn(interp),
            }
        } else {
            Rows {
                taps: Taps::<3>::of(src, fill),
                map,
                fill,
                row_fn: rgb_row_fn(interp, path),
                float_fn: rgb_float_fn(interp, path),
            }
        }
    }
}

impl<const C: usize> Rows<'_, C> {
    /// Output row `j` into `out` (at least `C` × the map's width bytes).
    pub(crate) fn row(&self, j: usize, out: &mut [u8]) {
        let w = self.map.geometry().width as usize;
        let (taps, fill) = (&self.taps, &self.fill[..C]);
        let out = &mut out[..w * C];
        match self.map {
            MapRef::Fixed(m) => {
                let r = j * w..(j + 1) * w;
                (self.row_fn)(taps, &m.xy[r.clone()], &m.frac[r], fill, out);
            }
            MapRef::Float(m) => {
                let r = j * w..(j + 1) * w;
                (self.float_fn)(taps, &m.map_x[r.clone()], &m.map_y[r], fill, out);
            }
            MapRef::Sub(m) => SUB_CELLS.with_borrow_mut(|(xy, frac)| {
                for (k, chunk) in out.chunks_mut(SUB_CHUNK * C).enumerate() {
                    let n = chunk.len() / C;
                    m.fixed_row_range((k * SUB_CHUNK) as u32, j as u32, &mut xy[..n], &mut frac[..n]);
                    (self.row_fn)(taps, &xy[..n], &frac[..n], fill, chunk);
                }
            }),
        }
    }
}

type RowFn<const C: usize> = fn(&Taps<C>, &[[i16; 2]], &[u16], &[u8], &mut [u8]);

fn oracle<const C: usize, const I: u8>(t: &Taps<C>, xy: &[[i16; 2]], f: &[u16], fill: &[u8], out: &mut [u8]) {
    let interp = match I {
        0 => Interp::Nearest,
        1 => Interp::Bilinear,
        _ => Interp::Bicubic,
    };
    row_fixed(t, interp, xy, f, fill, out);
}

fn oracle_fn<const C: usize>(interp: Interp) -> RowFn<C> {
    match interp {
        Interp::Nearest => oracle::<C, 0>,
        Interp::Bilinear => oracle::<C, 1>,
        Interp::Bicubic => oracle::<C, 2>,
    }
}

/// Row kernel over fixed-point cells for an RGB8 source.
fn rgb_row_fn(interp: Interp, path: Path) -> RowFn<3> {
    match (interp, path) {
        (_, Path::Scalar) => oracle_fn::<3>(interp),
        (Interp::Bilinear, Path::Best) => simd::bilinear_rgb_row,
        (Interp::Bilinear, Path::Portable) => fast::bilinear_rgb_row,
        (Interp::Nearest, Path::Best) => simd_more::nearest_fixed_row,
        (Interp::Nearest, Path::Portable) => fast::nearest_row::<3>,
        (Interp::Bicubic, Path::Best) => simd_more::bicubic_fixed_row,
        (Interp::Bicubic, Path::Portable) => fast::bicubic_row::<3>,
    }
}

/// Row kernel over fixed-point cells for a YUYV source (fused to RGB8).
fn yuyv_row_fn(interp: Interp, path: Path) -> RowFn<3> {
    match (interp, path) {
        (Interp::Bilinear, Path::Best) => simd::bilinear_yuyv_row,
        (Interp::Bilinear, Path::Portable) => fast::bilinear_yuyv_row,
        _ => oracle_fn::<3>(interp),
    }
}

/// Row kernel over fixed-point cells for a GRAY8 source.
fn gray_row_fn(interp: Interp, path: Path) -> RowFn<1> {
    match (interp, path) {
        (_, Path::Scalar) => oracle_fn::<1>(interp),
        (Interp::Bilinear, _) => fast::bilinear_gray_row,
        (Interp::Nearest, _) => fast::nearest_row::<1>,
        (Interp::Bicubic, _) => fast::bicubic_row::<1>,
    }
}

type FloatRowFn<const C: usize> = fn(&Taps<C>, &[f32], &[f32], &[u8], &mut [u8]);

/// The oracle over `f32` coordinates for kernel `I` (0 nearest, 1 bilinear, 2 bicubic), as a
/// row function.
fn float_oracle<const C: usize, const I: u8>(
    t: &Taps<C>,
    mx: &[f32],
    my: &[f32],
    fill: &[u8],
    out: &mut [u8],
) {
    let interp = match I {
        0 => Interp::Nearest,
        1 => Interp::Bilinear,
        _ => Interp::Bicubic,
    };
    row_float(t, interp, mx, my, fill, out);
}

fn float_oracle_fn<const C: usize>(interp: Interp) -> FloatRowFn<C> {
    match interp {
        Interp::Nearest => float_oracle::<C, 0>,
        Interp::Bilinear => float_oracle::<C, 1>,
        Interp::Bicubic => float_oracle::<C, 2>,
    }
}

/// Row kernel over `f32` coordinates for an RGB8 source.
fn rgb_float_fn(interp: Interp, path: Path) -> FloatRowFn<3> {
    match (interp, path) {
        (_, Path::Scalar) => float_oracle_fn::<3>(interp),
        (Interp::Nearest, Path::Best) => simd_more::float_row::<{ simd_more::NEAREST }>,
        (Interp::Bilinear, Path::Best) => simd_more::float_row::<{ simd_more::BILINEAR }>,
        (Interp::Bicubic, Path::Best) => simd_more::float_row::<{ simd_more::BICUBIC }>,
        (Interp::Bilinear, Path::Portable) => fast::bilinear_float_row::<3>,
        (_, Path::Portable) => float_oracle_fn::<3>(interp),
    }
}

/// Row kernel over `f32` coordinates for a GRAY8 source.
fn gray_float_fn(interp: Interp, path: Path) -> FloatRowFn<1> {
    match (interp, path) {
        (Interp::Bilinear, Path::Best | Path::Portable) => fast::bilinear_float_row::<1>,
        _ => float_oracle_fn::<1>(interp),
    }
}

/// Every output row of `rows` into `dst`, in parallel when the view is large enough.
fn run<const C: usize>(rows: &Rows<C>, dst: &mut ImageMut) -> Result<()> {
    let (w, h) = (dst.width as usize, dst.height as usize);
    let stride = dst.stride;
    let need = stride * (h - 1) + w * C;
    if w * h < PARALLEL_MIN_PIXELS {
        dst.data[..need].chunks_mut(stride).enumerate().for_each(|(j, out)| rows.row(j, out));
    } else {
        dst.data[..need].par_chunks_mut(stride * ROWS_PER_TASK).enumerate().for_each(|(t, block)| {
            for (r, out) in block.chunks_mut(stride).enumerate() {
                rows.row(t * ROWS_PER_TASK + r, out);
            }
        });
    }
    Ok(())
}
