//! Self-calibration from one image of any scene: the unit as far as the mirror's outline tells it
//! (issue 14 §3; cf. Xiang, Sun & Dai 2012, "The camera itself as a calibration pattern").
//!
//! 1. The outline is measured along [`crate::BOUNDARY_RAYS`] rays from the guess's principal point
//!    ([`crate::detect_boundary`]).
//! 2. The rays on the lens's image circle (a model-free circle fit, [`crate::boundary`]) fix the
//!    principal point and the circle's radius, i.e. the focal length for the guess's distortion
//!    (the two are one number here: the radius).
//! 3. With those held, the mirror's pose is fitted to every ray, the model being the unit's whole
//!    outline (the outermost visible pixel along the ray: the rim where the mirror ends the image
//!    first, else the circle). That radius has kinks (where rim and circle cross, between the
//!    rim's segments), so the fit is a derivative-free simplex (Nelder–Mead) on a Huber cost,
//!    not Levenberg–Marquardt.
//! 4. Which pose parameters the outline determines is read from the fit's own sensitivity: the
//!    standard deviation each would have (Gauss–Newton covariance with finite differences at
//!    the solution, n − k corrected); one above [`UNDETERMINED_DEG`] / [`UNDETERMINED_MM`] is
//!    held at the guess and the rest refitted, until none is.

use mirrorview_optics::Rig;

use crate::boundary::{self, Boundary};
use crate::detect::Gray;
use crate::error::{Error, Result};
use crate::linalg::spd_inverse;
use crate::unit::{Param, Unit, NPARAMS};

/// A pose rotation whose standard deviation would exceed this (degrees) is not determined by the
/// outline: held at the guess.
pub const UNDETERMINED_DEG: f64 = 0.1;
/// ... and a decentre (mm).
pub const UNDETERMINED_MM: f64 = 0.07;
/// Huber threshold of the outline's residuals (px).
const HUBER: f64 = 0.5;
/// A ray the model has no outline for (within 40 px of the measured one) costs this (px).
const MISSING_PX: f64 = 40.0;

/// What the outline of one image measured.
#[derive(Clone, Debug)]
pub struct SelfCalibration {
    /// The unit: the guess with the determined parameters replaced.
    pub unit: Unit,
    /// Standard deviations (n − k corrected); 0 for what was held.
    pub stddev: Unit,
    /// Parameters held at the guess (not determined by the outline, or never estimated by it:
    /// the distortion).
    pub fixed: [bool; NPARAMS],
    /// RMS of the outline's residuals (px).
    pub rms_px: f64,
    /// Rays of the outline used (measured, and with a modelled outline near the measured one).
    pub rays: usize,
    /// Rays on the image circle.
    pub circle_rays: usize,
    /// Simplex iterations of the pose fit (all passes).
    pub iterations: usize,
    /// Whether the simplex searches that set the result (the image circle's, the last pose
    /// pass's) stopped on their tolerance rather than their iteration limit.
    pub converged: bool,
}

impl SelfCalibration {
    /// `Ok` when the result can be used: its searches converged and every determined
    /// parameter's σ is finite. Else the named error ([`Error::NotConverged`],
    /// [`Error::Undetermined`]), as [`crate::Calibration::check`].
    pub fn check(&self) -> Result<()> {
        crate::unit::undetermined(&self.fixed, &self.stddev, "the outline's normal matrix")?;
        if !self.converged {
            return Err(Error::NotConverged {
                iterations: self.iterations,
                rms_px: self.rms_px,
                correlated: " (a simplex search ran out of iterations)".into(),
            });
        }
        Ok(())
    }
}

/// The image circle's simplex search stops after this many iterations (3 parameters).
const CIRCLE_MAX_ITERS: usize = 400;
/// Each pose pass's (up to 6 parameters).
const POSE_MAX_ITERS: usize = 1500;

/// Measures the unit from the outline of `img`, starting from `guess`.
pub fn calibrate_boundary(
    guess: &Rig,
    img: &Gray,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<SelfCalibration> {
    let c0 = [guess.camera().cx(), guess.camera().cy()];
    let b = boundary::detect_boundary(img, c0);
    if b.rays.len() < crate::adjust::MIN_OUTLINE_RAYS {
        return Err(Error::NoOutline { rays: b.rays.len(), need: crate::adjust::MIN_OUTLINE_RAYS });
    }
    let circle = boundary::circle_rays(&b);
    progress(&format!("the outline: {} rays, {} on the lens's image circle", b.rays.len(), circle.len()));
    let base = Unit::of_rig(guess).to_vec();
    let mut fixed = [true; NPARAMS];
    let mut converged = true;
    // Stage 1: the principal point and the focal length from the circle's rays.
    let mut v = base;
    if circle.len() >= crate::adjust::MIN_OUTLINE_RAYS {
        let cost = |x: &[f64]| -> f64 {
            let mut u = base;
            (u[Param::Focal], u[Param::Cx], u[Param::Cy]) = (x[0], x[1], x[2]);
            match Unit::from_vec(&u).rig(guess) {
                Ok(r) => {
                    huber_cost(boundary::circle_residuals(&r, b.centre, &circle).as_deref(), circle.len())
                }
                Err(_) => f64::INFINITY,
            }
        };
        let (x, _, it, done) = nelder_mead(
            &cost,
            &[base[Param::Focal], base[Param::Cx], base[Param::Cy]],
            &[2.0, 1.0, 1.0],
            1e-6,
            CIRCLE_MAX_ITERS,
        );
        converged &= done;
        (v[Param::Focal], v[Param::Cx], v[Param::Cy]) = (x[0], x[1], x[2]);
        fixed[Param::Focal] = false;
        fixed[Param::Cx] = false;
        fixed[Param::Cy] = false;
        progress(&format!(
            "the image circle: centre ({:.3}, {:.3}) px, focal {:.3} px ({it} iterations)",
            v[Param::Cx],
            v[Param::Cy],
            v[Param::Focal]
        ));
    } else {
        progress("the image circle: too few of its rays seen; the principal point and focal length held");
    }
    // Stage 2: the pose from every ray the model has an outline for near the measured one
    // (beyond it the rays end at the sensor's edge in the model: 7 of 163 for the nominal unit
    // at 720p, whose circle touches the frame's top and bottom), dropping what the outline does
    // not determine.
    let b = {
        let r = Unit::from_vec(&v).rig(guess)?;
        let rays: Vec<(f64, f64)> = b
            .rays
            .iter()
            .copied()
            .filter(|&(th, rad)| boundary::model_radius(&r, b.centre, th, rad).is_some())
            .collect();
        Boundary { centre: b.centre, rays, stop: b.stop }
    };
    if b.rays.len() < crate::adjust::MIN_OUTLINE_RAYS {
        return Err(Error::NoOutline { rays: b.rays.len(), need: crate::adjust::MIN_OUTLINE_RAYS });
    }
    let mut free: Vec<Param> = Param::POSE.to_vec();
    let mut iterations = 0;
    // The last pass's (an earlier one's parameters are searched again).
    let mut pose_converged;
    let mut sd = [0.0; NPARAMS];
    loop {
        let start: Vec<f64> = free.iter().map(|&p| v[p]).collect();
        // First steps: 0.2° and 0.2 mm.
        let scale = vec![0.2; free.len()];
        let cost = |x: &[f64]| -> f64 {
            let mut u = v;
            for (k, &p) in free.iter().enumerate() {
                u[p] = x[k];
            }
            match Unit::from_vec(&u).rig(guess) {
                Ok(r) => huber_cost(Some(&outline_residuals(&r, &b)), b.rays.len()),
                Err(_) => f64::INFINITY,
            }
        };
        let (x, _, it, done) = nelder_mead(&cost, &start, &scale, 1e-7, POSE_MAX_ITERS);
        iterations += it;
        pose_converged = done;
        let mut u = v;
        for (k, &p) in free.iter().enumerate() {
            u[p] = x[k];
        }
        // Sensitivity at the solution.
        let (sds, rms) = spread(guess, &u, &free, &|r| Some(outline_residuals(r, &b)))?;
        progress(&format!(
            "the pose from the outline: {} free, RMS {rms:.4} px, {it} iterations; stddev {}",
            free.len(),
            free.iter().zip(&sds).map(|(&p, s)| format!("{p} {s:.3}")).collect::<Vec<_>>().join(", ")
        ));
        let worst = free
            .iter()
            .zip(&sds)
            .map(|(&p, &s)| {
                (p, s / if Param::ROTATION.contains(&p) { UNDETERMINED_DEG } else { UNDETERMINED_MM })
            })
            .filter(|&(_, r)| !(r <= 1.0))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match worst {
            Some((p, _)) => {
                progress(&format!("{p}: not determined by the outline; held at the guess"));
                free.retain(|&q| q != p);
                if free.is_empty() {
                    v = u;
                    break;
                }
            }
            None => {
                v = u;
                for (&p, &s) in free.iter().zip(&sds) {
                    fixed[p] = false;
                    sd[p] = s;
                }
                break;
            }
        }
    }
    let r = Unit::from_vec(&v).rig(guess)?;
    let res = outline_residuals(&r, &b);
    let rms_px = (res.iter().map(|e| e * e).sum::<f64>() / res.len().max(1) as f64).sqrt();
    // The intrinsics' σ from the rays that determined them, the image circle's (the rest of
    // the outline — the rim — did not take part in their fit).
    if !fixed[Param::Focal] {
        let on_circle = |r: &Rig| boundary::circle_residuals(r, b.centre, &circle);
        let (s, _) = spread(guess, &v, &[Param::Focal, Param::Cx, Param::Cy], &on_circle)?;
        (sd[Param::Focal], sd[Param::Cx], sd[Param::Cy]) = (s[0], s[1], s[2]);
    }
    Ok(SelfCalibration {
        unit: Unit::from_vec(&v),
        stddev: Unit::from_vec(&sd),
        fixed,
        rms_px,
        rays: b.rays.len(),
        circle_rays: circle.len(),
        iterations,
        converged: converged && pose_converged,
    })
}

/// `measured − model` for every ray (the model's whole outline); [`MISSING_PX`] for a ray it has
/// none for.
fn outline_residuals(rig: &Rig, b: &Boundary) -> Vec<f64> {
    b.rays
        .iter()
        .map(|&(th, r)| boundary::model_radius(rig, b.centre, th, r).map_or(MISSING_PX, |m| r - m))
        .collect()
}

fn huber_cost(res: Option<&[f64]>, n: usize) -> f64 {
    let Some(res) = res else { return f64::INFINITY };
    if res.len() != n {
        return f64::INFINITY;
    }
    res.iter()
        .map(|&e| {
            let a = e.abs();
            if a <= HUBER {
                0.5 * e * e
            } else {
                HUBER * (a - 0.5 * HUBER)
            }
        })
        .sum()
}

/// Standard deviations of `free` at `u` (Gauss–Newton covariance of `residuals` by central
/// differences, σ² with n − k), and the residuals' RMS; infinite σ where a residual has no
/// model (the estimate is off the rays it was fitted to).
fn spread(
    guess: &Rig,
    u: &[f64; NPARAMS],
    free: &[Param],
    residuals: &dyn Fn(&Rig) -> Option<Vec<f64>>,
) -> Result<(Vec<f64>, f64)> {
    let at =
        |w: &[f64; NPARAMS]| -> Result<Option<Vec<f64>>> { Ok(residuals(&Unit::from_vec(w).rig(guess)?)) };
    let k = free.len();
    let Some(r0) = at(u)? else { return Ok((vec![f64::INFINITY; k], f64::NAN)) };
    let n = r0.len();
    let mut cols = Vec::with_capacity(k);
    for &p in free {
        // 0.05 px for the intrinsics, 0.005° / 0.005 mm for the pose.
        let h = if matches!(p, Param::Focal | Param::Cx | Param::Cy) { 0.05 } else { 0.005 };
        let eval = |d: f64| -> Result<Option<Vec<f64>>> {
            let mut w = *u;
            w[p] += d;
            at(&w)
        };
        let (Some(a), Some(m)) = (eval(h)?, eval(-h)?) else { return Ok((vec![f64::INFINITY; k], f64::NAN)) };
        cols.push(a.iter().zip(&m).map(|(x, y)| (x - y) / (2.0 * h)).collect::<Vec<f64>>());
    }
    let mut jtj = vec![0.0; k * k];
    for i in 0..k {
        for j in 0..k {
            jtj[i * k + j] = (0..n).map(|t| cols[i][t] * cols[j][t]).sum();
        }
    }
    let ssr: f64 = r0.iter().map(|e| e * e).sum();
    let rms = (ssr / n.max(1) as f64).sqrt();
    let sigma2 = if n > k { ssr / (n - k) as f64 } else { f64::INFINITY };
    let sds = match spd_inverse(&jtj, k) {
        Some(cov) => (0..k).map(|i| (sigma2 * cov[i * k + i]).max(0.0).sqrt()).collect(),
        None => vec![f64::INFINITY; k],
    };
    Ok((sds, rms))
}

/// Nelder–Mead on `f` from `x0` with initial steps `scale`: stops when the simplex's cost spread
/// is below `ftol` (relative to the best, plus 1e-12) or after `max_iter`. Returns the best point,
/// its cost, the iterations and whether it stopped on `ftol` (else it ran out of iterations).
fn nelder_mead(
    f: &dyn Fn(&[f64]) -> f64,
    x0: &[f64],
    scale: &[f64],
    ftol: f64,
    max_iter: usize,
) -> (Vec<f64>, f64, usize, bool) {
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut p = x0.to_vec();
        p[i] += scale[i];
        pts.push(p);
    }
    let mut vals: Vec<f64> = pts.iter().map(|p| f(p)).collect();
    let mut it = 0;
    let mut done = false;
    while it < max_iter {
        it += 1;
        let mut idx: Vec<usize> = (0..=n).collect();
        idx.sort_by(|&a, &b| vals[a].total_cmp(&vals[b]));
        pts = idx.iter().map(|&i| pts[i].clone()).collect();
        vals = idx.iter().map(|&i| vals[i]).collect();
        if (vals[n] - vals[0]).abs() <= ftol * vals[0].abs() + 1e-12 {
            done = true;
            break;
        }
        let centroid: Vec<f64> =
            (0..n).map(|j| pts[..n].iter().map(|p| p[j]).sum::<f64>() / n as f64).collect();
        let along =
            |t: f64| -> Vec<f64> { (0..n).map(|j| centroid[j] + t * (pts[n][j] - centroid[j])).collect() };
        let xr = along(-1.0);
        let fr = f(&xr);
        if fr < vals[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            if fe < fr {
                (pts[n], vals[n]) = (xe, fe);
            } else {
                (pts[n], vals[n]) = (xr, fr);
            }
        } else if fr < vals[n - 1] {
            (pts[n], vals[n]) = (xr, fr);
        } else {
            let (xc, fc) = if fr < vals[n] {
                let x = along(-0.5);
                let v = f(&x);
                (x, v)
            } else {
                let x = along(0.5);
                let v = f(&x);
                (x, v)
            };
            if fc < vals[n].min(fr) {
                (pts[n], vals[n]) = (xc, fc);
            } else {
                // Shrink toward the best.
                for i in 1..=n {
                    pts[i] = (0..n).map(|j| pts[0][j] + 0.5 * (pts[i][j] - pts[0][j])).collect();
                    vals[i] = f(&pts[i]);
                }
            }
        }
    }
    let best = (0..=n).min_by(|&a, &b| vals[a].total_cmp(&vals[b])).unwrap_or(0);
    (pts[best].clone(), vals[best], it, done)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock's valley from (−1.2, 1): far too few iterations are said to have run out;
    /// enough reach (1, 1) and say they stopped on the tolerance.
    #[test]
    fn a_search_that_runs_out_says_so() {
        let f = |x: &[f64]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let (_, _, it, done) = nelder_mead(&f, &[-1.2, 1.0], &[0.1, 0.1], 1e-12, 10);
        assert!(!done && it == 10);
        let (x, _, it, done) = nelder_mead(&f, &[-1.2, 1.0], &[0.1, 0.1], 1e-12, 5000);
        assert!(done && it < 5000, "{it}");
        assert!((x[0] - 1.0).abs() < 1e-3 && (x[1] - 1.0).abs() < 1e-3, "{x:?}");
    }

    /// A result whose search ran out, or with a σ that is not finite, is refused by name.
    #[test]
    fn an_unconverged_or_undetermined_outline_fit_is_refused() {
        let unit = Unit::of_rig(&Rig::paper_table1());
        let mut fixed = [true; NPARAMS];
        fixed[..3].iter_mut().for_each(|f| *f = false);
        let mut sd = [0.0; NPARAMS];
        sd[..3].copy_from_slice(&[0.1, 0.02, 0.02]);
        let good = SelfCalibration {
            unit,
            stddev: Unit::from_vec(&sd),
            fixed,
            rms_px: 0.05,
            rays: 170,
            circle_rays: 80,
            iterations: 200,
            converged: true,
        };
        assert!(good.check().is_ok());
        let ran_out = SelfCalibration { converged: false, ..good.clone() };
        assert!(matches!(ran_out.check(), Err(Error::NotConverged { .. })), "{:?}", ran_out.check());
        sd[Param::Cy] = f64::INFINITY;
        let singular = SelfCalibration { stddev: Unit::from_vec(&sd), ..good.clone() };
        let e = singular.check().err().unwrap();
        assert!(matches!(e, Error::Undetermined { .. }) && e.to_string().contains("cy"), "{e}");
    }
}
