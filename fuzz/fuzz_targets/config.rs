//! The config parsers on arbitrary text: a serve config (TOML → ServiceConfig → `build`, every
//! unit's optics and views validated, the [can] mapping against the example DBC), and the source specs.
#![no_main]

use libfuzzer_sys::fuzz_target;

static DBC: &str = include_str!("../../deploy/can/body.dbc");

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = mirrorview_capture::SourceSpec::parse(text);
    let _ = mirrorview_capture::CameraSpec::parse(text);
    let _ = mirrorview_can::BusSource::parse(text, std::path::Path::new("/"));
    if let Ok(cfg) = toml::from_str::<mirrorview_service::ServiceConfig>(text) {
        let _ = cfg.build();
        if let Some(can) = &cfg.can {
            if let Ok(db) = mirrorview_can::Database::parse(DBC, "body.dbc") {
                let _ = can.resolve_with(&db);
            }
        }
    }
});
