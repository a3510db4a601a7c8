//! The bundle adjustment: camera intrinsics, lens distortion, the mirror's pose and each board's
//! pose from the detected corners, by Levenberg–Marquardt on the reprojection error through the
//! unit's exact forward model ([`Rig::solve_target`]), with a Huber loss. This file holds the
//! results, [`calibrate`] (the staged start, the adjustment with the outline and its variance
//! components, the covariance) and [`calibrate_images`] (detection and adjustment in rounds);
//! `start` the initial poses and the checks before adjusting; `solver` the residuals, their
//! Jacobian and Levenberg–Marquardt.

use mirrorview_optics::{Rig, Rot3, Section, Solved, Target, Vec3};

use crate::boundary::{self, Boundary};
use crate::covariance;
use crate::detect::Checkerboard;
use crate::error::{Error, Result};
use crate::linalg::symmetric_eigen;
use crate::unit::{Param, Unit, NPARAMS};

mod solver;
mod start;
use solver::{exp_so3, huber_w, left_jacobian, mul, rms, Edge, Problem, State, MAX_ITERS};
use start::{initial_state, orientations_suffice, sections_suffice, start_stages};

/// Huber loss threshold (px): corners within it count quadratically, beyond it linearly.
pub const HUBER_PX: f64 = 1.0;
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

/// The field stop as the adjustment estimated it (see [`boundary::Stop`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StopEstimate {
    /// Its centre's offset from the principal point (px, image axes).
    pub offset_px: [f64; 2],
    /// Their σ (px).
    pub offset_sd_px: [f64; 2],
    /// Its radius's difference from the lens circle's (px).
    pub radius_px: f64,
    /// Its σ (px).
    pub radius_sd_px: f64,
    /// The prior it was estimated under, 1σ (px): centre, radius.
    pub prior_sd_px: [f64; 2],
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
    /// The edge the outline's rays lie on when it took part: `"circle"` (the lens's image
    /// circle) or `"rim"` (the mirror's rim, for a lens that shows no circle).
    pub outline_edge: Option<&'static str>,
    /// Why the measured outline was left out, when [`calibrate_images`] found that it does not
    /// fit the unit's model (the adjustment with it diverged where the corners alone did not):
    /// the result is then the corners' alone.
    pub outline_refused: Option<String>,
    /// The field stop, when the outline's [`Boundary::stop`] prior freed it: its offset and
    /// radius relative to the lens circle, each with its σ.
    pub stop: Option<StopEstimate>,
    /// Without a stop prior, the test of the circle's rays against a field stop ([`StopTest`]):
    /// when it finds one, [`Calibration::stop`] is estimated under [`DETECT_STOP_PRIOR`].
    pub stop_test: Option<StopTest>,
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

/// Calibrates the unit from `obs` (each image's board corners) and, when given, the mirror's
/// outline (its rays on the lens's image circle take part, or for a lens that shows no circle
/// those on the mirror's rim; see `RIM_TOL_PX`), starting from `initial` (the
/// config's unit, used as the initial guess), holding the parameters flagged in `fixed`. The
/// circle's rays measure a field stop under the outline's [`Boundary::stop`] prior when it has
/// one; without, the circle is tested against a field stop ([`StopTest`]) and the stop estimated
/// where it is found.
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
    let free = Param::free(&fixed);
    let per_view = 2 * board.corners() - 6;
    let intrinsics_free = free.iter().any(|p| Param::INTRINSICS.contains(p));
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
    // The outline's rays: on the lens's image circle (see the boundary module) where the guess
    // has its lens there; else, for a unit whose lens shows no circle, on the mirror's rim (see
    // the rim module).
    let rays = boundary.and_then(|b| outline_rays(initial, b).map(|(r, e)| (r, b.centre, e)));
    // From a guess whose lens is percent off (a real unit's focal length 1–3 %, its principal
    // point 5–20 px) and whose mirror sits up to 1° / 1 mm from the design's, every parameter at
    // once settled in false minima (3.15 px RMS from a focal 2.35 % and a principal point
    // 12.5 / 7.5 px off): the principal point and the mirror's pose form one long valley in the
    // corners' error (a random unit stalled 10 px along it at 0.2 px RMS). So the start runs in
    // stages, each from the last's estimate ([`start_stages`]): with the outline, the principal
    // point first from the lens's image circle alone, which has no such valley; then what the
    // boards determine best; the full set on the corners (the outline through a guess that far
    // off pulled a unit into a false minimum at 0.53 px); last, below, everything together.
    let circle = rays.as_ref().is_some_and(|r| r.2 == Edge::Circle);
    for (sub, outline_only) in start_stages(&free, circle) {
        let prob = if outline_only {
            Problem {
                boards_free: false,
                boundary: rays.as_ref().map(|(r, c, e)| (r.as_slice(), *c, *e)),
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
    let given_stop = boundary.and_then(|b| b.stop);
    if let Some(p) = given_stop {
        for (name, v) in [("centre", p.centre_sd_px), ("radius", p.radius_sd_px)] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::BadObservation {
                    name: "the field stop's prior".into(),
                    why: format!("its {name}'s σ is {v} px: a positive number of pixels"),
                });
            }
        }
    }
    let mut prob = Problem {
        boundary: rays.as_ref().map(|(r, c, e)| (r.as_slice(), *c, *e)),
        stop: given_stop,
        ..Problem::corners(initial, board, obs, free.clone())
    };
    let n_corner = 2 * obs.iter().map(|o| o.corners.len()).sum::<usize>();
    let n_outline = 2 * rays.as_ref().map_or(0, |r| r.0.len());
    // No stop given and the circle's rays taking part: is the measured circle the lens circle
    // about the principal point, or a field stop moved or scaled from it? Nested models, one
    // test: the same rays fitted again with the stop's offset and radius free under a prior wide
    // against anything the corners say ([`DETECT_STOP_PRIOR`]); the drop in the weighted sum of
    // squares, in each group's noise as the freer fit estimates it, is χ² with 3 degrees of
    // freedom where the circle is centred (measured over 30 random units: mean 3.49). Above
    // [`STOP_TEST_CHI2`] the stop is taken as found and the freer fit stands: its principal
    // point the corners', not one that a circle which is not the lens's pulled aside. Where the
    // circle as the lens's does not converge at all, the freer fit is tried from the same start.
    let testable = given_stop.is_none() && circle && n_outline > 0;
    let free_stop = |scale: f64| Problem {
        boundary: rays.as_ref().map(|(r, c, e)| (r.as_slice(), *c, *e)),
        stop: Some(DETECT_STOP_PRIOR),
        outline_scale: scale,
        ..Problem::corners(initial, board, obs, free.clone())
    };
    let converged = |p: &Problem<'_>| !p.stalled.load(std::sync::atomic::Ordering::Relaxed);
    let (mut fit, mut stop_test) =
        match weighted_fit(&mut prob, state.clone(), obs.len(), n_corner, n_outline) {
            Ok(f) => (f, None),
            Err(e @ Error::Diverged { .. }) if testable => {
                let mut alt = free_stop(prob.outline_scale);
                match weighted_fit(&mut alt, state, obs.len(), n_corner, n_outline) {
                    Ok(f) if converged(&alt) => {
                        prob = alt;
                        (f, Some(StopTest { statistic: None, threshold: STOP_TEST_CHI2, found: true }))
                    }
                    _ => return Err(e),
                }
            }
            Err(e) => return Err(e),
        };
    if testable && stop_test.is_none() {
        let mut alt = free_stop(prob.outline_scale);
        let tried = weighted_fit(&mut alt, fit.state.clone(), obs.len(), n_corner, n_outline);
        stop_test = Some(match tried {
            Ok(f1) if converged(&alt) => {
                let statistic =
                    stop_statistic(&fit, prob.outline_scale, &f1, alt.outline_scale, n_corner, n_outline);
                let found = statistic > STOP_TEST_CHI2;
                if found {
                    prob = alt;
                    fit = f1;
                }
                StopTest { statistic: Some(statistic), threshold: STOP_TEST_CHI2, found }
            }
            // The freer fit did not converge from the centred one's solution (it has no reason
            // not to): the test is not made, and the result says so.
            _ => StopTest { statistic: None, threshold: STOP_TEST_CHI2, found: false },
        });
    }
    let stop_prior = prob.stop_free();
    let Fit { state, iterations, r_all, est, k } = fit;
    let scale = prob.outline_scale;
    let (r, rest) = r_all.split_at(n_corner);
    let r_outline = &rest[..n_outline];
    // The outline's residuals in pixels again.
    let outline: Vec<f64> = r_outline.iter().step_by(2).map(|v| v / scale).collect();
    let n = r.len() + outline.len();
    let mut sd = [0.0; NPARAMS];
    let mut correlated = Vec::new();
    let stop = stop_prior.map(|p| {
        let f = free.len();
        let sd =
            |i: usize| est.cov.as_ref().map_or(f64::INFINITY, |c| c[(f + i) * k + f + i].max(0.0).sqrt());
        StopEstimate {
            offset_px: state.stop.offset_px,
            offset_sd_px: [sd(0), sd(1)],
            radius_px: state.stop.radius_px,
            radius_sd_px: sd(2),
            prior_sd_px: [p.centre_sd_px, p.radius_sd_px],
        }
    });
    if let Some(cov) = &est.cov {
        for (c, &p) in free.iter().enumerate() {
            sd[p] = cov[c * k + c].max(0.0).sqrt();
        }
        for (a, &pa) in free.iter().enumerate() {
            for (b, &pb) in free.iter().enumerate().skip(a + 1) {
                let rho = cov[a * k + b] / (cov[a * k + a] * cov[b * k + b]).sqrt();
                if rho.abs() > 0.95 {
                    correlated.push((pa.name().to_owned(), pb.name().to_owned(), rho));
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
        outline_edge: rays.as_ref().filter(|_| !outline.is_empty()).map(|r| r.2.name()),
        outline_refused: None,
        stop,
        stop_test,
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

/// One weighted adjustment's end: the state, iterations, residuals (scaled as solved), the
/// variance components and covariance, the unknowns.
struct Fit {
    state: State,
    iterations: usize,
    r_all: Vec<f64>,
    est: covariance::Estimate,
    k: usize,
}

/// Solves `prob` from `state`, estimates each group's noise (variance components), and while the
/// outline's weight relative to the corners' is off by more than 10 % in σ, re-weights and
/// solves again from there (measured: 2–3 solves; the later ones a few iterations each). The
/// first `n_corner` residuals are the corners', the next `n_outline` the outline's.
fn weighted_fit(
    prob: &mut Problem<'_>,
    mut state: State,
    views: usize,
    n_corner: usize,
    n_outline: usize,
) -> Result<Fit> {
    let stop_prior = prob.stop_free();
    let mut iterations = 0;
    loop {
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
                have: views,
                need: views + 1,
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
        let mut groups = vec![covariance::Group { rows: 0..n_corner, n: n_corner, known: None }];
        let end = n_corner + n_outline;
        if end > n_corner {
            groups.push(covariance::Group { rows: n_corner..end, n: n_outline / 2, known: None });
        }
        if rows > end {
            // The stop's prior: three residuals in units of the prior's σ, times prior_scale.
            let v = prob.prior_scale * prob.prior_scale;
            groups.push(covariance::Group { rows: end..rows, n: 3, known: Some(v) });
        }
        let est = covariance::estimate(&j, k, &r_all, &w, &groups);
        let ratio = match est.groups.as_slice() {
            [c, o, ..] => o.variance / c.variance,
            _ => 1.0,
        };
        let mut again = ratio.is_finite() && ratio > 0.0 && (ratio.sqrt() - 1.0).abs() >= 0.1;
        if again {
            prob.outline_scale /= ratio.sqrt();
        }
        // The prior weighs as its σ says only at the corners' own noise level.
        if let (Some(_), Some(c)) = (stop_prior, est.groups.first()) {
            let want = c.variance.sqrt();
            if want.is_finite() && want > 0.0 && (prob.prior_scale / want - 1.0).abs() >= 0.1 {
                prob.prior_scale = want;
                again = true;
            }
        }
        if !again || iterations >= MAX_ITERS {
            return Ok(Fit { state, iterations, r_all, est, k });
        }
    }
}

/// The test of a centred circle against a free field stop ([`calibrate`]): the drop from `centred`
/// to `free` in the corners' and the outline's sums of squares, each in pixels and in units of
/// its noise variance as the freer fit estimated it (the outline's residuals are stored scaled by
/// each fit's own weight). The prior's own residuals are not counted: they are what the freer fit
/// pays for the stop, not a misfit of the data.
fn stop_statistic(
    centred: &Fit,
    centred_scale: f64,
    free: &Fit,
    free_scale: f64,
    n_corner: usize,
    n_outline: usize,
) -> f64 {
    let ssq = |r: &[f64], scale: f64| r.iter().map(|v| (v / scale) * (v / scale)).sum::<f64>();
    let (Some(c), Some(o)) = (free.est.groups.first(), free.est.groups.get(1)) else {
        return f64::NAN;
    };
    let var_c = c.variance;
    let var_o = o.variance / (free_scale * free_scale);
    let corners = ssq(&centred.r_all[..n_corner], 1.0) - ssq(&free.r_all[..n_corner], 1.0);
    let end = n_corner + n_outline;
    let outline =
        ssq(&centred.r_all[n_corner..end], centred_scale) - ssq(&free.r_all[n_corner..end], free_scale);
    corners / var_c + outline / var_o
}

/// The prior a found field stop is estimated under (1σ, px): wide against what the corners say
/// of the principal point (σ ~1 px from 12 views), so that the stop's offset is the circle's
/// centre less the corners' principal point, pulled by the prior by (σ_pp / 20)² of it (0.4 %).
pub const DETECT_STOP_PRIOR: boundary::StopPrior =
    boundary::StopPrior { centre_sd_px: 20.0, radius_sd_px: 20.0 };

/// The 99th percentile of χ² with 3 degrees of freedom: a centred circle is taken for a field
/// stop in 1 calibration of 100 (which costs precision, not truth: the principal point is then
/// the corners').
pub const STOP_TEST_CHI2: f64 = 11.345;

/// The test of the measured circle against a field stop moved or scaled from the lens circle,
/// made when no stop prior is given and the circle's rays take part ([`calibrate`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StopTest {
    /// The drop in the weighted sum of squares when the stop's offset and radius are freed (χ²
    /// with 3 degrees of freedom for a centred circle). `None` with `found`: the circle as the
    /// lens's did not converge at all, the freer fit did; `None` without: the freer fit did not
    /// converge, the test was not made.
    pub statistic: Option<f64>,
    /// Above this the stop is found ([`STOP_TEST_CHI2`]).
    pub threshold: f64,
    /// Whether it was: then [`Calibration::stop`] holds it, estimated under [`DETECT_STOP_PRIOR`].
    pub found: bool,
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
/// A measured ray is the rim's when it lies within this of the guess's rim (px): the rim of a
/// guess percent off (a principal point 15 px, a pose 1° / 1 mm from the unit's) lies up to
/// ~30 px from the unit's; a ray farther off is not the rim (a reflection's edge, the housing).
pub const RIM_TOL_PX: f64 = 40.0;

/// The outline's rays that take part, and the edge they lie on: the lens's image circle's
/// ([`boundary::circle_rays`], those the guess's lens circle lies near — within the 40 px its
/// bisection searches), or where those are too few, the rim's ([`crate::rim::rim_rays`]);
/// `None` when neither has [`MIN_OUTLINE_RAYS`].
fn outline_rays(initial: &Rig, b: &Boundary) -> Option<(Vec<(f64, f64)>, Edge)> {
    let circle: Vec<(f64, f64)> = boundary::circle_rays(b)
        .into_iter()
        .filter(|&(th, r)| boundary::circle_radius(initial, b.centre, th, r).is_some())
        .collect();
    if circle.len() >= MIN_OUTLINE_RAYS {
        return Some((circle, Edge::Circle));
    }
    let rim = crate::rim::rim_rays(initial, b.centre, &b.rays, RIM_TOL_PX);
    (rim.len() >= MIN_OUTLINE_RAYS).then_some((rim, Edge::Rim))
}

/// The outline takes part when at least this many rays showed it (of [`boundary::RAYS`]).
pub const MIN_OUTLINE_RAYS: usize = 30;

/// Detects `board` in every image and calibrates, in rounds (see [`MAX_ROUNDS`]); `progress`
/// hears one line per image and round. With `use_outline` the mirror's outline takes part, and
/// `stop` is what is known of the field stop its circle's rays measure ([`Boundary::stop`]).
pub fn calibrate_images(
    guess: &Rig,
    board: &Checkerboard,
    images: &[Image],
    fixed: [bool; NPARAMS],
    use_outline: bool,
    stop: Option<boundary::StopPrior>,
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
    let mut outline = if use_outline {
        let c = [guess.camera().cx(), guess.camera().cy()];
        let all: Vec<Boundary> = images.iter().map(|im| boundary::detect_boundary(&im.gray, c)).collect();
        let merged = boundary::merge(&all)
            .filter(|b| b.rays.len() >= MIN_OUTLINE_RAYS)
            .map(|b| Boundary { stop, ..b });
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
    let mut refused: Option<String> = None;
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
        if round > 1 && moved <= ROUND_TOL_PX && (round > 2 || fixed[Param::K2]) {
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
            held[Param::K2] = true;
        }
        let mut cal = match calibrate(&model, board, &obs, outline.as_ref().filter(|_| round > 1), held) {
            // The corners alone converged in round 1; with the outline the adjustment finds no
            // descent, even with a field stop freed (`calibrate`'s test): the measured outline is
            // not the model's (a stop that contradicts the prior given, a housing that hides the
            // rim). Left out, and said so, rather than no result.
            Err(e @ Error::Diverged { .. }) if round > 1 && outline.is_some() => {
                // What was tried: the rim's rays have no stop model; the circle's were fitted as
                // a stop under the prior given, or freed by the test.
                let rim = outline
                    .as_ref()
                    .and_then(|b| outline_rays(&model, b))
                    .is_some_and(|(_, e)| e == Edge::Rim);
                let hint = if rim {
                    "as the mirror's rim: a housing that hides it, or a reflection's edge?"
                } else if stop.is_some() {
                    "not even as a field stop under the prior given"
                } else {
                    "not even as a field stop freed from the lens circle: a stop that crosses the lens circle?"
                };
                let why = format!(
                    "the mirror's outline does not fit the unit's model ({e}); left out, the corners alone calibrate ({hint}; docs/calibration.md)"
                );
                progress(&format!("round {round}: {why}"));
                outline = None;
                refused = Some(why);
                calibrate(&model, board, &obs, None, held)?
            }
            r => r?,
        };
        cal.outline_refused.clone_from(&refused);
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
        free: Vec<Param>,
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
            let free = Param::free(&fixed);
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
        fixed[Param::P1] = true;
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
            outline_edge: None,
            outline_refused: None,
            stop: None,
            stop_test: None,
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
}
