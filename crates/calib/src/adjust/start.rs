//! The adjustment's start: each board's pose from its rays, the checks that the views can
//! determine what is free (orientations, sections), and the stages that bring a guess percent
//! off to the valley of the solution.

use super::*;

/// A board's pose from the rays of its corners through `rig`: a homography from the board plane to
/// the bearings seen from the focus F (the unit is nearly central there), decomposed into a
/// rotation and translation. Good to a few percent: the adjustment refines it.
pub(super) fn initial_pose(rig: &Rig, board: &Checkerboard, obs: &Observation) -> Option<BoardPose> {
    let f = rig.mirror().focus();
    let mut bearings = Vec::with_capacity(obs.corners.len());
    for c in &obs.corners {
        let d = rig.camera().undistorted_ray(c[0], c[1])?;
        let t = rig.trace_unit_ray(d)?;
        bearings.push(t.world_dir.normalized()?);
    }
    let mean = bearings.iter().fold(Vec3::new(0.0, 0.0, 0.0), |a, b| a + *b).normalized()?;
    let helper = if mean.z.abs() < 0.9 { Vec3::new(0.0, 0.0, 1.0) } else { Vec3::new(1.0, 0.0, 0.0) };
    let e1 = helper.cross(mean).normalized()?;
    let e2 = mean.cross(e1);
    let img: Vec<[f64; 2]> =
        bearings.iter().map(|b| [b.dot(e1) / b.dot(mean), b.dot(e2) / b.dot(mean)]).collect();
    let pts: Vec<[f64; 2]> = obs.ids.iter().map(|&k| board.point(k).map(|v| v / board.square_mm)).collect();
    let h = homography(&pts, &img)?;
    // H ∝ [r1 r2 t/s] in the (e1, e2, mean) frame.
    let col = |c: usize| Vec3::new(h[c], h[3 + c], h[6 + c]);
    let (h1, h2, h3) = (col(0), col(1), col(2));
    let mut lam = 2.0 / (h1.length() + h2.length());
    if h3.z * lam < 0.0 {
        lam = -lam;
    }
    let r1 = (h1 * lam).normalized()?;
    let r2 = h2 * lam;
    let r2 = (r2 - r1 * r2.dot(r1)).normalized()?;
    let r3 = r1.cross(r2);
    let t = h3 * (lam * board.square_mm);
    let basis = |v: Vec3| e1 * v.x + e2 * v.y + mean * v.z;
    let (c1, c2, c3) = (basis(r1), basis(r2), basis(r3));
    let r = Rot3 { m: [[c1.x, c2.x, c3.x], [c1.y, c2.y, c3.y], [c1.z, c2.z, c3.z]] };
    Some(BoardPose { r, t_mm: f + basis(t) })
}

/// The homography (row-major 3×3) taking `src` to `dst` by the normalized DLT.
pub(super) fn homography(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<[f64; 9]> {
    let norm = |p: &[[f64; 2]]| {
        let n = p.len() as f64;
        let (mx, my) = (p.iter().map(|q| q[0]).sum::<f64>() / n, p.iter().map(|q| q[1]).sum::<f64>() / n);
        let d = p.iter().map(|q| (q[0] - mx).hypot(q[1] - my)).sum::<f64>() / n;
        let s = if d > 0.0 { std::f64::consts::SQRT_2 / d } else { 1.0 };
        [s, mx, my]
    };
    let (ns, nd) = (norm(src), norm(dst));
    let mut ata = [0.0; 81];
    for (p, q) in src.iter().zip(dst) {
        let (x, y) = ((p[0] - ns[1]) * ns[0], (p[1] - ns[2]) * ns[0]);
        let (u, v) = ((q[0] - nd[1]) * nd[0], (q[1] - nd[2]) * nd[0]);
        for row in
            [[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u], [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v]]
        {
            for a in 0..9 {
                for b in 0..9 {
                    ata[a * 9 + b] += row[a] * row[b];
                }
            }
        }
    }
    let (w, v) = symmetric_eigen(&ata, 9);
    let k = (0..9).min_by(|&a, &b| w[a].total_cmp(&w[b]))?;
    let hn: Vec<f64> = (0..9).map(|i| v[i * 9 + k]).collect();
    // H = Td⁻¹ · Hn · Ts.
    let ts = [ns[0], 0.0, -ns[0] * ns[1], 0.0, ns[0], -ns[0] * ns[2], 0.0, 0.0, 1.0];
    let td_inv = [1.0 / nd[0], 0.0, nd[1], 0.0, 1.0 / nd[0], nd[2], 0.0, 0.0, 1.0];
    let m3 = |a: &[f64], b: &[f64]| {
        let mut o = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                o[i * 3 + j] = (0..3).map(|k| a[i * 3 + k] * b[k * 3 + j]).sum();
            }
        }
        o
    };
    let h = m3(&td_inv, &m3(&hn, &ts));
    h.iter().all(|x| x.is_finite()).then_some(h)
}

/// The adjustment's start: the guess's unit, and each board's pose from its rays (a homography)
/// refined with the unit held at the guess, in the mirror's frame of the guess.
pub(super) fn initial_state(initial: &Rig, board: &Checkerboard, obs: &[Observation]) -> Result<State> {
    // Each board's pose from its rays, refined with the unit held at the guess.
    let mut boards = Vec::with_capacity(obs.len());
    for o in obs {
        let p = initial_pose(initial, board, o).ok_or_else(|| Error::Diverged {
            why: format!("{}: no initial pose for the board", o.name),
            last_rms_px: f64::NAN,
        })?;
        boards.push(p);
    }
    // Into the mirror's frame of the guess (see `project_board`).
    let to_mirror = |b: &BoardPose| BoardPose {
        r: mul(&initial.pose().nominal_from_mirror().transpose(), &b.r),
        t_mm: initial.pose().point_to_mirror(b.t_mm),
    };
    let boards: Vec<BoardPose> = boards.iter().map(to_mirror).collect();
    let u0 = Unit::of_rig(initial).to_vec();
    let mut state = State { u: u0, boards, stop: Default::default() };
    for b in 0..obs.len() {
        let prob = Problem { only: Some(b), ..Problem::corners(initial, board, obs, Vec::new()) };
        let (s, _, _) = prob.solve(state.clone()).map_err(|e| match e {
            Error::Diverged { why, last_rms_px } => Error::Diverged {
                why: format!("{}: fitting the board's pose: {why}", obs[b].name),
                last_rms_px,
            },
            e => e,
        })?;
        state.boards[b] = s.boards[b];
    }
    Ok(state)
}

/// Boards whose planes differ in direction by less than this (degrees) count as one orientation.
pub const MIN_ORIENTATION_DEG: f64 = 5.0;

/// The views' boards must lie in at least 3 planes of different direction: a plane's image
/// constrains the intrinsics by 2 equations through its direction only (Zhang 2000: a board
/// moved parallel to itself adds none), so with the focal length and the principal point free,
/// parallel boards leave them undetermined however many there are. Counted greedily: a board is
/// a new orientation when its normal is [`MIN_ORIENTATION_DEG`] or more from each one kept.
pub(super) fn orientations_suffice(boards: &[BoardPose], obs: &[Observation]) -> Result<()> {
    let normal = |b: &BoardPose| Vec3::new(b.r.m[0][2], b.r.m[1][2], b.r.m[2][2]);
    let cos_min = MIN_ORIENTATION_DEG.to_radians().cos();
    let mut kept: Vec<(Vec3, Vec<&str>)> = Vec::new();
    for (b, o) in boards.iter().zip(obs) {
        let n = normal(b);
        match kept.iter_mut().find(|(k, _)| k.dot(n).abs() > cos_min) {
            Some((_, names)) => names.push(&o.name),
            None => kept.push((n, vec![&o.name])),
        }
    }
    if kept.len() >= 3 {
        return Ok(());
    }
    let groups: Vec<String> = kept.iter().map(|(_, names)| format!("[{}]", names.join(", "))).collect();
    Err(Error::Degenerate {
        why: format!(
            "the boards lie in {} orientation(s) {} (planes within {MIN_ORIENTATION_DEG}° of each other count as one); the focal length and principal point need 3 or more: add views with the board tilted or turned by {MIN_ORIENTATION_DEG}° or more (or --fix intrinsics)",
            kept.len(),
            groups.join(" ")
        ),
    })
}

/// Corners a section must show for it to count as seen (fewer, all beside the seam, may belong
/// to either section within the start's error).
pub const MIN_SECTION_CORNERS: usize = 4;

/// Each section breaks a symmetry of the other: the cylinder is unchanged by a shift along its
/// axis (the mirror frame's z: the decentre `dz`), the bowl by a turn about its axis of
/// revolution (the frame's y: the rotation `ry`), and the boards' free poses take up what is
/// left (both measured on the unit scene's boards with 0.05 px of noise: the cylinder's alone
/// gave σ(dz) 1e5 mm, the bowl's alone a singular normal matrix until ry was held). So with
/// that parameter free, corners through only one section are degenerate: named, with what to
/// add. Sections as the start (`rig`, boards in its mirror frame) images the corners.
pub(super) fn sections_suffice(
    rig: &Rig,
    board: &Checkerboard,
    boards: &[BoardPose],
    obs: &[Observation],
    free: &[Param],
) -> Result<()> {
    let unit = rig.pose();
    let (mut cylinder, mut bowl) = (0, 0);
    for (b, o) in boards.iter().zip(obs) {
        for &k in &o.ids {
            match rig.solve_target_unbounded(Target::Point(unit.point_to_nominal(b.point(board, k)))) {
                Solved::Pixel(Section::Cylinder, _) => cylinder += 1,
                Solved::Pixel(Section::Bowl, _) => bowl += 1,
                _ => {}
            }
        }
    }
    let (seen, missing, param, symmetry) = if cylinder < MIN_SECTION_CORNERS && free.contains(&Param::Ry) {
        (
            "the bowl (the mirror's lower part)",
            "the cylinder (the upper part)",
            Param::Ry,
            "a turn of the mirror about the bowl's axis",
        )
    } else if bowl < MIN_SECTION_CORNERS && free.contains(&Param::Dz) {
        (
            "the cylinder (the mirror's upper part)",
            "the bowl (the lower part)",
            Param::Dz,
            "a shift of the mirror along the cylinder's axis",
        )
    } else {
        return Ok(());
    };
    Err(Error::Degenerate {
        why: format!(
            "the corners are seen through {seen} only ({cylinder} through the cylinder, {bowl} through the bowl; {MIN_SECTION_CORNERS} or more count as seen): {symmetry} leaves that section as it is, so {param} is undetermined; add views whose board shows in {missing} (or --fix {param})"
        ),
    })
}

/// The start's stages (see [`calibrate`]): the parameters each frees (of those `free`), and
/// whether it fits the outline alone (else the corners alone).
pub(super) fn start_stages(free: &[Param], outline: bool) -> Vec<(Vec<Param>, bool)> {
    let pose = Param::POSE.to_vec();
    let pick = |ps: &[Param]| free.iter().copied().filter(|p| ps.contains(p)).collect::<Vec<Param>>();
    let with_pose = |ps: &[Param]| pick(&[ps, &pose].concat());
    let mut stages = if outline {
        vec![
            (pick(&Param::INTRINSICS), true),
            (pick(&[Param::Focal, Param::K1]), false),
            (with_pose(&[Param::Focal, Param::K1]), false),
            (free.to_vec(), false),
        ]
    } else {
        vec![
            (pick(&Param::INTRINSICS), false),
            (pick(&[Param::Focal, Param::Cx, Param::Cy, Param::K1]), false),
            (with_pose(&[Param::Focal, Param::Cx, Param::Cy, Param::K1, Param::K2]), false),
        ]
    };
    // The last stage of each is the full set only with the outline (the adjustment after the
    // stages adds it); a stage that frees nothing is skipped.
    stages.retain(|(sub, _)| !sub.is_empty() && (outline || sub.len() < free.len()));
    stages
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_recovers_a_known_one() {
        let h = [1.2, 0.1, 3.0, -0.2, 0.9, 1.0, 0.01, 0.02, 1.0];
        let src: Vec<[f64; 2]> = (0..12).map(|k| [(k % 4) as f64, (k / 4) as f64]).collect();
        let dst: Vec<[f64; 2]> = src
            .iter()
            .map(|p| {
                let w = h[6] * p[0] + h[7] * p[1] + h[8];
                [(h[0] * p[0] + h[1] * p[1] + h[2]) / w, (h[3] * p[0] + h[4] * p[1] + h[5]) / w]
            })
            .collect();
        let g = homography(&src, &dst).unwrap();
        for (a, b) in g.iter().zip(h) {
            assert!((a / g[8] - b).abs() < 1e-9, "{g:?}");
        }
    }
}
