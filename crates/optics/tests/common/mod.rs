//! Test-only references: a generic 3-D ray–quadric intersection with `r = d − 2(d·n)n`
//! (independent of the crate's closed forms), a double-double version of it for truth values
//! in the hard cases, and a seeded RNG.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_optics::{Mirror, Section, Vec3};

/// SplitMix64: a tiny seeded generator so the sampled rays are the same on every run.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
}

/// Coefficients `k` of the quadric `k_x x² + k_y y² + k_z z² + 1 = 0` of a section.
fn quadric(m: &Mirror, section: Section) -> [f64; 3] {
    let (ia2, ib2) = (1.0 / (m.a_mm() * m.a_mm()), 1.0 / (m.b_mm() * m.b_mm()));
    match section {
        Section::Cylinder => [ia2, -ib2, 0.0],
        Section::Bowl => [ia2, -ib2, ia2],
    }
}

/// The section's bounds, written out again independently of `Mirror::in_bounds`.
pub fn ref_in_bounds(m: &Mirror, section: Section, p: Vec3) -> bool {
    let hw = m.w_mm() / 2.0;
    match section {
        Section::Cylinder => p.x.abs() <= hw && (0.0..=m.h1_mm()).contains(&p.z),
        Section::Bowl => (p.x * p.x + p.z * p.z).sqrt() <= hw && p.z < 0.0 && -p.z <= m.h2_mm(),
    }
}

/// Generic ray–quadric intersection from `o` along `d`: solves `A t² + B t + C = 0` with the
/// stable root pair `q = −(B + sgn(B)√disc)/2`, `t ∈ {q/A, C/q}`, keeps the smallest positive
/// root on the upper branch (y > 0).
pub fn ray_quadric(k: [f64; 3], o: Vec3, d: Vec3) -> Option<f64> {
    let a = k[0] * d.x * d.x + k[1] * d.y * d.y + k[2] * d.z * d.z;
    let b = 2.0 * (k[0] * o.x * d.x + k[1] * o.y * d.y + k[2] * o.z * d.z);
    let c = k[0] * o.x * o.x + k[1] * o.y * o.y + k[2] * o.z * o.z + 1.0;
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let q = -0.5 * (b + b.signum() * disc.sqrt());
    let mut best: Option<f64> = None;
    for t in [q / a, c / q] {
        if t.is_finite() && t > 0.0 && o.y + t * d.y > 0.0 {
            best = Some(best.map_or(t, |b: f64| b.min(t)));
        }
    }
    best
}

/// Reference backward trace: generic intersection from `F'`, bounds, normal from the gradient,
/// reflection `r = d − 2(d·n)n`. Returns (section, hit, unit world direction).
pub fn ref_trace(m: &Mirror, d: Vec3) -> Option<(Section, Vec3, Vec3)> {
    let section = if d.z >= 0.0 { Section::Cylinder } else { Section::Bowl };
    let k = quadric(m, section);
    let o = Vec3::new(0.0, -(m.a_mm().hypot(m.b_mm())), 0.0);
    let t = ray_quadric(k, o, d)?;
    let p = o + d * t;
    if !ref_in_bounds(m, section, p) {
        return None;
    }
    let n = Vec3::new(k[0] * p.x, k[1] * p.y, k[2] * p.z).normalized()?;
    let dn = d.normalized()?;
    let r = dn - n * (2.0 * dn.dot(n));
    Some((section, p, r.normalized()?))
}

/// A double-double number `hi + lo` (~106 bits), enough for truth values: its own arithmetic is
/// written here (error-free two-sum / FMA two-product), independent of the crate's code.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
pub struct Dd(pub f64, pub f64);

impl Dd {
    pub fn new(x: f64) -> Dd {
        Dd(x, 0.0)
    }
    fn two_sum(a: f64, b: f64) -> Dd {
        let s = a + b;
        let bb = s - a;
        Dd(s, (a - (s - bb)) + (b - bb))
    }
    fn quick(a: f64, b: f64) -> Dd {
        let s = a + b;
        Dd(s, b - (s - a))
    }
    pub fn add(self, o: Dd) -> Dd {
        let s = Dd::two_sum(self.0, o.0);
        let t = Dd::two_sum(self.1, o.1);
        let u = Dd::quick(s.0, s.1 + t.0);
        Dd::quick(u.0, u.1 + t.1)
    }
    pub fn neg(self) -> Dd {
        Dd(-self.0, -self.1)
    }
    pub fn sub(self, o: Dd) -> Dd {
        self.add(o.neg())
    }
    pub fn mul(self, o: Dd) -> Dd {
        let p = self.0 * o.0;
        let e = self.0.mul_add(o.0, -p);
        Dd::quick(p, e + (self.0 * o.1 + self.1 * o.0))
    }
    pub fn div(self, o: Dd) -> Dd {
        let q1 = self.0 / o.0;
        let r = self.sub(o.mul(Dd::new(q1)));
        let q2 = r.0 / o.0;
        let r = r.sub(o.mul(Dd::new(q2)));
        let q3 = r.0 / o.0;
        Dd::quick(q1, q2).add(Dd::new(q3))
    }
    pub fn sqrt(self) -> Dd {
        if self.0 <= 0.0 {
            return Dd::new(0.0);
        }
        let s = Dd::new(self.0.sqrt());
        // One Newton step in double-double: s + (x − s²)/(2s).
        s.add(self.sub(s.mul(s)).div(Dd::new(2.0 * s.0)))
    }
}

/// Double-double version of [`ray_quadric`] for truth values: the focus `c` is the exact
/// `sqrt(a² + b²)` (to ~106 bits), the ray starts at `(0, origin_sign·c, 0)`; returns the hit.
pub fn ray_quadric_dd(m: &Mirror, section: Section, origin_sign: f64, d: Vec3) -> Option<[f64; 3]> {
    let (a, b) = (Dd::new(m.a_mm()), Dd::new(m.b_mm()));
    let c = a.mul(a).add(b.mul(b)).sqrt();
    let one = Dd::new(1.0);
    let zero = Dd::new(0.0);
    let (ia2, ib2) = (one.div(a.mul(a)), one.div(b.mul(b)));
    let k = match section {
        Section::Cylinder => [ia2, ib2.neg(), zero],
        Section::Bowl => [ia2, ib2.neg(), ia2],
    };
    let o = [zero, c.mul(Dd::new(origin_sign)), zero];
    let dv = [Dd::new(d.x), Dd::new(d.y), Dd::new(d.z)];
    let (mut qa, mut qb, mut qc) = (zero, zero, one);
    for i in 0..3 {
        qa = qa.add(k[i].mul(dv[i]).mul(dv[i]));
        qb = qb.add(Dd::new(2.0).mul(k[i]).mul(o[i]).mul(dv[i]));
        qc = qc.add(k[i].mul(o[i]).mul(o[i]));
    }
    let disc = qb.mul(qb).sub(Dd::new(4.0).mul(qa).mul(qc));
    if disc.0 < 0.0 {
        return None;
    }
    let root = disc.sqrt();
    let q = Dd::new(-0.5).mul(if qb.0 >= 0.0 { qb.add(root) } else { qb.sub(root) });
    let mut best: Option<Dd> = None;
    for t in [q.div(qa), qc.div(q)] {
        let y = o[1].add(t.mul(dv[1]));
        if t.0.is_finite() && t.0 > 0.0 && y.0 > 0.0 {
            best = Some(match best {
                Some(b) if b.0 < t.0 => b,
                _ => t,
            });
        }
    }
    let t = best?;
    Some([0, 1, 2].map(|i| o[i].add(t.mul(dv[i])).0))
}

/// Relative error of `got` against `want`, by the largest component.
pub fn rel_err(got: [f64; 3], want: [f64; 3]) -> f64 {
    if got.iter().any(|g| !g.is_finite()) {
        return f64::INFINITY;
    }
    let scale = want.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
    let err = got.iter().zip(want).fold(0.0_f64, |e, (g, w)| e.max((g - w).abs()));
    err / scale
}

/// A family of designs with the paper's proportions but `a/b = ratio`, all lengths × `scale`.
pub fn design(ratio: f64, scale: f64) -> Mirror {
    let b = 28.095 * scale;
    let a = ratio * b;
    let w = 2.0 * a * (30.0 / 23.4125);
    Mirror::new(a, b, w * (50.0 / 60.0), w / 2.0, w).expect("valid design")
}
