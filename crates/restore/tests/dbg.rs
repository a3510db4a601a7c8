//! dbg
use mirrorview_restore::Config;
#[test]
fn dbg() {
    let nominal: Config = toml::from_str(include_str!("../../../deploy/hd-720p.toml")).unwrap();
    let mut unit = nominal.clone();
    unit.mirror.pose =
        Some(mirrorview_optics::PoseConfig { rotation_deg: [0.5, 0.3, 0.0], decenter_mm: [0.5, 0.2, 0.3] });
    unit.camera.k1 = -0.1;
    let rn = nominal.build().unwrap();
    let ru = unit.build().unwrap();
    let bn = rn.builder("panorama").unwrap();
    let bu = ru.builder("panorama").unwrap();
    for _ in 0..3 {
        let t = std::time::Instant::now();
        let _ = std::hint::black_box(bn.fixed_map());
        let tn = t.elapsed();
        let t = std::time::Instant::now();
        let _ = std::hint::black_box(bu.fixed_map());
        eprintln!("nominal {tn:?} unit {:?} nc {}", t.elapsed(), bu.not_converged());
    }
}
