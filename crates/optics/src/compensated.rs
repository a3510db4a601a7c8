//! Error-free transformations for the one cancelling quantity of the model,
//! `D = p² − q² − r²`, whose sign decides hit/miss and which vanishes for rays parallel to an
//! asymptote. Everything else in the model is a sum of positive terms.

/// `(a·b, err)` with `a·b = p + err` exactly (FMA-based two-product).
#[inline]
fn two_prod(a: f64, b: f64) -> (f64, f64) {
    let p = a * b;
    (p, a.mul_add(b, -p))
}

/// `(a + b, err)` with `a + b = s + err` exactly (Knuth's two-sum).
#[inline]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    (s, (a - (s - bb)) + (b - bb))
}

/// `(k_p·p)² − (k_q·q)² − (k_r·r)²` with a relative error of a few ulp, whatever the cancellation.
///
/// When the plain evaluation keeps at least half of the larger side (at most one bit lost) it
/// is returned as is: that is every ray of a practical design, where the margin is large. Below
/// that, the products and squares are split exactly (two-product) and summed with two-sum, which
/// makes the result correctly rounded to within a few ulp even as `D → 0`.
#[inline(always)]
pub(crate) fn diff_of_squares(kp: f64, p: f64, kq: f64, q: f64, kr: f64, r: f64) -> f64 {
    let (x, y, z) = (kp * p, kq * q, kr * r);
    let (xx, rest) = (x * x, y * y + z * z);
    let plain = xx - rest;
    if plain.abs() >= 0.5 * xx.max(rest) {
        return plain;
    }
    compensated(kp, p, kq, q, kr, r)
}

#[cold]
fn compensated(kp: f64, p: f64, kq: f64, q: f64, kr: f64, r: f64) -> f64 {
    let (x, ex) = two_prod(kp, p);
    let (y, ey) = two_prod(kq, q);
    let (z, ez) = two_prod(kr, r);
    let (xx, exx) = two_prod(x, x);
    let (yy, eyy) = two_prod(y, y);
    let (zz, ezz) = two_prod(z, z);
    let (s1, e1) = two_sum(xx, -yy);
    let (s2, e2) = two_sum(s1, -zz);
    // (x + ex)² = x² + 2·x·ex + ex²; the ex² terms are below ulp(ulp) and dropped.
    let tail = e1 + e2 + exx - eyy - ezz + 2.0 * (x * ex - y * ey - z * ez);
    s2 + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_on_representable_cancellation() {
        // (1 + 2^-30)² − 1² = 2^-29 + 2^-60 exactly; the plain form gives 2^-29 + 2^-60 only by luck
        // of rounding, the compensated form by construction.
        let p = 1.0 + 2f64.powi(-30);
        let d = diff_of_squares(1.0, p, 1.0, 1.0, 1.0, 0.0);
        assert_eq!(d, 2f64.powi(-29) + 2f64.powi(-60));
    }

    #[test]
    fn matches_plain_when_no_cancellation() {
        let d = diff_of_squares(2.0, 3.0, 1.0, 1.0, 1.0, 1.0);
        assert_eq!(d, 34.0);
    }

    #[test]
    fn sign_is_right_at_one_ulp() {
        // x = 1 + ulp, y = 1: x² − y² = 2ulp + ulp² > 0; x = 1, y = 1 + ulp: < 0.
        let u = f64::EPSILON;
        assert!(diff_of_squares(1.0, 1.0 + u, 1.0, 1.0, 0.0, 0.0) > 0.0);
        assert!(diff_of_squares(1.0, 1.0, 1.0, 1.0 + u, 0.0, 0.0) < 0.0);
        assert_eq!(diff_of_squares(3.0, 1.0, 1.0, 3.0, 0.0, 0.0), 0.0);
    }
}
