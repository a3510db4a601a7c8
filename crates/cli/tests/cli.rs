//! The `mirrorview` binary end to end: `design` and `trace`, JSON shapes, stdin streaming, errors.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use assert_cmd::Command;
use serde_json::Value;

fn mirrorview() -> Command {
    Command::cargo_bin("mirrorview").expect("binary built")
}

fn repo_file(rel: &str) -> String {
    format!("{}/../../{rel}", env!("CARGO_MANIFEST_DIR"))
}

/// `mirrorview-<name>-<pid>` under cargo's scratch folder for integration tests (target/tmp),
/// not created.
fn scratch_dir(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-{name}-{}", std::process::id()))
}

fn json_lines(out: &[u8]) -> Vec<Value> {
    String::from_utf8_lossy(out)
        .lines()
        .map(|l| serde_json::from_str(l).expect("each line is JSON"))
        .collect()
}

#[test]
fn design_json_has_the_figures() {
    let out = mirrorview()
        .args(["design", "--json", "--config", &repo_file("deploy/paper-table1.toml")])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: Value = serde_json::from_slice(&out).expect("json");
    let num = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing"));
    assert!((num("lens_fov_deg") - 40.08).abs() <= 0.01);
    assert!((num("horizontal_fov_deg") - 213.73).abs() <= 0.02);
    assert!(num("vertical_up_deg") > 0.0 && num("vertical_down_deg") < 0.0);
    assert!((num("vertical_fov_deg") - 126.9).abs() <= 0.05);
}

#[test]
fn design_table_is_the_default() {
    let out = mirrorview().arg("design").assert().success().get_output().stdout.clone();
    let text = String::from_utf8_lossy(&out);
    assert!(text.contains("horizontal FOV (2β)") && text.contains("213.727"), "{text}");
}

#[test]
fn trace_camera_ray_json() {
    let out = mirrorview()
        .args(["trace", "--camera-ray", "0.1,1,0.05", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v = &json_lines(&out)[0];
    assert_eq!(v["section"], "cylinder");
    let w: Vec<f64> = v["world_dir"].as_array().expect("dir").iter().filter_map(Value::as_f64).collect();
    let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-12);
    // lon = atan2(x, −y), lat = atan2(z, hypot(x, y)) of world_dir.
    let lon = w[0].atan2(-w[1]).to_degrees();
    let lat = w[2].atan2(w[0].hypot(w[1])).to_degrees();
    assert!((v["lon_deg"].as_f64().expect("lon") - lon).abs() < 1e-12);
    assert!((v["lat_deg"].as_f64().expect("lat") - lat).abs() < 1e-12);
    assert_eq!(v["hit_mm"].as_array().map(Vec::len), Some(3));
}

#[test]
fn trace_a_miss_is_section_none_exit_0() {
    for args in [
        ["trace", "--camera-ray", "0,-1,0", "--json"],
        ["trace", "--pixel", "0,0", "--json"],
        ["trace", "--world-dir", "0,0,1", "--json"],
    ] {
        let out = mirrorview().args(args).assert().success().get_output().stdout.clone();
        let v = &json_lines(&out)[0];
        assert_eq!(v["section"], "none", "{args:?}");
        assert!(v["hit_mm"].is_null());
    }
}

#[test]
fn trace_round_trip_through_the_cli() {
    let out = mirrorview()
        .args(["trace", "--pixel", "250,300", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v = &json_lines(&out)[0];
    assert_eq!(v["section"], "bowl");
    let dir: Vec<String> = v["world_dir"]
        .as_array()
        .expect("dir")
        .iter()
        .map(|x| format!("{}", x.as_f64().expect("num")))
        .collect();
    let out = mirrorview()
        .args(["trace", "--world-dir", &dir.join(","), "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v = &json_lines(&out)[0];
    let px: Vec<f64> = v["pixel"].as_array().expect("pixel").iter().filter_map(Value::as_f64).collect();
    assert!((px[0] - 250.0).abs() < 1e-9 && (px[1] - 300.0).abs() < 1e-9, "{px:?}");
    assert!(v["camera_ray"].is_array());
}

#[test]
fn trace_world_point() {
    let out = mirrorview()
        .args(["trace", "--world-point", "500,-2000,300", "--json"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v = &json_lines(&out)[0];
    assert_eq!(v["section"], "cylinder");
    assert!(v["pixel"].is_array());
}

#[test]
fn trace_stdin_streams_one_object_per_line() {
    let mut input = String::new();
    for i in 0..2000 {
        input.push_str(&format!("{},1,{}\n", (i as f64) * 1e-4 - 0.1, 0.05 - (i as f64) * 5e-5));
    }
    let out = mirrorview()
        .args(["trace", "--camera-ray", "-", "--json"])
        .write_stdin(input)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 2000);
    assert!(lines.iter().any(|v| v["section"] == "cylinder"));
    assert!(lines.iter().any(|v| v["section"] == "bowl"));
}

#[test]
fn trace_stdin_bad_line_is_reported_in_place_and_the_rest_go_on() {
    let assert = mirrorview()
        .args(["trace", "--pixel", "-", "--json"])
        .write_stdin("320,300\nbanana,1\n320,100\n1,2,3\n")
        .assert()
        .code(1);
    let lines = json_lines(&assert.get_output().stdout);
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0]["section"], "bowl");
    assert!(lines[1]["error"].as_str().expect("error").contains("banana"));
    assert_eq!(lines[2]["section"], "cylinder");
    assert!(lines[3]["error"].as_str().expect("error").contains("expected 2"));
}

#[test]
fn bad_config_field_is_named() {
    let dir = scratch_dir("cli");
    std::fs::create_dir_all(&dir).expect("tmp");
    let good = std::fs::read_to_string(repo_file("deploy/paper-table1.toml")).expect("config");
    for (from, to, expect) in [
        ("a_mm = 23.4125", "a_mm = -23.4125", "mirror.a_mm = -23.4125: must be finite and > 0"),
        ("h2_mm = 30.0", "h2_mm = 31.0", "mirror.h2_mm = 31: must be in (0, w_mm/2 = 30]"),
        ("focal_px = 497.0", "focal_px = 0.0", "camera.focal_px = 0"),
        ("width = 640", "width = 640\nzoom = 2", "unknown field `zoom`"),
    ] {
        let path = dir.join("bad.toml");
        std::fs::write(&path, good.replace(from, to)).expect("write");
        let out = mirrorview()
            .args(["design", "--config", path.to_str().expect("utf8")])
            .assert()
            .code(2)
            .get_output()
            .stderr
            .clone();
        let err = String::from_utf8_lossy(&out);
        assert!(err.contains(expect), "expected {expect:?} in {err}");
    }
}

#[test]
fn trace_rejects_two_inputs_and_none() {
    mirrorview().args(["trace", "--pixel", "1,2", "--camera-ray", "0,1,0"]).assert().failure();
    mirrorview().args(["trace"]).assert().failure();
}

#[test]
fn sim_renders_reports_and_compares() {
    let dir = scratch_dir("sim-cli");
    std::fs::create_dir_all(&dir).expect("tmp");
    let scene = repo_file("deploy/scenes/highway-blindspot.toml");
    let out = dir.join("f.png");
    let stdout = mirrorview()
        .args(["sim", "--scene", &scene, "--time", "2", "--output", out.to_str().expect("utf8"), "--report"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let report: Value = serde_json::from_slice(&stdout).expect("report json");
    assert_eq!(report["stages"][0]["name"], "trace");
    assert_eq!(report["stages"].as_array().map(Vec::len), Some(1));
    assert!(std::fs::metadata(&out).expect("png").len() > 1000);
    // A sequence.
    let seq = dir.join("seq");
    mirrorview()
        .args(["sim", "--scene", &scene, "--frames", "3", "--out-dir", seq.to_str().expect("utf8")])
        .assert()
        .success();
    for k in 0..3 {
        assert!(seq.join(format!("frame_{k:05}.png")).exists());
    }
    // Ground truth and the comparison.
    let gt = dir.join("gt.png");
    mirrorview()
        .args([
            "sim",
            "--scene",
            &scene,
            "--ground-truth",
            "--view",
            "panorama",
            "--output",
            gt.to_str().expect("utf8"),
        ])
        .assert()
        .success();
    let stdout = mirrorview()
        .args(["sim", "--scene", &scene, "--view", "blindspot-right", "--compare"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let acc: Value = serde_json::from_slice(&stdout).expect("json");
    assert!(acc["psnr_db"].as_f64().expect("psnr") > 20.0);
}

#[test]
fn sim_bad_scene_names_the_field() {
    let dir = scratch_dir("sim-bad");
    std::fs::create_dir_all(&dir).expect("tmp");
    let text = std::fs::read_to_string(repo_file("deploy/scenes/parking-curb.toml"))
        .expect("scene")
        .replace(
            "optics = \"../paper-table1.toml\"",
            &format!("optics = {:?}", repo_file("deploy/paper-table1.toml")),
        )
        .replace("height_m = 0.9", "height_m = -0.9");
    let path = dir.join("bad.toml");
    std::fs::write(&path, text).expect("write");
    let err = mirrorview()
        .args(["sim", "--scene", path.to_str().expect("utf8"), "--output", "/dev/null"])
        .assert()
        .code(2)
        .get_output()
        .stderr
        .clone();
    assert!(
        String::from_utf8_lossy(&err).contains("poles[0].height_m = -0.9"),
        "{}",
        String::from_utf8_lossy(&err)
    );
}

#[test]
fn restore_and_maps_commands() {
    let dir = scratch_dir("restore-cli");
    std::fs::create_dir_all(&dir).expect("tmp");
    let cam = dir.join("cam.png");
    mirrorview()
        .args([
            "sim",
            "--scene",
            &repo_file("deploy/scenes/paper-fig8-box.toml"),
            "--output",
            cam.to_str().expect("utf8"),
        ])
        .assert()
        .success();
    let cfg = repo_file("deploy/paper-table1.toml");
    for interp in ["nearest", "bilinear", "bicubic"] {
        let out = dir.join(format!("{interp}.png"));
        mirrorview()
            .args(["restore", "--config", &cfg, "--view", "panorama", "--input", cam.to_str().expect("utf8")])
            .args(["--output", out.to_str().expect("utf8"), "--interp", interp, "--map", "sub8"])
            .assert()
            .success();
        assert!(out.exists());
    }
    let err = mirrorview()
        .args([
            "restore",
            "--config",
            &cfg,
            "--view",
            "nope",
            "--input",
            cam.to_str().expect("utf8"),
            "--output",
            "/tmp/x.png",
        ])
        .assert()
        .code(2)
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8_lossy(&err).contains("no view named \"nope\""));
    let bench = |extra: &[&str]| {
        let mut c = mirrorview();
        c.args([
            "bench",
            "remap",
            "--config",
            &cfg,
            "--view",
            "reverse",
            "--input",
            cam.to_str().expect("utf8"),
        ])
        .args(extra);
        c.assert()
    };
    let json = bench(&["--iters", "3", "--json"]).success().get_output().stdout.clone();
    let v: Value = serde_json::from_slice(&json).expect("json");
    assert!(v["ms_median"].as_f64().expect("ms") > 0.0 && v["mpix_per_s"].as_f64().expect("rate") > 0.0);
    // Both floors measured (in cache and out of it), each with its ratio.
    for k in ["floor_ms_median", "floor_uncached_ms_median", "times_floor", "times_floor_uncached"] {
        assert!(v[k].as_f64().is_some_and(|x| x > 0.0 && x.is_finite()), "{k}: {v}");
    }
    assert!(v["floor_uncached"].as_str().is_some_and(|d| d.contains("last-level cache")), "{v}");
    // Into libjpeg's YUV 4:2:0 planes: the view's Y plane and two quarter-size chroma planes
    // written; a gray source has no such route (an error naming the flags).
    let out = bench(&["--iters", "2", "--format", "yuyv", "--into", "yuv420"])
        .success()
        .get_output()
        .stdout
        .clone();
    let v: Value = serde_json::from_slice(&out).expect("json");
    let even = |k: &str| v[k].as_u64().expect("size").next_multiple_of(2);
    let (w, h) = (even("width"), even("height"));
    assert_eq!(v["into"], "yuv420");
    assert_eq!(v["bytes_written"].as_u64(), Some(w * h + 2 * (w / 2) * (h / 2)), "{v}");
    let err = bench(&["--iters", "2", "--format", "gray", "--into", "yuv420"])
        .failure()
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8_lossy(&err).contains("--into yuv420 needs an RGB or YUYV source"));
}

#[test]
fn capture_prints_one_json_line_per_frame_and_records_raw() {
    let dir = scratch_dir("cli-capture");
    std::fs::create_dir_all(&dir).unwrap();
    let png = dir.join("a.png");
    let rgb: Vec<u8> = (0..32 * 24 * 3).map(|i| (i % 251) as u8).collect();
    image::save_buffer(&png, &rgb, 32, 24, image::ExtendedColorType::Rgb8).unwrap();
    let raw = dir.join("frames.rgb");
    let out = mirrorview()
        .args(["capture", "--source", &format!("still:{}@200", png.display()), "--frames", "5", "--raw"])
        .arg(&raw)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines = json_lines(&out.stdout);
    assert_eq!(lines.len(), 5);
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(l["sequence"], k as u64);
        assert_eq!(
            (l["width"].as_u64(), l["height"].as_u64(), l["stride"].as_u64()),
            (Some(32), Some(24), Some(96))
        );
        assert_eq!(l["format"], "Rgb8");
        assert_eq!(l["frozen"], false);
    }
    assert_eq!(std::fs::read(&raw).unwrap().len(), 5 * rgb.len());
    assert_eq!(&std::fs::read(&raw).unwrap()[..rgb.len()], &rgb[..]);
}

#[test]
fn capture_from_a_missing_camera_reports_and_gives_up_at_the_timeout() {
    let out = mirrorview()
        .args(["capture", "--source", "v4l2:/dev/mirrorview-no-such-camera@size=640x480", "--frames", "1"])
        .args(["--timeout-s", "0.5"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let lines = json_lines(&out.stdout);
    assert!(!lines.is_empty());
    let ev = lines[0]["event"].as_str().unwrap();
    assert!(ev.starts_with("no camera: v4l2:/dev/mirrorview-no-such-camera: "), "{ev}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("0 of 1 frames in 0.5 s"));
    // A bad option names itself and the range.
    let out = mirrorview().args(["capture", "--source", "v4l2:/dev/video0@buffers=99"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("buffers = \"99\": must be an integer in 2..=32"));
}

#[test]
fn demo_follows_its_can_replay() {
    // A 2 s drive, looped: gear D, then R from 1 s (BODY_LIGHTS quiet: lamps off).
    let dir = scratch_dir("cli-demo");
    std::fs::create_dir_all(&dir).unwrap();
    let log: String = (0..40)
        .flat_map(|k| {
            let t = 1000.0 + f64::from(k) * 0.05;
            let gear = if k >= 20 { "10" } else { "30" };
            [format!("({t:.6}) vcan0 3E9#{gear}00138800006400"), format!("({:.6}) vcan0 3E8#0000", t + 0.001)]
        })
        .collect::<Vec<_>>()
        .join("\n");
    let log_path = dir.join("drive.log");
    std::fs::write(&log_path, log + "\n").unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let bin = assert_cmd::cargo::cargo_bin("mirrorview");
    let mut demo = std::process::Command::new(&bin)
        .args(["demo", "--listen", &format!("127.0.0.1:{port}"), "--can-log"])
        .arg(&log_path)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let server = format!("http://127.0.0.1:{port}");
    let mut reasons = String::new();
    for _ in 0..60 {
        let out = std::process::Command::new(&bin)
            .args(["view", "--server", &server, "--view", "auto", "--frames", "20", "--out"])
            .arg(dir.join("frames"))
            .output()
            .unwrap();
        reasons.push_str(&String::from_utf8_lossy(&out.stdout));
        if reasons.contains("view=reverse reason=reverse") && reasons.contains("reason=default") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    // Stopped as a user stops it (SIGTERM, as Ctrl-C's SIGINT): it shuts down and removes the
    // folder it wrote its embedded config to.
    let scratch = std::env::temp_dir().join(format!("mirrorview-demo-{}", demo.id()));
    assert!(scratch.join("demo.toml").exists(), "the demo's config is not in {}", scratch.display());
    let term = std::process::Command::new("kill").args(["-TERM", &demo.id().to_string()]).status().unwrap();
    assert!(term.success());
    // A hang guard: a demo that ignores SIGTERM is killed after 60 s (and the test fails below).
    let mut status = None;
    for _ in 0..600 {
        status = demo.try_wait().unwrap();
        if status.is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    if status.is_none() {
        let _ = demo.kill();
        let _ = demo.wait();
    }
    assert!(reasons.contains("view=reverse reason=reverse signal=live"), "{reasons}");
    assert!(reasons.contains("view=panorama reason=default"), "{reasons}");
    assert!(status.is_some_and(|s| s.success()), "the demo did not exit cleanly on SIGTERM: {status:?}");
    assert!(!scratch.exists(), "the demo left {} behind", scratch.display());
}

/// `mirrorview serve` from a camera that is not there says so in its log (stderr, plain lines:
/// not a terminal), naming the device, and logs the configuration it starts with.
#[test]
fn serve_with_a_missing_camera_logs_no_camera_naming_the_device() {
    use std::io::{BufRead, BufReader};
    let dir = scratch_dir("log-test");
    std::fs::create_dir_all(&dir).unwrap();
    let optics = std::fs::read_to_string(repo_file("deploy/paper-table1.toml")).unwrap();
    let cfg = dir.join("serve.toml");
    std::fs::write(&cfg, format!("{optics}\n[service]\nsource = \"v4l2:/dev/video-mirrorview-absent\"\n"))
        .unwrap();
    let bin = assert_cmd::cargo::cargo_bin("mirrorview");
    let mut child = std::process::Command::new(bin)
        .args(["serve", "--listen", "127.0.0.1:0", "--config"])
        .arg(&cfg)
        .env_remove("RUST_LOG")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in lines.map_while(Result::ok) {
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    let mut seen: Vec<String> = Vec::new();
    let no_camera =
        |l: &String| l.contains("capture (main): no camera") && l.contains("/dev/video-mirrorview-absent");
    // Until the capture state's "no camera" and the config summary are both there; a guard
    // against a hang (both come at start), not a speed assumption.
    let found = loop {
        if seen.iter().any(no_camera) && seen.iter().any(|l| l.contains("unit \"")) {
            break true;
        }
        match rx.recv_timeout(std::time::Duration::from_secs(60)) {
            Ok(line) => seen.push(line),
            Err(_) => break false,
        }
    };
    let _ = child.kill(); // the test is over either way; wait reaps it
    let _ = child.wait();
    let log = seen.join("\n");
    assert!(found, "no \"no camera\" line naming the device, or no summary, in:\n{log}");
    assert!(log.contains(" INFO ") && log.contains("WARN"), "levels on plain lines:\n{log}");
    assert!(!log.contains('\u{1b}'), "no colour codes when stderr is not a terminal:\n{log}");
    assert!(log.contains("unit \"") && log.contains("views panorama"), "the config summary:\n{log}");
}

/// `bench soak` that ends before its second sample window has no data, and no data is no pass.
#[cfg(target_os = "linux")]
#[test]
fn a_soak_too_short_to_sample_fails() {
    let out = mirrorview()
        .current_dir(repo_file(""))
        .args(["bench", "soak", "--clients", "1", "--minutes", "0.05", "--sample-s", "10"])
        .assert()
        .code(1)
        .get_output()
        .stdout
        .clone();
    let last = json_lines(&out).pop().expect("a verdict line");
    assert_eq!(last["verdict"], "FAIL", "{last}");
    assert_eq!(last["windows"], 0, "{last}");
    assert!(last["reason"].as_str().unwrap().contains("too short to judge"), "{last}");
}

/// `can check` on a mapping with only the two lamps: accepted, and the others said to be not
/// mapped.
#[test]
fn can_check_accepts_a_lamps_only_mapping_and_names_what_is_not_mapped() {
    let text = std::fs::read_to_string(repo_file("deploy/serve-can.toml")).unwrap();
    let keep: Vec<&str> = text
        .lines()
        .filter(|l| {
            !["hazard =", "reverse =", "speed =", "blind_spot_left =", "blind_spot_right ="]
                .iter()
                .any(|k| l.starts_with(k))
        })
        .collect();
    let text = keep
        .join("\n")
        .replace("dbc = \"can/body.dbc\"", &format!("dbc = {:?}", repo_file("deploy/can/body.dbc")));
    let dir = scratch_dir("can-check");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("lamps.toml");
    std::fs::write(&cfg, text).unwrap();
    let out = mirrorview()
        .args(["can", "check", "--config"])
        .arg(&cfg)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let out = String::from_utf8_lossy(&out);
    for want in [
        "turn_left: BODY_LIGHTS.TURN_LAMP_LEFT",
        "turn_right: BODY_LIGHTS.TURN_LAMP_RIGHT",
        "hazard: not mapped",
        "reverse: not mapped",
        "speed: not mapped",
    ] {
        assert!(out.contains(want), "{want:?} missing in:\n{out}");
    }
}

/// `sim --frames N --out-dir D` writes the frames and `truth.json`: the unit as rendered and each
/// board's pose per frame.
#[test]
fn sim_frames_write_the_truth_of_a_calibration_scene() {
    let dir = scratch_dir("truth");
    let _ = std::fs::remove_dir_all(&dir); // a previous run's leftovers, if any
    mirrorview()
        .args([
            "sim",
            "--scene",
            &repo_file("deploy/scenes/calibration-unit.toml"),
            "--frames",
            "2",
            "--out-dir",
        ])
        .arg(&dir)
        .assert()
        .success();
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    assert_eq!(truth["mirror_pose"]["rotation_deg"], serde_json::json!([0.5, 0.3, 0.0]));
    assert_eq!(truth["camera"]["k1"], -0.1);
    let frames = truth["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[1]["file"], "frame_00001.png");
    assert!(dir.join("frame_00001.png").exists());
    let b0 = &frames[0]["boards"][0];
    let b1 = &frames[1]["boards"][0];
    assert_eq!((b0["cols"].as_u64(), b0["rows"].as_u64()), (Some(7), Some(4)));
    assert_ne!(b0["position_mm"], b1["position_mm"], "one pose per frame");
}

/// `calibrate` end to end on frames `sim` rendered: the report (text and `--json`), images that
/// cannot be used named and skipped, the calibrated config written with its header and loading in
/// another command, `--fix` holding a parameter, and the errors (exit status 2, never a panic).
#[test]
fn calibrate_measures_a_unit_from_simulated_frames() {
    let dir = scratch_dir("calibrate");
    let _ = std::fs::remove_dir_all(&dir); // a previous run's leftovers, if any
                                           // Frames 3..=8 of the 12 fps scene: three boards across the cylinder and the seam, three on the bowl.
    mirrorview()
        .args(["sim", "--scene", &repo_file("deploy/scenes/calibration-unit.toml"), "--time", "0.25"])
        .args(["--frames", "6", "--out-dir"])
        .arg(&dir)
        .assert()
        .success();
    let mut images: Vec<String> =
        (3..=8).map(|k| dir.join(format!("frame_{:05}.png", k - 3)).display().to_string()).collect();
    // A wrong-sized image and a missing one: named and skipped, the rest go on.
    let small = dir.join("small.png");
    image::RgbImage::new(64, 48).save(&small).unwrap();
    images.push(small.display().to_string());
    images.push(dir.join("absent.png").display().to_string());
    let out_toml = dir.join("CALIBRATED.toml");
    let config = repo_file("deploy/hd-720p.toml");
    let run = mirrorview()
        .args(["calibrate", "--config", &config, "--target", "checkerboard:7x4:30", "--json"])
        .args(&images)
        .arg("--out")
        .arg(&out_toml)
        .assert()
        .success();
    let v: Value = serde_json::from_slice(&run.get_output().stdout).expect("one JSON object");
    let rms = v["rms_px"].as_f64().unwrap();
    assert!(rms > 0.0 && rms < 0.3, "RMS {rms}");
    // Converged with every σ finite (else it would have exited 1 without --allow-unconverged).
    assert_eq!((v["converged"].as_bool(), v["usable"].as_bool()), (Some(true), Some(true)), "{v}");
    assert!(v["problem"].is_null(), "{v}");
    let imgs = v["images"].as_array().unwrap();
    assert_eq!(imgs.len(), 6, "{v}");
    for i in imgs {
        assert_eq!(i["corners"], 28);
        assert!(i["path"].as_str().unwrap().ends_with(".png") && i["rms_px"].as_f64().unwrap() < 0.5);
    }
    let skipped: Vec<&str> =
        v["skipped"].as_array().unwrap().iter().map(|s| s["path"].as_str().unwrap()).collect();
    assert!(
        skipped.iter().any(|p| p.ends_with("small.png")) && skipped.iter().any(|p| p.ends_with("absent.png"))
    );
    for key in ["params", "stddev"] {
        for k in ["focal_px", "cx", "cy", "k1", "k2"] {
            assert!(v[key][k].is_f64(), "{key}.{k} in {v}");
        }
        for k in ["rotation_deg", "decenter_mm"] {
            assert_eq!(v[key][k].as_array().map(Vec::len), Some(3), "{key}.{k}");
        }
    }
    // The lens's image circle is in the adjustment by default, each kind of residual with its
    // own noise estimate.
    assert!(v["outline"]["rays"].as_u64().unwrap() > 50, "{v}");
    let groups: Vec<&str> =
        v["groups"].as_array().unwrap().iter().map(|g| g["name"].as_str().unwrap()).collect();
    assert_eq!(groups, ["corners", "outline"], "{v}");
    // The sim's lens circle is centred on the principal point: the test against a field stop
    // keeps it (χ² with 3 degrees of freedom below its 1 % point), and no stop is estimated.
    let t = &v["outline"]["stop_test"];
    assert_eq!(t["found"].as_bool(), Some(false), "{v}");
    assert!(t["statistic"].as_f64().unwrap() <= t["threshold"].as_f64().unwrap(), "{v}");
    assert!(v["outline"]["stop"].is_null(), "{v}");
    // The pixel aspect is held by default at the config's (square pixels).
    assert_eq!(v["fixed"], serde_json::json!(["aspect"]), "{v}");
    assert_eq!((v["params"]["aspect"].as_f64(), v["stddev"]["aspect"].as_f64()), (Some(1.0), Some(0.0)));
    // Against the truth `sim` wrote (the unit's lens 2.35 % longer than the config's, its
    // principal point 12.5 / 7.5 px off, its mirror 0.5° / 0.5 mm off; every parameter free —
    // the default): each σ finite (`usable`) and each error within 3 of its σ (measured
    // 2026-12-24: at most 1.85 σ, k2), the principal point within 0.5 px and the focal length
    // within 0.1 % from these 6 views. (Holding p1/p2 at 0, the old default, put cx 11 σ off.)
    let truth: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    let (mut checked, mut worst) = (0, 0.0f64);
    for (k, t) in [
        ("focal_px", &truth["camera"]["focal_px"]),
        ("cx", &truth["camera"]["cx"]),
        ("cy", &truth["camera"]["cy"]),
        ("k1", &truth["camera"]["k1"]),
        ("k2", &truth["camera"]["k2"]),
        ("p1", &truth["camera"]["p1"]),
        ("p2", &truth["camera"]["p2"]),
    ]
    .into_iter()
    .chain((0..3).map(|i| (["rx", "ry", "rz"][i], &truth["mirror_pose"]["rotation_deg"][i])))
    .chain((0..3).map(|i| (["dx", "dy", "dz"][i], &truth["mirror_pose"]["decenter_mm"][i])))
    {
        let (got, sd) = match k {
            "rx" | "ry" | "rz" => {
                let i = ["rx", "ry", "rz"].iter().position(|n| *n == k).unwrap();
                (&v["params"]["rotation_deg"][i], &v["stddev"]["rotation_deg"][i])
            }
            "dx" | "dy" | "dz" => {
                let i = ["dx", "dy", "dz"].iter().position(|n| *n == k).unwrap();
                (&v["params"]["decenter_mm"][i], &v["stddev"]["decenter_mm"][i])
            }
            _ => (&v["params"][k], &v["stddev"][k]),
        };
        let (got, sd, t) = (got.as_f64().unwrap(), sd.as_f64().unwrap(), t.as_f64().unwrap());
        eprintln!("{k}: {got} ± {sd} (truth {t}): {:.2} σ", (got - t) / sd);
        assert!(sd.is_finite() && sd > 0.0, "{k}: σ {sd}");
        worst = worst.max((got - t).abs() / sd);
        checked += 1;
    }
    assert_eq!(checked, 13);
    assert!(worst <= 3.0, "a parameter {worst:.2} σ off its truth");
    let t_cam = &truth["camera"];
    for k in ["cx", "cy"] {
        assert!((v["params"][k].as_f64().unwrap() - t_cam[k].as_f64().unwrap()).abs() < 0.5, "{k} in {v}");
    }
    let f = v["params"]["focal_px"].as_f64().unwrap() / t_cam["focal_px"].as_f64().unwrap();
    assert!((f - 1.0).abs() < 0.001, "focal off by {:.4} %", 100.0 * (f - 1.0));
    // The calibrated config: a header, the measured values, every other line kept; it loads.
    let text = std::fs::read_to_string(&out_toml).unwrap();
    assert!(text.starts_with("# calibrated by mirrorview calibrate on 20"), "{text}");
    assert!(text.contains("[mirror.pose]") && text.contains("rotation_deg = [") && text.contains("k1 = "));
    assert!(text.contains("[[views]]") && text.contains("name = \"blindspot-left\""), "views kept");
    assert!(text.contains("# semi-axis across the mirror"), "comments kept");
    assert!(!text.contains("fy_px"), "square pixels write no fy_px: {text}");
    let design = mirrorview().args(["design", "--json", "--config"]).arg(&out_toml).assert().success();
    let d: Value = serde_json::from_slice(&design.get_output().stdout).unwrap();
    assert!(d.get("unit").is_some_and(|u| !u.is_null()), "the calibrated unit's figures: {d}");
    // The text report names the parameters and the correlated ones; --no-outline leaves the
    // image circle out.
    // `--fix rz` holds the mirror's yaw at the config's value (0, as the scene's unit has it).
    let run = mirrorview()
        .args([
            "calibrate",
            "--config",
            &config,
            "--target",
            "checkerboard:7x4:30",
            "--no-outline",
            "--fix",
            "rz",
        ])
        .args(&images[..6])
        .assert()
        .success();
    let report = String::from_utf8_lossy(&run.get_output().stdout).to_string();
    let rz_line = report.lines().find(|l| l.starts_with("rz ")).unwrap_or_default();
    assert!(rz_line.contains("held") && rz_line.contains("0.000000"), "{report}");
    let aspect_line = report.lines().find(|l| l.starts_with("aspect ")).unwrap_or_default();
    assert!(aspect_line.contains("held") && aspect_line.contains("1.000000"), "{report}");
    for want in
        ["RMS reprojection error", "focal_px", "stddev", "dz", "noise σ", "the mirror's outline: not used"]
    {
        assert!(report.contains(want), "{want:?} in\n{report}");
    }
    assert!(
        report.contains("correlation above 0.95") || report.contains("no two free parameters"),
        "{report}"
    );
    // Errors: exit status 2 with the reason.
    let fail = |args: &[&str], want: &str| {
        let out = mirrorview().args(["calibrate", "--config", &config]).args(args).assert().code(2);
        let err = String::from_utf8_lossy(&out.get_output().stderr).to_string();
        assert!(err.contains(want), "{want:?} in {err}");
    };
    fail(&["--target", "checkerboard:7x4:30", &images[3], &images[4]], "3 needed");
    fail(&["--target", "checkerboard:8x4:30", &images[3]], "must be odd");
    fail(&["--target", "checkerboard:7x4:30", "--fix", "k9", &images[3]], "not a parameter");
    fail(&["--target", "checkerboard:7x4:30", &images[6], &images[7]], "too few views");
    fail(
        &["--target", "checkerboard:7x4:30", "--stop-prior", "0,4", &images[3]],
        "CENTRE_PX \"0\": a number of pixels in (0, 1000]",
    );
    fail(
        &["--target", "checkerboard:7x4:30", "--stop-prior", "3", &images[3]],
        "two numbers CENTRE_PX,RADIUS_PX",
    );
    fail(
        &["--target", "checkerboard:7x4:30", "--stop-prior", "3,4", "--no-outline", &images[3]],
        "cannot be used with",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `calibrate --boundary`: the unit from the mirror's outline in one frame of any scene (the
/// highway, rendered as the calibration scene's unit): the JSON report (the keys, what
/// was held), the written config loading in another command, and the errors.
#[test]
fn calibrate_boundary_measures_the_outline_of_one_frame() {
    let dir = scratch_dir("boundary");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let highway = std::fs::read_to_string(repo_file("deploy/scenes/highway-blindspot-720p.toml")).unwrap();
    let scene = highway.replace("optics = \"../hd-720p.toml\"", &format!("optics = {:?}", repo_file("deploy/hd-720p.toml")))
        + "\n[[effects]]\nkind = \"misalignment\"\nrotation_deg = [0.5, 0.3, 0.0]\ndecenter_mm = [0.5, 0.2, 0.3]\n";
    let scene_path = dir.join("unit-highway.toml");
    std::fs::write(&scene_path, scene).unwrap();
    let frame = dir.join("frame.png");
    mirrorview()
        .args(["sim", "--scene"])
        .arg(&scene_path)
        .args(["--time", "3", "--output"])
        .arg(&frame)
        .assert()
        .success();
    let out_toml = dir.join("FROM-OUTLINE.toml");
    let config = repo_file("deploy/hd-720p.toml");
    let run = mirrorview()
        .args(["calibrate", "--config", &config, "--json", "--boundary"])
        .arg(&frame)
        .arg("--out")
        .arg(&out_toml)
        .assert()
        .success();
    let v: Value = serde_json::from_slice(&run.get_output().stdout).expect("one JSON object");
    assert!(v["rms_px"].as_f64().unwrap() < 0.5, "{v}");
    assert!(v["converged"] == true && v["usable"] == true && v["problem"].is_null(), "{v}");
    assert_eq!(v["images"][0]["corners"], 0);
    for key in ["params", "stddev"] {
        for k in ["focal_px", "cx", "cy", "k1", "k2"] {
            assert!(v[key][k].as_f64().is_some_and(f64::is_finite), "{key}.{k} in {v}");
        }
    }
    let fixed: Vec<&str> = v["fixed"].as_array().unwrap().iter().map(|f| f.as_str().unwrap()).collect();
    assert!(fixed.contains(&"k1") && fixed.contains(&"k2") && !fixed.contains(&"cx"), "{fixed:?}");
    // The principal point is the lens's image circle's centre (the truth: 639.5, 359.5).
    assert!((v["params"]["cx"].as_f64().unwrap() - 639.5).abs() < 0.1, "{v}");
    let text = std::fs::read_to_string(&out_toml).unwrap();
    assert!(text.starts_with("# calibrated by mirrorview calibrate --boundary on 20"), "{text}");
    mirrorview().args(["design", "--json", "--config"]).arg(&out_toml).assert().success();
    // Errors, exit 2: board images without --target; neither --target nor --boundary.
    let out = mirrorview()
        .args(["calibrate", "--config", &config, "--boundary"])
        .arg(&frame)
        .arg(&frame)
        .assert()
        .code(2);
    assert!(String::from_utf8_lossy(&out.get_output().stderr).contains("--target"));
    mirrorview().args(["calibrate", "--config", &config]).assert().failure();
    let _ = std::fs::remove_dir_all(&dir);
}

/// `bench video`: one JSON line for JPEG and one per H.264 bitrate, on the same frames. On the
/// noise-free highway scene (measured 2026-12-25, 90 frames: JPEG quality 80 at 14.5 Mbit/s and
/// 46.4 dB; H.264 at a 1 Mbit/s target 0.40 Mbit/s at 43.7 dB) H.264 takes a fraction of JPEG's
/// bitrate: here, over 4 frames with an IDR every 2, at most half (IDRs cost most), and each
/// codec's decoded pictures above 30 dB PSNR against the planes encoded. Bad settings are refused
/// by name.
#[test]
fn bench_video_measures_h264_against_jpeg_on_the_same_frames() {
    let out = mirrorview()
        .current_dir(repo_file(""))
        .args(["bench", "video", "--frames", "4", "--bitrates", "1000", "--keyframe-interval", "2"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 2, "{lines:?}");
    let (jpeg, h264) = (&lines[0], &lines[1]);
    assert_eq!((jpeg["codec"].as_str(), h264["codec"].as_str()), (Some("jpeg"), Some("h264")));
    assert_eq!(jpeg["common"], h264["common"], "the same frames");
    for v in [jpeg, h264] {
        assert!(v["psnr_y_db"].as_f64().is_some_and(|d| d > 30.0), "{v}");
        assert!(v["encode_ms_p50"].as_f64().is_some_and(|t| t > 0.0), "{v}");
    }
    let ratio = h264["jpeg_bitrate_ratio"].as_f64().unwrap();
    assert!(ratio >= 2.0, "H.264 {} Mbit/s against JPEG's {}", h264["mbit_s"], jpeg["mbit_s"]);
    let err = mirrorview()
        .current_dir(repo_file(""))
        .args(["bench", "video", "--frames", "1"])
        .assert()
        .failure()
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8_lossy(&err).contains("--frames 1: allowed 2..=3600"));
}
