//! Restoring straight into YUV 4:2:0 planes for a JPEG encoder that takes planes
//! (libjpeg-turbo's `tj3CompressFromYUV8`), so the encoder does no colour conversion and no
//! chroma downsampling of its own.
//!
//! The planes are exactly the ones libjpeg-turbo's compressor computes from the RGB8 view the
//! ordinary [`crate::remap`] writes — so a JPEG compressed from them is byte for byte the JPEG
//! compressed from that RGB8 image (for widths that are a multiple of 16: see below):
//! - Y, Cb, Cr per pixel with libjpeg's 16-bit fixed-point JFIF conversion (`jccolor.c`):
//!   `Y = (19595 R + 38470 G + 7471 B + 2^15) >> 16`,
//!   `Cb = (−11059 R − 21709 G + 32768 B + 128·2^16 + 2^15 − 1) >> 16`,
//!   `Cr = (32768 R − 27439 G − 5329 B + 128·2^16 + 2^15 − 1) >> 16`
//!   (the coefficients are `round(c · 2^16)` of 0.299, 0.587, 0.114, 0.16874, 0.33126, 0.5,
//!   0.41869, 0.08131);
//! - chroma downsampled over 2 × 2 pixels of the per-pixel values with the alternating bias of
//!   `jcsample.c` (`(a + b + c + d + bias) >> 2`, bias 1 in even and 2 in odd chroma columns);
//! - past the right and the bottom edge the last pixel and the last row are repeated, out to
//!   TurboJPEG's plane sizes (Y: width and height rounded up to even; chroma: half of those).
//!
//! Where the encoder pads a plane further, to whole 16 × 16 MCUs, the two routes differ: from RGB
//! libjpeg computes the padding chroma from repeated *pixels* (with the column's bias), from
//! planes it repeats the last chroma *sample*. Both are invisible padding, but they enter the last
//! MCU column's DCT; so for widths that are not a multiple of 16 the JPEGs differ slightly and a
//! caller that promises the RGB route's bytes (the service does) uses planes only for widths that
//! are a multiple of 16. Vertical padding is the same on both routes.
//!
//! The work runs per pair of output rows: both rows are restored into a small per-thread RGB8
//! buffer (it stays in the L1 cache) and converted from there, so the full RGB8 view is never
//! written. The conversion has an AVX2 path (16 pixels of both rows per step) and the scalar
//! [`pair_scalar`] it must equal; tests compare both with libjpeg-turbo's own planes.
#![allow(unsafe_code)]

use std::cell::RefCell;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::image::{ImageRef, PixelFormat};
use crate::kernel::Interp;
use crate::remap::{check_source, MapRef, Path, Rows};

/// Y = (Y_R R + Y_G G + Y_B B + HALF) >> 16 (libjpeg's `FIX(0.29900)` …).
const Y_R: i32 = 19595;
const Y_G: i32 = 38470;
const Y_B: i32 = 7471;
/// Cb's red and green coefficients (negative), Cr's green and blue ones (negative); the other
/// two are `FIX(0.5)` = 32768.
const CB_R: i32 = -11059;
const CB_G: i32 = -21709;
const CR_G: i32 = -27439;
const CR_B: i32 = -5329;
const HALF: i32 = 1 << 15;
/// The chroma offset with libjpeg's rounding: 128·2^16 + 2^15 − 1.
const CBCR_OFFSET: i32 = (128 << 16) + HALF - 1;

/// Output row pairs per parallel task.
const PAIRS_PER_TASK: usize = 2;
/// Below this many output pixels the work stays on the calling thread.
const PARALLEL_MIN_PIXELS: usize = 32 * 1024;

/// The sizes of a `width × height` image's YUV 4:2:0 planes in TurboJPEG's layout with row
/// alignment 1 (what `tj3YUVPlaneWidth` / `tj3YUVPlaneHeight` give): the Y plane, then Cb, then
/// Cr, one after the other in one buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Yuv420Layout {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl Yuv420Layout {
    /// Y plane width: the image width rounded up to even.
    pub fn y_width(&self) -> usize {
        (self.width as usize).next_multiple_of(2)
    }
    /// Y plane height: the image height rounded up to even.
    pub fn y_height(&self) -> usize {
        (self.height as usize).next_multiple_of(2)
    }
    /// Cb and Cr plane width.
    pub fn c_width(&self) -> usize {
        self.y_width() / 2
    }
    /// Cb and Cr plane height.
    pub fn c_height(&self) -> usize {
        self.y_height() / 2
    }
    /// Bytes of all three planes.
    pub fn len(&self) -> usize {
        self.y_width() * self.y_height() + 2 * self.c_width() * self.c_height()
    }
    /// `true` for a 0 × 0 image.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The three planes of `buf` (which must be `len()` bytes).
    fn split_mut<'b>(&self, buf: &'b mut [u8]) -> (&'b mut [u8], &'b mut [u8], &'b mut [u8]) {
        let (y, c) = buf.split_at_mut(self.y_width() * self.y_height());
        let (cb, cr) = c.split_at_mut(self.c_width() * self.c_height());
        (y, cb, cr)
    }
}

/// libjpeg's Y of one pixel.
#[inline]
fn y_of(p: &[u8]) -> u8 {
    let [r, g, b] = [p[0], p[1], p[2]].map(i32::from);
    ((Y_R * r + Y_G * g + Y_B * b + HALF) >> 16) as u8
}

/// libjpeg's Cb and Cr of one pixel (each in 0..=255).
#[inline]
fn cbcr_of(p: &[u8]) -> (i32, i32) {
    let [r, g, b] = [p[0], p[1], p[2]].map(i32::from);
    (
        (CB_R * r + CB_G * g + (b << 15) + CBCR_OFFSET) >> 16,
        ((r << 15) + CR_G * g + CR_B * b + CBCR_OFFSET) >> 16,
    )
}

/// One pair of packed RGB8 rows (`r1` a copy of `r0` below the image's last row) into two Y rows
/// and one row each of Cb and Cr, as libjpeg converts and downsamples them — the reference the
/// AVX2 path equals. The rows' pixels are `r0.len() / 3`; `y0` and `y1` may be longer (the
/// planes' even width: the last pixel repeated), `cb` and `cr` are `y0.len() / 2`. Starts at
/// chroma column `c0` (pixel `2 c0`): 0, or where the AVX2 steps stopped.
fn pair_scalar(c0: usize, r0: &[u8], r1: &[u8], y0: &mut [u8], y1: &mut [u8], cb: &mut [u8], cr: &mut [u8]) {
    let w = r0.len() / 3;
    let px = |row: &[u8], i: usize| {
        let i = i.min(w - 1);
        [row[3 * i], row[3 * i + 1], row[3 * i + 2]]
    };
    for i in 2 * c0..y0.len() {
        y0[i] = y_of(&px(r0, i));
        y1[i] = y_of(&px(r1, i));
    }
    for c in c0..cb.len() {
        let bias = 1 + (c as i32 & 1);
        let (mut sb, mut sr) = (bias, bias);
        for row in [r0, r1] {
            for i in [2 * c, 2 * c + 1] {
                let (b, r) = cbcr_of(&px(row, i));
                sb += b;
                sr += r;
            }
        }
        cb[c] = (sb >> 2) as u8;
        cr[c] = (sr >> 2) as u8;
    }
}

static AVX2_PAIRS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// How many 16-pixel steps of the YUV 4:2:0 conversion the AVX2 path has computed in this
/// process (tests assert that it ran).
#[doc(hidden)]
pub fn avx2_steps_run() -> u64 {
    AVX2_PAIRS.load(std::sync::atomic::Ordering::Relaxed)
}

/// [`pair_scalar`] with the fastest path `path` allows.
fn pair(path: Path, r0: &[u8], r1: &[u8], y0: &mut [u8], y1: &mut [u8], cb: &mut [u8], cr: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if path == Path::Best && crate::simd::avx2_available() {
        // SAFETY: AVX2 is present (checked above).
        let done = unsafe { pair_avx2(r0, r1, y0, y1, cb, cr) };
        pair_scalar(done, r0, r1, y0, y1, cb, cr);
        return;
    }
    let _ = path;
    pair_scalar(0, r0, r1, y0, y1, cb, cr);
}

/// The AVX2 conversion of whole 16-pixel steps from the start of the rows; returns the chroma
/// columns done (the caller finishes the rest with [`pair_scalar`]). Each step reads 54
/// bytes from its first pixel, so steps stop 18 pixels before the rows' end.
///
/// Per 8 pixels, two 16-byte loads (pixels 0–3 and 4–7 in the two 128-bit lanes) are shuffled
/// into 32-bit lanes holding (R, G), (B, G) and (G, B) as 16-bit pairs; `madd` then gives each
/// sum of products exactly (every coefficient split to fit in an `i16`: 38470 G = 2 · 19235 G,
/// 32768 x = x << 15), and the shifts and the 2 × 2 sums with the bias are libjpeg's.
///
/// # Safety
/// AVX2 must be available.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pair_avx2(
    r0: &[u8],
    r1: &[u8],
    y0: &mut [u8],
    y1: &mut [u8],
    cb: &mut [u8],
    cr: &mut [u8],
) -> usize {
    use std::arch::x86_64::*;
    let w = r0.len() / 3;
    if w < 18 || r1.len() < 3 * w || y0.len() < w || y1.len() < w || cb.len() < w / 2 || cr.len() < w / 2 {
        return 0;
    }
    let steps = (w - 2) / 16;
    // Byte indices within each 128-bit lane (pixel k of 4 at bytes 3k..3k + 3); -1 zeroes.
    let lane = |a: [i8; 4], b: [i8; 4], c: [i8; 4], d: [i8; 4]| {
        let m = [a, b, c, d].concat();
        _mm256_setr_epi8(
            m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9], m[10], m[11], m[12], m[13], m[14],
            m[15], m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9], m[10], m[11], m[12], m[13],
            m[14], m[15],
        )
    };
    let pairs = |o0: i8, o1: i8| {
        lane([o0, -1, o1, -1], [o0 + 3, -1, o1 + 3, -1], [o0 + 6, -1, o1 + 6, -1], [o0 + 9, -1, o1 + 9, -1])
    };
    let (rg, bg, gb) = (pairs(0, 1), pairs(2, 1), pairs(1, 2));
    let lo16 = _mm256_set1_epi32(0xFFFF);
    let k_y_rg = _mm256_set1_epi32((Y_R & 0xFFFF) | ((Y_G / 2) << 16));
    let k_y_bg = _mm256_set1_epi32((Y_B & 0xFFFF) | ((Y_G / 2) << 16));
    let k_cb_rg = _mm256_set1_epi32((CB_R & 0xFFFF) | (CB_G << 16));
    let k_cr_gb = _mm256_set1_epi32((CR_G & 0xFFFF) | (CR_B << 16));
    let half = _mm256_set1_epi32(HALF);
    let offset = _mm256_set1_epi32(CBCR_OFFSET);
    let bias = _mm256_setr_epi32(1, 2, 1, 2, 1, 2, 1, 2);
    // Y, Cb, Cr (32-bit lanes) of the 8 pixels at byte `p`.
    let ycc = |p: *const u8| {
        let v = _mm256_inserti128_si256::<1>(
            _mm256_castsi128_si256(_mm_loadu_si128(p as *const __m128i)),
            _mm_loadu_si128(p.add(12) as *const __m128i),
        );
        let (vrg, vbg, vgb) =
            (_mm256_shuffle_epi8(v, rg), _mm256_shuffle_epi8(v, bg), _mm256_shuffle_epi8(v, gb));
        let y = _mm256_add_epi32(_mm256_madd_epi16(vrg, k_y_rg), _mm256_madd_epi16(vbg, k_y_bg));
        let y = _mm256_srai_epi32::<16>(_mm256_add_epi32(y, half));
        let b15 = _mm256_slli_epi32::<15>(_mm256_and_si256(vbg, lo16));
        let r15 = _mm256_slli_epi32::<15>(_mm256_and_si256(vrg, lo16));
        let cb = _mm256_add_epi32(_mm256_madd_epi16(vrg, k_cb_rg), _mm256_add_epi32(b15, offset));
        let cr = _mm256_add_epi32(_mm256_madd_epi16(vgb, k_cr_gb), _mm256_add_epi32(r15, offset));
        (y, _mm256_srai_epi32::<16>(cb), _mm256_srai_epi32::<16>(cr))
    };
    // 16 Y values (two vectors of 8, in order) stored as 16 bytes at `out`.
    let store_y = |out: *mut u8, a: __m256i, b: __m256i| {
        let t = _mm256_permute4x64_epi64::<0xD8>(_mm256_packus_epi32(a, b));
        let t = _mm256_permute4x64_epi64::<0x08>(_mm256_packus_epi16(t, t));
        _mm_storeu_si128(out as *mut __m128i, _mm256_castsi256_si128(t));
    };
    // The 8 chroma sums of 16 pixels' two rows (`a` pixels 0–7, `b` 8–15): pairs added, in order.
    let down = |a: __m256i, b: __m256i| {
        let s = _mm256_permute4x64_epi64::<0xD8>(_mm256_hadd_epi32(a, b));
        _mm256_srai_epi32::<2>(_mm256_add_epi32(s, bias))
    };
    let (p0, p1) = (r0.as_ptr(), r1.as_ptr());
    for s in 0..steps {
        let (i, c) = (16 * s, 8 * s);
        let (ya0, cba0, cra0) = ycc(p0.add(3 * i));
        let (yb0, cbb0, crb0) = ycc(p0.add(3 * i + 24));
        let (ya1, cba1, cra1) = ycc(p1.add(3 * i));
        let (yb1, cbb1, crb1) = ycc(p1.add(3 * i + 24));
        store_y(y0.as_mut_ptr().add(i), ya0, yb0);
        store_y(y1.as_mut_ptr().add(i), ya1, yb1);
        let cbs = down(_mm256_add_epi32(cba0, cba1), _mm256_add_epi32(cbb0, cbb1));
        let crs = down(_mm256_add_epi32(cra0, cra1), _mm256_add_epi32(crb0, crb1));
        let t = _mm256_permute4x64_epi64::<0xD8>(_mm256_packus_epi32(cbs, crs));
        let t = _mm256_packus_epi16(t, t);
        _mm_storel_epi64(cb.as_mut_ptr().add(c) as *mut __m128i, _mm256_castsi256_si128(t));
        _mm_storel_epi64(cr.as_mut_ptr().add(c) as *mut __m128i, _mm256_extracti128_si256::<1>(t));
    }
    AVX2_PAIRS.fetch_add(steps as u64, std::sync::atomic::Ordering::Relaxed);
    8 * steps
}

thread_local! {
    /// Two restored RGB8 rows per worker thread, reused (the per-frame path allocates nothing
    /// once every thread has seen the widest view).
    static ROWS: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) };
}

/// Checks that `dst` holds exactly the planes of `layout`.
fn check_planes(layout: Yuv420Layout, dst: &[u8]) -> Result<()> {
    if dst.len() != layout.len() {
        return Err(Error::BadImage {
            what: format!(
                "YUV 4:2:0 planes of {}x{} take {} bytes (Y {}x{}, Cb and Cr {}x{} each), got {}",
                layout.width,
                layout.height,
                layout.len(),
                layout.y_width(),
                layout.y_height(),
                layout.c_width(),
                layout.c_height(),
                dst.len()
            ),
        });
    }
    Ok(())
}

/// Writes image row `j` as packed RGB8 into the buffer.
type FillRow<'a> = dyn Fn(usize, &mut [u8]) + Sync + 'a;

/// Fills each pair of image rows `2k`, `2k + 1` with `fill_row` (below the last row, `r1` is a
/// copy of `r0`, as libjpeg repeats the last row) and converts the pair into the planes.
fn planes_by_pairs(layout: Yuv420Layout, dst: &mut [u8], path: Path, fill_row: &FillRow) {
    let (w, h) = (layout.width as usize, layout.height as usize);
    if w == 0 || h == 0 {
        return;
    }
    let (yw, cw) = (layout.y_width(), layout.c_width());
    let (yp, cbp, crp) = layout.split_mut(dst);
    let one = |k: usize, y: &mut [u8], cb: &mut [u8], cr: &mut [u8]| {
        ROWS.with(|rows| {
            let mut rows = rows.borrow_mut();
            rows.resize(6 * w, 0);
            let (r0, r1) = rows.split_at_mut(3 * w);
            fill_row(2 * k, r0);
            if 2 * k + 1 < h {
                fill_row(2 * k + 1, r1);
            } else {
                r1.copy_from_slice(r0);
            }
            let (y0, y1) = y.split_at_mut(yw);
            pair(path, r0, r1, y0, y1, cb, cr);
        });
    };
    let task = |t: usize, (y, (cb, cr)): (&mut [u8], (&mut [u8], &mut [u8]))| {
        let pairs = y.chunks_mut(2 * yw).zip(cb.chunks_mut(cw).zip(cr.chunks_mut(cw)));
        for (r, (y, (cb, cr))) in pairs.enumerate() {
            one(t * PAIRS_PER_TASK + r, y, cb, cr);
        }
    };
    let (ny, nc) = (2 * yw * PAIRS_PER_TASK, cw * PAIRS_PER_TASK);
    if w * h < PARALLEL_MIN_PIXELS {
        yp.chunks_mut(ny)
            .zip(cbp.chunks_mut(nc).zip(crp.chunks_mut(nc)))
            .enumerate()
            .for_each(|(t, c)| task(t, c));
    } else {
        yp.par_chunks_mut(ny)
            .zip(cbp.par_chunks_mut(nc).zip(crp.par_chunks_mut(nc)))
            .enumerate()
            .for_each(|(t, c)| task(t, c));
    }
}

/// Remaps `src` (RGB8 or YUYV) through `map` straight into YUV 4:2:0 planes (`dst`, laid out as
/// [`Yuv420Layout`] of the map's output size): the planes libjpeg-turbo computes from what
/// [`crate::remap`] writes as RGB8 (module docs).
pub fn remap_yuv420(
    src: &ImageRef,
    map: MapRef,
    interp: Interp,
    fill: [u8; 3],
    dst: &mut [u8],
) -> Result<()> {
    remap_yuv420_with(src, map, interp, fill, dst, Path::Best)
}

/// [`remap_yuv420`] with an explicit kernel choice (the remap's and the conversion's).
pub fn remap_yuv420_with(
    src: &ImageRef,
    map: MapRef,
    interp: Interp,
    fill: [u8; 3],
    dst: &mut [u8],
    path: Path,
) -> Result<()> {
    check_source(src, map)?;
    if !matches!(src.format, PixelFormat::Rgb8 | PixelFormat::Yuyv) {
        return Err(Error::BadImage {
            what: format!("cannot remap {:?} into YUV 4:2:0 planes (RGB8 and YUYV sources only)", src.format),
        });
    }
    let g = map.geometry();
    let layout = Yuv420Layout { width: g.width, height: g.height };
    check_planes(layout, dst)?;
    let rows = Rows::rgb(src, map, interp, fill, path);
    planes_by_pairs(layout, dst, path, &|j, out| rows.row(j, out));
    Ok(())
}

/// Converts a packed RGB8 image (`width × height`, rows of `3 · width` bytes) into YUV 4:2:0
/// planes (`dst`, laid out as [`Yuv420Layout`]) exactly as libjpeg-turbo's compressor does.
pub fn yuv420_from_rgb(rgb: &[u8], width: u32, height: u32, dst: &mut [u8]) -> Result<()> {
    let layout = Yuv420Layout { width, height };
    let (w, h) = (width as usize, height as usize);
    if rgb.len() != 3 * w * h {
        return Err(Error::BadImage {
            what: format!("RGB8 {width}x{height} takes {} bytes, got {}", 3 * w * h, rgb.len()),
        });
    }
    check_planes(layout, dst)?;
    planes_by_pairs(layout, dst, Path::Best, &|j, out| out.copy_from_slice(&rgb[3 * j * w..3 * (j + 1) * w]));
    Ok(())
}
