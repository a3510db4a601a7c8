//! The deployment files: the systemd unit passes `systemd-analyze verify`, the unit configs load,
//! and `mirrorview serve` speaks systemd's notify protocol (READY, STATUS, WATCHDOG, STOPPING) to
//! a real datagram socket the way systemd listens for it.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-deploy-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn systemd_analyze_verifies_the_unit() {
    // The unit as installed, with ExecStart pointing at this build and the repository's config
    // (verify checks that the binary exists and is executable).
    let unit = std::fs::read_to_string(repo("deploy/systemd/mirrorview@.service")).unwrap();
    let unit = unit.replace("/usr/local/bin/mirrorview", env!("CARGO_BIN_EXE_mirrorview")).replace(
        "/etc/mirrorview/%i.toml",
        &repo("deploy").canonicalize().unwrap().join("%i.toml").display().to_string(),
    );
    let dir = tmp("units");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mirrorview@left.service");
    std::fs::write(&path, unit).unwrap();
    let out = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .arg(&path)
        .output()
        .expect("systemd-analyze (package systemd; scripts/deps installs it)");
    let err = String::from_utf8_lossy(&out.stderr);
    // Messages about the host's own units are not ours.
    let ours: Vec<&str> = err.lines().filter(|l| l.contains("mirrorview")).collect();
    assert!(out.status.success() && ours.is_empty(), "systemd-analyze verify:\n{err}");
}

#[test]
fn the_left_and_right_unit_configs_load() {
    for side in ["left", "right"] {
        let cfg = mirrorview_service::ServiceConfig::load(&repo(&format!("deploy/{side}.toml"))).unwrap();
        assert_eq!(cfg.service.source, format!("v4l2:/dev/mirrorview-{side}@stall_ms=1000,freeze_frames=30"));
        let can = cfg.can.as_ref().unwrap();
        can.resolve(&cfg.base).unwrap();
        let own = if side == "left" { &cfg.service.turn_left_view } else { &cfg.service.turn_right_view };
        assert_eq!(own, &format!("blindspot-{side}"));
    }
}

#[test]
fn the_two_camera_config_loads_with_both_units() {
    let cfg = mirrorview_service::ServiceConfig::load(&repo("deploy/two-cameras.toml")).unwrap();
    cfg.build().unwrap();
    assert_eq!(cfg.service.unit_name, "left");
    assert_eq!(cfg.units.len(), 1);
    assert_eq!(cfg.units[0].name, "right");
    assert_eq!(cfg.units[0].source, "v4l2:/dev/mirrorview-right@stall_ms=1000,freeze_frames=30");
    assert!(cfg.optics.views.iter().all(|v| v.name.starts_with("left-")));
    assert!(cfg.units[0].optics.views.iter().all(|v| v.name.starts_with("right-")));
    assert_eq!(cfg.service.turn_right_view, "right-blindspot-right");
    cfg.can.as_ref().unwrap().resolve(&cfg.base).unwrap();
}

#[test]
fn serve_notifies_ready_status_watchdog_and_stopping() {
    let sock_path = tmp("notify.sock");
    let _ = std::fs::remove_file(&sock_path);
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_mirrorview"))
        .args(["serve", "--listen", "127.0.0.1:0", "--config"])
        .arg(repo("deploy/serve-paper.toml"))
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "400000")
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut got: Vec<String> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut buf = [0u8; 512];
    while Instant::now() < deadline {
        if let Ok(n) = sock.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
        if got.iter().filter(|m| *m == "WATCHDOG=1").count() >= 3
            && got.iter().any(|m| m.starts_with("STATUS="))
        {
            break;
        }
    }
    assert_eq!(got.first().map(String::as_str), Some("READY=1"), "{got:?}");
    assert!(got.iter().any(|m| m.starts_with("STATUS=capture ")), "{got:?}");
    assert!(got.iter().filter(|m| *m == "WATCHDOG=1").count() >= 3, "{got:?}");
    Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut stopping = false;
    while Instant::now() < deadline && !stopping {
        if let Ok(n) = sock.recv(&mut buf) {
            stopping = &buf[..n] == b"STOPPING=1";
        }
    }
    let status = child.wait().unwrap();
    assert!(stopping, "STOPPING=1 on SIGTERM");
    assert!(status.success(), "graceful exit: {status:?}");
}
