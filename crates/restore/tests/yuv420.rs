//! Restoring into YUV 4:2:0 planes: the planes equal libjpeg-turbo's own conversion of the RGB8
//! view (`tj3EncodeYUV8`, an independent implementation: libjpeg's C or SIMD code) at every size,
//! odd ones included; the AVX2 path equals the scalar one and is asserted to have run; a JPEG
//! compressed from the planes is byte for byte the JPEG compressed from the RGB8 view for widths
//! that are a multiple of 16 (the service's promise), so decoded pixels are identical — 0 LSB,
//! within the 1.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report
#![allow(unsafe_code)] // one call of libjpeg-turbo's C API (tj3EncodeYUV8), which the turbojpeg crate does not wrap

use mirrorview_restore::color::yuyv_from_rgb;
use mirrorview_restore::cpu::yuv420_avx2_steps_run;
use mirrorview_restore::{
    remap_with, remap_yuv420_with, yuv420_from_rgb, Config, FloatMap, ImageMut, ImageRef, Interp,
    MapGeometry, MapRef, Path, PixelFormat, Yuv420Layout,
};

fn noise(n: usize, seed: u64) -> Vec<u8> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as u8
        })
        .collect()
}

/// libjpeg-turbo's YUV 4:2:0 planes of packed RGB8 (`tj3EncodeYUV8`, row alignment 1).
fn libjpeg_planes(rgb: &[u8], w: usize, h: usize) -> Vec<u8> {
    use turbojpeg::raw;
    let layout = Yuv420Layout { width: w as u32, height: h as u32 };
    let mut out = vec![0u8; layout.len()];
    // SAFETY: the handle is checked and destroyed here; `rgb` holds `h` rows of `3 w` bytes and
    // `out` the planes' size, which `yuv_pixels_len` (TurboJPEG's own formula) confirms.
    unsafe {
        let handle = raw::tj3Init(raw::TJINIT_TJINIT_COMPRESS as i32);
        assert!(!handle.is_null());
        assert_eq!(raw::tj3Set(handle, raw::TJPARAM_TJPARAM_SUBSAMP as i32, raw::TJSAMP_TJSAMP_420), 0);
        let rc = raw::tj3EncodeYUV8(
            handle,
            rgb.as_ptr(),
            w as i32,
            3 * w as i32,
            h as i32,
            raw::TJPF_TJPF_RGB,
            out.as_mut_ptr(),
            1,
        );
        raw::tj3Destroy(handle);
        assert_eq!(rc, 0, "tj3EncodeYUV8 failed on {w}x{h}");
    }
    assert_eq!(out.len(), turbojpeg::yuv_pixels_len(w, 1, h, turbojpeg::Subsamp::Sub2x2).unwrap());
    out
}

fn ours(rgb: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut out = vec![0u8; Yuv420Layout { width: w as u32, height: h as u32 }.len()];
    yuv420_from_rgb(rgb, w as u32, h as u32, &mut out).unwrap();
    out
}

fn jpeg_from_rgb(rgb: &[u8], w: usize, h: usize, quality: i32) -> Vec<u8> {
    let mut c = turbojpeg::Compressor::new().unwrap();
    c.set_quality(quality).unwrap();
    c.set_subsamp(turbojpeg::Subsamp::Sub2x2).unwrap();
    let img = turbojpeg::Image {
        pixels: rgb,
        width: w,
        pitch: 3 * w,
        height: h,
        format: turbojpeg::PixelFormat::RGB,
    };
    c.compress_to_vec(img).unwrap()
}

fn jpeg_from_planes(planes: &[u8], w: usize, h: usize, quality: i32) -> Vec<u8> {
    let mut c = turbojpeg::Compressor::new().unwrap();
    c.set_quality(quality).unwrap();
    let img = turbojpeg::YuvImage {
        pixels: planes,
        width: w,
        align: 1,
        height: h,
        subsamp: turbojpeg::Subsamp::Sub2x2,
    };
    c.compress_yuv_to_vec(img).unwrap()
}

/// First difference of two plane buffers, named by plane and position.
fn first_difference(a: &[u8], b: &[u8], w: usize, h: usize) -> Option<String> {
    let l = Yuv420Layout { width: w as u32, height: h as u32 };
    let ny = l.y_width() * l.y_height();
    let nc = l.c_width() * l.c_height();
    let k = a.iter().zip(b).position(|(x, y)| x != y)?;
    let (plane, off, pw) = if k < ny {
        ("Y", k, l.y_width())
    } else if k < ny + nc {
        ("Cb", k - ny, l.c_width())
    } else {
        ("Cr", k - ny - nc, l.c_width())
    };
    Some(format!("{w}x{h}: {plane} ({}, {}) ours {} libjpeg {}", off % pw, off / pw, a[k], b[k]))
}

#[test]
fn planes_equal_libjpegs_own_at_every_size() {
    // Noise (every value and neighbour combination), extremes and flat colours; sizes with and
    // without the AVX2 steps, odd widths and heights (the repeated last pixel and row), tails of
    // every length after the 16-pixel steps.
    let mut sizes =
        vec![(1, 1), (1, 7), (2, 2), (3, 5), (17, 3), (18, 4), (19, 19), (33, 9), (34, 2), (35, 1)];
    sizes.extend((0..16).map(|t| (64 + t, 5)));
    sizes.extend([(640, 360), (1280, 17), (333, 211)]);
    let before = yuv420_avx2_steps_run();
    for (i, &(w, h)) in sizes.iter().enumerate() {
        let mut rgb = noise(3 * w * h, 7 + i as u64);
        if i % 3 == 1 {
            // Saturated corners of the cube in runs: the conversion's largest sums.
            for (k, p) in rgb.chunks_exact_mut(3).enumerate() {
                let v = [0u8, 255][(k / 5) % 2];
                p.copy_from_slice(&[v, [255, 0][(k / 7) % 2], v ^ 255]);
            }
        }
        let a = ours(&rgb, w, h);
        let b = libjpeg_planes(&rgb, w, h);
        assert_eq!(first_difference(&a, &b, w, h), None);
    }
    if mirrorview_restore::cpu::avx2_available() {
        assert!(yuv420_avx2_steps_run() > before + 10_000, "the AVX2 conversion did not run");
    }
}

#[test]
fn avx2_and_scalar_planes_are_the_same() {
    // The AVX2 route (kernel and conversion) against the portable and the scalar ones, from RGB8
    // and YUYV sources, fixed and subsampled maps; the paper's panorama has invalid cells (the
    // fill colour) and groups at the source's border.
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let rgb = noise(3 * 640 * 480, 3);
    let yuyv = yuyv_from_rgb(&rgb, 640);
    let b = r.builder("panorama").unwrap();
    let (fixed, sub) = (b.fixed_map(), b.sub_map(8));
    let g = fixed.geometry;
    let (w, h) = (g.width as usize, g.height as usize);
    for src in [
        ImageRef::packed(640, 480, PixelFormat::Rgb8, &rgb).unwrap(),
        ImageRef::packed(640, 480, PixelFormat::Yuyv, &yuyv).unwrap(),
    ] {
        for map in [MapRef::Fixed(&fixed), MapRef::Sub(&sub)] {
            let mut planes = [Path::Best, Path::Portable, Path::Scalar]
                .map(|_| vec![0u8; Yuv420Layout { width: g.width, height: g.height }.len()]);
            let before = yuv420_avx2_steps_run();
            for (p, out) in [Path::Best, Path::Portable, Path::Scalar].into_iter().zip(&mut planes) {
                remap_yuv420_with(&src, map, Interp::Bilinear, [9, 80, 200], out, p).unwrap();
            }
            let what = format!("{:?} {map:?}", src.format);
            assert_eq!(first_difference(&planes[0], &planes[2], w, h), None, "{what}");
            assert_eq!(first_difference(&planes[1], &planes[2], w, h), None, "{what}");
            if mirrorview_restore::cpu::avx2_available() {
                // One pair of rows per 16-pixel step: (640 − 18) / 16 + 1 = 39 steps per pair,
                // 180 pairs.
                assert!(
                    yuv420_avx2_steps_run() - before >= 39 * 180,
                    "the AVX2 conversion did not run: {what}"
                );
            }
        }
    }
}

/// The RGB8 view `remap_with` writes.
fn rgb_view(src: &ImageRef, map: MapRef, interp: Interp, fill: [u8; 3]) -> Vec<u8> {
    let g = map.geometry();
    let mut out = vec![0u8; 3 * (g.width * g.height) as usize];
    let mut dst = ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out).unwrap();
    remap_with(src, map, interp, fill, &mut dst, Path::Best).unwrap();
    out
}

#[test]
fn restored_planes_give_the_rgb_routes_jpeg_byte_for_byte() {
    // Every view of the paper's unit (widths 640, 480, 400: multiples of 16), RGB8 and YUYV
    // sources, every interpolation and map kind; and a random map of an odd size, where the
    // planes still equal libjpeg's (the JPEG bytes are then not promised: module docs).
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let rgb = noise(3 * 640 * 480, 11);
    let yuyv = yuyv_from_rgb(&rgb, 640);
    let sources = [
        ImageRef::packed(640, 480, PixelFormat::Rgb8, &rgb).unwrap(),
        ImageRef::packed(640, 480, PixelFormat::Yuyv, &yuyv).unwrap(),
    ];
    let fill = [30, 60, 90];
    let mut checked = 0;
    for name in ["panorama", "blindspot-left", "blindspot-right", "reverse"] {
        let b = r.builder(name).unwrap();
        let (float, fixed, sub) = (b.float_map(), b.fixed_map(), b.sub_map(8));
        let g = fixed.geometry;
        let (w, h) = (g.width as usize, g.height as usize);
        assert_eq!(w % 16, 0, "{name}");
        for src in &sources {
            for interp in [Interp::Nearest, Interp::Bilinear, Interp::Bicubic] {
                for map in [MapRef::Float(&float), MapRef::Fixed(&fixed), MapRef::Sub(&sub)] {
                    if src.format == PixelFormat::Yuyv
                        && interp != Interp::Bilinear
                        && !matches!(map, MapRef::Fixed(_))
                    {
                        continue; // the YUYV oracle paths: slow in a debug build, covered by kernels.rs
                    }
                    let view = rgb_view(src, map, interp, fill);
                    let mut planes = vec![0u8; Yuv420Layout { width: g.width, height: g.height }.len()];
                    remap_yuv420_with(src, map, interp, fill, &mut planes, Path::Best).unwrap();
                    assert_eq!(
                        first_difference(&planes, &libjpeg_planes(&view, w, h), w, h),
                        None,
                        "{name} {interp:?} {map:?}"
                    );
                    if interp == Interp::Bilinear {
                        for q in [50, 80, 95] {
                            let (a, b) = (jpeg_from_planes(&planes, w, h, q), jpeg_from_rgb(&view, w, h, q));
                            assert!(
                                a == b,
                                "{name} {:?} q{q}: JPEG from planes differs from JPEG from RGB",
                                src.format
                            );
                        }
                    }
                    checked += 1;
                }
            }
        }
    }
    assert!(checked >= 4 * (9 + 3));
    // An odd-sized view from a random map.
    let (w, h) = (333usize, 211usize);
    let mx: Vec<f32> = noise(w * h, 5).iter().map(|&v| f32::from(v) * 2.5 - 5.0).collect();
    let my: Vec<f32> = noise(w * h, 6).iter().map(|&v| f32::from(v) * 1.9 - 3.0).collect();
    let geometry = MapGeometry { width: w as u32, height: h as u32, src_width: 640, src_height: 480 };
    let fixed = FloatMap { geometry, map_x: mx, map_y: my }.to_fixed();
    let mut planes = vec![0u8; Yuv420Layout { width: w as u32, height: h as u32 }.len()];
    for src in &sources {
        let view = rgb_view(src, MapRef::Fixed(&fixed), Interp::Bilinear, fill);
        remap_yuv420_with(src, MapRef::Fixed(&fixed), Interp::Bilinear, fill, &mut planes, Path::Best)
            .unwrap();
        assert_eq!(first_difference(&planes, &libjpeg_planes(&view, w, h), w, h), None, "{:?}", src.format);
    }
    let view = rgb_view(&sources[0], MapRef::Fixed(&fixed), Interp::Bilinear, fill);
    remap_yuv420_with(&sources[0], MapRef::Fixed(&fixed), Interp::Bilinear, fill, &mut planes, Path::Best)
        .unwrap();
    // Why the service keeps such widths on the RGB route: libjpeg pads the last MCU column's
    // chroma differently on the two routes, so the JPEGs differ although the planes agree.
    assert!(jpeg_from_planes(&planes, w, h, 80) != jpeg_from_rgb(&view, w, h, 80));
}

#[test]
fn wrong_planes_and_formats_are_errors() {
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let map = r.builder("reverse").unwrap().fixed_map();
    let data = vec![0u8; 640 * 480];
    let gray = ImageRef::packed(640, 480, PixelFormat::Gray8, &data).unwrap();
    let mut planes = vec![0u8; Yuv420Layout { width: 400, height: 400 }.len()];
    let err =
        remap_yuv420_with(&gray, MapRef::Fixed(&map), Interp::Bilinear, [0; 3], &mut planes, Path::Best)
            .unwrap_err();
    assert!(err.to_string().contains("Gray8"), "{err}");
    let rgb = vec![0u8; 3 * 640 * 480];
    let src = ImageRef::packed(640, 480, PixelFormat::Rgb8, &rgb).unwrap();
    let mut short = vec![7u8; planes.len() - 1];
    let err = remap_yuv420_with(&src, MapRef::Fixed(&map), Interp::Bilinear, [0; 3], &mut short, Path::Best)
        .unwrap_err();
    assert!(err.to_string().contains("240000 bytes"), "{err}");
    assert!(short.iter().all(|&v| v == 7), "a rejected buffer is left as it was");
    let small = ImageRef::packed(320, 240, PixelFormat::Rgb8, &rgb[..3 * 320 * 240]).unwrap();
    let err =
        remap_yuv420_with(&small, MapRef::Fixed(&map), Interp::Bilinear, [0; 3], &mut planes, Path::Best)
            .unwrap_err();
    assert!(err.to_string().contains("640x480"), "{err}");
    let err = yuv420_from_rgb(&rgb[..10], 400, 400, &mut planes).unwrap_err();
    assert!(err.to_string().contains("480000 bytes"), "{err}");
}
