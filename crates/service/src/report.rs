//! `GetStatus`'s answer, gathered from the hub's parts (each read under its own lock, one at a
//! time).

use crate::hub::Hub;
use crate::proto;

/// `GetStatus`'s answer.
pub(crate) fn status(h: &Hub) -> proto::Status {
    let units: Vec<proto::UnitStatus> = h.units().iter().map(crate::stats::Unit::status).collect();
    let u0 = units.first().cloned().unwrap_or_default();
    let can = h.vehicle().can();
    let streams = h
        .streams()
        .channels()
        .into_iter()
        .map(|c| {
            let h264 = c.key.encoding == proto::Encoding::H264;
            proto::StreamStatus {
                view: c.key.view,
                encoding: c.key.encoding as i32,
                jpeg_quality: if h264 { 0 } else { c.key.quality },
                subscribers: c.subscribers as u32,
                frames_published: c.published,
                bitrate_kbps: if h264 { c.key.quality } else { 0 },
                keyframes: c.keyframes,
                encode: h264.then_some(c.encode),
                encodes_late: c.encodes_late,
                idr_requests: c.idr_requests,
            }
        })
        .collect();
    // The deprecated top-level fields are the first unit's, still filled for v1 clients.
    #[allow(deprecated)]
    proto::Status {
        source: u0.source,
        capture_state: u0.capture_state,
        capture_detail: u0.capture_detail,
        capture_events: u0.capture_events,
        capture_faults: u0.capture_faults,
        frames_bad: u0.frames_bad,
        capture_fps: u0.capture_fps,
        frames_captured: u0.frames_captured,
        frames_dropped_by_source: u0.frames_dropped_by_source,
        units,
        client_events: h.clients().events(),
        clients_gone: h.clients().gone_count(),
        clients: h.clients().list(),
        can_state: can.state(),
        can_bus: Some(can.proto()),
        can_transmit: Some(can.transmit_proto()),
        can_decision_latency: Some(can.latency.stats()),
        vehicle: Some(h.vehicle().state()),
        latency: Some(h.latency().stats()),
        uptime_ms: h.uptime().as_millis() as u64,
        streams,
        blind_spot: Some(h.monitor().status(std::time::Instant::now())),
    }
}
