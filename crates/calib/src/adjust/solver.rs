//! The adjustment's problem and its solver: the residuals of every board's corners (and the
//! outline's rays) through the unit's exact forward model, their Jacobian by differences (with
//! the jump guard), Levenberg–Marquardt with Huber weights, and the rotation algebra of the
//! boards' poses. [`super::calibrate`] sets up the stages and the rounds that use it.
//!
//! Jacobians are central differences of that model: the posed forward model is itself the
//! solution of a nonlinear system (no closed form to differentiate), and its answer is exact to
//! far below the difference steps' effect (the solver stops at steps < 1e-6 px, converging
//! quadratically; the steps below move a pixel by ~1e-3 px), so the Jacobian is accurate to
//! ~1e-4 relative — it only sets how fast LM converges, not where: the residual itself is exact.

use mirrorview_optics::{Rig, Rot3, Target};
use rayon::prelude::*;

use super::{BoardPose, Observation, HUBER_PX};
use crate::boundary;
use crate::covariance;
use crate::detect::Checkerboard;
use crate::error::{Error, Result};
use crate::linalg::cholesky_solve;
use crate::unit::{Param, Unit, NPARAMS};

/// A parameter's central-difference step (each moves an image point by ~1e-3 px).
pub(super) const fn step(p: Param) -> f64 {
    use Param::*;
    match p {
        Focal | Cx | Cy => 1e-3,
        K1 | K2 | Aspect => 1e-6,
        P1 | P2 => 1e-7,
        Rx | Ry | Rz | Dx | Dy | Dz => 1e-4,
    }
}
/// ... and for a board's pose: rotation (rad), translation (mm).
pub(super) const BOARD_STEP: [f64; 2] = [1e-6, 1e-4];
/// A residual that changes by more than this (px, or the outline's scaled units) over one
/// difference step has jumped, not moved: each step is chosen to move an image point by ~1e-3
/// px, so this is 50 of them. A corner the mirror's seam runs beside, say, is imaged through the
/// other section on one side of the step (pixels away); a central difference across that jump
/// made one Jacobian entry ~1e3 times too large, and the adjustment stalled with a large
/// gradient that no step followed (measured on random units with an off-centre field stop).
pub(super) const JUMP_PX: f64 = 0.05;

/// One residual's derivative from its values a step `h` up, here and a step down (`None`: that
/// side loses a corner — one right at the lens cone's or the rim's edge): central where both
/// sides move smoothly, one-sided where one side jumped ([`JUMP_PX`]) or is missing, 0 where
/// neither side is usable (the residual is not differentiable there; the others carry the step).
pub(super) fn derivative(up: Option<f64>, here: f64, down: Option<f64>, h: f64) -> f64 {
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
pub(super) fn differences(up: Option<&[f64]>, here: &[f64], down: Option<&[f64]>, h: f64) -> Vec<f64> {
    (0..here.len()).map(|i| derivative(up.map(|u| u[i]), here[i], down.map(|d| d[i]), h)).collect()
}

/// A gradient (in the scaled units of [`Problem::solve`]'s convergence test, px) this small is
/// the forward model's precision: it solves each corner to [`mirrorview_optics::FORWARD_TOL_PX`]
/// (1e-6 px), so exact corners leave residuals ~1e-9 px whose slopes are noise.
pub(super) const GRADIENT_FLOOR_PX: f64 = 1e-7;

pub(super) const MAX_ITERS: usize = 100;

pub(super) fn mul(a: &Rot3, b: &Rot3) -> Rot3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a.m[i][k] * b.m[k][j]).sum();
        }
    }
    Rot3 { m }
}

/// Rodrigues: the rotation by the vector `w` (radians).
pub(super) fn exp_so3(w: [f64; 3]) -> Rot3 {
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
pub(super) fn skew_series(w: [f64; 3], a: f64, b: f64) -> [[f64; 3]; 3] {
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
pub(super) fn left_jacobian(v: [f64; 3]) -> [[f64; 3]; 3] {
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
pub(super) fn project_board(
    rig: &Rig,
    board: &Checkerboard,
    pose: &BoardPose,
    ids: &[usize],
) -> Option<Vec<[f64; 2]>> {
    let unit = rig.pose();
    ids.iter()
        .map(|&k| {
            rig.solve_target_unbounded(Target::Point(unit.point_to_nominal(pose.point(board, k)))).pixel()
        })
        .collect()
}

/// Residuals of one board (predicted − observed, 2 per corner).
pub(super) fn board_residuals(
    rig: &Rig,
    board: &Checkerboard,
    pose: &BoardPose,
    obs: &Observation,
) -> Option<Vec<f64>> {
    let p = project_board(rig, board, pose, &obs.ids)?;
    Some(p.iter().zip(&obs.corners).flat_map(|(p, o)| [p[0] - o[0], p[1] - o[1]]).collect())
}

/// The Huber weight of a corner's residual `(rx, ry)`.
pub(super) fn huber_w(rx: f64, ry: f64) -> f64 {
    let s = rx.hypot(ry);
    if s <= HUBER_PX {
        1.0
    } else {
        HUBER_PX / s
    }
}

/// The Huber cost of residuals (pairs per corner).
pub(super) fn cost(r: &[f64]) -> f64 {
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

pub(super) fn rms(r: &[f64]) -> f64 {
    if r.is_empty() {
        return 0.0;
    }
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2) as f64).sqrt()
}

/// The adjustment's state: the unit's vector and the boards' poses.
#[derive(Clone)]
pub(super) struct State {
    pub(super) u: [f64; NPARAMS],
    pub(super) boards: Vec<BoardPose>,
    /// The field stop relative to the lens circle (zero unless [`Problem::stop`] frees it).
    pub(super) stop: boundary::Stop,
}

/// The difference step of the field stop's offset and radius (px).
const STOP_STEP_PX: f64 = 1e-3;

/// Which edge an outline's rays measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Edge {
    /// The lens's image circle, or a field stop under a prior: [`boundary::stop_residuals`].
    Circle,
    /// The mirror's rim, where no image circle ends the image: [`crate::rim::rim_residuals`].
    Rim,
}

impl Edge {
    /// As the reports name it.
    pub(super) fn name(self) -> &'static str {
        match self {
            Edge::Circle => "circle",
            Edge::Rim => "rim",
        }
    }
}

/// The outline's rays `(angle, radius)`, their centre, and the edge they lie on.
pub(super) type OutlineRays<'a> = (&'a [(f64, f64)], [f64; 2], Edge);

pub(super) struct Problem<'a> {
    pub(super) base: &'a Rig,
    pub(super) board: &'a Checkerboard,
    pub(super) obs: &'a [Observation],
    /// Free unit parameters (indices into PARAMS).
    pub(super) free: Vec<Param>,
    /// Whether the boards' poses are free.
    pub(super) boards_free: bool,
    /// Only these boards take part (the initialization fits one at a time).
    pub(super) only: Option<usize>,
    /// The mirror's outline, measured, each ray on its piece (a block of residuals after the
    /// boards', one per ray, stored as pairs `(r, 0)` so the Huber weights and the pair
    /// bookkeeping stay one), and the rays' centre.
    pub(super) boundary: Option<OutlineRays<'a>>,
    /// The outline's residuals are multiplied by this (its weight's square root relative to the
    /// corners': the ratio of their noise levels, estimated in [`calibrate`]).
    pub(super) outline_scale: f64,
    /// The field stop's prior: when given (and the outline's rays are the circle's), its offset
    /// and radius are three more unknowns (after the unit's, before the boards'), each with a
    /// prior residual `value / σ` (a block after the outline's, two pairs).
    pub(super) stop: Option<boundary::StopPrior>,
    /// The prior's residuals are multiplied by this: the corners' σ (px), so that in the
    /// solve's one weight they count as the prior says (set in [`super::calibrate`]).
    pub(super) prior_scale: f64,
    /// Set when the solve stopped without converging (no descent with a gradient that is not
    /// small, or out of iterations).
    pub(super) stalled: std::sync::atomic::AtomicBool,
}

impl<'a> Problem<'a> {
    /// The corner adjustment of every image over `free` and the boards' poses, no outline: what
    /// each use below starts from, changing the fields it needs.
    pub(super) fn corners(
        base: &'a Rig,
        board: &'a Checkerboard,
        obs: &'a [Observation],
        free: Vec<Param>,
    ) -> Self {
        Problem {
            base,
            board,
            obs,
            free,
            boards_free: true,
            only: None,
            boundary: None,
            outline_scale: 1.0,
            stop: None,
            prior_scale: 0.01,
            stalled: Default::default(),
        }
    }

    pub(super) fn images(&self) -> Vec<usize> {
        match self.only {
            Some(b) => vec![b],
            None => (0..self.obs.len()).collect(),
        }
    }

    /// The field stop's prior, when its offset and radius are unknowns of this problem.
    pub(super) fn stop_free(&self) -> Option<boundary::StopPrior> {
        match (self.boundary, self.only) {
            (Some((_, _, Edge::Circle)), None) => self.stop,
            _ => None,
        }
    }

    /// The unknowns of the field stop (0 or 3), after the unit's.
    fn n_stop(&self) -> usize {
        if self.stop_free().is_some() {
            3
        } else {
            0
        }
    }

    pub(super) fn n_params(&self) -> usize {
        self.free.len() + self.n_stop() + if self.boards_free { 6 * self.images().len() } else { 0 }
    }

    pub(super) fn residuals(&self, s: &State) -> Option<Vec<Vec<f64>>> {
        let rig = Unit::from_vec(&s.u).rig(self.base).ok()?;
        let mut blocks: Vec<Vec<f64>> = self
            .images()
            .par_iter()
            .map(|&b| board_residuals(&rig, self.board, &s.boards[b], &self.obs[b]))
            .collect::<Option<_>>()?;
        blocks.extend(self.outline_blocks(&rig, s)?);
        Some(blocks)
    }

    /// The blocks after the boards': the outline's rays (when it takes part), then the field
    /// stop's prior (when it is free).
    fn outline_blocks(&self, rig: &Rig, s: &State) -> Option<Vec<Vec<f64>>> {
        let mut blocks = Vec::new();
        if let (Some(b), None) = (self.boundary, self.only) {
            let stop = if self.stop_free().is_some() { s.stop } else { boundary::Stop::default() };
            blocks.push(
                match b.2 {
                    Edge::Circle => boundary::stop_residuals(rig, b.1, b.0, &stop)?,
                    Edge::Rim => crate::rim::rim_residuals(rig, b.1, b.0)?,
                }
                .into_iter()
                .flat_map(|r| [r * self.outline_scale, 0.0])
                .collect(),
            );
        }
        if let Some(p) = self.stop_free() {
            let k = self.prior_scale;
            blocks.push(vec![
                k * s.stop.offset_px[0] / p.centre_sd_px,
                k * s.stop.offset_px[1] / p.centre_sd_px,
                k * s.stop.radius_px / p.radius_sd_px,
                0.0,
            ]);
        }
        Some(blocks)
    }

    /// The Jacobian (row-major, rows = residuals of the images in order, cols = free params).
    pub(super) fn jacobian(&self, s: &State) -> Option<(Vec<f64>, usize)> {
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
                let h = step(p);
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
        if self.stop_free().is_some() {
            // The stop moves the outline's rays and its prior only: the blocks after the boards'.
            let rig = Unit::from_vec(&s.u).rig(self.base).ok()?;
            let first = imgs.len();
            for m in 0..3 {
                let moved = |h: f64| {
                    let mut t = s.clone();
                    match m {
                        0 | 1 => t.stop.offset_px[m] += h,
                        _ => t.stop.radius_px += h,
                    }
                    self.outline_blocks(&rig, &t)
                };
                let (a, z) = (moved(STOP_STEP_PX), moved(-STOP_STEP_PX));
                if a.is_none() && z.is_none() {
                    return None;
                }
                let c = self.free.len() + m;
                for (bi, here) in base[first..].iter().enumerate() {
                    let col = differences(
                        a.as_ref().map(|a| &a[bi][..]),
                        here,
                        z.as_ref().map(|z| &z[bi][..]),
                        STOP_STEP_PX,
                    );
                    for (row, v) in col.iter().enumerate() {
                        j[(offsets[first + bi] + row) * k + c] = *v;
                    }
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
                    let c = self.free.len() + self.n_stop() + 6 * ii + m;
                    for (row, v) in col.iter().enumerate() {
                        j[(offsets[ii] + row) * k + c] = *v;
                    }
                }
            }
        }
        Some((j, rows))
    }

    pub(super) fn step(&self, s: &State, d: &[f64]) -> State {
        let mut n = s.clone();
        for (c, &p) in self.free.iter().enumerate() {
            n.u[p] += d[c];
        }
        let f = self.free.len();
        if self.n_stop() == 3 {
            n.stop.offset_px[0] += d[f];
            n.stop.offset_px[1] += d[f + 1];
            n.stop.radius_px += d[f + 2];
        }
        if self.boards_free {
            for (ii, b) in self.images().into_iter().enumerate() {
                let o = f + self.n_stop() + 6 * ii;
                n.boards[b] = s.boards[b].moved([d[o], d[o + 1], d[o + 2]], [d[o + 3], d[o + 4], d[o + 5]]);
            }
        }
        n
    }

    /// Levenberg–Marquardt with Huber weights (IRLS): `(JᵀWJ + λ·diag(JᵀWJ)) δ = −JᵀWr`.
    /// Returns the final state, iterations and residuals (the covariance is the caller's, from
    /// the Jacobian at that state).
    pub(super) fn solve(&self, mut s: State) -> Result<(State, usize, Vec<f64>)> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use mirrorview_optics::Vec3;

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
