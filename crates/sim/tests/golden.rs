//! Golden images: small renders of the paper scenes compared with committed PNGs.
//!
//! Regenerate (after an intended change, and look at the images before committing):
//!     MIRRORVIEW_REGEN_GOLDEN=1 cargo test -p mirrorview-sim --test golden
//! Tolerance: every channel within ±2 DN on ≥ 99.5 % of pixels. libm's sin/cos/atan may differ
//! in the last bit between platforms, which can flip a pixel that straddles a checker edge, and
//! the asphalt texture is a hash of the 5 cm cell a ray lands in; nothing else may move. On a
//! mismatch the actual image is written under target/golden-actual/ and its path printed.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;

use mirrorview_restore::Config;
use mirrorview_sim::SceneConfig;

/// The paper's mirror in front of a 160×120 camera (λ/4 = 124.25 px): small goldens.
const SMALL_OPTICS: &str = r#"
[mirror]
a_mm = 23.4125
b_mm = 28.0950
h1_mm = 50.0
h2_mm = 30.0
w_mm = 60.0

[camera]
focal_px = 124.25
cx = 79.5
cy = 59.5
width = 160
height = 120
"#;

fn check(name: &str, time_s: f64) {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let scene_text = std::fs::read_to_string(root.join(format!("../../deploy/scenes/{name}.toml"))).unwrap();
    let cfg: SceneConfig = toml::from_str(&scene_text).unwrap();
    let optics: Config = toml::from_str(SMALL_OPTICS).unwrap();
    let (img, _) = cfg.build(optics).unwrap().render(time_s, 0);
    let golden = root.join(format!("tests/golden/{name}-160x120.png"));
    if std::env::var_os("MIRRORVIEW_REGEN_GOLDEN").is_some() {
        image::save_buffer(&golden, &img.rgb, img.width, img.height, image::ExtendedColorType::Rgb8).unwrap();
        return;
    }
    let want = image::open(&golden)
        .unwrap_or_else(|e| panic!("{}: {e} (regenerate: see the file header)", golden.display()))
        .into_rgb8();
    assert_eq!(want.dimensions(), (img.width, img.height));
    let close = img
        .rgb
        .chunks(3)
        .zip(want.as_raw().chunks(3))
        .filter(|(a, b)| a.iter().zip(b.iter()).all(|(x, y)| x.abs_diff(*y) <= 2))
        .count();
    let n = (img.width * img.height) as usize;
    if (close as f64) < 0.995 * n as f64 {
        let dir = root.join("../../target/golden-actual");
        std::fs::create_dir_all(&dir).unwrap();
        let actual = dir.join(format!("{name}-160x120.png"));
        image::save_buffer(&actual, &img.rgb, img.width, img.height, image::ExtendedColorType::Rgb8).unwrap();
        panic!(
            "{name}: only {close} of {n} pixels within ±2 DN of {}; actual written to {}",
            golden.display(),
            actual.display()
        );
    }
}

#[test]
fn paper_fig8_box() {
    check("paper-fig8-box", 0.0);
}

#[test]
fn paper_fig12_checkerboard() {
    check("paper-fig12-checkerboard", 0.0);
}

#[test]
fn highway_blindspot_at_4s() {
    check("highway-blindspot", 4.0);
}
