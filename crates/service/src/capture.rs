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
use crate::h264::{Encoded, H264};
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
    /// The camera's frame period (µs; 0 while unknown: from its nominal rate, else the measured
    /// one): an encode longer than it is late.
    period_us: u64,
}

/// One H.264 key's encoder, kept by the unit's capture thread while the key is demanded.
pub(crate) struct Encoder {
    enc: H264,
    /// The view it last encoded and its size: an `auto` key switching to another view starts
    /// again at an IDR (another size: a new encoder, a new SPS).
    view: String,
    size: (u32, u32),
    /// The (epoch, index) of its last publication: when the key's channel last published
    /// something else (another unit's frame of `auto`, a new channel), the stream restarts at an
    /// IDR.
    last: Option<(u64, u64)>,
    /// When it last made an IDR (client requests are honoured at most once per
    /// `min_idr_interval`).
    last_idr: Option<Instant>,
}

/// A key's encoder slot: `Err` once the encoder could not be made (said once in the log; the
/// key then gets no frames, and its clients mark their picture STALE).
pub(crate) type EncoderSlot = Result<Encoder, String>;

/// The encoder of `key` for a `name` frame of `w`×`h`, made or restarted as needed, with an IDR
/// asked for where the stream cannot go on.
fn encoder_for<'a>(
    hub: &Hub,
    slot: &'a mut Option<EncoderSlot>,
    key: &Key,
    name: &str,
    (w, h): (u32, u32),
) -> Option<&'a mut Encoder> {
    let fresh = match slot {
        Some(Ok(e)) => e.size != (w, h),
        Some(Err(_)) => return None,
        None => true,
    };
    if fresh {
        let made = H264::new(w, h, &hub.catalog().h264().config).map(|enc| Encoder {
            enc,
            view: name.to_owned(),
            size: (w, h),
            last: None,
            last_idr: None,
        });
        if let Err(e) = &made {
            tracing::error!("the H.264 stream of {} ({name}, {w}x{h}) cannot start: {e}", key.view);
        }
        *slot = Some(made);
    }
    let Some(Ok(e)) = slot else { return None };
    let streams = hub.streams();
    let broken = e.view != name || e.last.is_none() || streams.last(key) != e.last;
    let asked = e.last_idr.is_none_or(|t| t.elapsed() >= hub.catalog().h264().min_idr_interval)
        && streams.take_idr_request(key);
    if broken || asked {
        e.enc.request_idr();
    }
    if e.view != name {
        e.view = name.to_owned();
    }
    Some(e)
}

/// Encodes one frame of `key` (planes, or RGB8) with its encoder: the access unit (and whether it
/// is an IDR), and the encode time (µs) when it was late — longer than the camera's frame period
/// `period_us` (0 while unknown); records the time on the key's channel.
fn encode_h264(
    hub: &Hub,
    slot: &mut Option<EncoderSlot>,
    key: &Key,
    name: &str,
    size: (u32, u32),
    pixels: (&[u8], bool),
    period_us: u64,
) -> Option<(Encoded, Option<u64>)> {
    let e = encoder_for(hub, slot, key, name, size)?;
    let t = Instant::now();
    let (buf, planes) = pixels;
    let out = if planes { e.enc.encode_yuv420(buf) } else { e.enc.encode_rgb(buf) };
    let us = t.elapsed().as_micros() as u64;
    match out {
        Ok(out) => {
            let late = period_us > 0 && us > period_us;
            hub.streams().record_encode(key, us, late);
            if out.keyframe {
                e.last_idr = Some(Instant::now());
            }
            Some((out, late.then_some(us)))
        }
        Err(err) => {
            tracing::error!("H.264 encoding of {name} for {}: {err}", key.view);
            None
        }
    }
}

/// One view to restore from a frame: the keys that show it, its buffer (RGB8, or YUV 4:2:0
/// planes when no key wants RGB8 and the planes give the same bytes; reused frame after frame)
/// and its H.264 keys' encoders (taken from the capture thread for the frame).
struct ViewJob<'a> {
    name: &'a str,
    keys: Vec<&'a Key>,
    buf: Vec<u8>,
    encoders: Vec<(Key, Option<EncoderSlot>)>,
    /// The longest H.264 encode of this frame that took longer than the frame period (µs).
    late_us: Option<u64>,
}

/// Restores `job`'s view from `c` into its buffer and encodes it for each of its keys,
/// publishing each as soon as it is ready.
fn restore_and_publish(hub: &Hub, c: &Captured, job: &mut ViewJob) {
    // JPEG and RGB8 first: an H.264 encode (the slower, ~5 ms at 720p against JPEG's ~2.5)
    // does not hold back the view's other keys.
    job.keys.sort_by_key(|k| k.encoding == proto::Encoding::H264);
    let (unit, frame, name, buf) = (c.unit, c.frame, job.name, &mut job.buf);
    let Some(map) = hub.catalog().map(name) else { return };
    let (w, h) = (map.geometry().width, map.geometry().height);
    // Straight into YUV 4:2:0 planes (the encoders then convert and downsample nothing) when
    // no key wants RGB8 and the planes give every key the RGB route's very bytes: H.264 only
    // (its encoder converts RGB8 to these planes anyway), or with `jpeg_from_planes` at a width
    // that is a multiple of 16 (libjpeg-turbo's planes route).
    let no_rgb = job.keys.iter().all(|k| k.encoding != proto::Encoding::Rgb8);
    let h264_only = job.keys.iter().all(|k| k.encoding == proto::Encoding::H264);
    let planes = no_rgb
        && if h264_only { w % 2 == 0 && h % 2 == 0 } else { hub.catalog().jpeg_from_planes() && w % 16 == 0 };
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
        let mut keyframe = true;
        let data = match encoded.iter().find(|(v, _)| *v == variant) {
            Some((_, d)) if key.encoding != proto::Encoding::H264 => d.clone(),
            _ => {
                let d = match key.encoding {
                    proto::Encoding::Rgb8 => Bytes::copy_from_slice(buf),
                    proto::Encoding::H264 => {
                        let Some((_, slot)) = job.encoders.iter_mut().find(|(k, _)| k == *key) else {
                            continue;
                        };
                        let Some((out, late)) =
                            encode_h264(hub, slot, key, name, (w, h), (buf, planes), c.period_us)
                        else {
                            continue;
                        };
                        job.late_us = job.late_us.max(late);
                        keyframe = out.keyframe;
                        out.data
                    }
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
                if key.encoding != proto::Encoding::H264 {
                    encoded.push((variant, d.clone()));
                }
                d
            }
        };
        let latency = frame.captured.elapsed();
        hub.latency().record(latency.as_micros() as u64);
        let published = hub.streams().publish(
            key,
            proto::Frame {
                sequence: frame.sequence,
                capture_unix_ns: frame.capture_unix_ns,
                server_latency_us: latency.as_micros() as u64,
                keyframe,
                ..frame_of(key, name, c.reason, (w, h), data, proto::Signal::Live)
            },
        );
        if key.encoding == proto::Encoding::H264 {
            if let Some((_, Some(Ok(e)))) = job.encoders.iter_mut().find(|(k, _)| k == *key) {
                e.last = published;
            }
        }
    }
}

/// Publishes the no-signal frame on every demanded key (instead of a stale image); H.264 keys
/// get it through their own encoders, in the same stream.
fn publish_no_signal(
    hub: &Hub,
    unit: usize,
    frames: &mut NoSignalFrames,
    encoders: &mut HashMap<Key, Option<EncoderSlot>>,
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
        let (data, keyframe) = if key.encoding == proto::Encoding::H264 {
            let slot = encoders.entry(key.clone()).or_default();
            let rgb = frames.rgb(name, signal, w, h);
            let Some((out, _)) = encode_h264(hub, slot, &key, name, (w, h), (rgb, false), 0) else {
                continue;
            };
            (out.data, out.keyframe)
        } else {
            let Some(data) = frames.get(name, signal, &key, w, h) else { continue };
            (data, true)
        };
        let published = hub.streams().publish(
            &key,
            proto::Frame {
                sequence: last_sequence,
                capture_unix_ns: unix_ns_now(),
                keyframe,
                ..frame_of(&key, name, reason, (w, h), data, signal)
            },
        );
        if let Some(Some(Ok(e))) = encoders.get_mut(&key) {
            e.last = published;
        }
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
    // The H.264 keys' encoders (made when a key is first demanded, dropped when nobody watches
    // it any more), and the warning when one takes longer than the frame period.
    let mut encoders: HashMap<Key, Option<EncoderSlot>> = HashMap::new();
    let late_warning = mirrorview_can::Throttle::new(Duration::from_secs(10));
    let mut late_count = 0u64;
    while !stop.load(Ordering::Relaxed) {
        use mirrorview_capture::Error as E;
        // The source's description changes as a camera connects; read it while not running.
        let desc = (lock(&u.capture).state() != CaptureState::Running).then(|| source.describe());
        u.capture_loops.fetch_add(1, Ordering::Relaxed);
        // The camera's own rate (what it delivers when nothing holds the loop back): an encode
        // longer than its period cannot keep up. (The measured rate would not do: a slow encode
        // slows the loop, the camera's frames then drop, and the period measured grows with it.)
        let nominal_fps = source.fps();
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
                let keys = hub.streams().demanded();
                encoders.retain(|k, _| keys.contains(k));
                publish_no_signal(&hub, unit, &mut no_signal, &mut encoders, signal, last_seq.unwrap_or(0));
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
        encoders.retain(|k, _| keys.contains(k));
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
            let j = match jobs.iter().position(|j| j.name == name) {
                Some(k) => &mut jobs[k],
                None => {
                    jobs.push(ViewJob {
                        name,
                        keys: Vec::new(),
                        buf: scratch.get_mut(name).map(std::mem::take).unwrap_or_default(),
                        encoders: Vec::new(),
                        late_us: None,
                    });
                    let k = jobs.len() - 1;
                    &mut jobs[k]
                }
            };
            j.keys.push(key);
            if key.encoding == proto::Encoding::H264 {
                j.encoders.push((key.clone(), encoders.remove(key).unwrap_or_default()));
            }
        }
        let fps = if nominal_fps > 0.0 { nominal_fps } else { *lock(&u.capture_fps) };
        let period_us = if fps > 0.0 { (1e6 / fps) as u64 } else { 0 };
        let captured = Captured { unit: u, frame: &frame, img: &img, reason, period_us };
        // On the service's pool (`[service] restore_threads`).
        pool.install(|| jobs.par_iter_mut().for_each(|job| restore_and_publish(&hub, &captured, job)));
        for job in jobs {
            if let Some(us) = job.late_us {
                late_count += 1;
                late_warning.warn(|held| {
                    tracing::warn!(
                        "unit {:?}: an H.264 encode of {} took {:.1} ms, longer than the camera's frame \
                         period ({:.1} ms): the encoder is not keeping up and the capture loop falls \
                         behind the camera ({late_count} late frames so far, {held} since the last \
                         warning; GetStatus streams[].encodes_late per stream); a lower \
                         [service.h264] bitrate_kbps or effort = \"low\" costs less",
                        u.name,
                        job.name,
                        us as f64 / 1e3,
                        period_us as f64 / 1e3,
                    )
                });
            }
            for (k, slot) in job.encoders {
                encoders.insert(k, slot);
            }
            if let Some(slot) = scratch.get_mut(job.name) {
                *slot = job.buf;
            }
        }
    }
}
