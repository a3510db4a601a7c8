//! Per-call cost of the imaging model: the map builder's budget (target: forward < 50 ns/pixel,
//! one thread). Run: `cargo bench -p mirrorview-optics --bench optics`.
//!
//! Inputs are 4096 seeded rays/directions spread over the whole image, so both sections and the
//! misses are in the mix as they are in a map build.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mirrorview_optics::{dir_from_lon_lat, Rig, Vec3};

const N: usize = 4096;

fn seeded(n: usize) -> impl Iterator<Item = f64> {
    let mut s = 0x2545_F491_4F6C_DD1D_u64;
    std::iter::repeat_with(move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    })
    .take(n)
}

fn bench(c: &mut Criterion) {
    let rig = Rig::paper_table1();
    let r: Vec<f64> = seeded(2 * N).collect();
    let pixels: Vec<(f64, f64)> =
        (0..N).map(|i| (140.0 + 360.0 * r[2 * i], 60.0 + 360.0 * r[2 * i + 1])).collect();
    let dirs: Vec<Vec3> =
        (0..N).map(|i| dir_from_lon_lat((r[2 * i] - 0.5) * 3.7, (r[2 * i + 1] - 0.8) * 2.2)).collect();
    let points: Vec<Vec3> = dirs.iter().map(|d| rig.mirror().focus() + *d * 2000.0).collect();

    let mut g = c.benchmark_group("optics");
    g.throughput(Throughput::Elements(N as u64));
    g.bench_function("backward_trace_pixel", |b| {
        b.iter(|| {
            for &(u, v) in &pixels {
                black_box(rig.trace_pixel(black_box(u), black_box(v)));
            }
        })
    });
    g.bench_function("forward_pixel_from_direction", |b| {
        b.iter(|| {
            for &d in &dirs {
                black_box(rig.pixel_from_direction(black_box(d)));
            }
        })
    });
    g.bench_function("forward_project_point", |b| {
        b.iter(|| {
            for &p in &points {
                black_box(rig.project_point(black_box(p)));
            }
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
