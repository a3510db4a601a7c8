//! View validation: every bad parameter is rejected with an error naming the view and the field.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_optics::Target;
use mirrorview_restore::{build_views, Config, ViewConfig};

fn persp() -> ViewConfig {
    ViewConfig {
        name: "crop".into(),
        kind: "perspective".into(),
        hfov_deg: Some(60.0),
        width: 320,
        height: 240,
        ..ViewConfig::default()
    }
}

fn pano() -> ViewConfig {
    ViewConfig {
        name: "pano".into(),
        kind: "mercator".into(),
        lon_deg: Some([-90.0, 90.0]),
        lat_deg: Some([-60.0, 20.0]),
        width: 400,
        height: 200,
        ..ViewConfig::default()
    }
}

fn ground() -> ViewConfig {
    ViewConfig {
        name: "rev".into(),
        kind: "ground".into(),
        center_m: Some([1.0, 0.0]),
        m_per_px: Some(0.01),
        height_m: Some(1.0),
        width: 200,
        height: 200,
        ..ViewConfig::default()
    }
}

fn err_of(v: ViewConfig) -> String {
    v.build().expect_err("must be rejected").to_string()
}

#[test]
fn bad_fields_are_named() {
    let cases: Vec<(ViewConfig, &str)> = vec![
        (
            ViewConfig { hfov_deg: Some(180.0), ..persp() },
            "view \"crop\": hfov_deg = 180: must be in (0, 180)",
        ),
        (ViewConfig { hfov_deg: Some(0.0), ..persp() }, "hfov_deg = 0"),
        (ViewConfig { hfov_deg: None, ..persp() }, "hfov_deg = (missing)"),
        (ViewConfig { pitch_deg: Some(90.0), ..persp() }, "pitch_deg = 90"),
        (ViewConfig { width: 0, ..persp() }, "width = 0: must be an integer in [1, 8192]"),
        (ViewConfig { height: 8193, ..persp() }, "height = 8193"),
        (
            ViewConfig { frame: Some("world".into()), ..persp() },
            "frame = \"world\": must be \"mirror\" or \"vehicle\"",
        ),
        (ViewConfig { kind: "fisheye".into(), ..persp() }, "kind = \"fisheye\": must be one of mercator"),
        (ViewConfig { lon_deg: Some([0.0, 10.0]), ..persp() }, "lon_deg = (set): must be absent"),
        (
            ViewConfig { lon_deg: Some([10.0, 10.0]), ..pano() },
            "lon_deg = [10, 10]: must be a non-empty range",
        ),
        (
            ViewConfig { lat_deg: Some([20.0, -60.0]), ..pano() },
            "lat_deg = [20, -60]: must be a non-empty range",
        ),
        (
            ViewConfig { lat_deg: Some([-90.0, 20.0]), ..pano() },
            "lat_deg = [-90, 20]: must be a range [min, max] inside (-90, 90)",
        ),
        (ViewConfig { lon0_deg: Some(120.0), ..pano() }, "lon0_deg = 120: must be inside lon_deg"),
        (ViewConfig { hfov_deg: Some(60.0), ..pano() }, "hfov_deg = (set)"),
        (ViewConfig { m_per_px: Some(0.0), ..ground() }, "m_per_px = 0"),
        (ViewConfig { height_m: None, ..ground() }, "height_m = (missing)"),
        (
            ViewConfig { frame: Some("vehicle".into()), ..ground() },
            "height_m = (set): must be absent in the vehicle frame",
        ),
        (ViewConfig { name: " ".into(), ..ground() }, "name"),
    ];
    for (cfg, want) in cases {
        let msg = err_of(cfg);
        assert!(msg.contains(want), "expected {want:?} in {msg:?}");
    }
}

#[test]
fn equirectangular_reaches_the_poles_but_mercator_does_not() {
    let eq = ViewConfig { kind: "equirectangular".into(), lat_deg: Some([-90.0, 90.0]), ..pano() };
    assert!(eq.build().is_ok());
    let cyl = ViewConfig { kind: "cylindrical".into(), lat_deg: Some([-90.0, 10.0]), ..pano() };
    assert!(err_of(cyl).contains("lat_deg"));
}

#[test]
fn names_are_unique() {
    let err = build_views(&[persp(), pano(), persp()]).unwrap_err().to_string();
    assert!(err.contains("\"crop\" is used twice"), "{err}");
    assert!(err.starts_with("views[2].name = \"crop\""), "{err}");
}

/// In a list, a bad field is named by its key path (the view's place), the view's name after.
#[test]
fn a_bad_field_in_a_list_is_named_by_its_place() {
    let bad = ViewConfig { hfov_deg: Some(180.0), name: "wide".into(), ..persp() };
    let err = build_views(&[pano(), bad]).unwrap_err().to_string();
    assert_eq!(err, "views[1].hfov_deg = 180 (view \"wide\"): must be in (0, 180) degrees");
}

#[test]
fn unknown_view_lists_the_known_ones() {
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    let err = r.view("nope").unwrap_err().to_string();
    assert!(err.contains("panorama, blindspot-left, blindspot-right, reverse"), "{err}");
}

#[test]
fn unknown_config_keys_are_named() {
    let text = include_str!("../../../deploy/paper-table1.toml").replace("hfov_deg", "fov_deg");
    let err = toml::from_str::<Config>(&text).unwrap_err().to_string();
    assert!(err.contains("fov_deg"), "{err}");
}

#[test]
fn perspective_boresight_and_mirror_image() {
    // The centre of a perspective view looks along (yaw, pitch); columns increase with azimuth
    // (mirror image) unless mirror_image = false.
    let cfg: Config = toml::from_str(include_str!("../../../deploy/paper-table1.toml")).unwrap();
    let r = cfg.build().unwrap();
    for mirror_image in [true, false] {
        let v = ViewConfig {
            yaw_deg: Some(30.0),
            pitch_deg: Some(-10.0),
            width: 101,
            height: 51,
            mirror_image: Some(mirror_image),
            ..persp()
        }
        .build()
        .unwrap();
        let p = v.prepare(&r.mount);
        let dir = |i, j| match p.target(i, j) {
            Target::Direction(d) => d.normalized().unwrap(),
            Target::Point(_) => unreachable!(),
        };
        let c = dir(50, 25);
        let (lon, lat) = mirrorview_optics::lon_lat(c);
        assert!((lon.to_degrees() - 30.0).abs() < 1e-9 && (lat.to_degrees() + 10.0).abs() < 1e-9);
        let (lon_right, _) = mirrorview_optics::lon_lat(dir(100, 25));
        assert_eq!(lon_right > lon, mirror_image);
        let (_, lat_top) = mirrorview_optics::lon_lat(dir(50, 0));
        assert!(lat_top > lat, "row 0 is the top");
    }
}

/// `Prepared::pixel_of` inverts `Prepared::target` for every projection, both mirror settings,
/// both frames (the deploy configs' views and a rolled, pitched perspective): each output pixel's
/// target (a direction, or a ground point) put through the inverse returns the pixel within
/// 1e-7 px (f64 round trips through atan2/asinh/tan, far below the map's 1/256 px resolution).
#[test]
fn pixel_of_inverts_target_for_every_projection() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../deploy/hd-720p.toml")).unwrap();
    let mut cfg: Config = toml::from_str(&text).unwrap();
    cfg.mount = Some(mirrorview_restore::MountConfig {
        position_m: [2.0, 1.0, 1.0],
        yaw_deg: 180.0,
        pitch_deg: 3.0,
        roll_deg: -2.0,
    });
    let mut extra = vec![
        ViewConfig { roll_deg: Some(12.0), pitch_deg: Some(-25.0), yaw_deg: Some(40.0), ..persp() },
        ViewConfig { mirror_image: Some(false), ..persp() },
        ViewConfig { name: "p2".into(), mirror_image: Some(false), ..pano() },
        ViewConfig { name: "eq".into(), kind: "equirectangular".into(), ..pano() },
        ViewConfig { name: "cyl".into(), kind: "cylindrical".into(), ..pano() },
        ViewConfig { name: "g2".into(), mirror_image: Some(false), heading_deg: Some(30.0), ..ground() },
        ViewConfig {
            name: "gv".into(),
            frame: Some("vehicle".into()),
            height_m: None,
            center_m: Some([-3.0, 3.0]),
            ..ground()
        },
    ];
    for (k, v) in extra.iter_mut().enumerate() {
        v.name = format!("extra{k}");
    }
    cfg.views.extend(extra);
    let r = cfg.build().unwrap();
    let focus = r.rig.mirror().focus();
    for v in &r.views {
        let p = v.prepare(&r.mount);
        let mut worst: f64 = 0.0;
        for j in (0..v.height).step_by(7) {
            for i in (0..v.width).step_by(7) {
                let point = match p.target(i, j) {
                    Target::Direction(d) => focus + d * 5000.0,
                    Target::Point(q) => q,
                };
                let [u, w] = p
                    .pixel_of(point, focus)
                    .unwrap_or_else(|| panic!("{}: ({i}, {j}) has no inverse", v.name));
                worst = worst.max((u - f64::from(i)).abs()).max((w - f64::from(j)).abs());
            }
        }
        assert!(worst < 1e-7, "{}: worst {worst} px", v.name);
    }
}
