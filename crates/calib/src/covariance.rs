//! The uncertainty of an adjustment whose residuals are of several kinds (the corners, the
//! mirror's outline): each kind — a *group* — has its own noise level, estimated from the fit
//! itself by variance-component estimation (Förstner's iteration; docs/calibration.md "How
//! uncertain"), and the parameters' covariance is the inverse of the normal matrix with each
//! group weighted by its own inverse variance, taken at the solution.
//!
//! For one group this is the textbook `σ² = WSSR / (n − k)`, `Σ = σ² (JᵀWJ)⁻¹`. For several, a
//! pooled σ² mixes them: the corners (~0.01 px) and the outline (~0.05 px) at weight 1 gave
//! the corners' parameters σ ~3× too large and the principal point's ~3× too small. Here each
//! group's share of the redundancy is `r_g = n_g − tr(N⁻¹ N_g / v_g)` (`N_g = J_gᵀ W_g J_g`,
//! `N = Σ N_g / v_g`) and its variance `v_g = WSSR_g / r_g`.

use std::ops::Range;

use crate::linalg::spd_inverse;

/// One group of residuals: its rows in the residual vector (whole pairs: the Huber weights are
/// per pair) and how many of those rows are residuals (the outline stores one per pair, its
/// second row always 0).
#[derive(Clone, Debug)]
pub struct Group {
    /// Its rows.
    pub rows: Range<usize>,
    /// Residuals it holds.
    pub n: usize,
    /// A variance known beforehand (a prior's, in its scaled units): kept, not estimated.
    pub known: Option<f64>,
}

/// What the estimate found for one group, in the residuals' own (possibly scaled) units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Component {
    /// Residuals.
    pub n: usize,
    /// Its share of the redundancy, `n_g − tr(N⁻¹ N_g / v_g)`.
    pub redundancy: f64,
    /// The Huber-weighted sum of squared residuals.
    pub wssr: f64,
    /// The variance estimated, `wssr / redundancy` (NaN where the redundancy is below
    /// [`MIN_REDUNDANCY`]: the group's noise is not measurable from its residuals).
    pub variance: f64,
}

/// A group with less redundancy than this keeps the variance it was given.
pub const MIN_REDUNDANCY: f64 = 1.0;

/// The covariance of the parameters and each group's variance.
#[derive(Clone, Debug)]
pub struct Estimate {
    /// `k × k`, row-major; `None` when the normal matrix is singular.
    pub cov: Option<Vec<f64>>,
    /// Per group, in the order given.
    pub groups: Vec<Component>,
}

/// The weighted normal equations of `rows` (whole pairs) of the row-major Jacobian `j` (`k`
/// columns) with `w` per pair: `JᵀWJ`, `JᵀWr`, and the weighted sum of squares `Σ w r²` there.
/// The adjustment's step solves them over every row; the variance estimate takes each group's.
pub fn weighted_normal(
    j: &[f64],
    k: usize,
    r: &[f64],
    w: &[f64],
    rows: &Range<usize>,
) -> (Vec<f64>, Vec<f64>, f64) {
    let mut a = vec![0.0; k * k];
    let mut g = vec![0.0; k];
    let mut wssr = 0.0;
    for row in rows.clone() {
        let wr = w[row / 2];
        wssr += wr * r[row] * r[row];
        let jr = &j[row * k..(row + 1) * k];
        for p in 0..k {
            let v = wr * jr[p];
            if v == 0.0 {
                continue;
            }
            g[p] += v * r[row];
            for q in p..k {
                a[p * k + q] += v * jr[q];
            }
        }
    }
    for p in 0..k {
        for q in 0..p {
            a[p * k + q] = a[q * k + p];
        }
    }
    (a, g, wssr)
}

/// Estimates each group's variance and the parameters' covariance from the Jacobian `j`
/// (`k` columns, row-major) and the residuals `r` at the solution, `w` the Huber weight per
/// pair. Iterates the variances from 1 until none changes by more than 1e-6 relative (50
/// passes at most; it converges in a few). The estimate of the parameters does not change here:
/// the caller re-weights and re-solves when the variances moved far from the weights it used.
pub fn estimate(j: &[f64], k: usize, r: &[f64], w: &[f64], groups: &[Group]) -> Estimate {
    let parts: Vec<(Vec<f64>, f64)> = groups
        .iter()
        .map(|g| {
            let (a, _, wssr) = weighted_normal(j, k, r, w, &g.rows);
            (a, wssr)
        })
        .collect();
    // N = Σ N_g / v_g.
    let combined = |v: &[f64]| {
        let mut n = vec![0.0; k * k];
        for ((a, _), vg) in parts.iter().zip(v) {
            for (x, y) in n.iter_mut().zip(a) {
                *x += y / vg;
            }
        }
        n
    };
    let mut v: Vec<f64> = groups.iter().map(|g| g.known.unwrap_or(1.0)).collect();
    let mut comps = Vec::new();
    for _ in 0..50 {
        let Some(inv) = spd_inverse(&combined(&v), k) else {
            return Estimate { cov: None, groups: Vec::new() };
        };
        comps = groups
            .iter()
            .zip(&parts)
            .zip(&v)
            .map(|((g, (a, wssr)), vg)| {
                // tr(N⁻¹ N_g) / v_g: both symmetric, so Σ_pq inv[p][q]·a[p][q].
                let tr: f64 = inv.iter().zip(a).map(|(x, y)| x * y).sum::<f64>() / vg;
                let redundancy = g.n as f64 - tr;
                let variance = match g.known {
                    Some(known) => known,
                    None if redundancy >= MIN_REDUNDANCY => wssr / redundancy,
                    None => f64::NAN,
                };
                Component { n: g.n, redundancy, wssr: *wssr, variance }
            })
            .collect();
        let next: Vec<f64> =
            comps.iter().zip(&v).map(|(c, vg)| if c.variance > 0.0 { c.variance } else { *vg }).collect();
        let moved = next.iter().zip(&v).map(|(a, b)| ((a - b) / b).abs()).fold(0.0, f64::max);
        v = next;
        if moved < 1e-6 {
            break;
        }
    }
    // The covariance with the final variances.
    let cov = spd_inverse(&combined(&v), k).filter(|c| c.iter().all(|x| x.is_finite()));
    Estimate { cov, groups: comps }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A line fitted to two groups of points with different noise: y = a + b·x, group 1 at
    /// σ = 0.01, group 2 at σ = 0.1, 500 points each. The estimated σ are each group's own
    /// (within 12 %: with 500 residuals a σ estimate's relative standard error is √(1/1000) =
    /// 3.2 %, so this is ~4 of them), and the covariance is the inverse of the properly weighted
    /// normal matrix, computed here in closed form for the line (a 2 × 2 inverse written out).
    #[test]
    fn two_groups_of_a_line_fit_get_their_own_noise() {
        let mut rng = crate::adjust::bench_support::SeededRng(12345);
        let mut gauss = move || rng.gauss();
        let (sa, sb) = (0.01, 0.1);
        const N: usize = 500;
        let xs: Vec<f64> = (0..N).map(|i| i as f64 / 10.0).collect();
        // Residuals after an exact fit would need the fit; the line through the truth leaves the
        // noise itself, and the redundancy accounts for the two parameters.
        let mut j = Vec::new();
        let mut r = Vec::new();
        for (s, off) in [(sa, 0.0), (sb, 0.5)] {
            for &x in &xs {
                j.extend([1.0, x + off]);
                r.push(s * gauss());
            }
        }
        // Least-squares fit weighted 1/σ² with the true σ, so r is the fit's residual.
        let w = vec![1.0; r.len().div_ceil(2)];
        let groups = [Group { rows: 0..N, n: N, known: None }, Group { rows: N..2 * N, n: N, known: None }];
        // Project r onto the orthogonal complement of the weighted fit: r − J (JᵀWJ)⁻¹ JᵀW r.
        let wt: Vec<f64> =
            (0..2 * N).map(|i| if i < N { 1.0 / (sa * sa) } else { 1.0 / (sb * sb) }).collect();
        let (mut a, mut g) = ([0.0; 4], [0.0; 2]);
        for i in 0..2 * N {
            let (j0, j1) = (j[2 * i], j[2 * i + 1]);
            a[0] += wt[i] * j0 * j0;
            a[1] += wt[i] * j0 * j1;
            a[3] += wt[i] * j1 * j1;
            g[0] += wt[i] * j0 * r[i];
            g[1] += wt[i] * j1 * r[i];
        }
        a[2] = a[1];
        let det = a[0] * a[3] - a[1] * a[2];
        let inv = [a[3] / det, -a[1] / det, -a[2] / det, a[0] / det];
        let d = [inv[0] * g[0] + inv[1] * g[1], inv[2] * g[0] + inv[3] * g[1]];
        let fitted: Vec<f64> = (0..2 * N).map(|i| r[i] - j[2 * i] * d[0] - j[2 * i + 1] * d[1]).collect();
        let e = estimate(&j, 2, &fitted, &w, &groups);
        let (va, vb) = (e.groups[0].variance, e.groups[1].variance);
        assert!((va.sqrt() / sa - 1.0).abs() < 0.12, "group 1: σ {} (truth {sa})", va.sqrt());
        assert!((vb.sqrt() / sb - 1.0).abs() < 0.12, "group 2: σ {} (truth {sb})", vb.sqrt());
        // The redundancies add up to n − k.
        let red = e.groups[0].redundancy + e.groups[1].redundancy;
        assert!((red - (2 * N - 2) as f64).abs() < 1e-9, "redundancy {red}");
        // The covariance: the closed-form inverse with the estimated variances.
        let (mut b, cov) = ([0.0; 4], e.cov.unwrap());
        for i in 0..2 * N {
            let wv = 1.0 / if i < N { va } else { vb };
            let (j0, j1) = (j[2 * i], j[2 * i + 1]);
            b[0] += wv * j0 * j0;
            b[1] += wv * j0 * j1;
            b[3] += wv * j1 * j1;
        }
        let det = b[0] * b[3] - b[1] * b[1];
        for (got, want) in cov.iter().zip([b[3] / det, -b[1] / det, -b[1] / det, b[0] / det]) {
            assert!((got - want).abs() <= 1e-9 * want.abs(), "{got} vs {want}");
        }
        // A pooled variance would have given group 1's parameters ~10× its σ: not so here.
        assert!(va < 0.1 * vb);
    }

    /// A singular problem (two identical columns) has no covariance, and says so.
    #[test]
    fn a_singular_normal_matrix_gives_no_covariance() {
        let j: Vec<f64> = (0..20).flat_map(|i| [f64::from(i), f64::from(i)]).collect();
        let r = vec![0.01; 20];
        let e = estimate(&j, 2, &r, &[1.0; 10], &[Group { rows: 0..20, n: 20, known: None }]);
        assert!(e.cov.is_none());
    }
}
