//! The bundle adjustment: camera intrinsics, lens distortion, the mirror's pose and each board's
//! pose from the detected corners, by Levenberg–Marquardt on the reprojection error through the
//! unit's exact forward model ([`Rig::solve_target`]), with a Huber loss.
//!
//! Jacobians are central differences of that model: the posed forward model is itself the
//! solution of a nonlinear system (no closed form to differentiate), and its answer is exact to
//! far below the difference steps' effect (the solver stops at steps < 1e-6 px, converging
//! quadratically; the steps below move a pixel by ~1e-3 px), so the Jacobian is accurate to
//! ~1e-4 relative — it only sets how fast LM converges, not where: the residual itself is exact.

use mirrorview_optics::{Rig, Rot3, Section, Solved, Target, Vec3};
use rayon::prelude::*;

use crate::boundary::{self, Boundary};
use crate::covariance;
use crate::detect::Checkerboard;
use crate::error::{Error, Result};
use crate::linalg::{cholesky_solve, symmetric_eigen};
use crate::unit::param::{self, DZ, K2, RY};
use crate::unit::{Param, Unit, NPARAMS, PARAMS};

mod start;
use start::{initial_state, orientations_suffice, sections_suffice, start_stages};

/// Central-difference steps per parameter (each moves an image point by ~1e-3 px).
const STEP: [f64; NPARAMS] =
    [1e-3, 1e-3, 1e-3, 1e-6, 1e-6, 1e-7, 1e-7, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-6];
/// ... and for a board's pose: rotation (rad), translation (mm).
const BOARD_STEP: [f64; 2] = [1e-6, 1e-4];
/// A residual that changes by more than this (px, or the outline's scaled units) over one
/// difference step has jumped, not moved: each step is chosen to move an image point by ~1e-3
/// px, so this is 50 of them. A corner the mirror's seam runs beside, say, is imaged through the
/// other section on one side of the step (pixels away); a central difference across that jump
/// made one Jacobian entry ~1e3 times too large, and the adjustment stalled with a large
/// gradient that no step followed (measured on random units with an off-centre field stop).
const JUMP_PX: f64 = 0.05;

/// One residual's derivative from its values a step `h` up, here and a step down (`None`: that
/// side loses a corner — one right at the lens cone's or the rim's edge): central where both
/// sides move smoothly, one-sided where one side jumped ([`JUMP_PX`]) or is missing, 0 where
/// neither side is usable (the residual is not differentiable there; the others carry the step).
fn derivative(up: Option<f64>, here: f64, down: Option<f64>, h: f64) -> f64 {
    let up = up.filter(|u| (u - here).abs() <= JUMP_PX);
    let down = down.filter(|d| (here - d).abs() <= JUMP_PX);
    match (up, down) {
        (Some(u), Some(d)) => (u - d) / (2.0 * h),
        (None, Some(d)) => (here - d) / h,
        (Some(u), None) => (u - here) / h,
        (None, None) => 0.0,
    }
}

/// [`derivative`] of each residual of a block.
fn differences(up: Option<&[f64]>, here: &[f64], down: Option<&[f64]>, h: f64) -> Vec<f64> {
    (0..here.len()).map(|i| derivative(up.map(|u| u[i]), here[i], down.map(|d| d[i]), h)).collect()
}

/// A gradient (in the scaled units of [`Problem::solve`]'s convergence test, px) this small is
/// the forward model's precision: it solves each corner to [`mirrorview_optics::FORWARD_TOL_PX`]
/// (1e-6 px), so exact corners leave residuals ~1e-9 px whose slopes are noise.
const GRADIENT_FLOOR_PX: f64 = 1e-7;

/// Huber loss threshold (px): corners within it count quadratically, beyond it linearly.
pub const HUBER_PX: f64 = 1.0;
const MAX_ITERS: usize = 100;
/// An adjustment that ends with a larger RMS reprojection error did not find the unit (detected
/// corners are good to ~0.1 px; a wrong board size or order leaves pixels).
pub const MAX_FIT_RMS_PX: f64 = 2.0;

/// One image's detected board: corners by their index in the board's order (`j·cols + i`).
#[derive(Clone, Debug)]
pub struct Observation {
    /// The image (its path, for reports).
    pub name: String,
    /// Camera pixels of the board's inner corners used, `ids[k]`'s at `k`.
    pub corners: Vec<[f64; 2]>,
    /// The board index of each entry of `corners`.
    pub ids: Vec<usize>,
}

impl Observation {
    /// Every corner of the board, in the board's order.
    pub fn new(name: impl Into<String>, corners: Vec<[f64; 2]>) -> Observation {
        let ids = (0..corners.len()).collect();
        Observation { name: name.into(), corners, ids }
    }

    /// The corners at `keep` (indices into `corners`) only.
    pub fn subset(&self, keep: &[usize]) -> Observation {
        Observation {
            name: self.name.clone(),
            corners: keep.iter().map(|&k| self.corners[k]).collect(),
            ids: keep.iter().map(|&k| self.ids[k]).collect(),
        }
    }
}

/// A board's pose in the nominal frame: `p = r·p_board + t_mm`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoardPose {
    /// Rotation (board axes → nominal frame).
    pub r: Rot3,
    /// Position of the board's origin (mm).
    pub t_mm: Vec3,
}

impl BoardPose {
    /// `[rx, ry, rz]` (degrees) with `R = Rz·Ry·Rx`.
    pub fn rotation_deg(&self) -> [f64; 3] {
        let m = &self.r.m;
        let ry = -m[2][0].clamp(-1.0, 1.0).asin();
        [m[2][1].atan2(m[2][2]).to_degrees(), ry.to_degrees(), m[1][0].atan2(m[0][0]).to_degrees()]
    }

    fn point(&self, board: &Checkerboard, k: usize) -> Vec3 {
        let [x, y] = board.point(k);
        self.r.apply(Vec3::new(x, y, 0.0)) + self.t_mm
    }

    /// This pose turned by the rotation vector `w` (radians, applied on the left) and moved by `dt`.
    fn moved(&self, w: [f64; 3], dt: [f64; 3]) -> BoardPose {
        BoardPose { r: mul(&exp_so3(w), &self.r), t_mm: self.t_mm + Vec3::from(dt) }
    }
}

/// One image's figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ImageReport {
    /// The image.
    pub path: String,
    /// Corners used.
    pub corners: usize,
    /// RMS reprojection error of its corners (px).
    pub rms_px: f64,
}

/// One kind of residual in a calibration.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ResidualGroup {
    /// `corners` (2 per corner) or `outline` (1 per ray).
    pub name: &'static str,
    /// Residuals.
    pub residuals: usize,
    /// Their RMS (px), per residual: for the corners per coordinate (the corner RMS of
    /// [`Calibration::rms_px`], a distance, is √2 of it for round noise).
    pub rms_px: f64,
    /// Their noise level as the fit estimates it (px, per residual as `rms_px`): `√(WSSR_g / r_g)` with `r_g` the group's
    /// share of the redundancy; NaN where that share is below 1 (nothing left to measure it).
    pub sigma_px: f64,
    /// The group's share of the redundancy `n − k`.
    pub redundancy: f64,
}

/// What a calibration found.
#[derive(Clone, Debug)]
pub struct Calibration {
    /// The estimate.
    pub unit: Unit,
    /// One standard deviation of each parameter (0 for a held one): from the normal matrix at the
    /// solution with each residual group weighted by its own estimated variance ([`groups`]).
    ///
    /// [`groups`]: Calibration::groups
    pub stddev: Unit,
    /// Held parameters.
    pub fixed: [bool; NPARAMS],
    /// RMS reprojection error over all corners (px).
    pub rms_px: f64,
    /// RMS of the mirror's outline, measured − modelled (px), when it took part.
    pub outline_rms_px: Option<f64>,
    /// Rays of the outline that took part.
    pub outline_rays: usize,
    /// Per image.
    pub images: Vec<ImageReport>,
    /// Each board's pose, in image order.
    pub boards: Vec<BoardPose>,
    /// Pairs of free parameters whose estimates are correlated above 0.95 (poorly determined
    /// separately), with the correlation.
    pub correlated: Vec<(String, String, f64)>,
    /// Each kind of residual (`corners`, then `outline` when it took part): its own noise level,
    /// estimated in the fit (variance components).
    pub groups: Vec<ResidualGroup>,
    /// LM iterations of the final adjustment (all its re-weighted solves).
    pub iterations: usize,
    /// Whether it converged (else it stopped where no step lowered the error, the gradient not
    /// small: the estimate may be poor — more views, or `--fix` one of a correlated pair).
    pub converged: bool,
    /// Residuals (2 per corner, 1 per outline ray).
    pub n_residuals: usize,
    /// Free parameters (the unit's and 6 per board).
    pub n_params: usize,
}

impl Calibration {
    /// `Ok` when the result can be used: the adjustment converged and every free parameter's σ
    /// is finite. Else a named error ([`Error::NotConverged`], [`Error::Undetermined`]): a
    /// caller that goes on anyway (`calibrate --allow-unconverged`) must say so.
    pub fn check(&self) -> Result<()> {
        crate::unit::undetermined(&self.fixed, &self.stddev, "the normal matrix")?;
        if !self.converged {
            let correlated = if self.correlated.is_empty() {
                String::new()
            } else {
                let pairs: Vec<String> =
                    self.correlated.iter().map(|(a, b, r)| format!("{a} ~ {b} ({r:+.3})")).collect();
                format!(" (correlated: {})", pairs.join(", "))
            };
            return Err(Error::NotConverged { iterations: self.iterations, rms_px: self.rms_px, correlated });
        }
        Ok(())
    }
}

fn mul(a: &Rot3, b: &Rot3) -> Rot3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a.m[i][k] * b.m[k][j]).sum();
        }
    }
    Rot3 { m }
}

/// Rodrigues: the rotation by the vector `w` (radians).
fn exp_so3(w: [f64; 3]) -> Rot3 {
    let th = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let (a, b) = if th < 1e-8 {
        (1.0 - th * th / 6.0, 0.5 - th * th / 24.0)
    } else {
        (th.sin() / th, (1.0 - th.cos()) / (th * th))
    };
    Rot3 { m: skew_series(w, a, b) }
}

/// `I + a·[w]× + b·[w]×²`: Rodrigues' form ([`exp_so3`]) and SO(3)'s left Jacobian
/// ([`left_jacobian`]) with their own `a`, `b`.
fn skew_series(w: [f64; 3], a: f64, b: f64) -> [[f64; 3]; 3] {
    let [x, y, z] = w;
    let k = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]];
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let kk: f64 = (0..3).map(|l| k[i][l] * k[l][j]).sum();
            m[i][j] = f64::from(u8::from(i == j)) + a * k[i][j] + b * kk;
        }
    }
    m
}

/// SO(3)'s left Jacobian at `v`: `exp(v + δ) = exp(J_l(v)·δ)·exp(v)` to first order in `δ`;
/// `J_l = I + (1 − cos θ)/θ²·[v]× + (θ − sin θ)/θ³·[v]×²`.
fn left_jacobian(v: [f64; 3]) -> [[f64; 3]; 3] {
    let th = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let (a, b) = if th < 1e-5 {
        (0.5 - th * th / 24.0, 1.0 / 6.0 - th * th / 120.0)
    } else {
        ((1.0 - th.cos()) / (th * th), (th - th.sin()) / (th * th * th))
    };
    skew_series(v, a, b)
}

/// Projects every corner of one board, its pose given in the *mirror's* frame (the adjustment's
/// parameterization: the images depend on the boards relative to the mirror far more than on the
/// camera's place, so a board pose in the camera's frame trades off against the mirror's decentre
/// and tilt; in the mirror's frame it does not). The corners were seen, so the model's
/// visibility limits do not apply to them ([`Rig::solve_target_unbounded`]): `None` only when
/// one has no solution at all.
fn project_board(rig: &Rig, board: &Checkerboard, pose: &BoardPose, ids: &[usize]) -> Option<Vec<[f64; 2]>> {
    let unit = rig.pose();
    ids.iter()
        .map(|&k| {
            rig.solve_target_unbounded(Target::Point(unit.point_to_nominal(pose.point(board, k)))).pixel()
        })
        .collect()
}

/// Residuals of one board (predicted − observed, 2 per corner).
fn board_residuals(rig: &Rig, board: &Checkerboard, pose: &BoardPose, obs: &Observation) -> Option<Vec<f64>> {
    let p = project_board(rig, board, pose, &obs.ids)?;
    Some(p.iter().zip(&obs.corners).flat_map(|(p, o)| [p[0] - o[0], p[1] - o[1]]).collect())
}

/// The Huber weight of a corner's residual `(rx, ry)`.
fn huber_w(rx: f64, ry: f64) -> f64 {
    let s = rx.hypot(ry);
    if s <= HUBER_PX {
        1.0
    } else {
        HUBER_PX / s
    }
}

/// The Huber cost of residuals (pairs per corner).
fn cost(r: &[f64]) -> f64 {
    r.chunks_exact(2)
        .map(|c| {
            let s = c[0].hypot(c[1]);
            if s <= HUBER_PX {
                0.5 * s * s
            } else {
                HUBER_PX * (s - 0.5 * HUBER_PX)
            }
        })
        .sum()
}

fn rms(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2) as f64).sqrt()
}

/// The adjustment's state: the unit's vector and the boards' poses.
#[derive(Clone)]
struct State {
    u: [f64; NPARAMS],
    boards: Vec<BoardPose>,
}

/// The outline's rays `(angle, radius)` on the lens's image circle, and their centre.
type OutlineRays<'a> = (&'a [(f64, f64)], [f64; 2]);

struct Problem<'a> {
    base: &'a Rig,
    board: &'a Checkerboard,
    obs: &'a [Observation],
    /// Free unit parameters (indices into PARAMS).
    free: Vec<usize>,
    /// Whether the boards' poses are free.
    boards_free: bool,
    /// Only these boards take part (the initialization fits one at a time).
    only: Option<usize>,
    /// The mirror's outline, measured, each ray on its piece (a block of residuals after the
    /// boards', one per ray, stored as pairs `(r, 0)` so the Huber weights and the pair
    /// bookkeeping stay one), and the rays' centre.
    boundary: Option<OutlineRays<'a>>,
    /// The outline's residuals are multiplied by this (its weight's square root relative to the
    /// corners': the ratio of their noise levels, estimated in [`calibrate`]).
    outline_scale: f64,
    /// Set when the solve stopped without converging (no descent with a gradient that is not
    /// small, or out of iterations).
    stalled: std::sync::atomic::AtomicBool,
}

impl<'a> Problem<'a> {
    /// The corner adjustment of every image over `free` and the boards' poses, no outline: what
    /// each use below starts from, changing the fields it needs.
    fn corners(base: &'a Rig, board: &'a Checkerboard, obs: &'a [Observation], free: Vec<usize>) -> Self {
        Problem {
            base,
            board,
            obs,
            free,
            boards_free: true,
            only: None,
            boundary: None,
            outline_scale: 1.0,
            stalled: Default::default(),
        }
    }

    fn images(&self) -> Vec<usize> {
        match self.only {
            Some(b) => vec![b],
            None => (0..self.obs.len()).collect(),
        }
    }

    fn n_params(&self) -> usize {
        self.free.len() + if self.boards_free { 6 * self.images().len() } else { 0 }
    }

    fn residuals(&self, s: &State) -> Option<Vec<Vec<f64>>> {
        let rig = Unit::from_vec(&s.u).rig(self.base).ok()?;
        let mut blocks: Vec<Vec<f64>> = self
            .images()
            .par_iter()
            .map(|&b| board_residuals(&rig, self.board, &s.boards[b], &self.obs[b]))
            .collect::<Option<_>>()?;
        if let (Some(b), None) = (self.boundary, self.only) {
            blocks.push(
                boundary::circle_residuals(&rig, b.1, b.0)?
                    .into_iter()
                    .flat_map(|r| [r * self.outline_scale, 0.0])
                    .collect(),
            );
        }
        Some(blocks)
    }

    /// The Jacobian (row-major, rows = residuals of the images in order, cols = free params).
    fn jacobian(&self, s: &State) -> Option<(Vec<f64>, usize)> {
        let imgs = self.images();
        // Unit columns: every image's residuals. Central differences; one-sided where one side
        // loses a corner (one right at the lens cone's or the rim's edge).
        let base = self.residuals(s)?;
        let rows: usize = base.iter().map(Vec::len).sum();
        let k = self.n_params();
        let mut j = vec![0.0; rows * k];
        let offsets: Vec<usize> = base
            .iter()
            .scan(0, |acc, b| {
                let o = *acc;
                *acc += b.len();
                Some(o)
            })
            .collect();
        let cols: Vec<Option<Vec<Vec<f64>>>> = self
            .free
            .par_iter()
            .map(|&p| {
                let h = STEP[p];
                let (mut up, mut dn) = (s.clone(), s.clone());
                up.u[p] += h;
                dn.u[p] -= h;
                let (a, b) = (self.residuals(&up), self.residuals(&dn));
                if a.is_none() && b.is_none() {
                    return None;
                }
                Some(
                    base.iter()
                        .enumerate()
                        .map(|(ii, here)| {
                            differences(
                                a.as_ref().map(|a| &a[ii][..]),
                                here,
                                b.as_ref().map(|b| &b[ii][..]),
                                h,
                            )
                        })
                        .collect(),
                )
            })
            .collect();
        for (c, col) in cols.into_iter().enumerate() {
            for (ii, r) in col?.iter().enumerate() {
                for (row, v) in r.iter().enumerate() {
                    j[(offsets[ii] + row) * k + c] = *v;
                }
            }
        }
        if self.boards_free {
            let rig = Unit::from_vec(&s.u).rig(self.base).ok()?;
            let blocks: Vec<Option<Vec<Vec<f64>>>> = imgs
                .par_iter()
                .enumerate()
                .map(|(ii, &b)| {
                    (0..6)
                        .map(|m| {
                            let h = BOARD_STEP[m / 3];
                            let mut e = [0.0; 6];
                            e[m] = h;
                            let plus = s.boards[b].moved([e[0], e[1], e[2]], [e[3], e[4], e[5]]);
                            let minus = s.boards[b].moved([-e[0], -e[1], -e[2]], [-e[3], -e[4], -e[5]]);
                            let a = board_residuals(&rig, self.board, &plus, &self.obs[b]);
                            let z = board_residuals(&rig, self.board, &minus, &self.obs[b]);
                            if a.is_none() && z.is_none() {
                                return None;
                            }
                            // This board's residuals here: its block of `base`.
                            Some(differences(a.as_deref(), &base[ii], z.as_deref(), h))
                        })
                        .collect()
                })
                .collect();
            for (ii, blk) in blocks.into_iter().enumerate() {
                for (m, col) in blk?.iter().enumerate() {
                    let c = self.free.len() + 6 * ii + m;
                    for (row, v) in col.iter().enumerate() {
                        j[(offsets[ii] + row) * k + c] = *v;
                    }
                }
            }
        }
        Some((j, rows))
    }

    fn step(&self, s: &State, d: &[f64]) -> State {
        let mut n = s.clone();
        for (c, &p) in self.free.iter().enumerate() {
            n.u[p] += d[c];
        }
        if self.boards_free {
            for (ii, b) in self.images().into_iter().enumerate() {
                let o = self.free.len() + 6 * ii;
                n.boards[b] = s.boards[b].moved([d[o], d[o + 1], d[o + 2]], [d[o + 3], d[o + 4], d[o + 5]]);
            }
        }
        n
    }

    /// Levenberg–Marquardt with Huber weights (IRLS): `(JᵀWJ + λ·diag(JᵀWJ)) δ = −JᵀWr`.
    /// Returns the final state, iterations and residuals (the covariance is the caller's, from
    /// the Jacobian at that state).
    fn solve(&self, mut s: State) -> Result<(State, usize, Vec<f64>)> {
        let k = self.n_params();
        let flat = |r: Vec<Vec<f64>>| r.into_iter().flatten().collect::<Vec<f64>>();
        let mut r = flat(self.residuals(&s).ok_or_else(|| Error::Diverged {
            why: "a corner is not seen through the initial guess".into(),
            last_rms_px: f64::NAN,
        })?);
        let mut c = cost(&r);
        let mut lambda = 1e-3;
        let mut iters = 0;
        for it in 0..MAX_ITERS {
            iters = it + 1;
            let (j, rows) = self.jacobian(&s).ok_or_else(|| Error::Diverged {
                why: "a corner left the mirror while differentiating".into(),
                last_rms_px: rms(&r),
            })?;
            let w: Vec<f64> = r.chunks_exact(2).map(|p| huber_w(p[0], p[1])).collect();
            let (a, g, _) = covariance::weighted_normal(&j, k, &r, &w, &(0..rows));
            let mut improved = false;
            while lambda < 1e12 {
                let mut m = a.clone();
                for i in 0..k {
                    m[i * k + i] += lambda * a[i * k + i].max(1e-12);
                }
                let neg_g: Vec<f64> = g.iter().map(|v| -v).collect();
                let Some(d) = cholesky_solve(&m, &neg_g, k) else {
                    lambda *= 10.0;
                    continue;
                };
                let trial = self.step(&s, &d);
                match self.residuals(&trial) {
                    Some(tr) => {
                        let tr = flat(tr);
                        let tc = cost(&tr);
                        if tc < c {
                            let rel = (c - tc) / c.max(1e-300);
                            s = trial;
                            r = tr;
                            c = tc;
                            // A tiny decrease is convergence only when the step was not damped
                            // to nothing: at a large λ the step is small because λ is, and the
                            // next ones (λ falls) may still descend far.
                            let damped = lambda > 1.0;
                            lambda = (lambda / 3.0).max(1e-9);
                            improved = true;
                            if rel < 1e-12 && !damped {
                                return Ok((s, iters, r));
                            }
                            break;
                        }
                        lambda *= 4.0;
                    }
                    None => lambda *= 4.0,
                }
            }
            if !improved {
                // No step lowers the cost: a minimum (to the model's precision) when the
                // gradient is tiny, else a failure to descend. Tiny in each parameter's own
                // units: `g_i / √A_ii` is the cost's slope along a step that moves the residuals
                // by 1 (px), so the test does not mix px, degrees and mm; below 1e-6 of the
                // residuals' norm (measured at converged noise-level fits: 1e-8–1e-7), or below
                // the forward model's own precision on exact data.
                let gmax =
                    (0..k).map(|i| g[i].abs() / a[i * k + i].max(1e-300).sqrt()).fold(0.0f64, f64::max);
                if gmax < 1e-6 * c.sqrt() + GRADIENT_FLOOR_PX {
                    return Ok((s, iters, r));
                }
                if rms(&r) < 1.0 {
                    // Stuck in a narrow valley (the principal point, the mirror's yaw and its
                    // decentre nearly trade off): the result stands, flagged.
                    self.stalled.store(true, std::sync::atomic::Ordering::Relaxed);
                    return Ok((s, iters, r));
                }
                return Err(Error::Diverged { why: "no step lowers the error".into(), last_rms_px: rms(&r) });
            }
        }
        self.stalled.store(true, std::sync::atomic::Ordering::Relaxed);
        Ok((s, iters, r))
    }
}

/// Calibrates the unit from `obs` (each image's board corners) and, when given, the mirror's
/// outline (only its rays on the lens's image circle take part), starting from `initial` (the
/// config's unit, used as the initial guess), holding the parameters flagged in `fixed`.
pub fn calibrate(
    initial: &Rig,
    board: &Checkerboard,
    obs: &[Observation],
    boundary: Option<&Boundary>,
    fixed: [bool; NPARAMS],
) -> Result<Calibration> {
    for o in obs {
        let n = board.corners();
        let mut seen = vec![false; n];
        let why = if o.ids.len() != o.corners.len() {
            Some(format!("{} corners but {} board indices", o.corners.len(), o.ids.len()))
        } else if o.ids.len() < 4 {
            Some(format!("{} corners: a board's pose needs 4 or more", o.ids.len()))
        } else {
            o.ids.iter().find_map(|&k| match seen.get_mut(k) {
                None => Some(format!("board index {k}: the board has {n} corners (0..{n})")),
                Some(true) => Some(format!("board index {k} given twice")),
                Some(s) => {
                    *s = true;
                    None
                }
            })
        };
        if let Some(why) = why {
            return Err(Error::BadObservation { name: o.name.clone(), why });
        }
    }
    let free: Vec<usize> = (0..NPARAMS).filter(|&p| !fixed[p]).collect();
    let per_view = 2 * board.corners() - 6;
    let intrinsics_free = free.iter().any(|p| param::INTRINSICS.contains(p));
    let need = if intrinsics_free { 3 } else { 1 }.max(free.len().div_ceil(per_view.max(1)));
    if obs.len() < need {
        return Err(Error::TooFewViews {
            have: obs.len(),
            need,
            params: free.len(),
            why: if intrinsics_free {
                "a plane fixes two constraints on the intrinsics per view: at least 3 views".into()
            } else {
                format!("each view adds {per_view} equations beyond its own pose")
            },
        });
    }
    let mut state = initial_state(initial, board, obs)?;
    if intrinsics_free {
        orientations_suffice(&state.boards, obs)?;
    }
    sections_suffice(initial, board, &state.boards, obs, &free)?;
    // The outline's rays on the lens's image circle (see the boundary module).
    let rays =
        boundary.map(|b| (boundary::circle_rays(b), b.centre)).filter(|(r, _)| r.len() >= MIN_OUTLINE_RAYS);
    // From a guess whose lens is percent off (a real unit's focal length 1–3 %, its principal
    // point 5–20 px) and whose mirror sits up to 1° / 1 mm from the design's, every parameter at
    // once settled in false minima (3.15 px RMS from a focal 2.35 % and a principal point
    // 12.5 / 7.5 px off): the principal point and the mirror's pose form one long valley in the
    // corners' error (a random unit stalled 10 px along it at 0.2 px RMS). So the start runs in
    // stages, each from the last's estimate ([`start_stages`]): with the outline, the principal
    // point first from the lens's image circle alone, which has no such valley; then what the
    // boards determine best; the full set on the corners (the outline through a guess that far
    // off pulled a unit into a false minimum at 0.53 px); last, below, everything together.
    for (sub, outline_only) in start_stages(&free, rays.is_some()) {
        let prob = if outline_only {
            Problem {
                boards_free: false,
                boundary: rays.as_ref().map(|(r, c)| (r.as_slice(), *c)),
                ..Problem::corners(initial, board, &[], sub)
            }
        } else {
            Problem::corners(initial, board, obs, sub)
        };
        // A stage that does not descend leaves the start as it was: the full adjustment decides.
        if let Ok((s, ..)) = prob.solve(state.clone()) {
            state = s;
        }
    }
    let mut prob = Problem {
        boundary: rays.as_ref().map(|(r, c)| (r.as_slice(), *c)),
        ..Problem::corners(initial, board, obs, free.clone())
    };
    let n_corner = 2 * obs.iter().map(|o| o.corners.len()).sum::<usize>();
    // Solve, estimate each group's noise (variance components), and while the outline's weight
    // relative to the corners' is off by more than 10 % in σ, re-weight and solve again from
    // there (measured: 2–3 solves; the later ones a few iterations each).
    let mut iterations = 0;
    let (r_all, est, k) = loop {
        prob.stalled.store(false, std::sync::atomic::Ordering::Relaxed);
        let (s, it, r_all) = prob.solve(state)?;
        state = s;
        iterations += it;
        let corners_rms = rms(&r_all[..n_corner]);
        if !(corners_rms <= MAX_FIT_RMS_PX) {
            return Err(Error::Diverged {
                why: format!(
                    "the model does not fit the corners (RMS above {MAX_FIT_RMS_PX} px): the wrong board, or images of another unit?"
                ),
                last_rms_px: corners_rms,
            });
        }
        let k = prob.n_params();
        let n = n_corner + (r_all.len() - n_corner) / 2;
        if n <= k {
            return Err(Error::TooFewViews {
                have: obs.len(),
                need: obs.len() + 1,
                params: k,
                why: format!("{n} equations for {k} unknowns"),
            });
        }
        // The covariance at the solution: the Jacobian there, not the last iteration's.
        let (j, rows) = prob.jacobian(&state).ok_or_else(|| Error::Diverged {
            why: "a corner left the mirror while differentiating at the solution".into(),
            last_rms_px: corners_rms,
        })?;
        let w: Vec<f64> = r_all.chunks_exact(2).map(|p| huber_w(p[0], p[1])).collect();
        let mut groups = vec![covariance::Group { rows: 0..n_corner, n: n_corner }];
        if rows > n_corner {
            groups.push(covariance::Group { rows: n_corner..rows, n: (rows - n_corner) / 2 });
        }
        let est = covariance::estimate(&j, k, &r_all, &w, &groups);
        let ratio = match est.groups.as_slice() {
            [c, o] => o.variance / c.variance,
            _ => 1.0,
        };
        if !ratio.is_finite() || ratio <= 0.0 || (ratio.sqrt() - 1.0).abs() < 0.1 || iterations >= MAX_ITERS {
            break (r_all, est, k);
        }
        prob.outline_scale /= ratio.sqrt();
    };
    let scale = prob.outline_scale;
    let (r, r_outline) = r_all.split_at(n_corner);
    // The outline's residuals in pixels again.
    let outline: Vec<f64> = r_outline.iter().step_by(2).map(|v| v / scale).collect();
    let n = r.len() + outline.len();
    let mut sd = [0.0; NPARAMS];
    let mut correlated = Vec::new();
    if let Some(cov) = &est.cov {
        for (c, &p) in free.iter().enumerate() {
            sd[p] = cov[c * k + c].max(0.0).sqrt();
        }
        for (a, &pa) in free.iter().enumerate() {
            for (b, &pb) in free.iter().enumerate().skip(a + 1) {
                let rho = cov[a * k + b] / (cov[a * k + a] * cov[b * k + b]).sqrt();
                if rho.abs() > 0.95 {
                    correlated.push((PARAMS[pa].to_owned(), PARAMS[pb].to_owned(), rho));
                }
            }
        }
    } else {
        sd = [f64::INFINITY; NPARAMS];
        for (p, v) in sd.iter_mut().enumerate() {
            if fixed[p] {
                *v = 0.0;
            }
        }
    }
    let group_report =
        |name: &'static str, res: &[f64], c: Option<&covariance::Component>, unit: f64| ResidualGroup {
            name,
            residuals: c.map_or(res.len(), |c| c.n),
            rms_px: (res.iter().map(|v| v * v).sum::<f64>() / res.len().max(1) as f64).sqrt(),
            sigma_px: c.map_or(f64::NAN, |c| c.variance.sqrt() / unit),
            redundancy: c.map_or(f64::NAN, |c| c.redundancy),
        };
    let mut groups = vec![group_report("corners", r, est.groups.first(), 1.0)];
    if !outline.is_empty() {
        groups.push(group_report("outline", &outline, est.groups.get(1), scale));
    }
    let mut images = Vec::new();
    let mut off = 0;
    for o in obs {
        let m = 2 * o.corners.len();
        images.push(ImageReport {
            path: o.name.clone(),
            corners: o.corners.len(),
            rms_px: rms(&r[off..off + m]),
        });
        off += m;
    }
    Ok(Calibration {
        unit: Unit::from_vec(&state.u),
        stddev: Unit::from_vec(&sd),
        fixed,
        rms_px: rms(r),
        outline_rms_px: (!outline.is_empty())
            .then(|| (outline.iter().map(|v| v * v).sum::<f64>() / outline.len() as f64).sqrt()),
        outline_rays: outline.len(),
        images,
        boards: {
            // Back in the camera's nominal frame, through the estimated mirror pose.
            let pose = Unit::from_vec(&state.u).rig(initial)?.pose().to_owned();
            state
                .boards
                .iter()
                .map(|b| BoardPose {
                    r: mul(&pose.nominal_from_mirror(), &b.r),
                    t_mm: pose.point_to_nominal(b.t_mm),
                })
                .collect()
        },
        correlated,
        groups,
        iterations,
        converged: !prob.stalled.load(std::sync::atomic::Ordering::Relaxed),
        n_residuals: n,
        n_params: k,
    })
}

/// One image to calibrate from.
pub struct Image {
    /// Its name (path) for reports.
    pub name: String,
    /// The pixels.
    pub gray: crate::detect::Gray,
}

/// What [`calibrate_images`] did.
pub struct Outcome {
    /// The calibration of the last round.
    pub calibration: Calibration,
    /// Images without a usable board in the last round, and why.
    pub skipped: Vec<(String, Error)>,
    /// Detect–adjust rounds run.
    pub rounds: usize,
    /// The largest move of a corner between the last two rounds' detections (px).
    pub last_corner_move_px: f64,
}

/// Rounds of detection and adjustment at most: each round detects through the previous round's
/// estimate (the detector resamples the image through a model of the unit, and the closer that
/// model, the straighter the board's edges there: 0.2 px of corner bias through the nominal model
/// of a unit 0.5° off, 0.05 px through the unit's own).
pub const MAX_ROUNDS: usize = 4;
/// ... stopping when no corner moves more than this between rounds (px).
pub const ROUND_TOL_PX: f64 = 0.002;
/// The outline takes part when at least this many rays showed it (of [`boundary::RAYS`]).
pub const MIN_OUTLINE_RAYS: usize = 30;

/// Detects `board` in every image and calibrates, in rounds (see [`MAX_ROUNDS`]); `progress`
/// hears one line per image and round.
pub fn calibrate_images(
    guess: &Rig,
    board: &Checkerboard,
    images: &[Image],
    fixed: [bool; NPARAMS],
    use_outline: bool,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Outcome> {
    // The same image twice adds no information but counts twice: its corners' noise would read
    // as agreement and shrink every σ. Refused by name (pixel for pixel: a re-saved copy too).
    for (k, b) in images.iter().enumerate() {
        if let Some(a) = images[..k].iter().find(|a| a.gray == b.gray) {
            return Err(Error::BadObservation {
                name: b.name.clone(),
                why: format!("the same image as {} (pixel for pixel): a duplicate view is refused", a.name),
            });
        }
    }
    let mut model = *guess;
    // The mirror's outline, the same in every image: measured in each, the median kept.
    let outline = if use_outline {
        let c = [guess.camera().cx(), guess.camera().cy()];
        let all: Vec<Boundary> = images.iter().map(|im| boundary::detect_boundary(&im.gray, c)).collect();
        let merged = boundary::merge(&all).filter(|b| b.rays.len() >= MIN_OUTLINE_RAYS);
        progress(&match &merged {
            Some(b) => format!("the mirror's outline: {} rays", b.rays.len()),
            None => "the mirror's outline: not seen in enough of the images; corners only".to_owned(),
        });
        merged
    } else {
        None
    };
    let mut prev: Vec<Option<Observation>> = vec![None; images.len()];
    let mut last = None;
    for round in 1..=MAX_ROUNDS {
        let pano = crate::detect::Panorama::new(&model);
        let found: Vec<Result<crate::detect::Detection>> =
            images.iter().map(|im| crate::detect::detect(&im.gray, &model, &pano, board)).collect();
        let mut obs = Vec::new();
        let mut skipped = Vec::new();
        let mut moved = 0.0f64;
        for (k, (im, f)) in images.iter().zip(found).enumerate() {
            match f {
                Ok(d) => {
                    // The first round detects through the guess, whose seam is not the unit's:
                    // the corners refined across it are held out until the next round (when
                    // enough are left to place the board).
                    let keep = d.clear_of_seam(&pano, board);
                    let hold =
                        round == 1 && keep.len() < d.corners.len() && 2 * keep.len() >= d.corners.len();
                    progress(&format!(
                        "round {round}: image {}/{}: {}: {} corners ({} placed by the model fit){}",
                        k + 1,
                        images.len(),
                        im.name,
                        d.corners.len(),
                        d.fitted,
                        if hold {
                            format!(
                                " ({} by the model's seam held out this round)",
                                d.corners.len() - keep.len()
                            )
                        } else {
                            String::new()
                        }
                    ));
                    for (id, why) in &d.lost {
                        progress(&format!("round {round}: {}: corner {id} left out: {why}", im.name));
                    }
                    if let Some(p) = &prev[k] {
                        // The same corners as last round: how far they moved; a corner gained or
                        // lost is a change.
                        if p.ids != d.ids {
                            moved = f64::INFINITY;
                        }
                        for (a, b) in p.corners.iter().zip(&d.corners) {
                            moved = moved.max((a[0] - b[0]).hypot(a[1] - b[1]));
                        }
                    } else if round > 1 {
                        moved = f64::INFINITY; // a newly found board
                    }
                    let o = Observation { name: im.name.clone(), corners: d.corners, ids: d.ids };
                    prev[k] = Some(o.clone());
                    obs.push(if hold { o.subset(&keep) } else { o });
                }
                Err(e) if prev[k].is_some() => {
                    // Found through an earlier round's model, lost through this one's (a corner's
                    // window now reaching the image's edge, say): its last corners stay.
                    progress(&format!(
                        "round {round}: image {}/{}: {}: not found through this round's model ({e}); the last round's corners kept",
                        k + 1,
                        images.len(),
                        im.name
                    ));
                    if let Some(kept) = prev[k].clone() {
                        obs.push(kept);
                    }
                }
                Err(e) => {
                    progress(&format!(
                        "round {round}: image {}/{}: {}: skipped: {e}",
                        k + 1,
                        images.len(),
                        im.name
                    ));
                    prev[k] = None;
                    skipped.push((im.name.clone(), e));
                }
            }
        }
        // (Round 2 always adjusts when round 1 held k2 for the user.)
        if round > 1 && moved <= ROUND_TOL_PX && (round > 2 || fixed[K2]) {
            // The detections did not change: the last adjustment stands.
            let calibration: Calibration = last
                .take()
                .ok_or_else(|| Error::Diverged { why: "no round".into(), last_rms_px: f64::NAN })?;
            return Ok(Outcome { calibration, skipped, rounds: round - 1, last_corner_move_px: moved });
        }
        // The outline from the second round on: from a guess pixels off (the nominal design's
        // circle is 5 px wider than a k1 = −0.1 lens's), corners and circle together did not
        // descend; the first round's estimate is close enough.
        // The first round also holds k2 at the guess: from the guess, with k1 and k2 trading
        // off and the corners still biased, the full set can settle in a false minimum (5 noisy
        // views: 0.49 px RMS, then divergence; with k2 held first, 0.096 px).
        let mut held = fixed;
        if round == 1 {
            held[K2] = true;
        }
        let cal = calibrate(&model, board, &obs, outline.as_ref().filter(|_| round > 1), held)?;
        let since = match round {
            1 => String::new(),
            _ if moved.is_infinite() => "; a board newly found this round".to_owned(),
            _ => format!("; corners moved ≤ {moved:.4} px since the last round"),
        };
        progress(&format!(
            "round {round}: {} images, RMS {:.4} px, {} iterations{since}",
            obs.len(),
            cal.rms_px,
            cal.iterations
        ));
        model = cal.unit.rig(guess)?;
        if round == MAX_ROUNDS {
            return Ok(Outcome { calibration: cal, skipped, rounds: round, last_corner_move_px: moved });
        }
        last = Some(cal);
    }
    unreachable!("the loop returns in its last round")
}

/// The corner adjustment as a plain least-squares problem, for the optimizer comparison
/// (crates/calib/benches/lm.rs, `levenberg-marquardt` against ours on the same residuals and
/// Jacobians): not an API.
#[doc(hidden)]
pub mod bench_support {
    use super::*;

    /// A seeded generator for the tests' and benchmarks' noise (splitmix64): the same draws on
    /// every machine, no dependency.
    pub struct SeededRng(pub u64);

    impl SeededRng {
        /// Uniform in `[0, 1)`.
        pub fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        /// Uniform in `[-1, 1)`.
        pub fn sym(&mut self) -> f64 {
            2.0 * self.uniform() - 1.0
        }
        /// Standard normal (Box–Muller).
        pub fn gauss(&mut self) -> f64 {
            let (a, b) = (1.0 - self.uniform(), self.uniform());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        }
    }

    /// One adjustment: the unit's free parameters, then 6 per board (a rotation vector applied
    /// on the left of the start's pose, and a translation, mm), from [`Adjustment::start`].
    pub struct Adjustment {
        base: Rig,
        board: Checkerboard,
        obs: Vec<Observation>,
        free: Vec<usize>,
        start: State,
    }

    impl Adjustment {
        /// The adjustment `calibrate` runs (corners only), from its start (the boards' poses
        /// fitted with the unit held at `initial`, then the staged start's corner stages).
        pub fn new(
            initial: &Rig,
            board: &Checkerboard,
            obs: &[Observation],
            fixed: [bool; NPARAMS],
        ) -> Result<Self> {
            let mut start = initial_state(initial, board, obs)?;
            let free: Vec<Param> = (0..NPARAMS).filter(|&p| !fixed[p]).collect();
            // The staged start `calibrate` runs without the outline (from a guess percent off,
            // the full set at once stalls in a false minimum: ours at 3.25 px RMS here).
            for (sub, _) in start_stages(&free, false) {
                if let Ok((s, ..)) = Problem::corners(initial, board, obs, sub).solve(start.clone()) {
                    start = s;
                }
            }
            Ok(Adjustment { base: *initial, board: *board, obs: obs.to_vec(), free, start })
        }

        fn problem(&self) -> Problem<'_> {
            Problem::corners(&self.base, &self.board, &self.obs, self.free.clone())
        }

        /// Unknowns.
        pub fn n_params(&self) -> usize {
            self.free.len() + 6 * self.obs.len()
        }

        /// The start as a parameter vector.
        pub fn start(&self) -> Vec<f64> {
            let mut x: Vec<f64> = self.free.iter().map(|&p| self.start.u[p]).collect();
            x.resize(self.n_params(), 0.0);
            x
        }

        fn state(&self, x: &[f64]) -> State {
            let mut s = self.start.clone();
            for (c, &p) in self.free.iter().enumerate() {
                s.u[p] = x[c];
            }
            for b in 0..self.obs.len() {
                let o = self.free.len() + 6 * b;
                s.boards[b] =
                    self.start.boards[b].moved([x[o], x[o + 1], x[o + 2]], [x[o + 3], x[o + 4], x[o + 5]]);
            }
            s
        }

        /// The unit at `x`, in [`PARAMS`] order.
        pub fn unit_at(&self, x: &[f64]) -> [f64; NPARAMS] {
            self.state(x).u
        }

        /// Unweighted residuals at `x` (px).
        pub fn raw_residuals(&self, x: &[f64]) -> Option<Vec<f64>> {
            Some(self.problem().residuals(&self.state(x))?.into_iter().flatten().collect())
        }

        /// Residuals at `x` times the square root of their Huber weights there (the system
        /// `JᵀWJ δ = −JᵀWr` our adjustment solves each iteration, as plain least squares).
        pub fn residuals(&self, x: &[f64]) -> Option<Vec<f64>> {
            let r = self.raw_residuals(x)?;
            Some(
                r.chunks_exact(2)
                    .flat_map(|p| {
                        let w = huber_w(p[0], p[1]).sqrt();
                        [w * p[0], w * p[1]]
                    })
                    .collect(),
            )
        }

        /// The Jacobian of [`Self::residuals`] at `x` (row-major; the weights held): the
        /// adjustment's own ([`Problem::jacobian`]: central differences, one-sided where a step
        /// loses a corner or a residual jumps). Its board columns perturb the current pose
        /// (`exp(δ)·R`); here a board's rotation is `exp(v)·R₀` with `v` in `x`, and
        /// `exp(v + δ) = exp(J_l(v)·δ)·exp(v)` to first order, so those columns are the
        /// adjustment's times SO(3)'s left Jacobian at `v` (translations add alike).
        pub fn jacobian(&self, x: &[f64]) -> Option<Vec<f64>> {
            let r = self.raw_residuals(x)?;
            let (mut j, rows) = self.problem().jacobian(&self.state(x))?;
            let k = self.n_params();
            for b in 0..self.obs.len() {
                let o = self.free.len() + 6 * b;
                let jl = left_jacobian([x[o], x[o + 1], x[o + 2]]);
                for row in j.chunks_exact_mut(k).take(rows) {
                    let local = [row[o], row[o + 1], row[o + 2]];
                    for c in 0..3 {
                        row[o + c] = (0..3).map(|l| local[l] * jl[l][c]).sum();
                    }
                }
            }
            for (row, pair) in r.chunks_exact(2).enumerate() {
                let w = huber_w(pair[0], pair[1]).sqrt();
                for v in &mut j[2 * row * k..(2 * row + 2) * k] {
                    *v *= w;
                }
            }
            Some(j)
        }

        /// Ours from the same start: the unit, iterations, the RMS (px).
        pub fn solve_own(&self) -> Result<([f64; NPARAMS], usize, f64)> {
            let (s, it, r) = self.problem().solve(self.start.clone())?;
            Ok((s.u, it, rms(&r)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Calibration::check`: a result that did not converge, or whose σ is not finite, is refused
    /// by name — the guard the σ-based assertions of the calibration tests rely on.
    #[test]
    fn an_unconverged_or_undetermined_result_is_refused_by_name() {
        let mut fixed = [false; NPARAMS];
        fixed[param::P1] = true;
        let good = Calibration {
            unit: Unit::from_vec(&[
                497.0, 319.5, 239.5, 0.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.1, 0.2, 0.3, 1.0,
            ]),
            stddev: Unit::from_vec(&[
                0.01, 0.02, 0.02, 1e-4, 1e-4, 0.0, 1e-6, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-7,
            ]),
            fixed,
            rms_px: 0.05,
            outline_rms_px: None,
            outline_rays: 0,
            images: Vec::new(),
            boards: Vec::new(),
            correlated: vec![("cx".into(), "rz".into(), 0.97)],
            groups: Vec::new(),
            iterations: 12,
            converged: true,
            n_residuals: 600,
            n_params: 84,
        };
        good.check().unwrap();
        let mut stalled = good.clone();
        stalled.converged = false;
        let e = stalled.check().unwrap_err().to_string();
        assert!(e.contains("did not converge after 12 iterations") && e.contains("cx ~ rz (+0.970)"), "{e}");
        let mut singular = good.clone();
        singular.stddev.cx = f64::INFINITY;
        let e = singular.check().unwrap_err().to_string();
        assert!(e.contains("σ of cx is not finite"), "{e}");
        singular.stddev.cx = good.stddev.cx;
        singular.stddev.focal_px = f64::NAN;
        assert!(singular.check().unwrap_err().to_string().contains("focal_px"));
        // A held parameter's σ is not looked at.
        let mut held = good.clone();
        held.stddev.p1 = f64::INFINITY;
        held.check().unwrap();
    }

    /// The Jacobian's difference: central on a smooth residual (exact for a parabola, where a
    /// one-sided one is not), one-sided away from a jump on either side, 0 across jumps on both.
    #[test]
    fn a_jump_is_not_taken_for_a_slope() {
        let h = 1e-3;
        let f = |x: f64| 3.0 * x + 2.0 * x * x;
        let d = derivative(Some(f(0.5 + h)), f(0.5), Some(f(0.5 - h)), h);
        assert!((d - 5.0).abs() < 1e-9, "{d}");
        // A step of 3 px (a corner imaged through the other section) above, smooth below.
        let jump = |x: f64| f(x) + if x > 0.5 + 0.5 * h { 3.0 } else { 0.0 };
        let d = derivative(Some(jump(0.5 + h)), jump(0.5), Some(jump(0.5 - h)), h);
        assert!((d - 5.0).abs() < 0.01, "{d}");
        let d = derivative(Some(f(0.5 + h)), f(0.5) + 3.0, Some(f(0.5 - h)), h);
        assert_eq!(d, 0.0);
        // A side that loses the corner: the other side's slope, whole (not halved).
        let d = derivative(Some(f(0.5 + h)), f(0.5), None, h);
        assert!((d - 5.0).abs() < 0.01, "{d}");
        let d = derivative(None, f(0.5), Some(f(0.5 - h)), h);
        assert!((d - 5.0).abs() < 0.01, "{d}");
        // The same 3 px over the central step: 1500 times the slope.
        assert!(((jump(0.5 + h) - jump(0.5 - h)) / (2.0 * h)).abs() > 1000.0);
    }

    #[test]
    fn rodrigues_is_a_rotation_and_small_angles_are_linear() {
        let r = exp_so3([0.3, -0.2, 0.5]);
        let rt = r.transpose();
        let i = mul(&r, &rt);
        for (a, row) in i.m.iter().enumerate() {
            for (b, v) in row.iter().enumerate() {
                assert!((v - f64::from(u8::from(a == b))).abs() < 1e-15);
            }
        }
        // A quarter turn about z takes x to y.
        let q = exp_so3([0.0, 0.0, std::f64::consts::FRAC_PI_2]).apply(Vec3::new(1.0, 0.0, 0.0));
        assert!((q - Vec3::new(0.0, 1.0, 0.0)).length() < 1e-15);
    }

    /// `exp(v + δ)` against `exp(J_l(v)·δ)·exp(v)` for a small `δ`: equal to second order
    /// (measured at |δ| = 1e-6: ~1e-13), while without `J_l` they differ at first order.
    #[test]
    fn the_left_jacobian_carries_a_step_through_exp() {
        for v in [[0.0, 0.0, 0.0], [0.05, -0.02, 0.03], [0.8, 0.3, -0.5]] {
            let d = [1e-6, -2e-6, 0.5e-6];
            let jl = left_jacobian(v);
            let jd: Vec<f64> = (0..3).map(|i| (0..3).map(|l| jl[i][l] * d[l]).sum()).collect();
            let direct = exp_so3([v[0] + d[0], v[1] + d[1], v[2] + d[2]]);
            let via = mul(&exp_so3([jd[0], jd[1], jd[2]]), &exp_so3(v));
            let naive = mul(&exp_so3(d), &exp_so3(v));
            let diff = |a: &Rot3, b: &Rot3| {
                (0..3)
                    .flat_map(|i| (0..3).map(move |j| (i, j)))
                    .map(|(i, j)| (a.m[i][j] - b.m[i][j]).abs())
                    .fold(0.0, f64::max)
            };
            assert!(diff(&direct, &via) < 1e-11, "{v:?}: {}", diff(&direct, &via));
            if v[0] != 0.0 {
                assert!(diff(&direct, &naive) > 1e-8, "{v:?}: {}", diff(&direct, &naive));
            }
        }
    }
}
