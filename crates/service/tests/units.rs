//! Two cameras in one service: a left unit and a right unit, each with its own source, optics,
//! mount and views (`[[units]]`); `auto` shows the side the driver signals, restored from that
//! side's camera. Still frames of different brightness stand in for the two cameras.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

mod common;

use common::*;
use mirrorview_service::proto::{self, Encoding};
use mirrorview_service::{Gear, Service, ServiceConfig, VehicleInput};

fn still(name: &str, level: u8) -> std::path::PathBuf {
    let p = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-units-{}-{name}.png", std::process::id()));
    // Written beside and renamed: the tests run in parallel.
    let part = p.with_extension(format!("{:?}.png", std::thread::current().id()).replace(['(', ')'], ""));
    image::save_buffer(&part, &vec![level; 640 * 480 * 3], 640, 480, image::ExtendedColorType::Rgb8).unwrap();
    std::fs::rename(&part, &p).unwrap();
    p
}

fn two_units() -> ServiceConfig {
    let optics = std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap();
    let (left, right) = (still("left", 40), still("right", 200));
    // The right unit: the same optics, its views renamed, inside [[units]].
    let body = &optics[optics.find("[mirror]").unwrap()..];
    let right_unit = body
        .replace("[mirror]", "[units.mirror]")
        .replace("[camera]", "[units.camera]")
        .replace("[[views]]", "[[units.views]]")
        .replace("name = \"", "name = \"right-");
    let left_views = optics.replace("name = \"", "name = \"left-");
    let text = format!(
        "{left_views}\n[service]\nunit_name = \"left\"\nsource = \"still:{}@20\"\ndefault_view = \"left-panorama\"\nturn_left_view = \"left-blindspot-left\"\nturn_right_view = \"right-blindspot-right\"\nreverse_view = \"left-reverse\"\n\n[[units]]\nname = \"right\"\nsource = \"still:{}@20\"\n{right_unit}",
        left.display(),
        right.display()
    );
    let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join(
        format!("mirrorview-units-{}-{:?}.toml", std::process::id(), std::thread::current().id())
            .replace(['(', ')'], ""),
    );
    std::fs::write(&path, text).unwrap();
    ServiceConfig::load(&path).unwrap()
}

fn mean(f: &proto::Frame) -> f64 {
    f.data.iter().map(|&b| f64::from(b)).sum::<f64>() / f.data.len() as f64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn auto_shows_the_signalled_side_from_that_sides_camera() {
    let mut s = start_with(&two_units()).await;
    let views = s.client.list_views(proto::ListViewsRequest {}).await.unwrap().into_inner();
    let units: Vec<(&str, &str)> = views.views.iter().map(|v| (v.name.as_str(), v.unit.as_str())).collect();
    assert!(
        units.contains(&("left-blindspot-left", "left"))
            && units.contains(&("right-blindspot-right", "right")),
        "{units:?}"
    );
    assert_eq!(views.views.len(), 8);
    let mut st = s.frames("auto", Encoding::Rgb8).await;
    let signal = |l: bool, r: bool| VehicleInput {
        turn_left: l,
        turn_right: r,
        gear: Gear::Drive,
        source: "test".into(),
        ..Default::default()
    };
    s.vehicle.send(signal(true, false)).await.unwrap();
    let left = until(&mut st, |f| f.reason == "turn_left").await;
    assert_eq!(left.view, "left-blindspot-left");
    s.vehicle.send(signal(false, true)).await.unwrap();
    let right = until(&mut st, |f| f.reason == "turn_right").await;
    assert_eq!(right.view, "right-blindspot-right");
    // Each side's image comes from its own camera: the right one is the bright still.
    let (ml, mr) = (mean(&left), mean(&right));
    assert!(mr > ml + 50.0, "left view mean {ml:.1}, right view mean {mr:.1}");
    let status = s.client.get_status(proto::GetStatusRequest {}).await.unwrap().into_inner();
    let names: Vec<&str> = status.units.iter().map(|u| u.name.as_str()).collect();
    assert_eq!(names, ["left", "right"]);
    for u in &status.units {
        assert_eq!(u.capture_state, "running", "{u:?}");
        assert!(u.frames_captured > 0);
        assert_eq!(u.views.len(), 4);
    }
    assert!(status.units[1].source.contains("right.png"));
    s.shutdown().await;
}

#[test]
fn unit_and_view_names_must_be_unique() {
    let mut cfg = two_units();
    cfg.units[0].name = "left".into();
    let e = mirrorview_service::Service::new(&cfg).err().unwrap().to_string();
    assert!(e.contains("units[0].name = \"left\""), "{e}");
    let mut cfg = two_units();
    cfg.units[0].optics.views[0].name = "left-panorama".into();
    let e = mirrorview_service::Service::new(&cfg).err().unwrap().to_string();
    assert!(
        e.contains("units[0].views[0].name = \"left-panorama\"") && e.contains("unique across all units"),
        "{e}"
    );
}

/// Every unit is validated by one `build`, and its errors name the key path from the file's top.
#[test]
fn errors_name_the_key_path() {
    let mut cfg = two_units();
    let k = cfg.units[0].optics.views.len() - 1;
    cfg.units[0].optics.views[k].width = 0;
    let e = cfg.build().err().unwrap().to_string();
    assert!(e.starts_with(&format!("config: units[0].views[{k}].width = 0 (view ")), "{e}");
    let mut cfg = two_units();
    cfg.optics.camera.focal_px = -1.0;
    let e = cfg.build().err().unwrap().to_string();
    assert!(e.starts_with("config: camera.focal_px = -1"), "{e}");
    let mut cfg = two_units();
    cfg.units[0].source = "nonsense:x".into();
    let e = cfg.build().err().unwrap().to_string();
    assert!(e.starts_with("config: units[0].source: "), "{e}");
    let mut cfg = two_units();
    cfg.service.max_clients = 0;
    let e = cfg.build().err().unwrap().to_string();
    assert!(e.contains("service.max_clients = 0: must be in [1, 1024]"), "{e}");
    // A wrong value or an unknown key inside the optics keeps its place in the file (the first
    // unit's optics are flattened into the top level; the parse does not lose the line).
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("mirrorview-units-syntax-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let optics = std::fs::read_to_string(repo("deploy/paper-table1.toml")).unwrap();
    for (from, to, says) in [
        ("a_mm = 23.4125", "a_mm = \"x\"", "invalid type: string \"x\", expected f64"),
        ("a_mm = 23.4125", "a_mmm = 23.4125", "unknown field `a_mmm`"),
        ("[mirror]", "bogus = 1\n[mirror]", "unknown field `bogus`"),
    ] {
        let text = optics.replacen(from, to, 1) + "\n[service]\nsource = \"still:x.png\"\n";
        let line = text.lines().position(|l| l.starts_with(to.lines().next().unwrap())).unwrap() + 1;
        let p = dir.join("bad.toml");
        std::fs::write(&p, &text).unwrap();
        let e = ServiceConfig::load(&p).err().unwrap().to_string();
        assert!(e.contains(says) && e.contains(&format!("line {line}")), "{from} -> {to}: {e}");
    }
}

/// `[service] restore_threads`: 0 (the default) gives one thread per core, and one more with a
/// single camera when the threads are not pinned; a count is taken as is; out of range is
/// refused naming the key and the range. On a single thread the service still streams two
/// views at once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restore_threads_default_and_count() {
    let cores = std::thread::available_parallelism().unwrap().get();
    let mut one = config(20);
    assert_eq!(one.service.restore_threads, 0, "the default");
    assert!(one.service.pin_restore_threads, "pinned by default");
    assert_eq!(Service::new(&one).unwrap().restore_threads(), cores, "one camera, pinned");
    let mut two = two_units();
    assert_eq!(Service::new(&two).unwrap().restore_threads(), cores, "two cameras, pinned");
    one.service.pin_restore_threads = false;
    two.service.pin_restore_threads = false;
    assert_eq!(Service::new(&one).unwrap().restore_threads(), cores + 1, "one camera, unpinned");
    assert_eq!(Service::new(&two).unwrap().restore_threads(), cores, "two cameras, unpinned");
    one.service.pin_restore_threads = true;
    for bad in [257, 10_000] {
        one.service.restore_threads = bad;
        let e = one.build().err().unwrap().to_string();
        assert!(e.contains(&format!("service.restore_threads = {bad}: must be in [1, 256]")), "{e}");
    }
    one.service.restore_threads = 1;
    let mut s = start_with(&one).await;
    let mut a = s.frames("panorama", Encoding::Jpeg).await;
    let mut b = s.frames("blindspot-left", Encoding::Jpeg).await;
    let (fa, fb) = (until(&mut a, |_| true).await, until(&mut b, |_| true).await);
    let (ga, gb) = (
        until(&mut a, |f| f.sequence > fa.sequence).await,
        until(&mut b, |f| f.sequence > fb.sequence).await,
    );
    for f in [&fa, &fb, &ga, &gb] {
        assert!(f.data.starts_with(&[0xFF, 0xD8]), "a JPEG");
    }
    s.shutdown().await;
}
