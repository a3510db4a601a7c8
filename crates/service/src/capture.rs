//! The capture loop of one unit: each frame, the demanded keys are grouped by the view they show
//! (`auto` resolves to the active view), each view is restored once and encoded once per
//! (encoding, quality), in parallel (rayon), and published as soon as it is ready; a fault shows
//! clients the no-signal frame instead of a stale image.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use bytes::Bytes;
use mirrorview_capture::FrameSource;
use mirrorview_restore::{remap, remap_yuv420, ImageMut, Interp, PixelFormat, Yuv420Layout};
use rayon::prelude::*;

use crate::encode::{encode_jpeg, encode_jpeg_yuv420, frame_of, NoSignalFrames};
use crate::hub::Hub;
use crate::proto;
use crate::selection::unix_ns_now;
use crate::stats::{CaptureState, Unit};
use crate::streams::Key;
use crate::sync::lock;

/// One captured frame, as every view restored from it sees it.
struct Captured<'a, 'f> {
    unit: &'a Unit,
    frame: &'a mirrorview_capture::Frame<'f>,
    img: &'a mirrorview_restore::ImageRef<'f>,
    /// Why `auto` shows what it shows for this frame.
    reason: &'a str,
}

/// One view to restore from a frame: the keys that show it, and its buffer (RGB8, or YUV 4:2:0
/// planes when every key wants JPEG; reused frame after frame).
struct ViewJob<'a> {
    name: &'a str,
    keys: Vec<&'a Key>,
    buf: Vec<u8>,
}

/// Restores `job`'s view from `c` into its buffer and encodes it for each of its keys,
/// publishing each as soon as it is ready.
fn restore_and_publish(hub: &Hub, c: &Captured, job: &mut ViewJob) {
    let (unit, frame, name, buf) = (c.unit, c.frame, job.name, &mut job.buf);
    let Some(map) = hub.catalog().map(name) else { return };
    let (w, h) = (map.geometry().width, map.geometry().height);
    // With `jpeg_from_planes`, JPEG only, at a width the planes give the RGB route's very bytes
    // for: restore straight into YUV 4:2:0 planes (the encoder then converts and downsamples
    // nothing).
    let planes = hub.catalog().jpeg_from_planes()
        && w % 16 == 0
        && job.keys.iter().all(|k| k.encoding != proto::Encoding::Rgb8);
    let fill = hub.catalog().fill();
    let ok = if planes {
        buf.resize(Yuv420Layout { width: w, height: h }.len(), 0);
        remap_yuv420(c.img, map.as_ref(), Interp::Bilinear, fill, buf)
    } else {
        buf.resize(3 * (w * h) as usize, 0);
        ImageMut::packed(w, h, PixelFormat::Rgb8, buf)
            .and_then(|mut dst| remap(c.img, map.as_ref(), Interp::Bilinear, fill, &mut dst))
    };
    if let Err(e) = ok {
        lock(&unit.capture).set(CaptureState::Error, format!("restoring {name}: {e}"));
        return;
    }
    let mut encoded: Vec<((proto::Encoding, u32), Bytes)> = Vec::new();
    for key in &job.keys {
        let variant = (key.encoding, key.quality);
        let data = match encoded.iter().find(|(v, _)| *v == variant) {
            Some((_, d)) => d.clone(),
            None => {
                let d = match key.encoding {
                    proto::Encoding::Rgb8 => Bytes::copy_from_slice(buf),
                    _ => match if planes {
                        encode_jpeg_yuv420(buf, w, h, key.quality)
                    } else {
                        encode_jpeg(buf, w, h, key.quality)
                    } {
                        Ok(d) => d,
                        Err(e) => {
                            lock(&unit.capture).set(CaptureState::Error, format!("JPEG: {e}"));
                            continue;
                        }
                    },
                };
                encoded.push((variant, d.clone()));
                d
            }
        };
        let latency = frame.captured.elapsed();
        hub.latency().record(latency.as_micros() as u64);
        hub.streams().publish(
            key,
            proto::Frame {
                sequence: frame.sequence,
                capture_unix_ns: frame.capture_unix_ns,
                server_latency_us: latency.as_micros() as u64,
                ..frame_of(key, name, c.reason, (w, h), data, proto::Signal::Live)
            },
        );
    }
}

/// Publishes the no-signal frame on every demanded key (instead of a stale image).
fn publish_no_signal(
    hub: &Hub,
    unit: usize,
    frames: &mut NoSignalFrames,
    signal: proto::Signal,
    last_sequence: u64,
) {
    let (active, reason) = hub.vehicle().active_at(unit, Instant::now());
    let unit = &hub.units()[unit];
    for key in hub.streams().demanded() {
        let name = if key.view == "auto" { active.as_str() } else { key.view.as_str() };
        // Each unit speaks for its own views only.
        if !unit.has_view(name) {
            continue;
        }
        let Some(map) = hub.catalog().map(name) else { continue };
        let (w, h) = (map.geometry().width, map.geometry().height);
        let Some(data) = frames.get(name, signal, &key, w, h) else { continue };
        hub.streams().publish(
            &key,
            proto::Frame {
                sequence: last_sequence,
                capture_unix_ns: unix_ns_now(),
                ..frame_of(&key, name, reason, (w, h), data, signal)
            },
        );
    }
}

/// Runs the unit's blind-spot monitor on `frame` with the vehicle's signals as of its capture.
fn monitor_frame(hub: &Hub, unit: usize, frame: &mirrorview_capture::Frame<'_>) {
    let Ok(img) = frame.image() else { return };
    let fr = match mirrorview_monitor::FrameRef::from_image(&img) {
        Ok(f) => f,
        Err(e) => {
            tracing::debug!("blind-spot monitor: frame {}: {e}", frame.sequence);
            return;
        }
    };
    let v = hub.vehicle().monitor_input(unit, frame.captured);
    hub.monitor().process(unit, frame.captured, frame.sequence, frame.capture_unix_ns, &fr, &v);
    hub.monitor_changed();
}

/// Shortest time between two no-signal publications of the same state.
const NO_SIGNAL_REPEAT: Duration = Duration::from_millis(100);

/// The capture thread: runs until `stop` is set. Each frame: the demanded keys are grouped by the
/// view they show (`auto` resolves to the active view), and the views are restored and encoded in
/// parallel (on `pool`), each published as soon as it is ready.
pub(crate) fn run(
    hub: Arc<Hub>,
    unit: usize,
    mut source: Box<dyn FrameSource>,
    stop: Arc<AtomicBool>,
    pool: &rayon::ThreadPool,
) {
    let u = &hub.units()[unit];
    // Restored RGB per view, reused frame after frame (the per-frame path allocates only the
    // encoded bytes it hands to clients).
    let mut scratch: HashMap<String, Vec<u8>> = u.views.iter().map(|k| (k.clone(), Vec::new())).collect();
    let mut last_seq: Option<u64> = None;
    let mut last_t: Option<Instant> = None;
    let mut no_signal = NoSignalFrames::default();
    let mut last_no_signal: Option<(proto::Signal, Instant)> = None;
    let drop_warning = mirrorview_can::Throttle::new(Duration::from_secs(10));
    while !stop.load(Ordering::Relaxed) {
        use mirrorview_capture::Error as E;
        // The source's description changes as a camera connects; read it while not running.
        let desc = (lock(&u.capture).state() != CaptureState::Running).then(|| source.describe());
        u.capture_loops.fetch_add(1, Ordering::Relaxed);
        let result = source.next_frame();
        // A fault: say so in the status and show clients the no-signal frame, never a stale one.
        let fault = match &result {
            Ok(f) if f.frozen => Some((
                proto::Signal::Frozen,
                CaptureState::Frozen,
                format!(
                    "{}: identical content frame after frame (the source's freeze_frames)",
                    desc.as_deref().unwrap_or("the source")
                ),
            )),
            Ok(_) => None,
            Err(E::BadFrame { .. }) => {
                u.frames_bad.fetch_add(1, Ordering::Relaxed);
                if let Err(e) = &result {
                    tracing::debug!("{e}");
                }
                continue;
            }
            Err(e @ E::NoCamera { .. }) => {
                Some((proto::Signal::NoCamera, CaptureState::NoCamera, e.to_string()))
            }
            Err(e @ E::Lost { .. }) => Some((proto::Signal::Lost, CaptureState::NoSignal, e.to_string())),
            Err(e @ E::Stalled { .. }) => {
                Some((proto::Signal::Stalled, CaptureState::Stalled, e.to_string()))
            }
            Err(e) => Some((proto::Signal::Lost, CaptureState::Error, e.to_string())),
        };
        if let Some((signal, state, detail)) = fault {
            if let Ok(f) = &result {
                u.frames_captured.fetch_add(1, Ordering::Relaxed);
                last_seq = Some(f.sequence);
            }
            lock(&u.capture).set(state, detail);
            // The monitor cannot see either: its sides turn unavailable now, not after stale_ms.
            if hub.monitor().enabled() {
                hub.monitor().no_signal(unit, last_seq.unwrap_or(0));
                hub.monitor_changed();
            }
            let due = last_no_signal.is_none_or(|(s, t)| s != signal || t.elapsed() >= NO_SIGNAL_REPEAT);
            if due {
                publish_no_signal(&hub, unit, &mut no_signal, signal, last_seq.unwrap_or(0));
                last_no_signal = Some((signal, Instant::now()));
            }
            if state == CaptureState::Error {
                // Sources that block on their own (V4L2) do not return plain errors.
                std::thread::sleep(Duration::from_millis(100));
            }
            continue;
        }
        let Ok(frame) = result else { continue };
        last_no_signal = None;
        u.frames_captured.fetch_add(1, Ordering::Relaxed);
        if let Some(prev) = last_seq {
            let gap = frame.sequence.saturating_sub(prev + 1);
            if gap > 0 {
                let total = u.source_dropped.fetch_add(gap, Ordering::Relaxed) + gap;
                drop_warning.warn(|held| {
                    tracing::warn!(
                        "unit {:?}: the source dropped {gap} frame(s) before frame {} ({total} so far; \
                         {held} more gaps since the last warning)",
                        u.name,
                        frame.sequence
                    )
                });
            }
        }
        last_seq = Some(frame.sequence);
        if let Some(t) = last_t {
            let dt = (frame.captured - t).as_secs_f64();
            if dt > 0.0 {
                let mut fps = lock(&u.capture_fps);
                *fps = if *fps == 0.0 { 1.0 / dt } else { 0.9 * *fps + 0.1 / dt };
            }
        }
        last_t = Some(frame.captured);
        if let Some(desc) = desc {
            *lock(&u.source_desc) = desc.clone();
            lock(&u.capture).set(CaptureState::Running, desc);
        }
        let (active, reason) = hub.vehicle().active_at(unit, frame.captured);
        // The blind-spot monitor reads every frame, watched or not.
        if hub.monitor().enabled() {
            monitor_frame(&hub, unit, &frame);
        }
        let keys = hub.streams().demanded();
        if keys.is_empty() {
            continue;
        }
        let img = match frame.image() {
            Ok(img) => img,
            Err(e) => {
                lock(&u.capture).set(CaptureState::Error, format!("frame {}: {e}", frame.sequence));
                continue;
            }
        };
        let mut jobs: Vec<ViewJob> = Vec::new();
        for key in &keys {
            let name = if key.view == "auto" { active.as_str() } else { key.view.as_str() };
            // Another unit's view: that unit's thread restores it from its own camera.
            if !u.has_view(name) {
                continue;
            }
            match jobs.iter_mut().find(|j| j.name == name) {
                Some(j) => j.keys.push(key),
                None => jobs.push(ViewJob {
                    name,
                    keys: vec![key],
                    buf: scratch.get_mut(name).map(std::mem::take).unwrap_or_default(),
                }),
            }
        }
        let captured = Captured { unit: u, frame: &frame, img: &img, reason };
        // On the service's pool (`[service] restore_threads`).
        pool.install(|| jobs.par_iter_mut().for_each(|job| restore_and_publish(&hub, &captured, job)));
        for job in jobs {
            if let Some(slot) = scratch.get_mut(job.name) {
                *slot = job.buf;
            }
        }
    }
}
