//! From a validated config to a service's parts: every view's map built once (its rows in parallel),
//! every unit's source opened and checked against its camera, and the hub that holds them.

use std::collections::HashMap;
use std::time::Duration;

use mirrorview_can::{BusSource, Mapping};
use mirrorview_capture::{open, FrameSource};
use mirrorview_restore::MapBuilder;

use crate::config::Plan;
use crate::error::{Error, Result};
use crate::hub::{Catalog, Hub, ViewMap};
use crate::proto;
use crate::stats::Unit;

/// A view as ListViews describes it.
fn view_info_of(v: &mirrorview_restore::View, unit: &str) -> proto::ViewInfo {
    proto::ViewInfo {
        name: v.name.clone(),
        kind: match v.projection {
            mirrorview_restore::Projection::Mercator { .. } => "mercator",
            mirrorview_restore::Projection::Equirectangular { .. } => "equirectangular",
            mirrorview_restore::Projection::Cylindrical { .. } => "cylindrical",
            mirrorview_restore::Projection::Perspective { .. } => "perspective",
            mirrorview_restore::Projection::Ground { .. } => "ground",
        }
        .into(),
        width: v.width,
        height: v.height,
        frame: match v.frame {
            mirrorview_restore::ViewFrame::Mirror => "mirror",
            mirrorview_restore::ViewFrame::Vehicle => "vehicle",
        }
        .into(),
        unit: unit.into(),
    }
}

/// What a service is made of before it serves.
pub(crate) struct Parts {
    pub hub: Hub,
    /// One per unit, in the hub's order.
    pub sources: Vec<Box<dyn FrameSource>>,
    pub can: Option<(BusSource, Mapping)>,
    /// The camera's warning sent on the bus.
    pub can_tx: Option<mirrorview_can::Transmitter>,
}

/// Builds the maps, opens the sources (each must deliver its camera's size) and makes the hub.
pub(crate) fn assemble(plan: Plan) -> Result<Parts> {
    let mut view_info = Vec::new();
    let mut maps = HashMap::new();
    let mut units = Vec::new();
    let mut sources = Vec::new();
    let map_step = plan.service.map_step;
    let mut monitors = Vec::new();
    for u in plan.units {
        if let Some(m) = &plan.monitor {
            // The ground grids through the unit's exact model: built once, like the maps.
            let monitor =
                mirrorview_monitor::Monitor::new(&u.restorer, &m.monitor_config()).map_err(|e| {
                    Error::Config { field: "monitor".into(), value: String::new(), allowed: e.to_string() }
                })?;
            monitors.push((u.name.clone(), monitor, u.restorer.clone()));
        }
        let r = &u.restorer;
        let mut own = Vec::new();
        for v in &r.views {
            own.push(v.name.clone());
            view_info.push(view_info_of(v, &u.name));
            let b = MapBuilder::new(&r.rig, v, &r.mount);
            let map = match map_step {
                0 => ViewMap::Fixed(b.fixed_map()),
                step => ViewMap::Sub(b.sub_map(step)),
            };
            maps.insert(v.name.clone(), map);
        }
        let cam = r.rig.camera();
        let source = open(&u.source, Some((cam.width(), cam.height())))?;
        if source.size() != (cam.width(), cam.height()) {
            return Err(Error::Config {
                field: u.source_key,
                value: format!("{} ({}x{})", source.describe(), source.size().0, source.size().1),
                allowed: format!("frames of the unit's camera size, {}x{}", cam.width(), cam.height()),
            });
        }
        units.push(Unit::new(u.name, own, source.describe()));
        sources.push(source);
    }
    let s = &plan.service;
    let h264 = crate::hub::H264Settings {
        config: s.h264.encoder_config()?,
        min_idr_interval: Duration::from_millis(u64::from(s.h264.min_idr_interval_ms)),
    };
    let catalog = Catalog::new(view_info, maps, s.fill, s.jpeg_quality, s.jpeg_from_planes, h264);
    let default_override = Duration::from_millis(u64::from(s.override_default_ms));
    let monitor = match &plan.monitor {
        Some(m) => crate::monitoring::MonitorHub::new(monitors, Duration::from_millis(u64::from(m.stale_ms))),
        None => crate::monitoring::MonitorHub::disabled(),
    };
    let hub = Hub::new(catalog, units, plan.views, plan.policy, default_override, monitor);
    Ok(Parts { hub, sources, can: plan.can, can_tx: plan.can_tx })
}
