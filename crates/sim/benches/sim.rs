//! Rendering cost of a 640×480 frame without effects (target: ≤ 20 ms on 2 cores, enough to feed
//! the demo live at 30 fps): `cargo bench -p mirrorview-sim --bench sim`.
#![allow(clippy::unwrap_used, clippy::expect_used)] // benches: a failed setup is the report

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use mirrorview_sim::SceneConfig;

fn bench(c: &mut Criterion) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../deploy/scenes");
    let mut g = c.benchmark_group("sim_640x480");
    g.throughput(Throughput::Elements(640 * 480));
    g.sample_size(30);
    for name in ["highway-blindspot", "paper-fig12-checkerboard", "parking-curb"] {
        let scene = SceneConfig::load(&root.join(format!("{name}.toml"))).unwrap();
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            g.bench_function(format!("{name}/{threads}threads"), |b| {
                pool.install(|| b.iter(|| black_box(scene.render(4.0, 0))))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
