//! The mirror's outline in the image: where the image the camera sees through the mirror ends —
//! the mirror's rim, or the lens's image circle where the mirror reaches beyond it. It depends
//! on the principal point, the focal length and the distortion (the circle) and on the mirror's
//! pose (the rim), not on the scene, so any image shows it (cf. Xiang, Sun & Dai 2012, "The
//! camera itself as a calibration pattern", who fit the mirror boundary's ellipse).
//!
//! Measured along rays from a fixed centre (the config's principal point): the outermost
//! crossing from the mirror's image to the dark outside, to sub-pixel by the half-contrast level.
//! Modelled along the same rays: the outermost pixel whose camera ray meets the mirror inside the
//! lens cone (bisection on the unit's backward model, to 1e-9 px).
//!
//! In the adjustment only the rays where the lens's image circle ends the image take part
//! ([`circle_rays`]): they pin the principal point (to 0.01 px on the simulated unit, from 4.5 px
//! of spread with the corners alone, which cannot tell it from the mirror's yaw and decentre).
//! The rim's rays agree with the true unit too (0.053 px RMS with the circle's), but added to the
//! adjustment they pulled it to a wrong minimum (outline RMS 3 px): the outline's radius has a
//! kink where rim and circle cross (they coincide in the nominal design), and the rim is made of
//! segments (the bowl's edge, the cylinder's sides and top) with kinks between them, which a
//! Levenberg–Marquardt step does not survive. Labelling rays rim or circle through the current
//! estimate failed too (a few pixels off, it mislabels the rays near the crossing), hence the
//! model-free circle fit. A unit whose lens shows no image circle has only the rim: its rays are
//! modelled in the closed form of [`crate::rim_residuals`] (smooth, no kinks but the top corners', which
//! are kept away from) and take part instead. The self-calibration from the outline alone
//! (`--boundary`, [`crate::calibrate_boundary`]) uses every ray, with a derivative-free fit.

use mirrorview_optics::Rig;

use crate::detect::Gray;

/// Rays around the centre.
pub const RAYS: usize = 180;
/// A crossing must rise this fraction of the image's own range of grey ([`Gray::spread`])
/// above the outside: 25 grey levels on the simulated unit's frames, which spread over 211 (it
/// was a fixed 25).
pub const OUTLINE_CONTRAST: f64 = 0.12;

/// The outline as measured: per ray, its angle (radians, image axes: 0 = +u, π/2 = +v) and the
/// radius (px) from `centre` where the mirror's image ends.
#[derive(Clone, Debug, PartialEq)]
pub struct Boundary {
    /// Where the rays start (px).
    pub centre: [f64; 2],
    /// `(angle, radius)` of each ray that showed a crossing.
    pub rays: Vec<(f64, f64)>,
    /// What is known of the field stop whose edge the circle's rays measure: `None`, it is the
    /// lens's image circle itself (centred on the principal point, of radius `focal·tan` of the
    /// lens's half-angle — the model's own circle, exactly); `Some`, a stop offset from it and of
    /// another size, both estimated in the adjustment under this prior.
    pub stop: Option<StopPrior>,
}

/// A prior on the field stop, 1σ (px): its centre's offset from the principal point along each
/// image axis, and its radius's difference from the lens circle's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StopPrior {
    /// The centre's offset, each axis (px, > 0).
    pub centre_sd_px: f64,
    /// The radius's difference (px, > 0).
    pub radius_sd_px: f64,
}

/// A field stop relative to the model's lens circle: the circle enlarged about the principal
/// point by `radius_px` (a scale of `1 + radius_px / r0`, `r0` the rays' mean radius), then
/// moved by `offset_px`. Zero is the lens circle itself.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Stop {
    /// The centre's offset from the principal point (px, image axes).
    pub offset_px: [f64; 2],
    /// The radius's difference from the lens circle's (px).
    pub radius_px: f64,
}

/// The rays of the outline that lie on the lens's image circle: a circle fitted to the outline's
/// points (algebraic least squares), refitted to the points on or outside it until none moves —
/// the rim's points lie inside the circle wherever the mirror ends the image first — then the rays
/// within [`ON_CIRCLE_SIGMAS`] of the crossings' own scatter about it (at least
/// [`ON_CIRCLE_MIN_PX`]), less those next to a ray that is not on it: where rim and circle cross,
/// the ray beside the kink reads partly the rim (measured on the simulated unit: 0.6 px inside
/// the circle, which moved the principal point 0.06 px). Model-free: a wrong guess cannot
/// mislabel a rim ray as the circle.
pub fn circle_rays(b: &Boundary) -> Vec<(f64, f64)> {
    let pts: Vec<[f64; 2]> =
        b.rays.iter().map(|&(th, r)| [b.centre[0] + r * th.cos(), b.centre[1] + r * th.sin()]).collect();
    let mut keep: Vec<bool> = vec![true; pts.len()];
    let mut tol = ON_CIRCLE_START_PX;
    let mut circle = None;
    for _ in 0..20 {
        let Some((c, rad)) = fit_circle(pts.iter().zip(&keep).filter(|(_, k)| **k).map(|(p, _)| *p)) else {
            return Vec::new();
        };
        circle = Some((c, rad));
        let d: Vec<f64> = pts.iter().map(|p| (p[0] - c[0]).hypot(p[1] - c[1]) - rad).collect();
        let mut on: Vec<f64> = d.iter().zip(&keep).filter(|(_, k)| **k).map(|(v, _)| v.abs()).collect();
        on.sort_by(f64::total_cmp);
        // The scatter of the points on the circle: 1.4826 × their median absolute distance.
        let sigma = 1.4826 * on.get(on.len() / 2).copied().unwrap_or(0.0);
        let next_tol = (ON_CIRCLE_SIGMAS * sigma).clamp(ON_CIRCLE_MIN_PX, ON_CIRCLE_START_PX);
        let next: Vec<bool> = d.iter().map(|&v| v > -next_tol).collect();
        if next == keep && next_tol == tol {
            break;
        }
        (keep, tol) = (next, next_tol);
    }
    let Some((c, rad)) = circle else { return Vec::new() };
    let on: Vec<bool> = pts.iter().map(|p| ((p[0] - c[0]).hypot(p[1] - c[1]) - rad).abs() < tol).collect();
    // Ray k's index around the centre, to find its neighbours.
    let step = std::f64::consts::TAU / RAYS as f64;
    let index = |th: f64| (th / step).round().rem_euclid(RAYS as f64) as usize;
    let mut state = [None; RAYS]; // None: not measured; Some(on the circle)
    for (&(th, _), &o) in b.rays.iter().zip(&on) {
        state[index(th)] = Some(o);
    }
    b.rays
        .iter()
        .zip(&on)
        .filter(|(&(th, _), &o)| {
            let k = index(th);
            o && state[(k + 1) % RAYS] != Some(false) && state[(k + RAYS - 1) % RAYS] != Some(false)
        })
        .map(|(r, _)| *r)
        .collect()
}

/// The first fit's band about the circle (px): the rim's points lie inside it by more.
const ON_CIRCLE_START_PX: f64 = 0.6;
/// A ray is on the circle within this many of the crossings' scatter about it...
pub const ON_CIRCLE_SIGMAS: f64 = 3.0;
/// ... and at least within this (px).
pub const ON_CIRCLE_MIN_PX: f64 = 0.1;

/// Kåsa's algebraic circle fit: `x² + y² + D x + E y + F = 0` by least squares.
fn fit_circle(pts: impl Iterator<Item = [f64; 2]>) -> Option<([f64; 2], f64)> {
    let mut m = [0.0f64; 9];
    let mut v = [0.0f64; 3];
    let mut n = 0;
    for [x, y] in pts {
        let row = [x, y, 1.0];
        let z = -(x * x + y * y);
        for i in 0..3 {
            v[i] += row[i] * z;
            for j in 0..3 {
                m[i * 3 + j] += row[i] * row[j];
            }
        }
        n += 1;
    }
    if n < 10 {
        return None;
    }
    let s = crate::linalg::cholesky_solve(&m, &v, 3)?;
    let c = [-0.5 * s[0], -0.5 * s[1]];
    let r2 = c[0] * c[0] + c[1] * c[1] - s[2];
    (r2 > 0.0).then(|| (c, r2.sqrt()))
}

/// One ray's radius of the lens's image circle along the ray at `th` from `centre`, near `hint`
/// (bisection on the lens cone of the undistorted camera ray, 1e-9 px).
pub fn circle_radius(rig: &Rig, centre: [f64; 2], th: f64, hint: f64) -> Option<f64> {
    lens_edge(rig, centre, th, hint, |u, v| (u, v))
}

/// The outermost point along the ray at `th` from `centre`, near `hint`, whose pixel mapped by
/// `to_lens` lies inside the lens cone.
fn lens_edge(
    rig: &Rig,
    centre: [f64; 2],
    th: f64,
    hint: f64,
    to_lens: impl Fn(f64, f64) -> (f64, f64),
) -> Option<f64> {
    let (c, s) = (th.cos(), th.sin());
    bisect_outer(
        |r| {
            let (u, v) = to_lens(centre[0] + r * c, centre[1] + r * s);
            rig.camera().undistorted_ray(u, v).is_some_and(|d| rig.in_lens(d))
        },
        hint,
    )
}

/// The outermost visible→hidden transition of `vis` within 40 px of `hint`.
fn bisect_outer(vis: impl Fn(f64) -> bool, hint: f64) -> Option<f64> {
    let mut r = hint + 15.0;
    while vis(r) {
        r += 2.0;
        if r > hint + 40.0 {
            return None;
        }
    }
    let mut lo = r - 0.5;
    while !vis(lo) {
        lo -= 0.5;
        if lo < hint - 40.0 {
            return None;
        }
    }
    let mut hi = lo + 0.5;
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if vis(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// Residuals `measured − model` (px) of the circle's rays.
pub fn circle_residuals(rig: &Rig, centre: [f64; 2], rays: &[(f64, f64)]) -> Option<Vec<f64>> {
    rays.iter().map(|&(th, r)| circle_radius(rig, centre, th, r).map(|m| r - m)).collect()
}

/// One ray's radius of the field stop `stop` (see [`Stop`]; `r0` its scale's reference radius)
/// along the ray at `th` from `centre`, near `hint`: a point is inside the stop where the point it
/// comes from on the lens circle's side (moved back, scaled back about the principal point) is
/// inside the lens cone. The zero stop is [`circle_radius`], bit for bit.
pub fn stop_radius(rig: &Rig, centre: [f64; 2], th: f64, hint: f64, stop: &Stop, r0: f64) -> Option<f64> {
    if *stop == Stop::default() {
        return circle_radius(rig, centre, th, hint);
    }
    let pp = [rig.camera().cx(), rig.camera().cy()];
    let k = r0 / (r0 + stop.radius_px);
    if !(k > 0.0 && k.is_finite()) {
        return None;
    }
    lens_edge(rig, centre, th, hint, |u, v| {
        (pp[0] + (u - pp[0] - stop.offset_px[0]) * k, pp[1] + (v - pp[1] - stop.offset_px[1]) * k)
    })
}

/// The scale's reference radius of [`stop_radius`] for `rays`: their mean radius.
pub fn stop_reference(rays: &[(f64, f64)]) -> f64 {
    rays.iter().map(|r| r.1).sum::<f64>() / rays.len().max(1) as f64
}

/// Residuals `measured − model` (px) of the circle's rays on the field stop `stop`.
pub fn stop_residuals(rig: &Rig, centre: [f64; 2], rays: &[(f64, f64)], stop: &Stop) -> Option<Vec<f64>> {
    let r0 = stop_reference(rays);
    rays.iter().map(|&(th, r)| stop_radius(rig, centre, th, r, stop, r0).map(|m| r - m)).collect()
}

/// Measures the outline of `img` along [`RAYS`] rays from `centre`; rays whose end leaves the
/// sensor first, or with no clear crossing, are left out.
pub fn detect_boundary(img: &Gray, centre: [f64; 2]) -> Boundary {
    let (w, h) = (img.width as f64, img.height as f64);
    let min_contrast = OUTLINE_CONTRAST * img.spread();
    let mut rays = Vec::new();
    for k in 0..RAYS {
        let th = k as f64 * std::f64::consts::TAU / RAYS as f64;
        let (c, s) = (th.cos(), th.sin());
        // Where the ray leaves the sensor (2 px inside it).
        let mut r_max = f64::INFINITY;
        for (d, lo, hi) in
            [(c, centre[0] - 2.0, w - 3.0 - centre[0]), (s, centre[1] - 2.0, h - 3.0 - centre[1])]
        {
            if d > 1e-12 {
                r_max = r_max.min(hi / d);
            } else if d < -1e-12 {
                r_max = r_max.min(lo / -d);
            }
        }
        let at = |r: f64| img.sample(centre[0] + r * c, centre[1] + r * s);
        let Some(out0) =
            (0..8).map(|i| at(r_max - 0.25 * f64::from(i))).sum::<Option<f64>>().map(|v| v / 8.0)
        else {
            continue;
        };
        // Inward from the sensor's edge to the first clearly brighter sample.
        let mut r = r_max;
        let mut found = None;
        while r > 0.25 * r_max {
            match at(r) {
                Some(v) if v > out0 + min_contrast => {
                    found = Some(r);
                    break;
                }
                Some(_) => r -= 0.25,
                None => break,
            }
        }
        let Some(r_in) = found else { continue };
        if r_in > r_max - 3.0 {
            continue; // bright at the sensor's edge: the outline is beyond it
        }
        let mean = |a: f64, b: f64| {
            let n = ((b - a) / 0.25) as usize + 1;
            (0..n).map(|i| at(a + 0.25 * i as f64)).sum::<Option<f64>>().map(|v| v / n as f64)
        };
        let (Some(inside), Some(outside)) =
            (mean(r_in - 8.0, r_in - 4.0), mean(r_in + 3.0, (r_in + 6.0).min(r_max)))
        else {
            continue;
        };
        if !(inside - outside >= min_contrast) {
            continue;
        }
        let level = 0.5 * (inside + outside);
        // The half-level crossing, outermost, between r_in − 3 and r_in + 3, linear between samples.
        let mut crossing = None;
        let mut q = r_in + 3.0;
        let mut prev = at(q);
        while q > r_in - 3.0 {
            let nq = q - 0.05;
            let cur = at(nq);
            if let (Some(a), Some(b)) = (prev, cur) {
                if a < level && b >= level {
                    crossing = Some(nq + 0.05 * (b - level) / (b - a));
                    break;
                }
            }
            (q, prev) = (nq, cur);
        }
        if let Some(rc) = crossing {
            rays.push((th, rc));
        }
    }
    Boundary { centre, rays, stop: None }
}

/// The median outline of several images of one unit (ray by ray, the rays all had).
pub fn merge(all: &[Boundary]) -> Option<Boundary> {
    let first = all.first()?;
    let mut rays = Vec::new();
    for &(th, _) in &first.rays {
        let mut rs: Vec<f64> = all
            .iter()
            .filter_map(|b| b.rays.iter().find(|(t, _)| (t - th).abs() < 1e-9).map(|&(_, r)| r))
            .collect();
        if rs.len() * 2 < all.len() {
            continue;
        }
        rs.sort_by(f64::total_cmp);
        let m = rs.len() / 2;
        rays.push((th, if rs.len() % 2 == 1 { rs[m] } else { 0.5 * (rs[m - 1] + rs[m]) }));
    }
    Some(Boundary { centre: first.centre, rays, stop: first.stop })
}

/// Whether pixel `(u, v)` sees the mirror through the unit (inside the lens cone, on the mirror).
fn visible(rig: &Rig, u: f64, v: f64) -> bool {
    rig.camera().undistorted_ray(u, v).and_then(|d| rig.trace_unit_ray(d)).is_some()
}

/// The model's outline radius along the ray at angle `th` from `centre`, looked for within 40 px
/// of `hint` (the measured one): the outermost visible→hidden transition, by bisection.
pub fn model_radius(rig: &Rig, centre: [f64; 2], th: f64, hint: f64) -> Option<f64> {
    let (c, s) = (th.cos(), th.sin());
    bisect_outer(|r| visible(rig, centre[0] + r * c, centre[1] + r * s), hint)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mirrorview_optics::{Camera, Mirror};

    /// A 720p camera without distortion and a 20° lens: its image circle is the circle of
    /// radius `f·tan 20°` about the principal point, so a stop's edge along a ray has a closed
    /// form — the ray's crossing of the circle of centre `pp + offset` and radius `R + dr`.
    fn plain() -> (Rig, f64) {
        let cam = Camera::new(1010.0, 652.0, 352.0, 1280, 720, Some(20.0)).unwrap();
        (Rig::new(Mirror::paper_table1(), cam), 1010.0 * 20f64.to_radians().tan())
    }

    /// The stop's radius by bisection on the lens cone agrees with the closed form (the ray's
    /// crossing of the moved, enlarged circle: a quadratic) within 1e-6 px on 72 rays for
    /// offsets up to 12 px and radii ±8 px; the zero stop is the lens circle's own radius bit for
    /// bit; a stop shrunk to nothing (radius ≤ −r0) has no edge, and says so (`None`, no NaN).
    #[test]
    fn a_field_stop_is_the_lens_circle_moved_and_scaled() {
        let (rig, big_r) = plain();
        let centre = [640.0, 360.0];
        let r0 = big_r;
        for (o, dr) in [
            ([0.0, 0.0], 0.0),
            ([3.0, -2.0], 0.0),
            ([-12.0, 7.5], 0.0),
            ([0.0, 0.0], -8.0),
            ([5.0, 5.0], 8.0),
        ] {
            let stop = Stop { offset_px: o, radius_px: dr };
            let mut worst = 0.0f64;
            for k in 0..72 {
                let th = f64::from(k) * std::f64::consts::TAU / 72.0;
                let e = [th.cos(), th.sin()];
                let w = [centre[0] - 652.0 - o[0], centre[1] - 352.0 - o[1]];
                let b = w[0] * e[0] + w[1] * e[1];
                let want = -b + (b * b - (w[0] * w[0] + w[1] * w[1] - (big_r + dr).powi(2))).sqrt();
                let got = stop_radius(&rig, centre, th, want + 3.0, &stop, r0).unwrap();
                worst = worst.max((got - want).abs());
                if stop == Stop::default() {
                    let circle = circle_radius(&rig, centre, th, want + 3.0).unwrap();
                    assert_eq!(got.to_bits(), circle.to_bits(), "the zero stop is the lens circle");
                }
            }
            assert!(worst <= 1e-6, "offset {o:?}, radius {dr:+}: {worst:e} px from the closed form");
        }
        let gone = Stop { offset_px: [0.0; 2], radius_px: -r0 };
        assert_eq!(stop_radius(&rig, centre, 0.3, 300.0, &gone, r0), None);
        let rays = [(0.0, 360.0), (1.0, 370.0)];
        assert_eq!(stop_reference(&rays), 365.0);
        assert!(stop_residuals(&rig, centre, &[], &Stop { offset_px: [1.0, 0.0], radius_px: 0.0 })
            .unwrap()
            .is_empty());
    }
}
