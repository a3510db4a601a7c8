//! Remap kernels and map builds at product resolutions (the deploy configs' panoramas):
//! `cargo bench -p mirrorview-restore --bench remap`. Inputs are seeded noise (kernel speed does
//! not depend on content; it depends on the map, which is the real one). The OpenCV comparison on
//! the same maps and input is `scripts/bench-opencv` (same machine, same run).
#![allow(clippy::unwrap_used, clippy::expect_used)] // benches: a failed setup is the report

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use mirrorview_restore::{remap_with, Config, ImageMut, ImageRef, Interp, MapRef, Path, PixelFormat};

fn config(name: &str) -> Config {
    let text = match name {
        "640x480" => include_str!("../../../deploy/paper-table1.toml"),
        "1280x720" => include_str!("../../../deploy/hd-720p.toml"),
        _ => include_str!("../../../deploy/hd-1080p.toml"),
    };
    toml::from_str(text).unwrap()
}

fn noise(n: usize, mut s: u64) -> Vec<u8> {
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 32) as u8
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    for res in ["640x480", "1280x720", "1920x1080"] {
        let r = config(res).build().unwrap();
        let b = r.builder("panorama").unwrap();
        let g = b.geometry();
        let pixels = u64::from(g.width * g.height);
        let rgb = noise(3 * (g.src_width * g.src_height) as usize, 7);
        let yuyv = noise(2 * (g.src_width * g.src_height) as usize, 9);
        let fixed = b.fixed_map();
        let float = b.float_map();
        let sub = b.sub_map(8);
        let mut out = vec![0u8; 3 * pixels as usize];
        let mut group = c.benchmark_group(format!("remap_{res}"));
        group.throughput(Throughput::Elements(pixels));
        let cases: Vec<(&str, PixelFormat, MapRef, Interp, Path)> = vec![
            (
                "bilinear_fixed_rgb_best",
                PixelFormat::Rgb8,
                MapRef::Fixed(&fixed),
                Interp::Bilinear,
                Path::Best,
            ),
            (
                "bilinear_fixed_rgb_portable",
                PixelFormat::Rgb8,
                MapRef::Fixed(&fixed),
                Interp::Bilinear,
                Path::Portable,
            ),
            (
                "bilinear_fixed_rgb_scalar",
                PixelFormat::Rgb8,
                MapRef::Fixed(&fixed),
                Interp::Bilinear,
                Path::Scalar,
            ),
            ("bilinear_sub8_rgb_best", PixelFormat::Rgb8, MapRef::Sub(&sub), Interp::Bilinear, Path::Best),
            (
                "bilinear_fixed_yuyv_fused",
                PixelFormat::Yuyv,
                MapRef::Fixed(&fixed),
                Interp::Bilinear,
                Path::Best,
            ),
            ("bilinear_f32_rgb", PixelFormat::Rgb8, MapRef::Float(&float), Interp::Bilinear, Path::Best),
            ("bicubic_fixed_rgb", PixelFormat::Rgb8, MapRef::Fixed(&fixed), Interp::Bicubic, Path::Best),
            ("nearest_fixed_rgb", PixelFormat::Rgb8, MapRef::Fixed(&fixed), Interp::Nearest, Path::Best),
        ];
        for (name, fmt, map, interp, path) in cases {
            let data = if fmt == PixelFormat::Yuyv { &yuyv } else { &rgb };
            let src = ImageRef::packed(g.src_width, g.src_height, fmt, data).unwrap();
            group.bench_function(BenchmarkId::new(name, "1thread"), |bch| {
                one.install(|| {
                    bch.iter(|| {
                        let mut dst =
                            ImageMut::packed(g.width, g.height, PixelFormat::Rgb8, &mut out).unwrap();
                        remap_with(&src, map, interp, [0, 0, 0], &mut dst, path).unwrap();
                        black_box(&out);
                    })
                })
            });
        }
        group.finish();
        let mut group = c.benchmark_group(format!("map_build_{res}"));
        group.throughput(Throughput::Elements(pixels));
        group.sample_size(20);
        group.bench_function("fixed_2threads", |bch| {
            let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
            two.install(|| bch.iter(|| black_box(b.fixed_map())))
        });
        // A real unit: mirror tilted [0.5°, 0.3°, 0], decentred [0.5, 0.2, 0.3] mm, lens
        // k1 = −0.1: the forward model by Newton's method per pixel, warm-started along rows.
        let mut unit = config(res);
        unit.mirror.pose = Some(mirrorview_optics::PoseConfig {
            rotation_deg: [0.5, 0.3, 0.0],
            decenter_mm: [0.5, 0.2, 0.3],
        });
        unit.camera.k1 = -0.1;
        let ru = unit.build().unwrap();
        let bu = ru.builder("panorama").unwrap();
        group.bench_function("fixed_2threads_posed_distorted_unit", |bch| {
            let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
            two.install(|| bch.iter(|| black_box(bu.fixed_map())))
        });
        assert_eq!(bu.not_converged(), 0, "{res}: pixels that did not converge");
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
