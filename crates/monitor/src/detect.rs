//! The detector of one side: structure that does not move with the road.
//!
//! Each frame the side's ground grid ([`crate::grid::Grid`]) is sampled. The road moves backward
//! in the vehicle frame by the ego's displacement `Δ = ∫ v dt`, so the road seen at cell `x` now
//! was at `x + Δ` in an earlier frame: the earlier grid shifted by `Δ` (linear interpolation
//! along x) predicts the current one wherever the cell shows road. Where it does not — a
//! vehicle moving relative to the road, anything standing above it (which the ground mapping
//! smears radially away from the camera and which moves by a different amount) — the residual
//! `|G_now − shift(G_then)|` is large. The residual takes the best of the shifts within
//! `Δ ± tolerance` (one cell, or one camera pixel's footprint where that is larger: far away),
//! so a sharp road edge (a lane dash) misregistered by a fraction of a pixel leaves nothing.
//!
//! Cells above `max(MIN_THRESHOLD_DN, K_SIGMA · 1.4826 · median residual)` form a mask, closed
//! along x (fragments of one vehicle's textured parts) and y, then split into connected blobs;
//! a blob too small, too thin across or too short is dropped. Each blob gives a measurement:
//! its largest x (the front of a vehicle behind the camera: the ground mapping smears all of a
//! vehicle's body backward and outward, never forward of its front bottom edge), its smallest
//! x, and its nearest y to the ego.
//!
//! The ego displacement comes from the speed signal when one is mapped and plausible, else from
//! the ground itself: the shift that best aligns the two grids (median residual, searched over
//! ±`MAX_SPEED_MPS`), refined to a fraction of a cell by a parabola through the best three.

use crate::grid::{Grid, CELL_M};

/// Lowest residual that counts as structure (DN of luma): above the simulator's road aggregate
/// (±8 DN on 5 cm) averaged over a cell and misregistered, which stays under 12 DN.
pub const MIN_THRESHOLD_DN: f32 = 22.0;
/// The threshold in robust standard deviations of the frame's residual (noise adapts it).
pub const K_SIGMA: f32 = 5.0;
/// Gaps closed along x (cells): the textured parts of one vehicle (front, window edges,
/// wheels, rear) are separated by uniform paint up to ~2 m long.
pub const CLOSE_X_CELLS: usize = 20;
/// Gaps closed along y (cells).
pub const CLOSE_Y_CELLS: usize = 2;
/// A blob needs this many cells (0.3 m²).
pub const MIN_BLOB_CELLS: usize = 30;
/// … and this extent across (m): more than a lane line (0.15 m) smeared by a cell either side.
pub const MIN_BLOB_WIDTH_M: f64 = 0.45;
/// … and along x (m).
pub const MIN_BLOB_LENGTH_M: f64 = 0.4;
/// Fastest ego speed searched for by the ground estimate (m/s, 252 km/h).
pub const MAX_SPEED_MPS: f64 = 70.0;
/// A speed signal that changes faster than this is not believed for that frame (m/s²; a car
/// brakes at ~10).
pub const MAX_ACCEL_MPS2: f64 = 15.0;
/// Compared frames are at least this far apart in time (s) where the road moves slowly, so a
/// slow vehicle's motion exceeds the ±1 cell tolerance.
pub const MIN_LAG_S: f64 = 0.2;
/// … and the road's shift between them reaches at least this (m) before the lag grows.
pub const MIN_SHIFT_M: f64 = 0.8;
/// The speed signal is believed while the road's residual at its shift is within this factor of
/// the best shift's.
pub const CAN_AGREE: f32 = 1.5;
/// A speed signal that agreed with the ground's full search is re-checked against it this often
/// (s); in between, only its own residual is (one median instead of a search).
pub const CAN_RECHECK_S: f64 = 0.5;
/// The fraction of the band's rows, nearest the ego, the road's own motion is read from.
pub const GROUND_ROWS: f64 = 0.4;
/// Weight of a frame's ground speed estimate in the smoothed one.
pub const GROUND_SMOOTHING: f64 = 0.3;
/// The second, longer comparison's lag (s).
pub const LONG_LAG_S: f64 = 0.2;
/// History kept (frames): 2·LONG_LAG_S at 30 fps and then some.
pub const HISTORY: usize = 20;

/// Past grids, newest last: (time s, luma per cell).
type History = std::collections::VecDeque<(f64, Vec<f32>)>;

/// One blob: what the detector saw in one frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Blob {
    /// Largest x (m): a vehicle's front when behind the camera.
    pub front_x_m: f64,
    /// Smallest x (m).
    pub rear_x_m: f64,
    /// Nearest y to the ego (m, signed).
    pub near_y_m: f64,
    /// Cells.
    pub cells: usize,
    /// Cells in the blind-spot zone.
    pub blind_cells: usize,
}

/// How the ego's displacement between the compared frames was found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SpeedSource {
    /// The mapped speed signal.
    Can,
    /// The ground's own motion.
    Ground,
}

/// The detector's result for one frame.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Detection {
    /// The blobs.
    pub blobs: Vec<Blob>,
    /// The ego speed used (m/s).
    pub speed_mps: f64,
    /// Where it came from.
    pub speed_source: SpeedSource,
    /// The residual threshold used (DN).
    pub threshold_dn: f32,
    /// Median residual over the seen cells (DN): how well the road was predicted.
    pub median_residual_dn: f32,
}

/// Why a side's detector could not run on a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Blind {
    /// No earlier frame far enough back yet.
    Starting,
    /// The road is too dark to see (mean luma below the limit).
    TooDark,
    /// The road is saturated.
    TooBright,
    /// The road shows no texture (defocus, fog, a covered lens).
    NoContrast,
    /// The road's motion matches neither the speed signal nor any shift.
    NoGroundMatch,
}

impl Blind {
    /// A short name for logs and the wire.
    pub fn name(self) -> &'static str {
        match self {
            Blind::Starting => "starting",
            Blind::TooDark => "too_dark",
            Blind::TooBright => "too_bright",
            Blind::NoContrast => "no_contrast",
            Blind::NoGroundMatch => "no_ground_match",
        }
    }
}

/// Mean luma below this: too dark (DN).
pub const MIN_MEAN_DN: f32 = 25.0;
/// Mean luma above this: saturated (DN).
pub const MAX_MEAN_DN: f32 = 235.0;
/// A cell this bright is saturated (DN).
pub const SATURATED_DN: f32 = 250.0;
/// More than this fraction of the cells saturated: too bright.
pub const MAX_SATURATED: f64 = 0.5;
/// Mean absolute difference between neighbouring cells along x, where the camera resolves the
/// road, below this: no texture (DN). Measured on the clutter scene: 2.0–2.6 plain, 2.7–3.4
/// with noise, 1.1–1.4 at exposure gain 0.5, 0.36–0.62 defocused by 1.5 px, 0.19–0.40 by 4 px (a
/// covered lens or fog: none).
pub const MIN_CONTRAST_DN: f32 = 0.25;
/// The best ground shift's median residual above this: no match (DN).
pub const MAX_MATCH_DN: f32 = 10.0;

/// One side's detector: the grid and its history.
#[derive(Clone, Debug)]
pub struct Detector {
    grid: Grid,
    /// Past grids, newest last.
    history: History,
    /// The last speed used (m/s) and when.
    last_speed: Option<(f64, f64)>,
    /// The values a median is taken of (reused: `median_residual` takes `&self`).
    median_buf: std::cell::RefCell<Vec<f32>>,
    /// When the speed signal last agreed with the ground's full search: (time s, its value,
    /// its median residual then).
    can_verified: Option<(f64, f64, f32)>,
    /// The last speed a detection used (time s, m/s): the ground estimate's prior.
    last_ground: Option<(f64, f64)>,
    /// The previous frame's closed mask: its cells are not road, and the ground estimate skips
    /// them (a car covering the near road would pull the estimate toward its own speed).
    prev_mask: Vec<bool>,
    scratch: Scratch,
}

#[derive(Clone, Debug, Default)]
struct Scratch {
    residual: Vec<f32>,
    short: Vec<f32>,
    long: [Vec<f32>; 2],
    row: Vec<f32>,
    values: Vec<f32>,
    mask: Vec<bool>,
    label: Vec<u32>,
    stack: Vec<usize>,
}

/// A shift in cells as its whole part and its fraction in [0, 1): one split for a whole row.
fn split_shift(shift_cells: f64) -> (i64, f32) {
    let k = shift_cells.floor();
    (k as i64, (shift_cells - k) as f32)
}

/// `then` at column `i + shift` of row `j`, linear between its two columns; `None` off the grid
/// (beyond its last column) or where either column is unseen.
#[inline]
fn shifted_at(g: &Grid, then: &[f32], i: usize, j: usize, (k, f): (i64, f32)) -> Option<f32> {
    let i0 = i as i64 + k;
    let last = g.nx as i64 - 1;
    if !(f >= 0.0) || i0 < 0 || i0 > last || (i0 == last && f > 0.0) {
        return None;
    }
    let i0 = i0 as usize;
    let i1 = (i0 + 1).min(g.nx - 1);
    let (a, b) = (j * g.nx + i0, j * g.nx + i1);
    (g.valid[a] && g.valid[b]).then(|| then[a] * (1.0 - f) + then[b] * f)
}

impl Detector {
    /// A detector on `grid`.
    pub fn new(grid: Grid) -> Detector {
        Detector {
            grid,
            history: Default::default(),
            last_speed: None,
            last_ground: None,
            can_verified: None,
            median_buf: Default::default(),
            prev_mask: Vec::new(),
            scratch: Scratch::default(),
        }
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// What the last frame showed, for pictures of the detector's work: the sampled grid
    /// (luma), the residual (DN, NaN where none) and the closed mask, row-major `ny × nx`.
    pub fn last(&self) -> Option<(&[f32], &[f32], &[bool])> {
        let (_, g) = self.history.back()?;
        Some((g, &self.scratch.residual, &self.scratch.mask))
    }

    /// Runs on the grid `now` sampled at `t_s`; `speed_mps` is the speed signal's value, if any.
    ///
    /// `now` is kept as history; it comes back holding the oldest grid's buffer (recycled: the
    /// per-frame path allocates nothing once the history is full).
    pub fn run(&mut self, t_s: f64, now: &mut Vec<f32>, speed_mps: Option<f64>) -> Result<Detection, Blind> {
        let now_grid = std::mem::take(now);
        let (result, recycled) = self.run_owned(t_s, now_grid, speed_mps);
        if let Some(r) = recycled {
            *now = r;
        }
        result
    }

    fn run_owned(
        &mut self,
        t_s: f64,
        now: Vec<f32>,
        speed_mps: Option<f64>,
    ) -> (Result<Detection, Blind>, Option<Vec<f32>>) {
        let health = self.health(&now);
        // The speed signal, where it is plausible (finite, within range, not jumping).
        let dt_prev = self.history.back().map(|h| t_s - h.0).filter(|d| *d > 0.0);
        let can = speed_mps.filter(|v| v.is_finite() && v.abs() <= MAX_SPEED_MPS).filter(|v| {
            match (self.last_speed, dt_prev) {
                (Some((_, last)), Some(dt)) => (v - last).abs() <= MAX_ACCEL_MPS2 * dt.max(1e-3) + 0.5,
                _ => true,
            }
        });
        let result = match health {
            Err(b) => Err(b),
            Ok(()) => self.detect(t_s, &now, can),
        };
        // The speed used (or the signal, or the last one) is the next frame's prior.
        let v = match &result {
            Ok(d) => Some(d.speed_mps),
            Err(_) => can.or(self.last_speed.map(|s| s.1)),
        };
        if let Some(v) = v {
            self.last_speed = Some((t_s, v));
        }
        let recycled =
            if self.history.len() == HISTORY { self.history.pop_front().map(|h| h.1) } else { None };
        self.history.push_back((t_s, now));
        (result, recycled)
    }

    fn health(&self, g: &[f32]) -> Result<(), Blind> {
        let grid = &self.grid;
        let (mut sum, mut n) = (0f64, 0usize);
        for (v, &ok) in g.iter().zip(&grid.valid) {
            if ok {
                sum += f64::from(*v);
                n += 1;
            }
        }
        if n == 0 {
            return Err(Blind::NoContrast);
        }
        let mean = (sum / n as f64) as f32;
        if mean < MIN_MEAN_DN {
            return Err(Blind::TooDark);
        }
        let saturated = g.iter().zip(&grid.valid).filter(|(v, &ok)| ok && **v >= SATURATED_DN).count();
        if mean > MAX_MEAN_DN || saturated as f64 > MAX_SATURATED * n as f64 {
            return Err(Blind::TooBright);
        }
        let (mut sum_d, mut n_d) = (0f32, 0usize);
        for j in 0..grid.ny {
            for i in 1..grid.nx {
                let (a, b) = (j * grid.nx + i - 1, j * grid.nx + i);
                // Where the camera resolves the road (a pixel at most two cells): far away a
                // cell is a fraction of a pixel and neighbours are smooth by construction.
                if grid.valid[a] && grid.valid[b] && grid.tolerance_cells[b] <= 2 {
                    sum_d += (g[a] - g[b]).abs();
                    n_d += 1;
                }
            }
        }
        if n_d == 0 || sum_d / (n_d as f32) < MIN_CONTRAST_DN {
            return Err(Blind::NoContrast);
        }
        Ok(())
    }

    /// The earlier frame to compare with: the newest one at least `MIN_LAG_S` back or whose
    /// road shift reaches `MIN_SHIFT_M` (at the speed `v`), the oldest kept otherwise.
    fn reference(history: &History, t_s: f64, v: f64) -> Option<usize> {
        let mut pick = None;
        for (k, (t, _)) in history.iter().enumerate().rev() {
            let lag = t_s - t;
            if lag <= 0.0 {
                continue;
            }
            pick = Some(k);
            if lag >= MIN_LAG_S || (v * lag).abs() >= MIN_SHIFT_M {
                break;
            }
        }
        pick
    }

    fn detect(&mut self, t_s: f64, now: &[f32], can: Option<f64>) -> Result<Detection, Blind> {
        // Moved out while the earlier grids are read (no copy), put back after.
        let history = std::mem::take(&mut self.history);
        let r = self.detect_with(&history, t_s, now, can);
        self.history = history;
        r
    }

    fn detect_with(
        &mut self,
        history: &History,
        t_s: f64,
        now: &[f32],
        can: Option<f64>,
    ) -> Result<Detection, Blind> {
        // The speed from the newest earlier frame (one frame back: the road's shift is small, so
        // nearly every cell has a prediction and a vehicle covers few of them).
        let Some((t_new, new_grid)) = history.back() else { return Err(Blind::Starting) };
        let lag1 = t_s - t_new;
        if !(lag1 > 0.0) {
            return Err(Blind::Starting);
        }
        // The full ground search runs when the signal has not been checked against the road in
        // the last CAN_RECHECK_S, or changed since by more than 1 m/s, or fits the road worse
        // than it did then (the signal's own residual, one median, every frame).
        let verified = match (can, self.can_verified) {
            (Some(v), Some((t0, v0, m0))) if t_s - t0 <= CAN_RECHECK_S && (v - v0).abs() <= 1.0 => {
                self.median_residual(now, new_grid, v * lag1).is_some_and(|m| m <= m0 * CAN_AGREE + 0.5)
            }
            _ => false,
        };
        let (speed_mps, speed_source) = match (can, verified) {
            (Some(v), true) => (v, SpeedSource::Can),
            _ => match (can, self.ground_speed(t_s, now, new_grid, lag1)) {
                // Believe the signal unless the ground clearly disagrees (its residual more than
                // CAN_AGREE times the best shift's, plus 0.5 DN for the noise floor).
                (Some(v), Some((gv, g_m))) => match self.median_residual(now, new_grid, v * lag1) {
                    Some(m) if m > g_m * CAN_AGREE + 0.5 => (gv, SpeedSource::Ground),
                    m => {
                        self.can_verified = m.map(|m| (t_s, v, m));
                        (v, SpeedSource::Can)
                    }
                },
                (Some(v), None) => (v, SpeedSource::Can),
                (None, Some((gv, _))) => (gv, SpeedSource::Ground),
                (None, None) => return Err(Blind::NoGroundMatch),
            },
        };
        // The frame the residual compares with, far enough back for a slow vehicle's motion.
        let Some(k) = Self::reference(history, t_s, speed_mps) else { return Err(Blind::Starting) };
        let lag = t_s - history[k].0;
        if lag < MIN_LAG_S * 0.5 && (speed_mps * lag).abs() < MIN_SHIFT_M {
            return Err(Blind::Starting);
        }
        let ref_grid = &history[k].1;
        let shift_m = speed_mps * lag;
        self.finish(history, t_s, now, ref_grid, k, speed_mps, speed_source, shift_m)
    }

    /// The residuals at the chosen speed, the threshold and the blobs.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        &mut self,
        history: &History,
        t_s: f64,
        now: &[f32],
        ref_grid: &[f32],
        k: usize,
        speed_mps: f64,
        speed_source: SpeedSource,
        shift_m: f64,
    ) -> Result<Detection, Blind> {
        // The prior of the next ground estimate: the speed used, from either source.
        self.last_ground = Some((t_s, speed_mps));
        self.residual(now, ref_grid, shift_m);
        // Two longer looks back: a far vehicle is a few pixels wide and blurred over many cells,
        // and its motion in one frame hides inside the misregistration tolerance; over
        // LONG_LAG_S it has moved far enough to stand out. A long comparison also marks a
        // ghost — where the vehicle was, carried along with the road — a different place for
        // each lag: a cell counts only when it differs from both (three-frame differencing),
        // and each cell keeps the larger of that and the short comparison.
        if let (Some(k1), Some(k2)) =
            (reference_at(history, t_s, LONG_LAG_S, k), reference_at(history, t_s, 2.0 * LONG_LAG_S, k))
        {
            // The buffers rotate (short → its slot, each long one into its own, short back):
            // nothing is allocated per frame.
            std::mem::swap(&mut self.scratch.residual, &mut self.scratch.short);
            for (slot, kk) in [k1, k2].into_iter().enumerate() {
                let (tk, gk) = &history[kk];
                self.residual(now, gk, speed_mps * (t_s - tk));
                std::mem::swap(&mut self.scratch.residual, &mut self.scratch.long[slot]);
            }
            std::mem::swap(&mut self.scratch.residual, &mut self.scratch.short);
            let s = &mut self.scratch;
            for (c, r) in s.residual.iter_mut().enumerate() {
                // Both must exist (f32::min would return the one that does: a ghost).
                let (a, b) = (s.long[0][c], s.long[1][c]);
                let l = if a.is_finite() && b.is_finite() { a.min(b) } else { f32::NAN };
                if l.is_finite() && (!r.is_finite() || l > *r) {
                    *r = l;
                }
            }
        }
        let s = &mut self.scratch;
        s.values.clear();
        s.values.extend(s.residual.iter().copied().filter(|r| r.is_finite()));
        let med = median(&mut s.values).unwrap_or(0.0);
        // The road was not predicted (a wrong speed, a scene change): the residual says nothing
        // about structure, and a threshold raised to match it would see nothing — blind.
        if med > MAX_MATCH_DN {
            return Err(Blind::NoGroundMatch);
        }
        let threshold_dn = MIN_THRESHOLD_DN.max(K_SIGMA * 1.4826 * med);
        let blobs = self.blobs(threshold_dn);
        self.prev_mask.clone_from(&self.scratch.mask);
        Ok(Detection { blobs, speed_mps, speed_source, threshold_dn, median_residual_dn: med })
    }

    /// The ego speed from the ground between `then` (`lag` s earlier) and `now`, smoothed over
    /// frames, and the best shift's median residual; `None` when the road matches at no shift
    /// within [`MAX_MATCH_DN`].
    fn ground_speed(&self, t_s: f64, now: &[f32], then: &[f32], lag: f64) -> Option<(f64, f32)> {
        let (g_shift, g_m) = self.ground_shift(t_s, now, then, lag);
        let g_m = g_m.filter(|g| *g <= MAX_MATCH_DN)?;
        // Smoothed (a frame's estimate scatters by ~1 m/s; the ego's speed does not):
        // exponential, GROUND_SMOOTHING per frame; a frame far from the recent ones (occlusion)
        // moves it by at most MAX_ACCEL_MPS2 over the frame.
        let raw = g_shift / lag;
        let v = match self.last_ground {
            Some((t0, v0)) if t_s - t0 <= 0.5 => {
                let step = (MAX_ACCEL_MPS2 * (t_s - t0)).max(0.1);
                v0 + (GROUND_SMOOTHING * (raw - v0)).clamp(-step, step)
            }
            _ => raw,
        };
        Some((v, g_m))
    }

    /// `G_then` at `x + shift` for cell `(i, j)`, linear along x; `None` off the grid or unseen.
    #[inline]
    fn shifted(&self, then: &[f32], i: usize, j: usize, shift_cells: f64) -> Option<f32> {
        shifted_at(&self.grid, then, i, j, split_shift(shift_cells))
    }

    /// Residual per cell at the road shift `shift_m` (NaN where it cannot be computed): per row,
    /// the earlier grid shifted once (`P[k] = G_then(k + shift)`, NaN off the grid or unseen),
    /// then for each cell the best of `|G_now[i] − P[i + d]|` over `|d| ≤ tolerance`.
    fn residual(&mut self, now: &[f32], then: &[f32], shift_m: f64) {
        let g = &self.grid;
        let sc = shift_m / CELL_M;
        let mut out = std::mem::take(&mut self.scratch.residual);
        let mut row = std::mem::take(&mut self.scratch.row);
        out.clear();
        out.resize(g.nx * g.ny, f32::NAN);
        row.resize(g.nx, f32::NAN);
        let split = split_shift(sc);
        for j in 0..g.ny {
            for (i, p) in row.iter_mut().enumerate() {
                *p = shifted_at(g, then, i, j, split).unwrap_or(f32::NAN);
            }
            let base = j * g.nx;
            for i in 0..g.nx {
                let c = base + i;
                if !g.valid[c] {
                    continue;
                }
                let tol = usize::from(g.tolerance_cells[c]);
                let (lo, hi) = (i.saturating_sub(tol), (i + tol).min(g.nx - 1));
                let v = now[c];
                // NaN compares false: unseen neighbours never win.
                let best = row[lo..=hi].iter().fold(f32::INFINITY, |b, &p| {
                    let d = (v - p).abs();
                    if d < b {
                        d
                    } else {
                        b
                    }
                });
                if best.is_finite() {
                    out[c] = best;
                }
            }
        }
        self.scratch.residual = out;
        self.scratch.row = row;
    }

    /// Median of the plain residual at `shift_m` (no tolerance) over the road cells it can
    /// trust: the camera resolves them (a pixel at most two cells: far away the road is smooth
    /// and matches at any shift), they lie in the [`GROUND_ROWS`] of the band nearest the ego
    /// (a vehicle in the zone stands further out and its body, mapped to the ground, smears
    /// outward over the rest), and the last frame did not mark them; every 2nd column.
    fn median_residual(&self, now: &[f32], then: &[f32], shift_m: f64) -> Option<f32> {
        let g = &self.grid;
        let sc = shift_m / CELL_M;
        let near = ((g.ny as f64 * GROUND_ROWS).ceil() as usize).clamp(1, g.ny);
        // Row 0 is the band's smallest y: nearest the ego on the left, farthest on the right.
        let rows = match g.side {
            crate::zones::Side::Left => 0..near,
            crate::zones::Side::Right => g.ny - near..g.ny,
        };
        // A buffer kept across calls (this runs every frame and ~50 times per full search).
        let mut v = self.median_buf.borrow_mut();
        v.clear();
        for j in rows {
            for i in (0..g.nx).step_by(2) {
                let c = j * g.nx + i;
                if g.valid[c] && g.tolerance_cells[c] <= 2 && !self.prev_mask.get(c).copied().unwrap_or(false)
                {
                    if let Some(p) = self.shifted(then, i, j, sc) {
                        v.push((now[c] - p).abs());
                    }
                }
            }
        }
        if v.len() < 50 {
            return None;
        }
        median(&mut v)
    }

    /// The shift (m) that best predicts `now` from `then`, searched over ±`MAX_SPEED_MPS·lag`
    /// in cells, refined by a parabola; and its median residual.
    fn ground_shift(&self, t_s: f64, now: &[f32], then: &[f32], lag: f64) -> (f64, Option<f32>) {
        let max_cells = ((MAX_SPEED_MPS * lag / CELL_M).ceil() as i64).min(self.grid.nx as i64 / 2);
        // Around the last ground estimate where there is a recent one (a car's speed changes by
        // at most MAX_ACCEL_MPS2), else the whole range.
        let (lo, hi) = match self.last_ground {
            Some((t0, v0)) if t_s - t0 <= 0.5 => {
                let dv = MAX_ACCEL_MPS2 * 0.5 + 2.0;
                (
                    (((v0 - dv) * lag / CELL_M).floor() as i64).max(-max_cells),
                    (((v0 + dv) * lag / CELL_M).ceil() as i64).min(max_cells),
                )
            }
            _ => (-max_cells, max_cells),
        };
        let mut best: Option<(i64, f32)> = None;
        let mut scores = std::collections::HashMap::new();
        for k in lo..=hi {
            if let Some(m) = self.median_residual(now, then, k as f64 * CELL_M) {
                scores.insert(k, m);
                if best.is_none_or(|(_, b)| m < b) {
                    best = Some((k, m));
                }
            }
        }
        let Some((k, m)) = best else { return (0.0, None) };
        let mut shift = k as f64;
        if let (Some(&a), Some(&c)) = (scores.get(&(k - 1)), scores.get(&(k + 1))) {
            let den = f64::from(a) - 2.0 * f64::from(m) + f64::from(c);
            if den > 0.0 {
                shift += (0.5 * (f64::from(a) - f64::from(c)) / den).clamp(-0.5, 0.5);
            }
        }
        let refined = self.median_residual(now, then, shift * CELL_M).map_or(m, |r| r.min(m));
        (shift * CELL_M, Some(refined))
    }

    fn blobs(&mut self, threshold: f32) -> Vec<Blob> {
        let g = &self.grid;
        let (nx, ny) = (g.nx, g.ny);
        let s = &mut self.scratch;
        s.mask.clear();
        s.mask.extend(s.residual.iter().map(|&r| r > threshold));
        close(&mut s.mask, nx, ny, 1, nx, CLOSE_X_CELLS);
        close(&mut s.mask, ny, nx, nx, 1, CLOSE_Y_CELLS);
        s.label.clear();
        s.label.resize(nx * ny, 0);
        let mut blobs = Vec::new();
        let mut next = 1u32;
        for start in 0..nx * ny {
            if !s.mask[start] || s.label[start] != 0 {
                continue;
            }
            s.stack.clear();
            s.stack.push(start);
            s.label[start] = next;
            let (mut i_min, mut i_max, mut near) = (usize::MAX, 0usize, f64::INFINITY);
            let (mut j_min, mut j_max) = (usize::MAX, 0usize);
            let (mut cells, mut blind_cells) = (0usize, 0usize);
            while let Some(c) = s.stack.pop() {
                let (i, j) = (c % nx, c / nx);
                cells += 1;
                blind_cells += usize::from(g.in_blind[c]);
                i_min = i_min.min(i);
                i_max = i_max.max(i);
                j_min = j_min.min(j);
                j_max = j_max.max(j);
                near = near.min(g.y_m(j).abs());
                let mut push = |n: usize| {
                    if s.mask[n] && s.label[n] == 0 {
                        s.label[n] = next;
                        s.stack.push(n);
                    }
                };
                if i > 0 {
                    push(c - 1);
                }
                if i + 1 < nx {
                    push(c + 1);
                }
                if j > 0 {
                    push(c - nx);
                }
                if j + 1 < ny {
                    push(c + nx);
                }
            }
            next += 1;
            let length = (i_max - i_min + 1) as f64 * CELL_M;
            let width = (j_max - j_min + 1) as f64 * CELL_M;
            if cells < MIN_BLOB_CELLS || width < MIN_BLOB_WIDTH_M || length < MIN_BLOB_LENGTH_M {
                continue;
            }
            blobs.push(Blob {
                front_x_m: g.x_m(i_max) + CELL_M / 2.0,
                rear_x_m: g.x_m(i_min) - CELL_M / 2.0,
                near_y_m: g.side.sign() * (near - CELL_M / 2.0),
                cells,
                blind_cells,
            });
        }
        blobs
    }
}

/// The frame about `lag_s` back (within [0.75, 1.5]·lag_s), older than frame `short`.
fn reference_at(history: &History, t_s: f64, lag_s: f64, short: usize) -> Option<usize> {
    (0..short)
        .rev()
        .find(|&k| t_s - history[k].0 >= lag_s * 0.75)
        .filter(|&k| t_s - history[k].0 <= lag_s * 1.5)
}

/// Fills runs of false of at most `gap` between two true cells along lines of `mask`: `lines`
/// lines of `len` cells, cell `k` of line `l` at `l * line_stride + k * step`.
fn close(mask: &mut [bool], len: usize, lines: usize, step: usize, line_stride: usize, gap: usize) {
    for l in 0..lines {
        let at = |k: usize| l * line_stride + k * step;
        let mut last: Option<usize> = None;
        for k in 0..len {
            if mask[at(k)] {
                if let Some(p) = last {
                    if k - p > 1 && k - p - 1 <= gap {
                        for q in p + 1..k {
                            mask[at(q)] = true;
                        }
                    }
                }
                last = Some(k);
            }
        }
    }
}

/// Median (upper of the two middle values) of `v`, reordering it; `None` when empty.
pub(crate) fn median(v: &mut [f32]) -> Option<f32> {
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn close_fills_short_gaps_only() {
        let mut m = vec![true, false, false, true, false, false, false, true];
        close(&mut m, 8, 1, 1, 8, 2);
        assert_eq!(m, [true, true, true, true, false, false, false, true]);
    }

    #[test]
    fn median_of_odd_and_even() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(3.0));
        assert_eq!(median(&mut []), None);
    }
}
