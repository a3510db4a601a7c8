//! V4L2 capture on the `v4l` crate: device lookup, format negotiation, mmap streaming, and the
//! reconnect / stall / freeze handling a camera monitor needs.

use std::io;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use mirrorview_restore::PixelFormat;
use v4l::buffer::{Flags, Type};
use v4l::capability::Flags as CapFlags;
use v4l::framesize::FrameSizeEnum;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::prelude::*;
use v4l::video::Capture;
use v4l::{Format, FourCC};

use crate::camera::{decode_mjpeg, CameraSpec, CaptureFormat, DeviceSel};
use crate::error::{Error, Result};
use crate::negotiate::{choose, Choice, FreezeDetector, Interval, Mode, Rates, SequenceMap};
use crate::source::{unix_ns, Frame, FrameSource};

/// One camera as `mirrorview devices` lists it.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DeviceInfo {
    /// Device node.
    pub path: PathBuf,
    /// Card name.
    pub card: String,
    /// Driver.
    pub driver: String,
    /// Bus info.
    pub bus: String,
    /// Every (format, size) with its rates, in the driver's order.
    pub modes: Vec<Mode>,
}

/// Every video-capture node under /dev (nodes without capture formats, such as UVC metadata
/// nodes, are left out), sorted by path.
pub fn list_devices() -> Vec<DeviceInfo> {
    let mut nodes: Vec<PathBuf> =
        v4l::context::enum_devices().into_iter().map(|n| n.path().to_owned()).collect();
    nodes.sort_by_key(|p| {
        let s = p.display().to_string();
        let digits: String = s.chars().rev().take_while(char::is_ascii_digit).collect();
        (digits.chars().rev().collect::<String>().parse::<u32>().unwrap_or(u32::MAX), s)
    });
    nodes.iter().filter_map(|p| describe_device(p).ok()).filter(|d| !d.modes.is_empty()).collect()
}

/// Card, driver, bus and capture modes of one node.
pub fn describe_device(path: &Path) -> io::Result<DeviceInfo> {
    let dev = Device::with_path(path)?;
    let caps = dev.query_caps()?;
    let modes =
        if caps.capabilities.contains(CapFlags::VIDEO_CAPTURE) { modes(&dev, None)? } else { Vec::new() };
    Ok(DeviceInfo { path: path.to_owned(), card: caps.card, driver: caps.driver, bus: caps.bus, modes })
}

fn fraction(f: v4l::Fraction) -> Interval {
    Interval { num: f.numerator, den: f.denominator }
}

fn rates(dev: &Device, code: FourCC, w: u32, h: u32) -> io::Result<Rates> {
    let mut intervals = Vec::new();
    for fi in dev.enum_frameintervals(code, w, h)? {
        match fi.interval {
            v4l::frameinterval::FrameIntervalEnum::Discrete(f) => intervals.push(fraction(f)),
            v4l::frameinterval::FrameIntervalEnum::Stepwise(s) => {
                return Ok(Rates::Range { min: fraction(s.min), max: fraction(s.max) })
            }
        }
    }
    Ok(Rates::Discrete { intervals })
}

/// The device's capture modes. Stepwise sizes are listed at their bounds, and at `want` when
/// it fits their steps (so a negotiation sees the wanted size).
fn modes(dev: &Device, want: Option<(u32, u32)>) -> io::Result<Vec<Mode>> {
    let mut out = Vec::new();
    for desc in dev.enum_formats()? {
        let code = desc.fourcc;
        let name = code
            .str()
            .map(|s| s.trim_end().to_owned())
            .unwrap_or_else(|_| format!("{:08x}", u32::from(code)));
        let format = CaptureFormat::from_fourcc(code.repr);
        let mut push = |w: u32, h: u32| -> io::Result<()> {
            let rates = rates(dev, code, w, h).unwrap_or(Rates::Discrete { intervals: Vec::new() });
            out.push(Mode { fourcc: name.clone(), format, width: w, height: h, rates });
            Ok(())
        };
        for fs in dev.enum_framesizes(code).unwrap_or_default() {
            match fs.size {
                FrameSizeEnum::Discrete(d) => push(d.width, d.height)?,
                FrameSizeEnum::Stepwise(s) => {
                    push(s.min_width, s.min_height)?;
                    if let Some((w, h)) = want {
                        let fits = |v: u32, lo: u32, hi: u32, step: u32| {
                            (lo..=hi).contains(&v) && (step == 0 || (v - lo) % step == 0)
                        };
                        if fits(w, s.min_width, s.max_width, s.step_width)
                            && fits(h, s.min_height, s.max_height, s.step_height)
                            && (w, h) != (s.min_width, s.min_height)
                        {
                            push(w, h)?;
                        }
                    }
                    if (s.max_width, s.max_height) != (s.min_width, s.min_height) {
                        push(s.max_width, s.max_height)?;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Finds the node a selector names.
fn find_device(sel: &DeviceSel) -> std::result::Result<PathBuf, String> {
    let all = || {
        v4l::context::enum_devices()
            .into_iter()
            .filter_map(|n| {
                let dev = Device::with_path(n.path()).ok()?;
                let caps = dev.query_caps().ok()?;
                // Capture nodes only (a UVC camera's metadata node has the same card and bus).
                let capture = dev.enum_formats().map(|f| !f.is_empty()).unwrap_or(false);
                capture.then(|| (n.path().to_owned(), caps.card, caps.bus))
            })
            .collect::<Vec<_>>()
    };
    let listing = |v: &[(PathBuf, String, String)]| {
        if v.is_empty() {
            "no capture devices are present".to_owned()
        } else {
            let l: Vec<String> =
                v.iter().map(|(p, c, b)| format!("{} (card {c:?}, bus {b:?})", p.display())).collect();
            format!("present: {}", l.join(", "))
        }
    };
    match sel {
        DeviceSel::Path(p) => {
            if p.exists() {
                Ok(p.clone())
            } else {
                Err(format!("{} does not exist", p.display()))
            }
        }
        DeviceSel::Card(name) => {
            let v = all();
            if let Some((p, _, _)) = v.iter().find(|(_, c, _)| c == name) {
                return Ok(p.clone());
            }
            let lower = name.to_lowercase();
            let hits: Vec<_> = v.iter().filter(|(_, c, _)| c.to_lowercase().contains(&lower)).collect();
            match hits.as_slice() {
                [(p, _, _)] => Ok(p.clone()),
                [] => Err(format!("no camera with card name {name:?}; {}", listing(&v))),
                _ => Err(format!("card name {name:?} matches several cameras; {}", listing(&v))),
            }
        }
        DeviceSel::Bus(bus) => {
            let v = all();
            v.iter()
                .find(|(_, _, b)| b == bus)
                .map(|(p, _, _)| p.clone())
                .ok_or_else(|| format!("no camera on bus {bus:?}; {}", listing(&v)))
        }
    }
}

/// What a failed connection attempt means.
enum ConnectError {
    /// Not there (yet): retry.
    Missing(String),
    /// There but unusable as configured (formats, permissions): retry slowly, and report.
    Unusable(String),
}

/// An open, streaming camera.
struct Live {
    path: PathBuf,
    card: String,
    choice: Choice,
    stride: usize,
    stream: Stream<'static>,
    /// `next` has been called once (STREAMON done, buffers queued).
    started: bool,
    // Declared after the stream: dropped after it (the stream unmaps and frees the buffers).
    _dev: Device,
}

fn connect(spec: &CameraSpec, size: (u32, u32)) -> std::result::Result<Live, ConnectError> {
    let path = find_device(&spec.device).map_err(ConnectError::Missing)?;
    let dev = Device::with_path(&path).map_err(|e| match e.kind() {
        io::ErrorKind::NotFound => ConnectError::Missing(format!("{}: {e}", path.display())),
        _ => ConnectError::Unusable(format!("opening {}: {e}", path.display())),
    })?;
    let unusable =
        |what: &str, e: io::Error| ConnectError::Unusable(format!("{}: {what}: {e}", path.display()));
    let caps = dev.query_caps().map_err(|e| unusable("VIDIOC_QUERYCAP", e))?;
    if !caps.capabilities.contains(CapFlags::VIDEO_CAPTURE)
        || !caps.capabilities.contains(CapFlags::STREAMING)
    {
        return Err(ConnectError::Unusable(format!(
            "{} ({}) is not a streaming video-capture device",
            path.display(),
            caps.card
        )));
    }
    let modes = modes(&dev, Some(size)).map_err(|e| unusable("enumerating formats", e))?;
    let choice = choose(&modes, spec.format, size, spec.fps)
        .map_err(|why| ConnectError::Unusable(format!("{} ({}): {why}", path.display(), caps.card)))?;
    let want = Format::new(choice.width, choice.height, FourCC::new(&choice.format.fourcc()));
    let got = dev.set_format(&want).map_err(|e| unusable("VIDIOC_S_FMT", e))?;
    if (got.width, got.height, got.fourcc) != (want.width, want.height, want.fourcc) {
        return Err(ConnectError::Unusable(format!(
            "{}: asked for {} {}x{}, the driver set {} {}x{}",
            path.display(),
            choice.format,
            want.width,
            want.height,
            got.fourcc,
            got.width,
            got.height
        )));
    }
    let params =
        v4l::video::capture::Parameters::new(v4l::Fraction::new(choice.interval.num, choice.interval.den));
    let set = dev.set_params(&params).map_err(|e| unusable("VIDIOC_S_PARM", e))?;
    let choice = Choice { interval: fraction(set.interval), ..choice };
    let bpp = match choice.format {
        CaptureFormat::Yuyv => 2,
        CaptureFormat::Rgb24 => 3,
        CaptureFormat::Grey => 1,
        CaptureFormat::Mjpeg => 0,
    };
    let stride = if bpp == 0 { 0 } else { (got.stride as usize).max(bpp * choice.width as usize) };
    let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, spec.buffers)
        .map_err(|e| unusable("allocating mmap buffers (VIDIOC_REQBUFS)", e))?;
    stream.set_timeout(Duration::from_millis(u64::from(spec.stall_ms)));
    Ok(Live { path, card: caps.card, choice, stride, stream, started: false, _dev: dev })
}

/// Closes a camera; the `v4l` crate panics on unmap errors other than ENODEV while dropping, so
/// a device that vanished in an unexpected way cannot take the capture thread down with it.
fn close(live: Live) {
    if catch_unwind(AssertUnwindSafe(move || drop(live))).is_err() {
        tracing::warn!("v4l2: releasing the buffers of a lost device failed; continuing");
    }
}

/// First wait between connection attempts; doubles up to [`RETRY_MAX`].
const RETRY_MIN: Duration = Duration::from_millis(100);
/// Longest wait between connection attempts.
const RETRY_MAX: Duration = Duration::from_secs(1);
/// `POLLIN` (Linux): a buffer is ready to dequeue.
const POLLIN: i16 = 0x001;
/// A stall this many times `stall_ms` long closes and reopens the device.
const REOPEN_AFTER_STALLS: u32 = 3;

/// A V4L2 camera: mmap streaming, reconnecting with backoff when the device is missing or goes
/// away, reporting stalls and frozen images. YUYV and RGB24 frames are lent straight from the
/// mmap buffer; MJPEG is decoded by libjpeg-turbo and GREY expanded to RGB, into one reused
/// buffer.
///
/// `next_frame` returns: a frame; or [`Error::NoCamera`] (not present or not usable; it waited
/// the backoff), [`Error::Lost`] (gone mid-stream; the next call reconnects), [`Error::Stalled`]
/// (no frame for `stall_ms`), [`Error::BadFrame`] (a buffer flagged as corrupt or that does not
/// decode; skipped, the next call continues).
pub struct V4l2Source {
    spec: CameraSpec,
    size: (u32, u32),
    live: Option<Live>,
    retry: Duration,
    stalled_for: u32,
    desc: String,
    fps: f64,
    sequence: SequenceMap,
    freeze: FreezeDetector,
    rgb: Vec<u8>,
    decoder: Option<turbojpeg::Decompressor>,
    reconnects: u64,
    reopen: bool,
}

impl V4l2Source {
    /// Opens the camera `spec` names at `size` (the spec's size wins when it has one). A camera
    /// that is not there yet is not an error: the source retries on every `next_frame`. A camera
    /// that is there but cannot capture what is asked is an error listing what it offers.
    pub fn open(spec: &CameraSpec, size: Option<(u32, u32)>) -> Result<Self> {
        let bad = |why: String| Error::BadSpec { spec: spec.to_string(), why };
        let size = match spec.size.or(size) {
            Some(s) => s,
            // No size asked for: the one the device is set to now (it must be there to ask).
            None => {
                let path =
                    find_device(&spec.device).map_err(|why| bad(format!("{why} (and no size=WxH given)")))?;
                let fmt = Device::with_path(&path)
                    .and_then(|d| d.format())
                    .map_err(|e| bad(format!("{}: reading the current format: {e}", path.display())))?;
                (fmt.width, fmt.height)
            }
        };
        let mut s = V4l2Source {
            spec: spec.clone(),
            size,
            live: None,
            retry: RETRY_MIN,
            stalled_for: 0,
            desc: String::new(),
            fps: spec.fps.unwrap_or(30.0),
            sequence: SequenceMap::default(),
            freeze: FreezeDetector::default(),
            rgb: Vec::new(),
            decoder: None,
            reconnects: 0,
            reopen: false,
        };
        match connect(&s.spec, size) {
            Ok(live) => s.went_live(live),
            Err(ConnectError::Missing(why)) => {
                tracing::warn!("{}: no camera yet ({why}); retrying", s.spec);
                s.desc = format!("{} (not connected: {why})", s.spec);
            }
            Err(ConnectError::Unusable(why)) => return Err(bad(why)),
        }
        Ok(s)
    }

    fn went_live(&mut self, live: Live) {
        let c = live.choice;
        self.fps = c.interval.fps();
        self.desc = format!(
            "{} ({} \"{}\", {} {}x{} at {} fps, {} buffers)",
            self.spec,
            live.path.display(),
            live.card,
            c.format,
            c.width,
            c.height,
            (self.fps * 1000.0).round() / 1000.0,
            self.spec.buffers
        );
        tracing::info!("capturing from {}", self.desc);
        self.sequence.restart();
        self.freeze.reset();
        self.retry = RETRY_MIN;
        self.stalled_for = 0;
        self.live = Some(live);
    }

    /// Connections made after the first (reconnects after a loss or a long stall).
    pub fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// The format in use, when connected.
    pub fn format(&self) -> Option<CaptureFormat> {
        self.live.as_ref().map(|l| l.choice.format)
    }

    fn lose(&mut self) {
        if let Some(l) = self.live.take() {
            close(l);
        }
    }

    fn try_connect(&mut self) -> Result<()> {
        match connect(&self.spec, self.size) {
            Ok(live) => {
                self.reconnects += 1;
                self.went_live(live);
                Ok(())
            }
            Err(ConnectError::Missing(why) | ConnectError::Unusable(why)) => {
                std::thread::sleep(self.retry);
                let retry_ms = self.retry.as_millis() as u64;
                self.retry = (self.retry * 2).min(RETRY_MAX);
                Err(Error::NoCamera { device: self.spec.to_string(), why, retry_ms })
            }
        }
    }
}

/// One more stall period without a frame; a long stall closes and reopens the device. (Fields, not
/// `&mut self`: the caller holds a borrow of the stream.)
fn stalled(stalled_for: &mut u32, reopen: &mut bool, stall_ms: u32, device: String) -> Error {
    *stalled_for += 1;
    let ms = u64::from(*stalled_for) * u64::from(stall_ms);
    if *stalled_for >= REOPEN_AFTER_STALLS {
        tracing::warn!("{device}: no frame for {ms} ms; reopening the device");
        *reopen = true;
    }
    Error::Stalled { device, ms }
}

/// Monotonic-clock age of a V4L2 timestamp (`CLOCK_MONOTONIC`, as `Instant` uses on Linux).
fn age(ts: v4l::timestamp::Timestamp) -> Option<Duration> {
    let now = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    let now_ns = i128::from(now.tv_sec) * 1_000_000_000 + i128::from(now.tv_nsec);
    let ts_ns = i128::from(ts.sec) * 1_000_000_000 + i128::from(ts.usec) * 1000;
    let d = now_ns - ts_ns;
    // A timestamp in the future or older than 10 s is not a capture time.
    (0..10_000_000_000).contains(&d).then(|| Duration::from_nanos(d as u64))
}

impl FrameSource for V4l2Source {
    fn describe(&self) -> String {
        self.desc.clone()
    }
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn fps(&self) -> f64 {
        self.fps
    }
    fn next_frame(&mut self) -> Result<Frame<'_>> {
        if self.reopen {
            self.reopen = false;
            self.lose();
        }
        if self.live.is_none() {
            self.try_connect()?;
        }
        let device = self.spec.to_string();
        let Some(live) = self.live.as_mut() else { unreachable!("connected above") };
        // Wait for a frame ourselves once streaming: the `v4l` crate's `next` re-queues the last
        // buffer before it waits, which after a time-out would queue it twice (EINVAL).
        if live.started {
            match live.stream.handle().poll(POLLIN, self.spec.stall_ms as i32) {
                Ok(0) => {
                    return Err(stalled(&mut self.stalled_for, &mut self.reopen, self.spec.stall_ms, device))
                }
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {
                    return Err(Error::BadFrame { device, why: "interrupted while waiting; retrying".into() })
                }
                Err(e) => {
                    self.reopen = true;
                    return Err(Error::Lost { device, why: format!("poll: {e}") });
                }
            }
        }
        // The error arms only touch fields other than `live` (the frame borrows it); a lost device
        // is closed at the start of the next call.
        let first = !live.started;
        live.started = true;
        let (buf, meta) = match live.stream.next() {
            Ok(x) => x,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                self.reopen = true;
                if !first {
                    // After the first frame we poll before dequeuing, so the driver said a buffer
                    // was ready and then had none: its fault, not a stall. Reopen.
                    tracing::warn!("{device}: the driver signalled a frame, then timed out dequeuing it");
                    return Err(Error::Lost {
                        device,
                        why: format!("the driver signalled a frame ready, then timed out dequeuing it ({e})"),
                    });
                }
                // The first frame after STREAMON waits inside `next`: a stall; start over.
                return Err(stalled(&mut self.stalled_for, &mut self.reopen, self.spec.stall_ms, device));
            }
            Err(e) => {
                tracing::warn!("{device}: lost: {e}");
                self.reopen = true;
                return Err(Error::Lost { device, why: e.to_string() });
            }
        };
        self.stalled_for = 0;
        let (captured, capture_unix_ns) = {
            let monotonic = meta.flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC;
            let now = Instant::now();
            let unix = unix_ns();
            match age(meta.timestamp).filter(|_| monotonic) {
                Some(a) => (now.checked_sub(a).unwrap_or(now), unix.saturating_sub(a.as_nanos() as u64)),
                None => (now, unix),
            }
        };
        let c = live.choice;
        let used = (meta.bytesused as usize).min(buf.len());
        if meta.flags.contains(Flags::ERROR) {
            return Err(Error::BadFrame { device, why: "the driver flagged the buffer as corrupt".into() });
        }
        let sequence = self.sequence.next(meta.sequence);
        let (w, h) = (c.width, c.height);
        let raw_len = if c.format == CaptureFormat::Mjpeg {
            used
        } else {
            live.stride * (h as usize - 1) + w as usize * bpp(c.format)
        };
        if used < raw_len || raw_len == 0 {
            return Err(Error::BadFrame {
                device,
                why: format!("{used} bytes in the buffer, a {}x{} {} frame needs {raw_len}", w, h, c.format),
            });
        }
        let repeats = if self.spec.freeze_frames > 0 { self.freeze.feed(&buf[..raw_len]) } else { 0 };
        let frozen = self.spec.freeze_frames > 0 && repeats + 1 >= self.spec.freeze_frames;
        let frame = |format: PixelFormat, stride: usize, data| Frame {
            sequence,
            captured,
            capture_unix_ns,
            width: w,
            height: h,
            stride,
            format,
            data,
            frozen,
        };
        match c.format {
            CaptureFormat::Yuyv => Ok(frame(PixelFormat::Yuyv, live.stride, &buf[..raw_len])),
            CaptureFormat::Rgb24 => Ok(frame(PixelFormat::Rgb8, live.stride, &buf[..raw_len])),
            CaptureFormat::Grey => {
                self.rgb.resize(3 * (w * h) as usize, 0);
                for (y, row) in self.rgb.chunks_exact_mut(3 * w as usize).enumerate() {
                    let src = &buf[y * live.stride..][..w as usize];
                    for (d, &g) in row.chunks_exact_mut(3).zip(src) {
                        d.fill(g);
                    }
                }
                Ok(frame(PixelFormat::Rgb8, 3 * w as usize, &self.rgb))
            }
            CaptureFormat::Mjpeg => {
                decode_mjpeg(&mut self.decoder, &buf[..used], w, h, &mut self.rgb)
                    .map_err(|why| Error::BadFrame { device, why })?;
                Ok(frame(PixelFormat::Rgb8, 3 * w as usize, &self.rgb))
            }
        }
    }
}

fn bpp(f: CaptureFormat) -> usize {
    match f {
        CaptureFormat::Yuyv => 2,
        CaptureFormat::Rgb24 => 3,
        CaptureFormat::Grey | CaptureFormat::Mjpeg => 1,
    }
}
