//! Remap kernels: every fast path equals the scalar oracle exactly (widths with tails, 1×1,
//! 8192-wide), border and fill behaviour, the fused YUYV path against convert-then-remap, the
//! fixed-point bicubic weights and results against Keys' kernel in f64, errors.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_restore::color::{rgb_from_yuyv, yuyv_from_rgb};
use mirrorview_restore::cpu::{avx2_available, avx2_groups_run};
use mirrorview_restore::fixed::{fixed_cell, BICUBIC_ONE, BICUBIC_W, INTERPOLATED, INVALID};
use mirrorview_restore::{
    remap_with, Config, FixedMap, FloatMap, ImageMut, ImageRef, Interp, MapGeometry, MapRef, Path,
    PixelFormat, SubMap,
};

/// The AVX2 group counter is one per process: tests that run kernels take this lock, so a test
/// that counts its own groups sees no other test's.
static KERNELS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    KERNELS.lock().unwrap_or_else(|e| e.into_inner())
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A random map over a `sw × sh` source: mostly interior coordinates, some on and past every
/// border, some invalid — so SIMD groups mix all cases.
fn random_maps(w: u32, h: u32, sw: u32, sh: u32, seed: u64) -> (FloatMap, FixedMap) {
    let mut rng = Rng(seed);
    let n = (w * h) as usize;
    let (mut mx, mut my) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let r = rng.unit();
        let (x, y) = if r < 0.05 {
            (-1.0, -1.0)
        } else if r < 0.15 {
            // Around the borders, in and out.
            (
                rng.unit() * (f64::from(sw) + 3.0) - 2.0,
                [-1.5, -0.4, f64::from(sh) - 1.2, f64::from(sh) - 0.5][rng.next() as usize % 4],
            )
        } else {
            (rng.unit() * (f64::from(sw) - 1.0), rng.unit() * (f64::from(sh) - 1.0))
        };
        mx.push(x as f32);
        my.push(y as f32);
    }
    let geometry = MapGeometry { width: w, height: h, src_width: sw, src_height: sh };
    let float = FloatMap { geometry, map_x: mx, map_y: my };
    let fixed = float.to_fixed();
    (float, fixed)
}

fn noise(n: usize, seed: u64) -> Vec<u8> {
    let mut rng = Rng(seed);
    (0..n).map(|_| (rng.next() >> 40) as u8).collect()
}

fn run(src: &ImageRef, map: MapRef, interp: Interp, path: Path, w: u32, h: u32, gray: bool) -> Vec<u8> {
    let fmt = if gray { PixelFormat::Gray8 } else { PixelFormat::Rgb8 };
    let mut out = vec![0u8; fmt.bytes_per_pixel() * (w * h) as usize];
    let mut dst = ImageMut::packed(w, h, fmt, &mut out).unwrap();
    remap_with(src, map, interp, [10, 200, 30], &mut dst, path).unwrap();
    out
}

#[test]
fn fast_paths_equal_the_scalar_oracle() {
    let _serial = serial();
    let (sw, sh) = (64, 48);
    let rgb = noise(3 * 64 * 48, 1);
    let gray = noise(64 * 48, 2);
    let yuyv = noise(2 * 64 * 48, 3);
    // Widths with tails around the 8-pixel SIMD groups, 1×1, and an 8192-wide row.
    for (w, h) in [(35, 7), (1, 1), (8, 3), (9, 2), (8192, 2), (640, 33)] {
        let (float, fixed) = random_maps(w, h, sw, sh, u64::from(w * 31 + h));
        for (fmt, data) in
            [(PixelFormat::Rgb8, &rgb), (PixelFormat::Gray8, &gray), (PixelFormat::Yuyv, &yuyv)]
        {
            let src = ImageRef::packed(sw, sh, fmt, data).unwrap();
            let g = fmt == PixelFormat::Gray8;
            for interp in [Interp::Nearest, Interp::Bilinear, Interp::Bicubic] {
                for map in [MapRef::Fixed(&fixed), MapRef::Float(&float)] {
                    let oracle = run(&src, map, interp, Path::Scalar, w, h, g);
                    for path in [Path::Portable, Path::Best] {
                        let got = run(&src, map, interp, path, w, h, g);
                        assert!(
                            got == oracle,
                            "{fmt:?} {interp:?} {path:?} {w}x{h}: differs from the oracle"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn fast_paths_equal_the_oracle_on_real_maps_with_strided_source() {
    let _serial = serial();
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let (sw, sh) = (640u32, 480u32);
    let stride = 3 * 640 + 17; // a padded row, as a V4L2 buffer may have
    let data = noise(stride * 480, 5);
    let rgb = ImageRef::new(sw, sh, stride, PixelFormat::Rgb8, &data).unwrap();
    // YUYV with the padded stride (2·640 + 18), as a camera's mmap buffer hands it over.
    let yuyv = ImageRef::new(sw, sh, 2 * 640 + 18, PixelFormat::Yuyv, &data).unwrap();
    for view in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
        let b = r.builder(view).unwrap();
        let g = b.geometry();
        let float = b.float_map();
        let fixed = b.fixed_map();
        let sub = b.sub_map(8);
        for src in [&rgb, &yuyv] {
            for interp in [Interp::Nearest, Interp::Bilinear, Interp::Bicubic] {
                for map in [MapRef::Float(&float), MapRef::Fixed(&fixed), MapRef::Sub(&sub)] {
                    let oracle = run(src, map, interp, Path::Scalar, g.width, g.height, false);
                    let before = avx2_groups_run();
                    let best = run(src, map, interp, Path::Best, g.width, g.height, false);
                    let groups = avx2_groups_run() - before;
                    let what = format!("{view} {:?} {interp:?} {map:?}", src.format);
                    let what = &what[..what.find('(').unwrap_or(what.len())];
                    assert!(best == oracle, "{what}: the fast path differs from the oracle");
                    // The comparison means something only if the SIMD kernel did the work: where
                    // the CPU has AVX2 it must have computed most groups (the rest: borders, the
                    // row tails, groups the mirror does not see). Other tests running at the same
                    // time can only add to the count.
                    if !has_avx2_kernel(src.format, interp, map) {
                        continue;
                    }
                    let all = u64::from(g.width / 8 * g.height);
                    if avx2_available() {
                        assert!(
                            groups * 4 >= all,
                            "{what}: the AVX2 kernel computed {groups} of {all} groups"
                        );
                    } else {
                        eprintln!("no AVX2 on this CPU: the portable path was compared");
                    }
                }
            }
        }
    }
}

/// Bilinear from subsampled maps of every step kind (4 and multiples of 8: whole batches of
/// cells interpolated at once; 5: cell by cell), from RGB8 and YUYV, on every view (seam, rim,
/// the source's border): the oracle's bytes, and where the CPU has AVX2, the AVX2 kernel
/// computed most groups.
#[test]
fn subsampled_bilinear_equals_the_oracle_at_every_step() {
    let _serial = serial();
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let data = noise(3 * 640 * 480, 11);
    let rgb = ImageRef::packed(640, 480, PixelFormat::Rgb8, &data).unwrap();
    let yuyv = ImageRef::new(640, 480, 2 * 640, PixelFormat::Yuyv, &data).unwrap();
    for view in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
        let b = r.builder(view).unwrap();
        let g = b.geometry();
        for step in [4, 5, 8, 16, 32] {
            let sub = b.sub_map(step);
            for src in [&rgb, &yuyv] {
                let map = MapRef::Sub(&sub);
                let oracle = run(src, map, Interp::Bilinear, Path::Scalar, g.width, g.height, false);
                let before = avx2_groups_run();
                let best = run(src, map, Interp::Bilinear, Path::Best, g.width, g.height, false);
                let groups = avx2_groups_run() - before;
                assert!(best == oracle, "{view} {:?} step {step}: differs from the oracle", src.format);
                // As in the test above: other tests running meanwhile can only add to the count.
                let all = u64::from(g.width / 8 * g.height);
                if avx2_available() {
                    assert!(
                        groups * 4 >= all,
                        "{view} step {step}: the AVX2 kernel computed {groups} of {all} groups"
                    );
                }
            }
        }
    }
}

/// The (source, kernel, map) combinations with an AVX2 kernel: every kernel on every map kind
/// from RGB8; bilinear from fixed and subsampled maps from YUYV.
fn has_avx2_kernel(format: PixelFormat, interp: Interp, map: MapRef) -> bool {
    matches!(
        (format, interp, map),
        (PixelFormat::Rgb8, _, _) | (PixelFormat::Yuyv, Interp::Bilinear, MapRef::Fixed(_) | MapRef::Sub(_))
    )
}

/// The `f32` kernels' rounding: coordinates on and next to every 1/64 of a pixel (half-way
/// points of nearest, exact integers of floor), one ulp either side, around −0.5 and the far
/// edges — so `floor`, round-half-away and the weights' rounding are tried where they can tip. The
/// AVX2 kernels must give the oracle's bytes, and must have run.
#[test]
fn float_kernels_round_like_the_oracle_at_halves_and_integers() {
    let _serial = serial();
    let (sw, sh) = (40u32, 30u32);
    let rgb = noise(3 * 40 * 30, 9);
    let src = ImageRef::packed(sw, sh, PixelFormat::Rgb8, &rgb).unwrap();
    // Values on, and one ulp either side of, every 1/64 after the integers `ks`.
    let around = |ks: &[i32]| -> Vec<f32> {
        let mut v = Vec::new();
        for &k in ks {
            for m in 0..64 {
                let c = k as f32 + m as f32 / 64.0;
                v.extend([c, c.next_up(), c.next_down()]);
            }
        }
        v
    };
    // Inside every kernel's reach (bicubic takes x0 in 1..=37; one ulp below 2 is still 1): the SIMD groups.
    let (inner_x, inner_y) = (around(&[2, 17, 36]), around(&[2, 13, 26]));
    // On and past the borders, the extremes: the groups handed to the portable path.
    let mut edge = around(&[-1, 0, 1, 37, 38, 39, 40]);
    edge.extend([-0.5, -0.49999997, -0.50000006, -4.5, 1e6, -1e6]);
    let n = inner_x.len();
    let mut rng = Rng(77);
    let (mx, my): (Vec<f32>, Vec<f32>) = (0..8 * n)
        .map(|i| {
            let pick = |v: &[f32], r: u64| v[r as usize % v.len()];
            if (i / 8) % 4 == 3 {
                (pick(&edge, rng.next()), pick(&edge, rng.next()))
            } else {
                (inner_x[i % n], pick(&inner_y, rng.next()))
            }
        })
        .unzip();
    let (w, h) = (8 * n as u32 / 4, 4);
    let float = FloatMap {
        geometry: MapGeometry { width: w, height: h, src_width: sw, src_height: sh },
        map_x: mx,
        map_y: my,
    };
    for interp in [Interp::Nearest, Interp::Bilinear, Interp::Bicubic] {
        let oracle = run(&src, MapRef::Float(&float), interp, Path::Scalar, w, h, false);
        let before = avx2_groups_run();
        let best = run(&src, MapRef::Float(&float), interp, Path::Best, w, h, false);
        let groups = avx2_groups_run() - before;
        let bad = best.iter().zip(&oracle).position(|(a, b)| a != b);
        assert!(
            bad.is_none(),
            "{interp:?}: byte {bad:?} differs from the oracle (x {}, y {})",
            float.map_x[bad.unwrap_or(0) / 3],
            float.map_y[bad.unwrap_or(0) / 3]
        );
        if avx2_available() {
            // Three groups in four are inside: all of them must have run in SIMD.
            assert!(
                groups * 4 >= 3 * u64::from(w * h / 8),
                "{interp:?}: the AVX2 kernel computed only {groups} groups"
            );
        }
    }
}

/// Bilinear and bicubic taps against the very end of a tightly packed source: each row of taps
/// is one read (bilinear 8 bytes, bicubic 16), so a group whose last tap row's read would pass
/// the data's end must go to the portable row, and every group must give the oracle's bytes — on
/// f32 and fixed maps. Groups take x0 from sw − 8 to sw − 2 on the last rows the kernel takes
/// (both sides of the cut-off), so some run in SIMD and some not.
#[test]
fn row_reads_stop_at_the_end_of_the_data() {
    let _serial = serial();
    let (sw, sh) = (40u32, 30u32);
    let (w, h) = (64u32, 8u32);
    // The data ends right after the last pixel, or `pad` bytes later (the reads' extra bytes may
    // then be in it).
    for pad in [0u32, 1, 2, 3] {
        let rgb = noise((3 * sw * sh + pad) as usize, 21);
        let src = ImageRef::packed(sw, sh, PixelFormat::Rgb8, &rgb).unwrap();
        // (kernel, taps left of x0 / after it, read length): the last tap row y0 + after = sh − 1.
        for (interp, before, after, read) in
            [(Interp::Bilinear, 0u32, 1u32, 8u32), (Interp::Bicubic, 1, 2, 16)]
        {
            let mut rng = Rng(5);
            // All 8 lanes of group g share x0 = sw − 8 + g % 7 (up to sw − 1 − after, the last the
            // kernel takes) and y0 (the last it takes, or one row up); fractions random.
            let x0_of = |g: u32| sw - 1 - after - 6 + g % 7;
            let last_row = |g: u32| (g / 7) % 2 == 0;
            let (mx, my): (Vec<f32>, Vec<f32>) = (0..w * h)
                .map(|i| {
                    let g = i / 8;
                    let y0 = sh - 1 - after - u32::from(!last_row(g));
                    let t = |r: u64| (r % 32) as f32 / 32.0;
                    (x0_of(g) as f32 + t(rng.next()), y0 as f32 + t(rng.next()))
                })
                .unzip();
            let float = FloatMap {
                geometry: MapGeometry { width: w, height: h, src_width: sw, src_height: sh },
                map_x: mx,
                map_y: my,
            };
            let fixed = float.to_fixed();
            // The bytes past a read's 7th (bilinear) or 13th (bicubic) are never used, so a read
            // past the end would not change the output: the groups the kernel keeps are counted
            // instead. On the last tap row the read from column x0 − before ends at byte
            // 3·(x0 − before) + read of the row: past its 3·sw bytes and the pad, the group goes portable.
            let simd_expected = (0..w * h / 8)
                .filter(|&g| !(last_row(g) && 3 * (x0_of(g) - before) + read > 3 * sw + pad))
                .count() as u64;
            // Without padding both kinds of group occur.
            assert!(simd_expected > 0 && (pad > 0 || simd_expected < u64::from(w * h / 8)));
            for (name, map) in [("f32", MapRef::Float(&float)), ("fixed", MapRef::Fixed(&fixed))] {
                let oracle = run(&src, map, interp, Path::Scalar, w, h, false);
                let before_run = avx2_groups_run();
                let best = run(&src, map, interp, Path::Best, w, h, false);
                let groups = avx2_groups_run() - before_run;
                assert!(best == oracle, "{interp:?} {name} pad {pad}: differs from the oracle");
                if avx2_available() {
                    assert_eq!(
                        groups, simd_expected,
                        "{interp:?} {name} pad {pad}: groups the AVX2 kernel computed"
                    );
                }
            }
        }
    }
}

/// The fused YUYV bilinear kernel against the very end of a tightly packed YUYV source: each row
/// of taps is one 8-byte read from the left tap's pixel pair (byte 2·(x0 & !1)), so on the last
/// tap row a group whose read would pass the data's end goes to the portable row, one row up
/// every group runs in SIMD (the reads stay inside), and every group gives the oracle's bytes.
#[test]
fn yuyv_reads_stop_at_the_end_of_the_data() {
    let _serial = serial();
    let (sw, sh) = (40u32, 30u32);
    let (w, h) = (64u32, 8u32);
    for pad in [0u32, 1, 2, 3, 4, 5] {
        let yuyv = noise((2 * sw * sh + pad) as usize, 23);
        let src = ImageRef::packed(sw, sh, PixelFormat::Yuyv, &yuyv).unwrap();
        let mut rng = Rng(9);
        // Group g: x0 = sw − 8 + g % 7 (up to sw − 2), on the last tap row (sh − 2) or one up.
        let x0_of = |g: u32| sw - 8 + g % 7;
        let last_row = |g: u32| (g / 7) % 2 == 0;
        let (mx, my): (Vec<f32>, Vec<f32>) = (0..w * h)
            .map(|i| {
                let g = i / 8;
                let y0 = sh - 2 - u32::from(!last_row(g));
                let t = |r: u64| (r % 32) as f32 / 32.0;
                (x0_of(g) as f32 + t(rng.next()), y0 as f32 + t(rng.next()))
            })
            .unzip();
        let geometry = MapGeometry { width: w, height: h, src_width: sw, src_height: sh };
        let fixed = FloatMap { geometry, map_x: mx, map_y: my }.to_fixed();
        let simd_expected = (0..w * h / 8)
            .filter(|&g| !(last_row(g) && 2 * (x0_of(g) & !1) + 8 > 2 * sw + pad))
            .count() as u64;
        assert!(simd_expected > 0 && (pad > 3 || simd_expected < u64::from(w * h / 8)));
        let map = MapRef::Fixed(&fixed);
        let oracle = run(&src, map, Interp::Bilinear, Path::Scalar, w, h, false);
        let before_run = avx2_groups_run();
        let best = run(&src, map, Interp::Bilinear, Path::Best, w, h, false);
        let groups = avx2_groups_run() - before_run;
        assert!(best == oracle, "pad {pad}: differs from the oracle");
        if avx2_available() {
            assert_eq!(groups, simd_expected, "pad {pad}: groups the AVX2 kernel computed");
        }
    }
}

/// A source row stride past the fixed-point kernel's i16 offset arithmetic (32767 bytes) takes
/// the portable row: the oracle's bytes, RGB8 and YUYV, and no group counted as SIMD.
#[test]
fn a_stride_past_i16_gives_the_oracle_bytes() {
    let _serial = serial();
    let (sw, sh, w, h) = (64u32, 6u32, 48u32, 4u32);
    let (_, fixed) = random_maps(w, h, sw, sh, 77);
    for (fmt, stride) in [(PixelFormat::Rgb8, 40_000usize), (PixelFormat::Yuyv, 32_768)] {
        let data = noise(stride * sh as usize, 5);
        let src = ImageRef::new(sw, sh, stride, fmt, &data).unwrap();
        let map = MapRef::Fixed(&fixed);
        let oracle = run(&src, map, Interp::Bilinear, Path::Scalar, w, h, false);
        let before_run = avx2_groups_run();
        let best = run(&src, map, Interp::Bilinear, Path::Best, w, h, false);
        assert!(best == oracle, "{fmt:?} stride {stride}: differs from the oracle");
        assert_eq!(avx2_groups_run() - before_run, 0, "{fmt:?} stride {stride}: SIMD groups");
    }
    // One byte less: the vector path runs again (and still gives the oracle's bytes).
    let data = noise(32_767 * sh as usize, 6);
    let src = ImageRef::new(sw, sh, 32_767, PixelFormat::Rgb8, &data).unwrap();
    let map = MapRef::Fixed(&fixed);
    let oracle = run(&src, map, Interp::Bilinear, Path::Scalar, w, h, false);
    let before_run = avx2_groups_run();
    assert!(run(&src, map, Interp::Bilinear, Path::Best, w, h, false) == oracle);
    if avx2_available() {
        assert!(avx2_groups_run() > before_run, "stride 32767: no SIMD group");
    }
}

/// Keys' cubic convolution kernel (`a = −0.75`, OpenCV's `INTER_CUBIC`) as a function of the tap
/// distance, in `f64`: written here from its definition, independently of the library's weights.
fn keys(d: f64) -> f64 {
    let (a, d) = (-0.75, d.abs());
    if d < 1.0 {
        (a + 2.0) * d * d * d - (a + 3.0) * d * d + 1.0
    } else if d < 2.0 {
        a * d * d * d - 5.0 * a * d * d + 8.0 * a * d - 4.0 * a
    } else {
        0.0
    }
}

/// The fixed-point bicubic table: every fraction pair's 16 weights sum to exactly 2^14, each is
/// the product of Keys' 1-D weights × 2^14 within rounding (½) plus the remainder the largest one
/// took (at most 8), and all together they move a sum of 0..=255 taps by under a quarter level.
#[test]
fn bicubic_fixed_weights_are_the_products_rounded() {
    for (f, w) in BICUBIC_W.iter().enumerate() {
        assert_eq!(w.iter().map(|&v| i32::from(v)).sum::<i32>(), BICUBIC_ONE, "fraction {f}");
        let (tx, ty) = ((f & 31) as f64 / 32.0, (f >> 5) as f64 / 32.0);
        let mut moved = 0.0;
        for (k, &v) in w.iter().enumerate() {
            let exact = keys(tx + 1.0 - (k % 4) as f64) * keys(ty + 1.0 - (k / 4) as f64) * 16384.0;
            let d = (f64::from(v) - exact).abs();
            moved += d;
            assert!(d <= 8.5, "fraction {f} tap {k}: {v} against {exact}");
        }
        assert!(moved * 255.0 / 16384.0 < 0.25, "fraction {f}: weights moved by {moved} in all");
    }
    // Fraction 0 is the tap itself.
    assert_eq!(BICUBIC_W[0][5], 16384);
}

/// Fixed-point bicubic (integer Q14 weights, every path) against Keys' kernel (`a = −0.75`)
/// evaluated in `f64` at the cells' fractions, here, from the kernel's definition as a function of
/// the tap distance: within 1 level everywhere (the weights' rounding moves a sum by under a
/// quarter level, so a 1 appears only where the exact value lies near a half), and almost all
/// pixels exact.
#[test]
fn fixed_bicubic_is_keys_in_f64_within_one_level() {
    let _serial = serial();
    let (sw, sh, w, h) = (64u32, 48u32, 640u32, 40u32);
    // Smooth content plus noise, the full 0..=255 range (overshoot gets clamped).
    let data: Vec<u8> = (0..3 * sw * sh)
        .map(|k| {
            let (x, y, c) = (k / 3 % sw, k / 3 / sw, k % 3);
            let v = 128.0 + 127.0 * (f64::from(x) * 0.4 + f64::from(c)).sin() * (f64::from(y) * 0.3).cos();
            (v as i32 + (k as i32 * 7919 % 31) - 15).clamp(0, 255) as u8
        })
        .collect();
    let src = ImageRef::packed(sw, sh, PixelFormat::Rgb8, &data).unwrap();
    let (_, fixed) = random_maps(w, h, sw, sh, 77);
    let (mut checked, mut off) = (0usize, 0usize);
    for path in [Path::Scalar, Path::Portable, Path::Best] {
        let out = run(&src, MapRef::Fixed(&fixed), Interp::Bicubic, path, w, h, false);
        for (i, (xy, &f)) in fixed.xy.iter().zip(&fixed.frac).enumerate() {
            let (x0, y0) = (i32::from(xy[0]), i32::from(xy[1]));
            // Interior cells only: every tap inside the source.
            if f & INVALID != 0 || x0 < 1 || y0 < 1 || x0 + 2 >= sw as i32 || y0 + 2 >= sh as i32 {
                continue;
            }
            let (tx, ty) = (f64::from(f & 31) / 32.0, f64::from((f >> 5) & 31) / 32.0);
            for c in 0..3 {
                let mut acc = 0.0;
                for j in 0..4 {
                    for k in 0..4 {
                        let at = ((y0 - 1 + j) as usize * sw as usize + (x0 - 1 + k) as usize) * 3 + c;
                        acc += keys(tx + 1.0 - f64::from(k))
                            * keys(ty + 1.0 - f64::from(j))
                            * f64::from(data[at]);
                    }
                }
                let want = (acc + 0.5).floor().clamp(0.0, 255.0);
                let d = (f64::from(out[3 * i + c]) - want).abs();
                assert!(d <= 1.0, "{path:?} pixel {i} channel {c}: {} against {acc}", out[3 * i + c]);
                checked += 1;
                off += usize::from(d > 0.0);
            }
        }
    }
    assert!(checked > 150_000, "only {checked} interior samples");
    assert!(off * 100 < checked, "{off} of {checked} samples off by one");
}

#[test]
fn invalid_pixels_take_the_fill_and_border_taps_blend_it() {
    let _serial = serial();
    let src_data = vec![100u8; 3 * 4 * 4];
    let src = ImageRef::packed(4, 4, PixelFormat::Rgb8, &src_data).unwrap();
    let geometry = MapGeometry { width: 3, height: 1, src_width: 4, src_height: 4 };
    let cells: Vec<_> = [(-1.0, -1.0), (1.0, 1.0), (-0.5, 1.0)]
        .iter()
        .map(|&(x, y)| if x == -1.0 { ([0i16, 0], INVALID) } else { fixed_cell(x, y) })
        .collect();
    let map = FixedMap {
        geometry,
        xy: cells.iter().map(|c| c.0).collect(),
        frac: cells.iter().map(|c| c.1).collect(),
    };
    for path in [Path::Scalar, Path::Best] {
        let out = run(&src, MapRef::Fixed(&map), Interp::Bilinear, path, 3, 1, false);
        assert_eq!(&out[0..3], &[10, 200, 30], "invalid → fill");
        assert_eq!(&out[3..6], &[100, 100, 100], "interior");
        // Half the weight on the border tap (x = −1): (100 + fill)/2.
        assert_eq!(&out[6..9], &[55, 150, 65], "half outside blends with the fill");
    }
}

#[test]
fn fused_yuyv_matches_convert_then_remap() {
    let _serial = serial();
    // YUYV → RGB then bilinear, against bilinear in YUV then → RGB: the conversion is affine, so
    // they differ only by rounding (each path rounds once) and by clamping of out-of-gamut YUV.
    // Tolerance: ±2 LSB, on ≥ 99.9 % of pixels within ±1.
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    // A smooth in-gamut scene (sinusoids in [40, 215]), packed to YUYV.
    let scene: Vec<u8> = (0..480 * 640 * 3)
        .map(|k| {
            let (x, y, c) = ((k / 3) % 640, k / 3 / 640, k % 3);
            let t = (x as f64 * (0.05 + 0.02 * c as f64)).sin() * (y as f64 * 0.03).cos();
            (127.5 + 87.5 * t) as u8
        })
        .collect();
    let yuyv = yuyv_from_rgb(&scene, 640);
    let src = ImageRef::packed(640, 480, PixelFormat::Yuyv, &yuyv).unwrap();
    let mut rgb = vec![0u8; 3 * 640 * 480];
    rgb_from_yuyv(&src, &mut ImageMut::packed(640, 480, PixelFormat::Rgb8, &mut rgb).unwrap()).unwrap();
    let rgb_src = ImageRef::packed(640, 480, PixelFormat::Rgb8, &rgb).unwrap();
    let b = r.builder("blindspot-right").unwrap();
    let g = b.geometry();
    let fixed = b.fixed_map();
    let fused = run(&src, MapRef::Fixed(&fixed), Interp::Bilinear, Path::Best, g.width, g.height, false);
    let two_step =
        run(&rgb_src, MapRef::Fixed(&fixed), Interp::Bilinear, Path::Best, g.width, g.height, false);
    let mut within1 = 0usize;
    for (a, c) in fused.iter().zip(&two_step) {
        let d = (i32::from(*a) - i32::from(*c)).abs();
        assert!(d <= 2, "fused vs two-step differ by {d}");
        within1 += usize::from(d <= 1);
    }
    assert!(within1 as f64 / fused.len() as f64 >= 0.999, "{within1} of {}", fused.len());
}

#[test]
fn wrong_sizes_and_formats_are_errors() {
    let _serial = serial();
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let fixed = r.builder("reverse").unwrap().fixed_map();
    let data = vec![0u8; 3 * 320 * 240];
    let src = ImageRef::packed(320, 240, PixelFormat::Rgb8, &data).unwrap();
    let mut out = vec![0u8; 3 * 400 * 400];
    let mut dst = ImageMut::packed(400, 400, PixelFormat::Rgb8, &mut out).unwrap();
    let err =
        remap_with(&src, MapRef::Fixed(&fixed), Interp::Bilinear, [0; 3], &mut dst, Path::Best).unwrap_err();
    assert!(err.to_string().contains("640x480"), "{err}");
    assert!(ImageRef::packed(641, 480, PixelFormat::Yuyv, &[0u8; 641 * 480 * 2]).is_err());
    assert!(ImageRef::packed(10, 10, PixelFormat::Rgb8, &[0u8; 299])
        .unwrap_err()
        .to_string()
        .contains("need 300"));
}

/// Images and maps assembled by hand (their fields are public) that do not hold what their sizes
/// say are errors naming what is wrong, on every path and into RGB8 or planes — never a read past
/// the data or a panic.
#[test]
fn inconsistent_images_and_maps_are_errors() {
    let _serial = serial();
    let (sw, sh, w, h) = (16u32, 8u32, 12u32, 4u32);
    let (float, fixed) = random_maps(w, h, sw, sh, 3);
    let data = noise(3 * (sw * sh) as usize, 4);
    let good = ImageRef::packed(sw, sh, PixelFormat::Rgb8, &data).unwrap();
    let mut out = vec![0u8; 3 * (w * h) as usize];
    let short = ImageRef { data: &data[..data.len() - 1], ..good };
    let narrow = ImageRef { stride: 3 * sw as usize - 1, ..good };
    let odd_yuyv = ImageRef { width: 15, stride: 30, format: PixelFormat::Yuyv, ..good };
    let cut_fixed = FixedMap { xy: fixed.xy[..fixed.xy.len() - 1].to_vec(), ..fixed.clone() };
    let cut_float = FloatMap { map_y: float.map_y[..3].to_vec(), ..float.clone() };
    let cases: [(&ImageRef, MapRef, &str); 5] = [
        (&short, MapRef::Fixed(&fixed), "383 bytes"),
        (&narrow, MapRef::Fixed(&fixed), "stride 47 < 48"),
        (&odd_yuyv, MapRef::Fixed(&fixed), "YUYV width 15 must be even"),
        (&good, MapRef::Fixed(&cut_fixed), "xy and frac hold 47 and 48 entries; a 12x4 map needs 48"),
        (&good, MapRef::Float(&cut_float), "map_x and map_y hold 48 and 3 entries"),
    ];
    for (src, map, want) in cases {
        for path in [Path::Best, Path::Portable, Path::Scalar] {
            for interp in [Interp::Nearest, Interp::Bilinear, Interp::Bicubic] {
                let mut dst = ImageMut::packed(w, h, PixelFormat::Rgb8, &mut out).unwrap();
                let err = remap_with(src, map, interp, [0; 3], &mut dst, path).unwrap_err().to_string();
                assert!(err.contains(want), "{path:?} {interp:?}: {err} (wanted {want:?})");
            }
        }
    }
    // Into YUV 4:2:0 planes the same checks hold.
    let mut planes = vec![0u8; mirrorview_restore::Yuv420Layout { width: w, height: h }.len()];
    let err = mirrorview_restore::remap_yuv420_with(
        &short,
        MapRef::Fixed(&fixed),
        Interp::Bilinear,
        [0; 3],
        &mut planes,
        Path::Best,
    )
    .unwrap_err();
    assert!(err.to_string().contains("383 bytes"), "{err}");
    // A hand-made output image with too few bytes.
    let mut few = vec![0u8; 3 * (w * h) as usize - 2];
    let mut dst = ImageMut::packed(w, h, PixelFormat::Rgb8, &mut out).unwrap();
    dst.data = &mut few;
    let err =
        remap_with(&good, MapRef::Fixed(&fixed), Interp::Bilinear, [0; 3], &mut dst, Path::Best).unwrap_err();
    assert!(err.to_string().contains("142 bytes"), "{err}");
    // Subsampled maps: a zero step, a node grid or cell table of the wrong size, a stored cell
    // whose exact entries lie past the arrays.
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let b = r.builder("reverse").unwrap();
    let g = b.geometry();
    let sub = b.sub_map(8);
    let data = noise(3 * (g.src_width * g.src_height) as usize, 5);
    let src = ImageRef::packed(g.src_width, g.src_height, PixelFormat::Rgb8, &data).unwrap();
    let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
    let stored = sub.cells.iter().position(|&c| c != INTERPOLATED).expect("a stored cell");
    let mut past = sub.clone();
    past.cells[stored] = past.exact_xy.len() as u32 - 63;
    let bad_subs = [
        (SubMap { step: 0, ..sub.clone() }, "step = 0"),
        (SubMap { nodes: sub.nodes[1..].to_vec(), ..sub.clone() }, "nodes"),
        (SubMap { cells: sub.cells[1..].to_vec(), ..sub.clone() }, "cells"),
        (SubMap { exact_frac: sub.exact_frac[1..].to_vec(), ..sub.clone() }, "exact entries"),
        (past, "exact entries lie past"),
    ];
    for (bad, want) in &bad_subs {
        let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out).unwrap();
        let err = remap_with(&src, MapRef::Sub(bad), Interp::Bilinear, [0; 3], &mut dst, Path::Best)
            .unwrap_err()
            .to_string();
        assert!(err.contains(want), "{err} (wanted {want:?})");
    }
    let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out).unwrap();
    remap_with(&src, MapRef::Sub(&sub), Interp::Bilinear, [0; 3], &mut dst, Path::Best).unwrap();
}
