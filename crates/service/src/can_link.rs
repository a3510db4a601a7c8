//! The CAN side of `serve`: the bus task (SocketCAN or a candump replay) reading into a bounded
//! queue, and the decoder task turning each frame into observations for the vehicle hub.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use mirrorview_can::{BusSource, Fed, FrameQueue, Mapping};

use crate::hub::Hub;
use crate::stats::CanCounters;
use crate::sync::lock;

/// The CAN tasks: the bus (SocketCAN or a replay) and the decoder feeding the policy.
pub(crate) fn start(hub: Arc<Hub>, source: BusSource, mapping: Mapping) {
    // Bounded, newest kept: a flood drops (and counts) the oldest frames instead of growing.
    let queue = FrameQueue::new(mirrorview_can::QUEUE_FRAMES);
    let status = hub.vehicle().can().bus.clone();
    let stop = hub.on_shutdown();
    hub.vehicle().set_source(format!("can:{}", source.describe()));
    hub.vehicle().set_speed_unit(mapping.speed_unit().unwrap_or_default());
    let ids = mapping.ids.clone();
    let tx = queue.clone();
    let tasks = hub.tasks().clone();
    tasks.spawn(async move {
        let st = status.clone();
        if let Err(e) = source.run(ids, tx, status, stop).await {
            tracing::error!("CAN: {e}");
            lock(&st).state = format!("error: {e}");
        }
    });
    let mut shutdown = hub.on_shutdown();
    tasks.spawn(async move {
        let bad = mirrorview_can::Throttle::new(Duration::from_secs(10));
        loop {
            let ev = tokio::select! {
                ev = queue.pop() => ev,
                () = Hub::stopped(&mut shutdown) => None,
            };
            let Some(ev) = ev else { break };
            let vehicle = hub.vehicle();
            let _done = DoneGuard(vehicle.can());
            match mapping.feed(&ev.msg) {
                Fed::Ignored => {}
                Fed::WrongLength { message, got, want } => {
                    let n = vehicle.can().wrong_length.fetch_add(1, Ordering::Relaxed) + 1;
                    bad.warn(|held| {
                        tracing::warn!(
                            "CAN: {message} ({:#X}) with {got} data bytes, the DBC says {want}: ignored \
                             ({n} such frames so far, {held} more since the last warning)",
                            ev.msg.id
                        )
                    });
                }
                Fed::Observed(obs) => {
                    vehicle.can().decoded.fetch_add(1, Ordering::Relaxed);
                    if !obs.is_empty() {
                        vehicle.observe(ev.at, ev.unix_ns, obs, || describe_frame(&mapping, &ev.msg));
                    }
                }
            }
        }
    });
}

/// The camera's warning on the bus: every cycle, each side's state as `GetStatus` would report it
/// at that instant (staleness applied: a side whose camera stopped reporting goes out as
/// `unavailable`).
pub(crate) fn start_transmit(hub: Arc<Hub>, tx: mirrorview_can::Transmitter) {
    use mirrorview_can::WarnState;
    let status = hub.vehicle().can().transmit.clone();
    let stop = hub.on_shutdown();
    let tasks = hub.tasks().clone();
    let h = hub.clone();
    let states = move || {
        let s = h.monitor().status(std::time::Instant::now());
        crate::monitoring::MonitorHub::states(&s).map(|m| match m {
            crate::proto::MonitorState::Clear => WarnState::Clear,
            crate::proto::MonitorState::Occupied => WarnState::Occupied,
            crate::proto::MonitorState::Closing => WarnState::Closing,
            crate::proto::MonitorState::Alert => WarnState::Alert,
            _ => WarnState::Unavailable,
        })
    };
    tasks.spawn(mirrorview_can::run_transmit(tx, states, status, stop));
}

/// Counts a CAN frame as finished with when dropped (after its observations are in the tracker).
struct DoneGuard<'a>(&'a CanCounters);

impl Drop for DoneGuard<'_> {
    fn drop(&mut self) {
        self.0.done.fetch_add(1, Ordering::Release);
    }
}

/// `0x3E8 BODY_LIGHTS TURN_LAMP_LEFT=1 TURN_LAMP_RIGHT=0 ...` (the frame that decided a view).
fn describe_frame(mapping: &Mapping, msg: &mirrorview_can::CanMsg) -> String {
    let Some(spec) = mapping.database().message(msg.dbc_id()) else { return msg.to_string() };
    let signals: Vec<String> = spec
        .decode(msg)
        .unwrap_or_default()
        .iter()
        .map(|d| match &d.label {
            Some(l) => format!("{}={l}", d.name),
            None => format!("{}={}", d.name, d.physical),
        })
        .collect();
    format!("{:#X} {} {}", msg.id, spec.name, signals.join(" "))
}
