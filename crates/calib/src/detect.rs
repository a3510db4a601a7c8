//! Finding a checkerboard's inner corners in a camera image through the mirror.
//!
//! The camera sees a board curved, mirrored, squeezed about 5:1 across on the cylinder and cut by
//! the seam where the scale changes abruptly, so corners are neither found nor ordered in the
//! camera image itself. Instead:
//! 1. The image is resampled into a Mercator panorama through the config's model of the unit
//!    (the initial guess): there the board looks like a perspective view of a plane (conformal,
//!    continuous across the seam; the guess's error only bends it slightly).
//! 2. X-corners are found there: saddle points of the smoothed image (`−det H`, non-maximum
//!    suppression), kept when a circle around them crosses dark/light exactly four times.
//! 3. A grid is grown from a seed whose four nearest corners form a cross, by predicting each next
//!    corner from the two before it (or the parallelogram of its neighbours).
//! 4. The grid is mapped back to camera pixels through the same model, and each corner refined
//!    in two steps, both in a rectified patch (a gnomonic view centred on the corner's direction,
//!    where the board's edges are straight lines through the corner again):
//!    - the gradient-orthogonality condition (every gradient in a window around a corner is
//!      orthogonal to the vector from the corner, the condition OpenCV's `cornerSubPix` solves)
//!      on the patch resampled from the camera image, on a window shaped by the corner's
//!      neighbours, so it is as wide as the squares in each direction: within ~0.05 px, but
//!      locked to the pixel grid by the interpolation (its answer is pulled toward pixel
//!      centres) and biased where the window crosses the seam;
//!    - from there, a model of the corner fitted to the camera pixels themselves
//!      (`fit_corner`): two straight edges in the patch, a blurred X-pattern, integrated over
//!      each pixel's footprint traced through the model — nothing interpolated, and the
//!      footprint changes across the seam as the pixels' own do (0.009 px RMS on the 12
//!      calibration views through the unit's model, against 0.058 px for the first step alone).
//! 5. Ordering (stated): corner `(i, j)` of the board, `i` along its `cols`, `j` along its
//!    `rows`, index `j·cols + i`, the first corner the one whose squares `(0,0)` and `(−1,−1)`
//!    are black; a board with `cols + rows` odd has only one such order with the printed face
//!    toward the mirror (the mirror reverses handedness: in the panorama, which shows the scene as
//!    the mirror does, `(corner(1,0) − corner(0,0)) × (corner(0,1) − corner(0,0)) > 0`).

use mirrorview_optics::{dir_from_lon_lat, Rig, Solved, Target, Warm};
use rayon::prelude::*;

use crate::error::{Error, Result};

/// A checkerboard target: `cols × rows` inner corners, `square_mm` squares.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Checkerboard {
    /// Inner corners along the board's x.
    pub cols: u32,
    /// Inner corners along the board's y.
    pub rows: u32,
    /// Square size (mm).
    pub square_mm: f64,
}

impl Checkerboard {
    /// Parses `checkerboard:COLSxROWS:SQUARE_MM` (inner corners), e.g. `checkerboard:7x4:30`.
    pub fn parse(spec: &str) -> Result<Checkerboard> {
        let bad = |why: &str| Error::BadTarget { spec: spec.to_owned(), why: why.to_owned() };
        let rest =
            spec.strip_prefix("checkerboard:").ok_or_else(|| bad("must start with `checkerboard:`"))?;
        let (size, square) =
            rest.split_once(':').ok_or_else(|| bad("expected checkerboard:COLSxROWS:SQUARE_MM"))?;
        let (c, r) = size.split_once(['x', 'X']).ok_or_else(|| bad("COLSxROWS, e.g. 7x4 (inner corners)"))?;
        let parse_n = |s: &str, what: &str| -> Result<u32> {
            match s.trim().parse::<u32>() {
                Ok(n) if (3..=64).contains(&n) => Ok(n),
                _ => Err(bad(&format!("{what} {s:?}: inner corners, an integer in 3..=64"))),
            }
        };
        let (cols, rows) = (parse_n(c, "COLS")?, parse_n(r, "ROWS")?);
        if (cols + rows) % 2 == 0 {
            return Err(bad(&format!(
                "{cols}x{rows}: COLS + ROWS must be odd (one even, one odd), else the board looks the same turned by 180° and its corners cannot be ordered"
            )));
        }
        let square_mm = match square.trim().parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 && v <= 1000.0 => v,
            _ => return Err(bad(&format!("SQUARE_MM {square:?}: in (0, 1000] mm"))),
        };
        Ok(Checkerboard { cols, rows, square_mm })
    }

    /// Number of inner corners.
    pub fn corners(&self) -> usize {
        (self.cols * self.rows) as usize
    }

    /// Corner `k` (index `j·cols + i`) in the board's frame (mm, z = 0).
    pub fn point(&self, k: usize) -> [f64; 2] {
        let c = self.cols as usize;
        [(k % c) as f64 * self.square_mm, (k / c) as f64 * self.square_mm]
    }
}

/// A grey image (`f32`, 0–255), row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Pixels.
    pub data: Vec<f32>,
}

impl Gray {
    /// From packed RGB8 (Rec. 601 luma).
    pub fn from_rgb(width: usize, height: usize, rgb: &[u8]) -> Gray {
        let data = rgb
            .chunks_exact(3)
            .map(|p| 0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2]))
            .collect();
        Gray { width, height, data }
    }

    /// The image's own range of grey: its 99th percentile less its 1st (over at most 2¹⁶
    /// evenly spaced pixels), so a few hot or dead pixels do not set it. The detectors'
    /// contrast thresholds are fractions of it ([`X_CONTRAST`], the outline's): an image
    /// exposed darker, or with a smaller gain, is detected as the same image brighter.
    pub fn spread(&self) -> f64 {
        let step = (self.data.len() >> 16).max(1);
        let mut v: Vec<f32> = self.data.iter().step_by(step).copied().filter(|v| v.is_finite()).collect();
        if v.is_empty() {
            return 0.0;
        }
        let n = v.len() - 1;
        let hi = *v.select_nth_unstable_by(n * 99 / 100, f32::total_cmp).1;
        let lo = *v.select_nth_unstable_by(n / 100, f32::total_cmp).1;
        f64::from(hi - lo)
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample at `(x, y)` (pixel centres at integers); `None` outside.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0 && x <= (self.width - 1) as f64 && y <= (self.height - 1) as f64) {
            return None;
        }
        let (x0, y0) = ((x as usize).min(self.width - 2), (y as usize).min(self.height - 2));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let a = f64::from(self.at(x0, y0)) * (1.0 - fx) + f64::from(self.at(x0 + 1, y0)) * fx;
        let b = f64::from(self.at(x0, y0 + 1)) * (1.0 - fx) + f64::from(self.at(x0 + 1, y0 + 1)) * fx;
        Some(a * (1.0 - fy) + b * fy)
    }
}

/// Panorama resolution (pixels per degree of longitude; Mercator is conformal, so also of
/// latitude at the equator): about twice the camera's across the cylinder at 720p, a 30 mm square
/// at 450 mm is ~23 px.
const PANO_PX_PER_DEG: f64 = 6.0;
/// Panorama extent: longitude and latitude (degrees), a little beyond the paper's mirror.
const PANO_LON_DEG: f64 = 115.0;
const PANO_LAT_DEG: [f64; 2] = [-75.0, 30.0];

/// The camera pixel of every panorama pixel through one model of the unit (shared by all images
/// of a calibration: built once).
pub struct Panorama {
    width: usize,
    height: usize,
    y_top: f64,
    /// Mercator y per row step, longitude per column step (radians).
    step: f64,
    lon0: f64,
    coords: Vec<[f32; 2]>,
}

fn mercator_y(lat: f64) -> f64 {
    lat.tan().asinh()
}

impl Panorama {
    /// Builds the panorama's map through `rig` (in parallel over rows).
    pub fn new(rig: &Rig) -> Panorama {
        let step = (1.0 / PANO_PX_PER_DEG).to_radians();
        let lon0 = -PANO_LON_DEG.to_radians();
        let width = (2.0 * PANO_LON_DEG * PANO_PX_PER_DEG).round() as usize;
        let y_top = mercator_y(PANO_LAT_DEG[1].to_radians());
        let height = ((y_top - mercator_y(PANO_LAT_DEG[0].to_radians())) / step).round() as usize;
        let mut coords = vec![[-1.0f32; 2]; width * height];
        coords.par_chunks_mut(width).enumerate().for_each(|(j, row)| {
            let mut warm = Warm::default();
            for (i, c) in row.iter_mut().enumerate() {
                let d = pano_dir(lon0, y_top, step, i as f64, j as f64);
                if let Solved::Pixel(_, [u, v]) = rig.solve_target(Target::Direction(d), &mut warm) {
                    *c = [u as f32, v as f32];
                }
            }
        });
        Panorama { width, height, y_top, step, lon0, coords }
    }

    /// The panorama row of the seam between the cylinder and the bowl in the model it was built
    /// through (latitude 0 seen from F: the cylinder sees upward directions, the bowl downward).
    pub fn seam_row(&self) -> f64 {
        self.y_top / self.step - 0.5
    }

    /// Resamples the camera image (bilinear); 0 where the mirror is not seen.
    fn resample(&self, img: &Gray) -> Gray {
        let data = self
            .coords
            .par_iter()
            .map(
                |&[u, v]| {
                    if u < 0.0 {
                        0.0
                    } else {
                        img.sample(f64::from(u), f64::from(v)).unwrap_or(0.0) as f32
                    }
                },
            )
            .collect();
        Gray { width: self.width, height: self.height, data }
    }
}

/// Direction of panorama position `(x, y)`: longitude increasing with x (the mirror's own
/// handedness), Mercator y decreasing downward.
fn pano_dir(lon0: f64, y_top: f64, step: f64, x: f64, y: f64) -> mirrorview_optics::Vec3 {
    let lon = lon0 + (x + 0.5) * step;
    let lat = (y_top - (y + 0.5) * step).sinh().atan();
    dir_from_lon_lat(lon, lat)
}

/// Separable Gaussian blur (σ in pixels, kernel ±3σ, edges clamped).
fn blur(img: &Gray, sigma: f64) -> Gray {
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let sum: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / sum).collect();
    let (w, h) = (img.width as isize, img.height as isize);
    let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
        let mut out = vec![0.0f32; src.len()];
        out.par_chunks_mut(w as usize).enumerate().for_each(|(y, row)| {
            let y = y as isize;
            for (x, o) in row.iter_mut().enumerate() {
                let x = x as isize;
                let mut acc = 0.0;
                for (t, kv) in k.iter().enumerate() {
                    let d = t as isize - r;
                    let (sx, sy) =
                        if horizontal { ((x + d).clamp(0, w - 1), y) } else { (x, (y + d).clamp(0, h - 1)) };
                    acc += kv * src[(sy * w + sx) as usize];
                }
                *o = acc;
            }
        });
        out
    };
    let tmp = pass(&img.data, true);
    Gray { width: img.width, height: img.height, data: pass(&tmp, false) }
}

/// An X-corner candidate in the panorama.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    p: [f64; 2],
    score: f32,
}

/// An X-corner's ring must span this fraction of the panorama's own range of grey
/// ([`Gray::spread`]) from its darkest to its lightest sample: 29 grey levels on the simulated
/// unit's frames, whose panoramas spread over 235 (it was a fixed 30, which found no corner at
/// all in a frame exposed 12 times darker).
pub const X_CONTRAST: f64 = 0.125;

/// The least range of grey ([`Gray::spread`]) an image must show for a board to be looked for:
/// below it the contrast thresholds, fractions of the range, would take noise for corners.
pub const MIN_SPREAD: f64 = 8.0;

/// Saddle points of the smoothed panorama that look like a checkerboard's X.
fn candidates(pano: &Gray) -> Vec<Candidate> {
    let s = blur(pano, 1.5);
    let min_contrast = X_CONTRAST * pano.spread();
    let (w, h) = (s.width, s.height);
    let mut resp = vec![0.0f32; w * h];
    resp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        if y < 1 || y + 1 >= h {
            return;
        }
        for (x, r) in row.iter_mut().enumerate().take(w - 1).skip(1) {
            let c = s.at(x, y);
            let ixx = s.at(x + 1, y) - 2.0 * c + s.at(x - 1, y);
            let iyy = s.at(x, y + 1) - 2.0 * c + s.at(x, y - 1);
            let ixy =
                0.25 * (s.at(x + 1, y + 1) - s.at(x + 1, y - 1) - s.at(x - 1, y + 1) + s.at(x - 1, y - 1));
            *r = (ixy * ixy - ixx * iyy).max(0.0);
        }
    });
    let max = resp.iter().copied().fold(0.0f32, f32::max);
    if !(max > 0.0) {
        return Vec::new();
    }
    let thresh = 0.05 * max;
    const NMS: usize = 3;
    const RING: f64 = 4.0;
    let margin = NMS.max(RING.ceil() as usize + 1);
    let mut out = Vec::new();
    for y in margin..h.saturating_sub(margin) {
        for x in margin..w.saturating_sub(margin) {
            let r = resp[y * w + x];
            if r < thresh {
                continue;
            }
            let mut is_max = true;
            'n: for yy in y - NMS..=y + NMS {
                for xx in x - NMS..=x + NMS {
                    let o = resp[yy * w + xx];
                    if o > r || (o == r && (yy, xx) < (y, x)) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if !is_max || !is_x_corner(&s, x as f64, y as f64, RING, min_contrast) {
                continue;
            }
            // Sub-pixel: the peak of a parabola through the response in each direction.
            let peak = |a: f32, b: f32, c: f32| {
                let d = a - 2.0 * b + c;
                if d < 0.0 {
                    (0.5 * (a - c) / d).clamp(-0.5, 0.5) as f64
                } else {
                    0.0
                }
            };
            let dx = peak(resp[y * w + x - 1], r, resp[y * w + x + 1]);
            let dy = peak(resp[(y - 1) * w + x], r, resp[(y + 1) * w + x]);
            out.push(Candidate { p: [x as f64 + dx, y as f64 + dy], score: r });
        }
    }
    out
}

/// A circle of radius `r` around `(x, y)` crosses between dark and light exactly four times,
/// spanning `min_contrast` or more.
fn is_x_corner(s: &Gray, x: f64, y: f64, r: f64, min_contrast: f64) -> bool {
    const N: usize = 32;
    let vals: Vec<f64> = (0..N)
        .filter_map(|k| {
            let a = k as f64 * std::f64::consts::TAU / N as f64;
            s.sample(x + r * a.cos(), y + r * a.sin())
        })
        .collect();
    if vals.len() < N {
        return false;
    }
    let (lo, hi) = vals.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    if !(hi - lo >= min_contrast) {
        return false;
    }
    let mid = 0.5 * (lo + hi);
    let mut changes = 0;
    for k in 0..N {
        if (vals[k] > mid) != (vals[(k + 1) % N] > mid) {
            changes += 1;
        }
    }
    changes == 4
}

/// A grid of panorama points indexed `(a, b)`, grown from a seed. Ordered maps and sets here:
/// the growth visits the known points in their order, and which candidate a prediction takes
/// can depend on it — with a hash map's per-process order the same image gave different grids
/// from run to run (a 10-view calibration diverged in one run of four).
struct Grid {
    pts: std::collections::BTreeMap<(i32, i32), [f64; 2]>,
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}
fn add(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] + b[0], a[1] + b[1]]
}
fn len(a: [f64; 2]) -> f64 {
    a[0].hypot(a[1])
}
fn cross2(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn nearest(
    cands: &[Candidate],
    p: [f64; 2],
    radius: f64,
    used: &std::collections::BTreeSet<usize>,
) -> Option<usize> {
    let mut best = None;
    let mut best_d = radius;
    for (k, c) in cands.iter().enumerate() {
        let d = len(sub(c.p, p));
        if d < best_d && !used.contains(&k) {
            best_d = d;
            best = Some(k);
        }
    }
    best
}

/// The grid grown from seed `s`, if its four nearest candidates form a cross.
fn grow(cands: &[Candidate], s: usize) -> Option<Grid> {
    let p0 = cands[s].p;
    let mut near: Vec<(f64, usize)> =
        cands.iter().enumerate().filter(|&(k, _)| k != s).map(|(k, c)| (len(sub(c.p, p0)), k)).collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    let near_idx: Vec<usize> = near.iter().take(4).map(|&(_, k)| k).collect();
    let near: Vec<[f64; 2]> = near_idx.iter().map(|&k| sub(cands[k].p, p0)).collect();
    if near.len() < 4 {
        return None;
    }
    // Pair each with its most opposite.
    let e1 = near[0];
    let (opp1, _) = near[1..]
        .iter()
        .enumerate()
        .map(|(k, v)| (k + 1, (e1[0] * v[0] + e1[1] * v[1]) / (len(e1) * len(*v))))
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let rest: Vec<usize> = (1..4).filter(|&k| k != opp1).collect();
    let (e2, e2o) = (near[rest[0]], near[rest[1]]);
    let cos = |a: [f64; 2], b: [f64; 2]| (a[0] * b[0] + a[1] * b[1]) / (len(a) * len(b));
    if cos(e1, near[opp1]) > -0.8 || cos(e2, e2o) > -0.8 || cos(e1, e2).abs() > 0.8 {
        return None;
    }
    for (a, b) in [(e1, near[opp1]), (e2, e2o)] {
        let r = len(a) / len(b);
        if !(0.5..=2.0).contains(&r) {
            return None;
        }
    }
    let mut pts = std::collections::BTreeMap::new();
    let mut used = std::collections::BTreeSet::new();
    pts.insert((0, 0), p0);
    used.insert(s);
    for (idx, k) in [((1, 0), 0), ((-1, 0), opp1), ((0, 1), rest[0]), ((0, -1), rest[1])] {
        used.insert(near_idx[k]);
        pts.insert(idx, cands[near_idx[k]].p);
    }
    // Grow: predict every free neighbour of a known point, accept the nearest candidate within
    // 0.3 of the local step.
    loop {
        let mut added = false;
        let known: Vec<(i32, i32)> = pts.keys().copied().collect();
        for (a, b) in known {
            for (da, db) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let t = (a + da, b + db);
                if pts.contains_key(&t) {
                    continue;
                }
                let p = pts[&(a, b)];
                let pred = if let Some(&q) = pts.get(&(a - da, b - db)) {
                    // Straight on, with the step's change along the line (perspective).
                    let step = sub(p, q);
                    let step = match pts.get(&(a - 2 * da, b - 2 * db)) {
                        Some(&r) => {
                            let prev = sub(q, r);
                            let ratio = (len(step) / len(prev)).clamp(0.5, 2.0);
                            [step[0] * ratio, step[1] * ratio]
                        }
                        None => step,
                    };
                    Some((add(p, step), len(step)))
                } else {
                    // Parallelogram with a side neighbour.
                    [(db, da), (-db, -da)].iter().find_map(|&(sa, sb)| {
                        let n = pts.get(&(a + sa, b + sb))?;
                        let nt = pts.get(&(a + sa + da, b + sb + db))?;
                        let step = sub(*nt, *n);
                        Some((add(p, step), len(step)))
                    })
                };
                let Some((pred, step)) = pred else { continue };
                if let Some(k) = nearest(cands, pred, 0.3 * step, &used) {
                    used.insert(k);
                    pts.insert(t, cands[k].p);
                    added = true;
                }
            }
        }
        if !added || pts.len() > 64 * 64 {
            break;
        }
    }
    Some(Grid { pts })
}

/// What [`detect`] found: the board's corners in camera pixels, in the stated order.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// The corners refined, camera pixels (distorted sensor coordinates): corner `ids[k]`
    /// (`j·cols + i`) at `k`. A corner whose refinement failed (its window leaves the image or
    /// crosses the mirror's rim) is left out; a board keeps at least [`MIN_CORNERS_FRACTION`]
    /// of its corners or is not found.
    pub corners: Vec<[f64; 2]>,
    /// The board index of each entry of `corners`.
    pub ids: Vec<usize>,
    /// Why each corner left out was (board index, reason).
    pub lost: Vec<(usize, String)>,
    /// Every corner of the board in the detection panorama (board order; for drawing), pixels.
    pub panorama: Vec<[f64; 2]>,
    /// How many corners the model fit placed (`fit_corner`); the others kept the gradient
    /// condition's answer (the fit did not converge or moved too far).
    pub fitted: usize,
    /// Board indices of the corners the grid stage did not find but predicted from their
    /// neighbours (up to [`max_holes`]); each was then refined like the others, or lost.
    pub predicted: Vec<usize>,
}

impl Detection {
    /// The corners (indices) whose refinement window stays clear of the model's seam, with a
    /// margin: where the model is not yet the unit (a first round through the nominal design),
    /// its seam is not the unit's, and a corner refined across it is biased by pixels (2.4 px
    /// at the seam for a unit 0.5° off) while the others are within 0.1 px. The window is
    /// `WINDOW_SQ` squares around the corner; the margin adds a quarter square and 3 panorama
    /// pixels (half a degree, the seam's shift for a 0.5° tilt).
    /// Positions in `corners` (not board indices).
    pub fn clear_of_seam(&self, pano: &Panorama, board: &Checkerboard) -> Vec<usize> {
        let (cols, rows) = (board.cols as usize, board.rows as usize);
        let seam = pano.seam_row();
        let p = &self.panorama;
        (0..self.ids.len())
            .filter(|&pos| {
                let k = self.ids[pos];
                let (i, j) = (k % cols, k / cols);
                let mut square = 0.0f64;
                for (di, dj) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                    let (a, b) = (i as i64 + di, j as i64 + dj);
                    if a >= 0 && b >= 0 && (a as usize) < cols && (b as usize) < rows {
                        square = square.max(len(sub(p[b as usize * cols + a as usize], p[k])));
                    }
                }
                (p[k][1] - seam).abs() > (WINDOW_SQ + 0.25) * square + 3.0
            })
            .collect()
    }
}

/// The least fraction of a board's corners a detection keeps (a board cut by the image's edge
/// or the mirror's rim is used with the corners refined, if at least this many and 8).
pub const MIN_CORNERS_FRACTION: f64 = 0.5;

/// The fewest corners a detection of `board` keeps.
pub fn min_corners(board: &Checkerboard) -> usize {
    ((board.corners() as f64 * MIN_CORNERS_FRACTION).ceil() as usize).max(8).min(board.corners())
}

/// Finds `board` in the camera image `img` through `pano` (the panorama of `rig`, the model the
/// image is resampled through).
pub fn detect(img: &Gray, rig: &Rig, pano: &Panorama, board: &Checkerboard) -> Result<Detection> {
    let spread = img.spread();
    if !(spread >= MIN_SPREAD) {
        return Err(Error::NoBoard {
            why: format!(
                "the image spreads over {spread:.1} grey levels (its 1st to 99th percentile, of 255; {MIN_SPREAD} or more needed): under- or overexposed, or the lens covered?"
            ),
        });
    }
    let p = pano.resample(img);
    let cands = candidates(&p);
    let want = (board.cols as usize, board.rows as usize);
    if cands.len() + max_holes(board) < board.corners() {
        return Err(Error::NoBoard {
            why: format!(
                "{} checkerboard corners seen, a {}x{} board has {}",
                cands.len(),
                want.0,
                want.1,
                board.corners()
            ),
        });
    }
    // Seeds by response; the first grid of the board's size wins; remember the largest otherwise.
    let mut order: Vec<usize> = (0..cands.len()).collect();
    order.sort_by(|&a, &b| cands[b].score.total_cmp(&cands[a].score));
    let mut best: Option<(usize, usize)> = None;
    let mut found = None;
    let mut tried = std::collections::BTreeSet::new();
    for &s in order.iter().take(40) {
        if tried.contains(&s) {
            continue;
        }
        let Some(grid) = grow(&cands, s) else { continue };
        let (amin, amax) =
            grid.pts.keys().fold((i32::MAX, i32::MIN), |(lo, hi), k| (lo.min(k.0), hi.max(k.0)));
        let (bmin, bmax) =
            grid.pts.keys().fold((i32::MAX, i32::MIN), |(lo, hi), k| (lo.min(k.1), hi.max(k.1)));
        let (na, nb) = ((amax - amin + 1) as usize, (bmax - bmin + 1) as usize);
        for k in grid.pts.values() {
            if let Some(idx) = cands.iter().position(|c| c.p == *k) {
                tried.insert(idx);
            }
        }
        // The board's window of the grid: every placement of a cols×rows (or rows×cols) window
        // whose squares' colours are the board's (a grid grown past the board, onto X-like
        // crossings at the mirror's rim, keeps its board part) — first those whose corners are
        // all there, then those missing up to `max_holes` (a corner the candidate stage lost to
        // blur or noise), each hole predicted from its neighbours in the grid (the refinement
        // then finds the corner there, or reports it lost).
        let max_holes = max_holes(board);
        let mut hit = None;
        'holes: for holes in 0..=max_holes {
            for (wa, wb) in [want, (want.1, want.0)] {
                if wa > na || wb > nb {
                    continue;
                }
                for ob in 0..=nb - wb {
                    for oa in 0..=na - wa {
                        let at = |a: i32, b: i32| {
                            grid.pts.get(&(amin + oa as i32 + a, bmin + ob as i32 + b)).copied()
                        };
                        // Which of the window's corners (`b·wa + a`) the grid has.
                        let seen: Vec<bool> = (0..wb as i32)
                            .flat_map(|b| (0..wa as i32).map(move |a| (a, b)))
                            .map(|(a, b)| at(a, b).is_some())
                            .collect();
                        if seen.iter().filter(|s| !**s).count() != holes {
                            continue;
                        }
                        let Some(arr) = fill_window(wa, wb, &at) else { continue };
                        if let Ok(order) = order_corners(&p, board, wa, wb, &arr) {
                            hit = Some((order, arr, seen));
                            break 'holes;
                        }
                    }
                }
            }
        }
        if let Some(h) = hit {
            found = Some(h);
            break;
        }
        if best.is_none_or(|(x, y)| x * y < grid.pts.len()) {
            best = Some((na.min(grid.pts.len()), nb.min(grid.pts.len())));
        }
    }
    let Some((order, arr, seen)) = found else {
        let (a, b) = best.unwrap_or((0, 0));
        return Err(Error::NoBoard {
            why: if a * b > 0 {
                format!(
                    "the largest grid of corners found spans {a}x{b}, not {}x{} (the board partly outside the mirror or hidden?)",
                    want.0, want.1
                )
            } else {
                "no grid of checkerboard corners".to_owned()
            },
        });
    };
    let pano_pts: Vec<[f64; 2]> = order.iter().map(|&k| arr[k]).collect();
    let predicted: Vec<usize> = (0..order.len()).filter(|&i| !seen[order[i]]).collect();
    let refined: Vec<Result<([f64; 2], bool)>> = (0..pano_pts.len())
        .into_par_iter()
        .map(|k| refine_rectified(img, rig, pano, board, &pano_pts, k))
        .collect();
    let (mut corners, mut ids, mut lost, mut fitted) = (Vec::new(), Vec::new(), Vec::new(), 0);
    for (k, r) in refined.into_iter().enumerate() {
        match r {
            Ok((p, f)) => {
                corners.push(p);
                ids.push(k);
                fitted += usize::from(f);
            }
            Err(Error::NoBoard { why }) => lost.push((k, why)),
            Err(e) => lost.push((k, e.to_string())),
        }
    }
    let need = min_corners(board);
    if corners.len() < need {
        return Err(Error::NoBoard {
            why: format!(
                "{} of {} corners refined, at least {need} needed; {}",
                corners.len(),
                pano_pts.len(),
                lost.first()
                    .map_or(String::new(), |(_, why)| why.trim_start_matches("no board found: ").to_owned())
            ),
        });
    }
    Ok(Detection { corners, ids, lost, panorama: pano_pts, fitted, predicted })
}

/// Corners a board's window of the grid may miss and still be taken, predicted from their
/// neighbours: a tenth of the board's, at least 1 (2 of a 7×4 board's 28).
pub fn max_holes(board: &Checkerboard) -> usize {
    (board.corners() / 10).max(1)
}

/// The `wa × wb` window's corners in order (`b·wa + a`), `at(a, b)` giving the grid's where it
/// has one; each missing corner predicted from neighbours that are known (or predicted before
/// it): the middle of the two beside it on a line, else the parallelogram of three around it,
/// else two in a row continued. `None` when a hole has none of these.
fn fill_window(wa: usize, wb: usize, at: &dyn Fn(i32, i32) -> Option<[f64; 2]>) -> Option<Vec<[f64; 2]>> {
    let idx = |a: i32, b: i32| (b as usize) * wa + a as usize;
    let inside = |a: i32, b: i32| a >= 0 && b >= 0 && (a as usize) < wa && (b as usize) < wb;
    let mut arr: Vec<Option<[f64; 2]>> =
        (0..wb as i32).flat_map(|b| (0..wa as i32).map(move |a| (a, b))).map(|(a, b)| at(a, b)).collect();
    // A neighbour of the window's corner (a, b) from the grid, or the window's own prediction.
    let get = |arr: &[Option<[f64; 2]>], a: i32, b: i32| if inside(a, b) { arr[idx(a, b)] } else { at(a, b) };
    loop {
        let holes: Vec<(i32, i32)> = (0..wb as i32)
            .flat_map(|b| (0..wa as i32).map(move |a| (a, b)))
            .filter(|&(a, b)| arr[idx(a, b)].is_none())
            .collect();
        if holes.is_empty() {
            return arr.into_iter().collect();
        }
        let mut filled = false;
        for (a, b) in holes {
            let g = |da: i32, db: i32| get(&arr, a + da, b + db);
            let line = [((1, 0), (-1, 0)), ((0, 1), (0, -1))]
                .iter()
                .find_map(|&(u, v)| Some(mid(g(u.0, u.1)?, g(v.0, v.1)?)));
            let para = || {
                [(1, 1), (1, -1), (-1, 1), (-1, -1)]
                    .iter()
                    .find_map(|&(da, db)| Some(sub(add(g(da, 0)?, g(0, db)?), g(da, db)?)))
            };
            let row = || {
                [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().find_map(|&(da, db)| {
                    let (p1, p2) = (g(da, db)?, g(2 * da, 2 * db)?);
                    Some(sub(add(p1, p1), p2))
                })
            };
            if let Some(q) = line.or_else(para).or_else(row) {
                arr[idx(a, b)] = Some(q);
                filled = true;
            }
        }
        if !filled {
            return None;
        }
    }
}

fn mid(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])]
}

/// Refines corner `k` in a rectified patch of the camera image (see the module docs, step 4): a
/// gnomonic (perspective) view centred on the corner's direction from F, resampled from the
/// camera image through the model, where the board's edges are straight lines through the corner
/// again (the model's error bends them only slightly) and the squares square, on a grid fine
/// enough to keep every camera pixel (≤ 0.35 camera px per sample in every direction); the
/// refined point goes back to the camera through the same model, exactly.
fn refine_rectified(
    img: &Gray,
    rig: &Rig,
    pano: &Panorama,
    board: &Checkerboard,
    pts: &[[f64; 2]],
    k: usize,
) -> Result<([f64; 2], bool)> {
    use mirrorview_optics::Vec3;
    use std::f64::consts::FRAC_1_SQRT_2;
    let (cols, rows) = (board.cols as usize, board.rows as usize);
    let (i, j) = (k % cols, k / cols);
    let dir_of = |q: [f64; 2]| pano_dir(pano.lon0, pano.y_top, pano.step, q[0], q[1]);
    let c = dir_of(pts[k]);
    let up = Vec3::new(0.0, 0.0, 1.0);
    let e1 = up
        .cross(c)
        .normalized()
        .ok_or_else(|| Error::NoBoard { why: format!("corner {k} straight up or down") })?;
    let e2 = c.cross(e1);
    let gn = |d: Vec3| {
        let dc = d.dot(c);
        [d.dot(e1) / dc, d.dot(e2) / dc]
    };
    // Neighbours in the patch (the mirror image in the panorama where one is missing).
    let q = pts[k];
    let nb = |di: isize, dj: isize| -> [f64; 2] {
        let (ii, jj) = (i as isize + di, j as isize + dj);
        let inside = ii >= 0 && jj >= 0 && (ii as usize) < cols && (jj as usize) < rows;
        let p = if inside {
            pts[jj as usize * cols + ii as usize]
        } else {
            let o = pts[(j as isize - dj) as usize * cols + (i as isize - di) as usize];
            add(q, sub(q, o))
        };
        gn(dir_of(p))
    };
    let (r, l, d, u) = (nb(1, 0), nb(-1, 0), nb(0, 1), nb(0, -1));
    let fail = |why: &str| Error::NoBoard { why: format!("corner {k}: {why}") };
    // The camera's stretch at the corner: camera pixels per patch unit, its largest over directions.
    let cam_of = |a: f64, b: f64| -> Option<[f64; 2]> {
        let d = (c + e1 * a + e2 * b).normalized()?;
        rig.solve_target(Target::Direction(d), &mut Warm::default()).pixel()
    };
    let p0 = cam_of(0.0, 0.0).ok_or_else(|| fail("not seen through the model"))?;
    let h = 1e-4;
    let stretch = [[1.0, 0.0], [0.0, 1.0], [FRAC_1_SQRT_2, FRAC_1_SQRT_2], [FRAC_1_SQRT_2, -FRAC_1_SQRT_2]]
        .iter()
        .filter_map(|v| cam_of(h * v[0], h * v[1]).map(|p| len(sub(p, p0)) / h))
        .fold(0.0f64, f64::max);
    if !(stretch > 0.0) {
        return Err(fail("at the mirror's edge"));
    }
    let delta = RECTIFIED_SPACING_PX / stretch;
    // The patch: the window's extent plus a margin, on a grid of spacing `delta`.
    let ext = [r, l, d, u].iter().map(|v| len(*v)).fold(0.0f64, f64::max) * (WINDOW_SQ + 0.15);
    let half = ((ext / delta).ceil() as usize).clamp(4, MAX_PATCH_HALF);
    let delta = delta.max(ext / MAX_PATCH_HALF as f64);
    let n = 2 * half + 1;
    let mut data = vec![0.0f32; n * n];
    for gy in 0..n {
        let mut warm = Warm::default();
        for gx in 0..n {
            let (a, b) = ((gx as f64 - half as f64) * delta, (gy as f64 - half as f64) * delta);
            let Some(dd) = (c + e1 * a + e2 * b).normalized() else { continue };
            let px = rig.solve_target(Target::Direction(dd), &mut warm).pixel();
            let v = px.and_then(|p| img.sample(p[0], p[1]));
            data[gy * n + gx] = v.ok_or_else(|| fail("its window leaves the image"))? as f32;
        }
    }
    let patch = Gray { width: n, height: n, data };
    let to_grid = |v: [f64; 2]| [v[0] / delta, v[1] / delta];
    let centre = [half as f64, half as f64];
    let g = saddle(&patch, centre, to_grid(r), to_grid(l), to_grid(d), to_grid(u))
        .ok_or_else(|| fail("no edges around it to refine on"))?;
    let min_half = [r, l, d, u].iter().map(|v| len(*v)).fold(f64::MAX, f64::min) / delta;
    if !(len(sub(g, centre)) < 0.3 * min_half) {
        return Err(fail("drifted while refining (blurred or occluded?)"));
    }
    let mut at = [(g[0] - half as f64) * delta, (g[1] - half as f64) * delta];
    let frame = Rectified { c, e1, e2 };
    let fit = fit_corner(img, rig, &frame, at, [r, l, d, u], &cam_of)
        .filter(|f| len(sub(*f, at)) < 0.3 * min_half * delta);
    if let Some(f) = fit {
        at = f;
    }
    Ok((cam_of(at[0], at[1]).ok_or_else(|| fail("not seen through the model"))?, fit.is_some()))
}

/// The gnomonic frame of a corner's rectified patch: a direction `d` is at
/// `(d·e1 / d·c, d·e2 / d·c)`.
struct Rectified {
    c: mirrorview_optics::Vec3,
    e1: mirrorview_optics::Vec3,
    e2: mirrorview_optics::Vec3,
}

impl Rectified {
    fn of(&self, d: mirrorview_optics::Vec3) -> Option<[f64; 2]> {
        let dc = d.dot(self.c);
        (dc > 1e-6).then(|| [d.dot(self.e1) / dc, d.dot(self.e2) / dc])
    }
}

/// Sub-samples per camera pixel side for the corner model's pixel integration.
const FIT_SUB: usize = 4;

/// One camera pixel of a corner fit: its value, its window weight, where its sub-samples fall in
/// the rectified plane, and how the plane moves per camera pixel there (`ju` = ∂q/∂u, `jv`).
struct FitPixel {
    value: f64,
    weight: f64,
    q: Vec<[f64; 2]>,
    ju: [f64; 2],
    jv: [f64; 2],
}

/// `erf` (Abramowitz & Stegun 7.1.26, |error| ≤ 1.5e-7).
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let y = 1.0
        - (((((1.061_405_429 * t - 1.453_152_027) * t) + 1.421_413_741) * t - 0.284_496_736) * t
            + 0.254_829_592)
            * t
            * (-x * x).exp();
    y.copysign(x)
}

/// Fits a model of the corner to the camera pixels themselves: two straight edges through `P` in
/// the rectified plane (angles θ1, θ2), the X-pattern `m + a·S(d1)·S(d2)` with `S` a Gaussian-blurred
/// step (σ in camera pixels, fitted), integrated over each camera pixel's footprint by tracing
/// `FIT_SUB²` points of it through the model. Started from `p0` (the gradient condition's answer).
/// No interpolation of the image and no gradients: nothing locks the answer to the pixel grid,
/// and the footprint changes across the seam as the pixels' own do. `None` if it does not
/// converge.
fn fit_corner(
    img: &Gray,
    rig: &Rig,
    frame: &Rectified,
    p0: [f64; 2],
    [r, l, d, u]: [[f64; 2]; 4],
    cam_of: &dyn Fn(f64, f64) -> Option<[f64; 2]>,
) -> Option<[f64; 2]> {
    let hs = [0.5 * (r[0] - l[0]), 0.5 * (r[1] - l[1])];
    let ht = [0.5 * (d[0] - u[0]), 0.5 * (d[1] - u[1])];
    let det = hs[0] * ht[1] - hs[1] * ht[0];
    if !(det.abs() > 0.0) {
        return None;
    }
    // (s, t) of a rectified point: q − p0 = s·hs + t·ht.
    let st = |q: [f64; 2]| {
        let v = sub(q, p0);
        [(v[0] * ht[1] - v[1] * ht[0]) / det, (hs[0] * v[1] - hs[1] * v[0]) / det]
    };
    let win = WINDOW_SQ;
    let mut lo = [f64::MAX; 2];
    let mut hi = [f64::MIN; 2];
    for (a, b) in
        [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0), (0.0, 1.0), (1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)]
    {
        let q = add(p0, add([hs[0] * a * win, hs[1] * a * win], [ht[0] * b * win, ht[1] * b * win]));
        let px = cam_of(q[0], q[1])?;
        for k in 0..2 {
            lo[k] = lo[k].min(px[k]);
            hi[k] = hi[k].max(px[k]);
        }
    }
    let (u0, u1) = ((lo[0] - 1.0).floor().max(0.0) as usize, (hi[0] + 1.0).ceil() as usize);
    let (v0, v1) = ((lo[1] - 1.0).floor().max(0.0) as usize, (hi[1] + 1.0).ceil() as usize);
    if u1 >= img.width || v1 >= img.height || (u1 - u0) * (v1 - v0) > 40_000 {
        return None;
    }
    let plane = |x: f64, y: f64| rig.trace_pixel(x, y).and_then(|t| frame.of(t.world_dir));
    let mut pixels = Vec::new();
    for v in v0..=v1 {
        for uu in u0..=u1 {
            let Some(qc) = plane(uu as f64, v as f64) else { continue };
            let [s, t] = st(qc);
            if s.abs() > win || t.abs() > win {
                continue;
            }
            let n = FIT_SUB;
            let mut q = Vec::with_capacity(n * n);
            for sy in 0..n {
                for sx in 0..n {
                    let du = (sx as f64 + 0.5) / n as f64 - 0.5;
                    let dv = (sy as f64 + 0.5) / n as f64 - 0.5;
                    q.push(plane(uu as f64 + du, v as f64 + dv));
                }
            }
            let Some(q) = q.into_iter().collect::<Option<Vec<_>>>() else { continue };
            let span = (n - 1) as f64 / n as f64;
            let ju = [(q[n - 1][0] - q[0][0]) / span, (q[n - 1][1] - q[0][1]) / span];
            let jv = [(q[(n - 1) * n][0] - q[0][0]) / span, (q[(n - 1) * n][1] - q[0][1]) / span];
            let weight = (-(s * s + t * t) / (2.0 * 0.25 * 0.25)).exp();
            pixels.push(FitPixel { value: f64::from(img.at(uu, v)), weight, q, ju, jv });
        }
    }
    if pixels.len() < 12 {
        return None;
    }
    // Residuals for x = [Px, Py, θ1, θ2, ln σ], with m and a solved linearly (variable projection).
    let residuals = |x: &[f64; 5], out: &mut Vec<f64>| -> bool {
        let (n1, n2) = ([-x[2].sin(), x[2].cos()], [-x[3].sin(), x[3].cos()]);
        let sigma = x[4].exp();
        let k = 1.0 / (sigma * std::f64::consts::SQRT_2);
        let mut basis = Vec::with_capacity(pixels.len());
        for p in &pixels {
            let l1 = (n1[0] * p.ju[0] + n1[1] * p.ju[1]).hypot(n1[0] * p.jv[0] + n1[1] * p.jv[1]);
            let l2 = (n2[0] * p.ju[0] + n2[1] * p.ju[1]).hypot(n2[0] * p.jv[0] + n2[1] * p.jv[1]);
            if !(l1 > 0.0 && l2 > 0.0) {
                return false;
            }
            let mut acc = 0.0;
            for q in &p.q {
                let dq = [q[0] - x[0], q[1] - x[1]];
                let d1 = (n1[0] * dq[0] + n1[1] * dq[1]) / l1;
                let d2 = (n2[0] * dq[0] + n2[1] * dq[1]) / l2;
                acc += erf(d1 * k) * erf(d2 * k);
            }
            basis.push(acc / p.q.len() as f64);
        }
        // Weighted linear least squares for m, a.
        let (mut sw, mut sb, mut sbb, mut si, mut sbi) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (p, &b) in pixels.iter().zip(&basis) {
            sw += p.weight;
            sb += p.weight * b;
            sbb += p.weight * b * b;
            si += p.weight * p.value;
            sbi += p.weight * b * p.value;
        }
        let den = sw * sbb - sb * sb;
        if !(den.abs() > 1e-12 * sw * sw) {
            return false;
        }
        let a = (sw * sbi - sb * si) / den;
        let m = (si - a * sb) / sw;
        out.clear();
        out.extend(pixels.iter().zip(&basis).map(|(p, &b)| p.weight.sqrt() * (p.value - m - a * b)));
        true
    };
    let t1 = (r[1] - l[1]).atan2(r[0] - l[0]);
    let t2 = (d[1] - u[1]).atan2(d[0] - u[0]);
    let mut x = [p0[0], p0[1], t1, t2, 0.5f64.ln()];
    let mut r0 = Vec::new();
    if !residuals(&x, &mut r0) {
        return None;
    }
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut c0 = cost(&r0);
    // Steps for the finite differences: a thousandth of a camera pixel in the plane.
    let px_scale = pixels.iter().map(|p| len(p.ju).max(len(p.jv))).fold(0.0f64, f64::max);
    let steps = [1e-3 * px_scale, 1e-3 * px_scale, 1e-4, 1e-4, 1e-3];
    let mut lambda = 1e-3;
    let mut rj = Vec::new();
    for _ in 0..50 {
        let mut jac = vec![[0.0f64; 5]; r0.len()];
        for k in 0..5 {
            let mut xp = x;
            xp[k] += steps[k];
            if !residuals(&xp, &mut rj) {
                return None;
            }
            for (row, (a, b)) in jac.iter_mut().zip(rj.iter().zip(&r0)) {
                row[k] = (a - b) / steps[k];
            }
        }
        let mut jtj = [[0.0f64; 5]; 5];
        let mut jtr = [0.0f64; 5];
        for (row, &ri) in jac.iter().zip(&r0) {
            for ((g, a), &ji) in jtr.iter_mut().zip(jtj.iter_mut()).zip(row) {
                *g += ji * ri;
                for (h, &jj) in a.iter_mut().zip(row) {
                    *h += ji * jj;
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj;
            for (i, row) in a.iter_mut().enumerate() {
                row[i] *= 1.0 + lambda;
            }
            let dx = solve5(a, jtr.map(|v| -v))?;
            let xn = std::array::from_fn(|i| x[i] + dx[i]);
            let mut rn = Vec::new();
            if residuals(&xn, &mut rn) && cost(&rn) < c0 {
                let small = (dx[0].hypot(dx[1])) < 1e-4 * px_scale;
                x = xn;
                r0 = rn;
                c0 = cost(&r0);
                lambda = (lambda * 0.3).max(1e-9);
                improved = true;
                if small {
                    return Some([x[0], x[1]]);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            // No step lowers the cost: at its minimum (to the finite differences' precision).
            return Some([x[0], x[1]]);
        }
    }
    None
}

/// Solves the 5×5 system `a x = b` (Gaussian elimination with partial pivoting); `None` when a
/// pivot falls below 1e-12 of the matrix's largest entry (singular to working precision).
fn solve5(mut a: [[f64; 5]; 5], mut b: [f64; 5]) -> Option<[f64; 5]> {
    let scale = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    for c in 0..5 {
        let p = (c..5).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if !(a[p][c].abs() > 1e-12 * scale) {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        let (pivot_row, pivot_b) = (a[c], b[c]);
        for (row, bi) in a.iter_mut().zip(b.iter_mut()).skip(c + 1) {
            let f = row[c] / pivot_row[c];
            for (v, &p) in row.iter_mut().zip(&pivot_row).skip(c) {
                *v -= f * p;
            }
            *bi -= f * pivot_b;
        }
    }
    let mut x = [0.0; 5];
    for i in (0..5).rev() {
        let s: f64 = (i + 1..5).map(|j| a[i][j] * x[j]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    Some(x)
}

/// Gradient-orthogonality refinement on `img` from `p0`, the window spanned by the vectors toward
/// the four neighbours (`WINDOW_SQ` of each, one side at a time), weighted by a Gaussian.
fn saddle(img: &Gray, p0: [f64; 2], r: [f64; 2], l: [f64; 2], d: [f64; 2], u: [f64; 2]) -> Option<[f64; 2]> {
    let n_of = |a: [f64; 2], b: [f64; 2]| ((WINDOW_SQ * len(a).max(len(b)) / 0.5).ceil() as usize).max(4);
    let (ns, nt) = (n_of(r, l), n_of(d, u));
    let mut p = p0;
    for _ in 0..50 {
        let (mut a, mut bx, mut by) = ([0.0f64; 3], 0.0, 0.0);
        for sy in 0..=2 * nt {
            let t = (sy as f64 / nt as f64 - 1.0) * WINDOW_SQ;
            for sx in 0..=2 * ns {
                let s = (sx as f64 / ns as f64 - 1.0) * WINDOW_SQ;
                if s.abs() < 0.03 && t.abs() < 0.03 {
                    continue;
                }
                let hs = if s > 0.0 { [r[0] * s, r[1] * s] } else { [-l[0] * s, -l[1] * s] };
                let ht = if t > 0.0 { [d[0] * t, d[1] * t] } else { [-u[0] * t, -u[1] * t] };
                let q = add(p, add(hs, ht));
                let w = (-(s * s + t * t) / (2.0 * 0.25 * 0.25)).exp();
                let (Some(xp), Some(xm), Some(yp), Some(ym)) = (
                    img.sample(q[0] + 0.5, q[1]),
                    img.sample(q[0] - 0.5, q[1]),
                    img.sample(q[0], q[1] + 0.5),
                    img.sample(q[0], q[1] - 0.5),
                ) else {
                    continue;
                };
                let (gx, gy) = (xp - xm, yp - ym);
                let (gxx, gxy, gyy) = (w * gx * gx, w * gx * gy, w * gy * gy);
                a[0] += gxx;
                a[1] += gxy;
                a[2] += gyy;
                bx += gxx * q[0] + gxy * q[1];
                by += gxy * q[0] + gyy * q[1];
            }
        }
        let det = a[0] * a[2] - a[1] * a[1];
        if !(det > 1e-9 * (a[0] + a[2]).powi(2)) {
            return None;
        }
        let np = [(a[2] * bx - a[1] * by) / det, (a[0] * by - a[1] * bx) / det];
        let moved = len(sub(np, p));
        p = np;
        if moved < 1e-5 {
            break;
        }
    }
    Some(p)
}

/// The grid index (`b·na + a`) of each board corner `j·cols + i`, from the squares' colours and
/// the mirror's handedness.
fn order_corners(
    p: &Gray,
    board: &Checkerboard,
    na: usize,
    nb: usize,
    arr: &[[f64; 2]],
) -> Result<Vec<usize>> {
    let (cols, rows) = (board.cols as usize, board.rows as usize);
    // Mean of each inner grid square around its centre.
    let mut dark = vec![0.0; (na - 1) * (nb - 1)];
    for b in 0..nb - 1 {
        for a in 0..na - 1 {
            let c = [arr[b * na + a], arr[b * na + a + 1], arr[(b + 1) * na + a], arr[(b + 1) * na + a + 1]];
            let m = [0.25 * c.iter().map(|q| q[0]).sum::<f64>(), 0.25 * c.iter().map(|q| q[1]).sum::<f64>()];
            dark[b * (na - 1) + a] = p.sample(m[0], m[1]).unwrap_or(0.0);
        }
    }
    let (lo, hi) = dark.iter().fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    let mid = 0.5 * (lo + hi);
    let mut best: Option<(usize, Vec<usize>)> = None;
    for transpose in [false, true] {
        if (if transpose { (nb, na) } else { (na, nb) }) != (cols, rows) {
            continue;
        }
        for fi in [false, true] {
            for fj in [false, true] {
                let map = |i: usize, j: usize| -> (usize, usize) {
                    let (i2, j2) = (if fi { cols - 1 - i } else { i }, if fj { rows - 1 - j } else { j });
                    if transpose {
                        (j2, i2)
                    } else {
                        (i2, j2)
                    }
                };
                let idx = |i: usize, j: usize| {
                    let (a, b) = map(i, j);
                    b * na + a
                };
                let o = arr[idx(0, 0)];
                if cross2(sub(arr[idx(1, 0)], o), sub(arr[idx(0, 1)], o)) <= 0.0 {
                    continue;
                }
                let mut mismatches = 0;
                for j in 0..rows - 1 {
                    for i in 0..cols - 1 {
                        let (a0, b0) = map(i, j);
                        let (a1, b1) = map(i + 1, j + 1);
                        let (a, b) = (a0.min(a1), b0.min(b1));
                        let is_dark = dark[b * (na - 1) + a] < mid;
                        if is_dark != ((i + j) % 2 == 0) {
                            mismatches += 1;
                        }
                    }
                }
                if best.as_ref().is_none_or(|(m, _)| mismatches < *m) {
                    let v = (0..rows)
                        .flat_map(|j| (0..cols).map(move |i| (i, j)))
                        .map(|(i, j)| idx(i, j))
                        .collect();
                    best = Some((mismatches, v));
                }
            }
        }
    }
    match best {
        Some((m, v)) if m * 10 <= (cols - 1) * (rows - 1) => Ok(v),
        Some((m, _)) => Err(Error::NoBoard {
            why: format!(
                "the squares' colours do not match the board ({m} of {} wrong)",
                (cols - 1) * (rows - 1)
            ),
        }),
        None => Err(Error::NoBoard {
            why: "the grid is mirror-reversed (the board's back toward the mirror?)".into(),
        }),
    }
}

/// Half-width of the refinement window, in squares.
const WINDOW_SQ: f64 = 0.4;
/// The rectified patch's sample spacing, in camera pixels along the most stretched direction.
const RECTIFIED_SPACING_PX: f64 = 0.35;
/// ... and its largest half-size in samples (a square 20× the camera's resolution is sampled
/// coarser).
const MAX_PATCH_HALF: usize = 120;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erf_matches_tabulated_values() {
        // Abramowitz & Stegun table 7.1 (10 digits).
        for (x, want) in [
            (0.0, 0.0),
            (0.1, 0.1124629160),
            (0.5, 0.5204998778),
            (1.0, 0.8427007929),
            (2.0, 0.9953222650),
            (3.5, 0.9999992569),
        ] {
            assert!((erf(x) - want).abs() < 2e-7, "erf({x}) = {}", erf(x));
            assert!((erf(-x) + want).abs() < 2e-7, "erf(-{x})");
        }
        assert_eq!(erf(40.0), 1.0);
        assert!(erf(f64::NAN).is_nan());
    }

    #[test]
    fn solve5_solves_and_refuses_singular_systems() {
        // A non-symmetric system that needs pivoting (a zero on the first diagonal).
        let a = [
            [0.0, 2.0, 1.0, 0.0, 3.0],
            [1.0, 1.0, 0.0, 2.0, 0.0],
            [4.0, 0.0, 1.0, 1.0, 1.0],
            [0.0, 3.0, 2.0, 1.0, 0.0],
            [2.0, 1.0, 0.0, 0.0, 5.0],
        ];
        let x = [1.0, -2.0, 0.5, 3.0, -1.5];
        let b: [f64; 5] = std::array::from_fn(|i| (0..5).map(|j| a[i][j] * x[j]).sum());
        let got = solve5(a, b).unwrap();
        for i in 0..5 {
            assert!((got[i] - x[i]).abs() < 1e-12, "{got:?}");
        }
        let mut s = a;
        s[4] = s[3];
        assert!(solve5(s, b).is_none(), "two equal rows");
        assert!(solve5([[0.0; 5]; 5], b).is_none());
    }
}
