//! Measuring what accuracy costs: geometric error of a map against the exact `f64` model, a
//! reference restoration (exact `f64` coordinates, `f64` bicubic weights), and PSNR on valid
//! pixels. Used by `mirrorview bench accuracy` and docs/accuracy-vs-time.md.

use rayon::prelude::*;

use crate::image::{ImageRef, PixelFormat};
use crate::map::{FixedMap, FloatMap, MapBuilder, SubMap};
use crate::remap::MapRef;

/// Geometric error of a map against the exact model over the pixels valid in both.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct GeometricError {
    /// Largest coordinate error (px, max over x and y).
    pub max_px: f64,
    /// Root mean square of the per-pixel error (px, Euclidean).
    pub rms_px: f64,
    /// Pixels valid in the exact model.
    pub valid: usize,
    /// Pixels whose validity differs between map and model.
    pub validity_mismatch: usize,
}

/// The coordinate a map stands for at output pixel `k = j·width + i`.
fn map_coord(map: MapRef, k: usize, i: u32, j: u32) -> Option<[f64; 2]> {
    match map {
        MapRef::Float(FloatMap { map_x, map_y, .. }) => {
            (map_x[k] != -1.0 || map_y[k] != -1.0).then(|| [f64::from(map_x[k]), f64::from(map_y[k])])
        }
        MapRef::Fixed(m @ FixedMap { .. }) => m.coord(k),
        MapRef::Sub(m @ SubMap { .. }) => m.coord(i, j),
    }
}

/// Compares `map` with the exact coordinates of `builder`'s view.
pub fn geometric_error(builder: &MapBuilder, map: MapRef) -> GeometricError {
    let g = builder.geometry();
    let w = g.width as usize;
    let (max, sum2, valid, mismatch) = (0..g.height)
        .into_par_iter()
        .map(|j| {
            let mut acc = (0f64, 0f64, 0usize, 0usize);
            for i in 0..g.width {
                let k = j as usize * w + i as usize;
                match (builder.exact(i, j), map_coord(map, k, i, j)) {
                    (Some(e), Some(c)) => {
                        let (dx, dy) = ((c[0] - e[0]).abs(), (c[1] - e[1]).abs());
                        acc.0 = acc.0.max(dx.max(dy));
                        acc.1 += dx * dx + dy * dy;
                        acc.2 += 1;
                    }
                    (None, None) => {}
                    (e, _) => {
                        acc.2 += usize::from(e.is_some());
                        acc.3 += 1;
                    }
                }
            }
            acc
        })
        .reduce(|| (0.0, 0.0, 0, 0), |a, b| (a.0.max(b.0), a.1 + b.1, a.2 + b.2, a.3 + b.3));
    GeometricError {
        max_px: max,
        rms_px: (sum2 / valid.max(1) as f64).sqrt(),
        valid,
        validity_mismatch: mismatch,
    }
}

/// The reference restoration: exact `f64` coordinates and `f64` bicubic weights (border = fill),
/// RGB8 source → RGB8; invalid pixels get `fill`. Also returns the validity mask.
pub fn reference_bicubic(builder: &MapBuilder, src: &ImageRef, fill: [u8; 3]) -> (Vec<u8>, Vec<bool>) {
    assert_eq!(src.format, PixelFormat::Rgb8, "the reference restores RGB8");
    let g = builder.geometry();
    let (w, h) = (g.width as usize, g.height as usize);
    let mut out = vec![0u8; 3 * w * h];
    let mut valid = vec![false; w * h];
    let tap = |x: i64, y: i64, c: usize| -> f64 {
        if x < 0 || y < 0 || x >= i64::from(src.width) || y >= i64::from(src.height) {
            f64::from(fill[c])
        } else {
            f64::from(src.data[y as usize * src.stride + 3 * x as usize + c])
        }
    };
    out.par_chunks_mut(3 * w).zip(valid.par_chunks_mut(w)).enumerate().for_each(|(j, (row, vrow))| {
        for i in 0..w {
            let px = &mut row[3 * i..3 * i + 3];
            let Some([x, y]) = builder.exact(i as u32, j as u32) else {
                px.copy_from_slice(&fill);
                continue;
            };
            vrow[i] = true;
            let (xf, yf) = (x.floor(), y.floor());
            let wx = cubic_weights_f64(x - xf);
            let wy = cubic_weights_f64(y - yf);
            for (c, p) in px.iter_mut().enumerate() {
                let mut acc = 0.0;
                for (jj, wyj) in wy.iter().enumerate() {
                    for (ii, wxi) in wx.iter().enumerate() {
                        acc += wyj * wxi * tap(xf as i64 - 1 + ii as i64, yf as i64 - 1 + jj as i64, c);
                    }
                }
                *p = acc.round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    (out, valid)
}

/// Keys' weights in `f64` (the same polynomial as [`cubic_weights`]).
fn cubic_weights_f64(t: f64) -> [f64; 4] {
    let a = -0.75;
    let w0 = ((a * (t + 1.0) - 5.0 * a) * (t + 1.0) + 8.0 * a) * (t + 1.0) - 4.0 * a;
    let w1 = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0;
    let w2 = ((a + 2.0) * (1.0 - t) - (a + 3.0)) * (1.0 - t) * (1.0 - t) + 1.0;
    [w0, w1, w2, 1.0 - w0 - w1 - w2]
}

/// PSNR (dB) of `a` against `b` (RGB8) over the pixels where `mask` is set; `inf` when equal.
pub fn psnr_rgb(a: &[u8], b: &[u8], mask: &[bool]) -> f64 {
    let (mut se, mut n) = (0f64, 0usize);
    for ((pa, pb), &m) in a.chunks_exact(3).zip(b.chunks_exact(3)).zip(mask) {
        if m {
            for c in 0..3 {
                let d = f64::from(pa[c]) - f64::from(pb[c]);
                se += d * d;
            }
            n += 3;
        }
    }
    if se == 0.0 {
        return f64::INFINITY;
    }
    10.0 * (255.0 * 255.0 / (se / n as f64)).log10()
}

/// PSNR (dB) of the `width × height` plane `got` (rows `got_stride` bytes apart: a decoder's
/// padded rows) against `want` (rows packed); `inf` when equal. The video benchmark's measure on
/// Y planes.
pub fn psnr_plane(got: &[u8], got_stride: usize, want: &[u8], width: usize, height: usize) -> f64 {
    let mut se = 0f64;
    for y in 0..height {
        let row = &got[y * got_stride..y * got_stride + width];
        for (a, b) in row.iter().zip(&want[y * width..(y + 1) * width]) {
            let d = f64::from(*a) - f64::from(*b);
            se += d * d;
        }
    }
    if se == 0.0 {
        return f64::INFINITY;
    }
    10.0 * (255.0 * 255.0 / (se / (width * height) as f64)).log10()
}

/// Mean SSIM (Wang et al. 2004) of `a` against `b` (RGB8, `width` wide) on luma, over 7×7 box
/// windows whose 49 pixels are all set in `mask`; `None` when no window qualifies. Constants
/// `C1 = (0.01·255)²`, `C2 = (0.03·255)²`.
pub fn ssim_rgb(a: &[u8], b: &[u8], width: usize, mask: &[bool]) -> Option<f64> {
    let luma = |img: &[u8]| -> Vec<f64> {
        img.chunks_exact(3)
            .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
            .collect()
    };
    ssim_luma(&luma(a), &luma(b), width, mask)
}

/// Mean SSIM of the plane `got` (rows `got_stride` bytes apart) against `want` (rows packed),
/// `width` × `height`, over every 7×7 box window, as [`ssim_rgb`] computes it on luma: for a
/// decoded video's Y plane against the Y plane encoded.
pub fn ssim_plane(got: &[u8], got_stride: usize, want: &[u8], width: usize, height: usize) -> Option<f64> {
    let la: Vec<f64> = (0..height)
        .flat_map(|y| got[y * got_stride..y * got_stride + width].iter().map(|&v| f64::from(v)))
        .collect();
    let lb: Vec<f64> = want[..width * height].iter().map(|&v| f64::from(v)).collect();
    ssim_luma(&la, &lb, width, &vec![true; width * height])
}

/// Mean SSIM of two luma planes (rows packed, `width` wide) over the 7×7 windows inside `mask`.
fn ssim_luma(la: &[f64], lb: &[f64], width: usize, mask: &[bool]) -> Option<f64> {
    const R: usize = 3;
    let height = mask.len() / width;
    let (c1, c2) = ((0.01f64 * 255.0).powi(2), (0.03f64 * 255.0).powi(2));
    let (sum, n) = (R..height.saturating_sub(R))
        .into_par_iter()
        .map(|j| {
            let mut acc = (0f64, 0usize);
            'win: for i in R..width.saturating_sub(R) {
                let (mut sa, mut sb, mut saa, mut sbb, mut sab) = (0f64, 0f64, 0f64, 0f64, 0f64);
                for y in j - R..=j + R {
                    for x in i - R..=i + R {
                        let k = y * width + x;
                        if !mask[k] {
                            continue 'win;
                        }
                        let (p, q) = (la[k], lb[k]);
                        sa += p;
                        sb += q;
                        saa += p * p;
                        sbb += q * q;
                        sab += p * q;
                    }
                }
                let m = ((2 * R + 1) * (2 * R + 1)) as f64;
                let (ma, mb) = (sa / m, sb / m);
                let (va, vb, cov) = (saa / m - ma * ma, sbb / m - mb * mb, sab / m - ma * mb);
                acc.0 +=
                    ((2.0 * ma * mb + c1) * (2.0 * cov + c2)) / ((ma * ma + mb * mb + c1) * (va + vb + c2));
                acc.1 += 1;
            }
            acc
        })
        .reduce(|| (0.0, 0), |x, y| (x.0 + y.0, x.1 + y.1));
    (n > 0).then(|| sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::cubic_weights;

    /// The plane's SSIM is the RGB one's on a gray picture (R = G = B = Y, so luma is Y up to
    /// rounding of the coefficients, which sum to 1), row padding skipped; identical planes give
    /// 1; a shifted copy less.
    #[test]
    fn plane_ssim_is_the_rgb_ssim_of_gray() {
        let (w, h) = (40usize, 30usize);
        let a: Vec<u8> = (0..w * h).map(|k| ((k * 7 + k / w * 13) % 251) as u8).collect();
        let b: Vec<u8> = a.iter().map(|&v| v.saturating_add(9) / 2 + 40).collect();
        let gray = |p: &[u8]| p.iter().flat_map(|&v| [v, v, v]).collect::<Vec<u8>>();
        let want = ssim_rgb(&gray(&a), &gray(&b), w, &vec![true; w * h]).unwrap();
        let stride = w + 5;
        let padded: Vec<u8> =
            (0..h).flat_map(|y| a[y * w..(y + 1) * w].iter().copied().chain([0; 5])).collect();
        let got = ssim_plane(&padded, stride, &b, w, h).unwrap();
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        assert!(got < 0.99);
        assert!((ssim_plane(&a, w, &a, w, h).unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn f64_weights_match_f32_weights() {
        for k in 0..32 {
            let t = f64::from(k) / 32.0;
            let (a, b) = (cubic_weights_f64(t), cubic_weights(t as f32));
            for i in 0..4 {
                assert!((a[i] - f64::from(b[i])).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn ssim_is_one_for_equal_images_and_drops_with_noise() {
        let (w, h) = (32usize, 24usize);
        let a: Vec<u8> = (0..w * h * 3).map(|k| ((k * 37) % 251) as u8).collect();
        let mask = vec![true; w * h];
        assert!((ssim_rgb(&a, &a, w, &mask).unwrap() - 1.0).abs() < 1e-12);
        let b: Vec<u8> = a.iter().enumerate().map(|(k, &v)| v.wrapping_add((k % 7) as u8 * 9)).collect();
        assert!(ssim_rgb(&a, &b, w, &mask).unwrap() < 0.99);
        assert!(ssim_rgb(&a, &a, w, &vec![false; w * h]).is_none());
    }

    #[test]
    fn psnr_of_equal_images_is_infinite() {
        let a = [10u8, 20, 30, 40, 50, 60];
        assert_eq!(psnr_rgb(&a, &a, &[true, true]), f64::INFINITY);
        let b = [11u8, 20, 30, 40, 50, 60];
        let p = psnr_rgb(&a, &b, &[true, true]);
        assert!((p - 10.0 * (255.0f64 * 255.0 * 6.0).log10()).abs() < 1e-9);
        assert_eq!(psnr_rgb(&a, &b, &[false, true]), f64::INFINITY);
    }

    /// A 2×2 plane read from rows 3 bytes apart (the padding byte ignored): equal → inf; one
    /// sample off by 1 → 10·log10(255²·4).
    #[test]
    fn psnr_of_a_plane_skips_the_row_padding() {
        let want = [10u8, 20, 30, 40];
        let got = [10u8, 20, 99, 30, 40, 99];
        assert_eq!(psnr_plane(&got, 3, &want, 2, 2), f64::INFINITY);
        let got = [11u8, 20, 0, 30, 40, 0];
        let p = psnr_plane(&got, 3, &want, 2, 2);
        assert!((p - 10.0 * (255.0f64 * 255.0 * 4.0).log10()).abs() < 1e-9, "{p}");
    }
}
