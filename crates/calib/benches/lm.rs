//! Our Levenberg–Marquardt against the `levenberg-marquardt` crate (MINPACK's algorithm on
//! nalgebra) on the same problem: the corner adjustment `calibrate` runs on 12 views of the
//! simulated unit (deploy/scenes/calibration-unit.toml: the truth's corners through the true
//! unit plus 0.05 px Gaussian noise, no rendering), 11 unit parameters and 72 board parameters
//! from the same start (`calibrate`'s staged one), the same residuals (Huber-weighted, as our IRLS
//! solves them) and the adjustment's own finite-difference Jacobian. `cargo bench -p mirrorview-calib --bench lm`; prints one JSON line
//! per solver (time, iterations, residual and Jacobian evaluations, RMS, the unit's error
//! against the truth) before criterion's timings.
#![allow(clippy::unwrap_used, clippy::expect_used)] // benches: a failed setup is the report

use std::cell::Cell;
use std::path::PathBuf;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use mirrorview_calib::bench_support::Adjustment;
use mirrorview_calib::{Checkerboard, Observation, Param, DEFAULT_FIXED, NPARAMS};
use mirrorview_optics::{Rot3, Target, Vec3, Warm};
use mirrorview_sim::SceneConfig;
use nalgebra::{storage::Owned, DMatrix, DVector, Dyn};

/// The adjustment and the truth's unit vector.
fn setup() -> (Adjustment, [f64; NPARAMS]) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenes/calibration-unit.toml");
    let scene = SceneConfig::load(&path).unwrap();
    let names: Vec<(u64, String)> = (0..12).map(|k| (k, format!("frame {k}"))).collect();
    let truth = scene.truth(&names);
    let t = [
        truth.camera.focal_px,
        truth.camera.cx,
        truth.camera.cy,
        truth.camera.k1,
        truth.camera.k2,
        0.0,
        0.0,
        truth.mirror_pose.rotation_deg[0],
        truth.mirror_pose.rotation_deg[1],
        truth.mirror_pose.rotation_deg[2],
        truth.mirror_pose.decenter_mm[0],
        truth.mirror_pose.decenter_mm[1],
        truth.mirror_pose.decenter_mm[2],
        truth.camera.fy_px / truth.camera.focal_px,
    ];
    let true_rig = mirrorview_calib::Unit::from_vec(&t).rig(&scene.restorer.rig).unwrap();
    let board = Checkerboard::parse("checkerboard:7x4:30").unwrap();
    let mut rng = mirrorview_calib::bench_support::SeededRng(0x2545_f491_4f6c_dd1d);
    let mut gauss = move || rng.gauss();
    let obs: Vec<Observation> = (0..12)
        .map(|k| {
            let b = truth.frames[k].boards[0];
            let r = b.rotation_deg.map(f64::to_radians);
            let rot = Rot3::from_yaw_pitch_roll(r[2], r[1], r[0]);
            let corners = (0..board.corners())
                .map(|c| {
                    let [x, y] = board.point(c);
                    let p = rot.apply(Vec3::new(x, y, 0.0)) + Vec3::from(b.position_mm);
                    let px = true_rig.solve_target(Target::Point(p), &mut Warm::default()).pixel().unwrap();
                    [px[0] + 0.05 * gauss(), px[1] + 0.05 * gauss()]
                })
                .collect();
            Observation::new(format!("frame {k}"), corners)
        })
        .collect();
    let mut fixed = DEFAULT_FIXED;
    fixed[Param::P1] = true;
    fixed[Param::P2] = true;
    (Adjustment::new(&scene.restorer.rig, &board, &obs, fixed).unwrap(), t)
}

/// The crate's view of the adjustment, counting evaluations.
struct Crate<'a> {
    adj: &'a Adjustment,
    /// Residuals (2 per corner).
    m: usize,
    x: DVector<f64>,
    residual_evals: Cell<usize>,
    jacobian_evals: Cell<usize>,
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Crate<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        self.residual_evals.set(self.residual_evals.get() + 1);
        // Where a corner is not seen the crate would stop at once (`None` ends its solve): a
        // large residual instead makes it reject the step and shrink its trust region, as ours
        // does.
        Some(DVector::from_vec(self.adj.residuals(self.x.as_slice()).unwrap_or_else(|| vec![1e3; self.m])))
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        self.jacobian_evals.set(self.jacobian_evals.get() + 1);
        let k = self.adj.n_params();
        let j = self.adj.jacobian(self.x.as_slice())?;
        Some(DMatrix::from_row_slice(j.len() / k, k, &j))
    }
}

/// RMS reprojection error per corner (px), as `calibrate` reports it.
fn rms(r: &[f64]) -> f64 {
    (r.iter().map(|v| v * v).sum::<f64>() / (r.len() / 2) as f64).sqrt()
}

fn errors(u: &[f64; NPARAMS], t: &[f64; NPARAMS]) -> serde_json::Value {
    let m: serde_json::Map<String, serde_json::Value> = Param::ALL
        .into_iter()
        .filter(|&p| ![Param::P1, Param::P2, Param::Aspect].contains(&p))
        .map(|p| (p.name().to_owned(), (u[p] - t[p]).into()))
        .collect();
    m.into()
}

/// The crate's solve: the final parameters, its evaluation count, residual and Jacobian calls,
/// and how it ended.
fn solve_crate(adj: &Adjustment) -> (Vec<f64>, usize, usize, usize, String) {
    let x0 = DVector::from_vec(adj.start());
    let m = adj.raw_residuals(x0.as_slice()).unwrap().len();
    let p = Crate { adj, m, x: x0, residual_evals: Cell::new(0), jacobian_evals: Cell::new(0) };
    let (p, report) = LevenbergMarquardt::new().minimize(p);
    (
        p.x.as_slice().to_vec(),
        report.number_of_evaluations,
        p.residual_evals.get(),
        p.jacobian_evals.get(),
        format!("{:?}", report.termination),
    )
}

fn bench(c: &mut Criterion) {
    let (adj, truth) = setup();
    let t0 = Instant::now();
    let (u, iters, r) = adj.solve_own().unwrap();
    let own_s = t0.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({"solver": "ours", "time_s": own_s, "iterations": iters, "jacobian_evals": iters,
            "rms_px": r, "error": errors(&u, &truth)})
    );
    let t0 = Instant::now();
    let (x, evals, res_evals, jac_evals, end) = solve_crate(&adj);
    let crate_s = t0.elapsed().as_secs_f64();
    // `None` when the crate ended on parameters where a corner is not seen.
    let rr = adj.raw_residuals(&x).map(|r| rms(&r));
    println!(
        "{}",
        serde_json::json!({"solver": "levenberg-marquardt 0.15", "time_s": crate_s, "evaluations": evals,
            "residual_evals": res_evals, "jacobian_evals": jac_evals, "rms_px": rr, "termination": end,
            "error": errors(&adj.unit_at(&x), &truth)})
    );
    let mut g = c.benchmark_group("corner_adjustment_12_views");
    g.sample_size(10);
    g.bench_function("ours", |b| b.iter(|| adj.solve_own().unwrap()));
    g.bench_function("levenberg_marquardt_crate", |b| b.iter(|| solve_crate(&adj)));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
