//! Frame sources: descriptions, pacing (a lower bound only: no wall-clock upper limits in tests),
//! sequence numbers, looping, errors, and frames that feed the restore kernels without a copy.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::path::PathBuf;
use std::time::Instant;

#[cfg(feature = "sim")]
use mirrorview_capture::SimSource;
use mirrorview_capture::{open, FrameSource, SequenceSource, SourceSpec, Stall, StillSource};
use mirrorview_restore::PixelFormat;
#[cfg(feature = "sim")]
use mirrorview_restore::{remap, Config, ImageMut, Interp, MapRef};

fn tmp(name: &str) -> PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-capture-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_png(path: &PathBuf, w: u32, h: u32, v: u8) {
    let data: Vec<u8> = (0..w * h * 3).map(|k| v.wrapping_add((k % 251) as u8)).collect();
    image::save_buffer(path, &data, w, h, image::ExtendedColorType::Rgb8).unwrap();
}

#[cfg(feature = "sim")]
fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

#[test]
fn specs_parse_and_bad_ones_say_why() {
    assert_eq!(
        SourceSpec::parse("still:a.png@15").unwrap(),
        SourceSpec::Still { path: "a.png".into(), fps: 15.0, stall: None }
    );
    assert_eq!(
        SourceSpec::parse("dir:frames").unwrap(),
        SourceSpec::Sequence { dir: "frames".into(), fps: 30.0, stall: None }
    );
    assert_eq!(
        SourceSpec::parse("dir:frames@30,stall_after=90,stall_ms=500").unwrap(),
        SourceSpec::Sequence { dir: "frames".into(), fps: 30.0, stall: Some(Stall { after: 90, ms: 500 }) }
    );
    assert_eq!(
        SourceSpec::parse("sim:s.toml@prerender").unwrap(),
        SourceSpec::Sim { scene: "s.toml".into(), prerender: true, yuyv: false, phase_ms: 0.0 }
    );
    assert_eq!(
        SourceSpec::parse("sim:s.toml@prerender,yuyv").unwrap(),
        SourceSpec::Sim { scene: "s.toml".into(), prerender: true, yuyv: true, phase_ms: 0.0 }
    );
    assert_eq!(
        SourceSpec::parse("sim:s.toml@yuyv").unwrap(),
        SourceSpec::Sim { scene: "s.toml".into(), prerender: false, yuyv: true, phase_ms: 0.0 }
    );
    assert_eq!(
        SourceSpec::parse("sim:s.toml@prerender,yuyv,phase_ms=16.5").unwrap(),
        SourceSpec::Sim { scene: "s.toml".into(), prerender: true, yuyv: true, phase_ms: 16.5 }
    );
    let e = SourceSpec::parse("sim:s.toml@prerender,nv12").unwrap_err().to_string();
    assert!(e.contains("unknown option \"nv12\"") && e.contains("@prerender, yuyv and phase_ms=P"), "{e}");
    for bad in ["-1", "1000.5", "x", "NaN", ""] {
        let e = SourceSpec::parse(&format!("sim:s.toml@phase_ms={bad}")).unwrap_err().to_string();
        assert!(e.contains(&format!("phase_ms = {bad:?}: must be a number of ms in [0, 1000]")), "{e}");
    }
    for (bad, why) in [
        ("cam.png", "expected KIND:PATH"),
        ("still:a.png@0", "frame rate"),
        ("still:a.png@fast", "frame rate"),
        ("still:a.png@30,stall_ms=500", "stall_ms needs stall_after"),
        ("still:a.png@30,stall_after=5,stall_ms=10", "stall_ms = \"10\": must be an integer in 50..=60000"),
        ("still:a.png@30,speed=2", "unknown option \"speed=2\""),
        ("tape:x", "KIND must be"),
        ("still:", "path is empty"),
        ("sim:s.toml@30", "@prerender"),
        ("v4l2:/dev/video0@fps=fast", "fps = \"fast\""),
    ] {
        let err = SourceSpec::parse(bad).unwrap_err().to_string();
        assert!(err.contains(why) && err.contains(bad), "{bad}: {err}");
    }
}

#[test]
fn still_source_is_paced_and_sequenced() {
    let d = tmp("still");
    let p = d.join("a.png");
    write_png(&p, 64, 48, 7);
    let mut s = StillSource::open(&p, 100.0).unwrap();
    assert_eq!(s.size(), (64, 48));
    let t0 = Instant::now();
    let mut last = None;
    for k in 0..10u64 {
        let f = s.next_frame().unwrap();
        assert_eq!(f.sequence, k);
        assert_eq!((f.width, f.height, f.stride, f.format), (64, 48, 192, PixelFormat::Rgb8));
        if let Some(prev) = last {
            assert!(f.captured > prev);
        }
        last = Some(f.captured);
    }
    // Ten frames at 100 fps cannot come faster than nine periods.
    assert!(t0.elapsed().as_secs_f64() >= 9.0 / 100.0 - 1e-3);
}

/// `stall_after`: the source delivers that many frames, then reports a stall on every call, each
/// after waiting `stall_ms` (a lower bound only), as a stalled V4L2 camera does.
#[test]
fn a_stalling_file_source_stops_after_its_frames() {
    let d = tmp("stall");
    let p = d.join("a.png");
    write_png(&p, 32, 24, 9);
    let spec = SourceSpec::parse(&format!("still:{}@200,stall_after=3,stall_ms=60", p.display())).unwrap();
    let mut s = open(&spec, None).unwrap();
    for k in 0..3u64 {
        assert_eq!(s.next_frame().unwrap().sequence, k);
    }
    for _ in 0..2 {
        let t0 = Instant::now();
        let e = s.next_frame().err().unwrap();
        assert!(matches!(e, mirrorview_capture::Error::Stalled { ms: 60, .. }), "{e}");
        assert!(e.to_string().contains("no frame for 60 ms"), "{e}");
        assert!(t0.elapsed().as_millis() >= 60);
    }
}

#[test]
fn sequence_loops_in_name_order_and_rejects_odd_sizes() {
    let d = tmp("seq");
    for (name, v) in [("b.png", 2u8), ("a.png", 1), ("c.jpg", 3)] {
        let p = d.join(name);
        if name.ends_with(".jpg") {
            let data = vec![v * 50; 16 * 8 * 3];
            image::save_buffer(&p, &data, 16, 8, image::ExtendedColorType::Rgb8).unwrap();
        } else {
            write_png(&p, 16, 8, v);
        }
    }
    std::fs::write(d.join("notes.txt"), "not an image").unwrap();
    let mut s = SequenceSource::open_dir(&d, 1000.0).unwrap();
    assert_eq!(s.len(), 3);
    let firsts: Vec<u8> = (0..6).map(|_| s.next_frame().unwrap().data[0]).collect();
    assert_eq!(&firsts[..3], &firsts[3..], "loops");
    assert_eq!(firsts[0], 1, "a.png first");
    assert_eq!(firsts[1], 2, "then b.png");
    write_png(&d.join("d.png"), 17, 8, 0);
    let err = SequenceSource::open_dir(&d, 30.0).err().expect("odd size").to_string();
    assert!(err.contains("d.png") && err.contains("17x8") && err.contains("16x8"), "{err}");
    let empty = tmp("empty");
    assert!(SequenceSource::open_dir(&empty, 30.0)
        .err()
        .expect("empty")
        .to_string()
        .contains("no .png/.jpg"));
}

#[cfg(feature = "sim")]
#[test]
fn sim_source_live_equals_prerendered_and_feeds_restore_without_copy() {
    let scene = repo("deploy/scenes/parking-curb.toml");
    let mut live = SimSource::open(&scene, false).unwrap();
    let (w, h) = live.size();
    assert_eq!((w, h), (640, 480));
    let want = live.scene().render(0.0, 0).0.rgb;
    let f = live.next_frame().unwrap();
    assert_eq!(f.sequence, 0);
    assert!(f.data == want.as_slice(), "frame 0 is the scene at t = 0");
    // The frame's bytes go straight into the kernels.
    let cfg: Config =
        toml::from_str(&std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap()).unwrap();
    let r = cfg.build().unwrap();
    let m = r.builder("reverse").unwrap().fixed_map();
    let mut out = vec![0u8; 3 * 400 * 400];
    remap(
        &f.image().unwrap(),
        MapRef::Fixed(&m),
        Interp::Bilinear,
        [0; 3],
        &mut ImageMut::packed(400, 400, PixelFormat::Rgb8, &mut out).unwrap(),
    )
    .unwrap();
    assert!(out.iter().any(|&v| v > 0));
    // The open() entry point and a description for status.
    let s =
        open(&SourceSpec::Sim { scene: scene.clone(), prerender: false, yuyv: false, phase_ms: 0.0 }, None)
            .unwrap();
    assert!(s.describe().contains("live") && (s.fps() - 30.0).abs() < 1e-9);
    // A phase within the 33.3 ms period is taken and told; at or past it, refused naming it.
    let s =
        open(&SourceSpec::Sim { scene: scene.clone(), prerender: false, yuyv: false, phase_ms: 16.5 }, None)
            .unwrap();
    assert!(s.describe().contains("phase 16.5 ms"), "{}", s.describe());
    for bad in [33.4, 500.0] {
        let e = open(
            &SourceSpec::Sim { scene: scene.clone(), prerender: false, yuyv: false, phase_ms: bad },
            None,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains(&format!("phase_ms = {bad}: must be in [0, 33.333)")), "{e}");
    }
}

#[cfg(feature = "sim")]
#[test]
fn a_yuyv_sim_source_delivers_the_rgb_frames_as_a_yuyv_camera_would() {
    let scene = repo("deploy/scenes/highway-blindspot.toml");
    let mut rgb =
        open(&SourceSpec::Sim { scene: scene.clone(), prerender: false, yuyv: false, phase_ms: 0.0 }, None)
            .unwrap();
    let mut yuyv =
        open(&SourceSpec::Sim { scene, prerender: false, yuyv: true, phase_ms: 0.0 }, None).unwrap();
    assert!(yuyv.describe().contains("YUYV"), "{}", yuyv.describe());
    let a = rgb.next_frame().unwrap();
    let (w, h, rgb_bytes) = (a.width, a.height, a.data.to_vec());
    let b = yuyv.next_frame().unwrap();
    assert_eq!((b.width, b.height, b.format, b.stride), (w, h, PixelFormat::Yuyv, 2 * w as usize));
    // The same frame (sequence 0 of the same scene), in the camera's format.
    assert_eq!(b.sequence, 0);
    assert_eq!(b.data, mirrorview_restore::color::yuyv_from_rgb(&rgb_bytes, w as usize).as_slice());
}

#[cfg(feature = "sim")]
#[test]
fn prerender_is_bounded() {
    // highway-blindspot: 240 frames × 921 600 B = 211 MiB fits; a 1080p camera would not.
    let scene = repo("deploy/scenes/highway-blindspot.toml");
    let text = std::fs::read_to_string(&scene).unwrap().replace("duration_s = 8.0", "duration_s = 400.0");
    let d = tmp("big");
    let big = d.join("big.toml");
    std::fs::write(
        &big,
        text.replace(
            "optics = \"../paper-table1.toml\"",
            &format!("optics = {:?}", repo("deploy/paper-table1.toml")),
        ),
    )
    .unwrap();
    let err = SimSource::open(&big, true).err().expect("too big").to_string();
    assert!(err.contains("render live instead"), "{err}");
}

/// Built without the simulator (`--no-default-features` on the CLI: the in-vehicle binary), a
/// `sim:` source parses but does not open: a clear error, not a missing symbol.
#[cfg(not(feature = "sim"))]
#[test]
fn a_sim_source_without_the_sim_feature_says_so() {
    let spec = SourceSpec::parse("sim:deploy/scenes/highway-blindspot.toml").unwrap();
    let err = open(&spec, None).err().expect("no simulator").to_string();
    assert!(err.contains("no simulator") && err.contains("`sim` feature"), "{err}");
}
