//! The frame-source trait and the still, sequence and simulation sources.

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use mirrorview_restore::{ImageRef, PixelFormat};

use crate::camera::CameraSpec;
use crate::error::{Error, Result};
use crate::pacer::Pacer;

/// Most bytes a pre-rendered simulation or a sequence may hold in memory.
pub const MAX_PRELOAD_BYTES: usize = 512 << 20;

/// One captured frame. Its bytes are lent by the source until the next `next_frame` call (a V4L2
/// source lends its mmap buffer the same way), so nothing is copied on the way to the restore.
#[derive(Clone, Copy, Debug)]
pub struct Frame<'a> {
    /// Source sequence number (gaps = frames the source dropped).
    pub sequence: u64,
    /// Monotonic instant of capture.
    pub captured: Instant,
    /// Wall-clock capture time, ns since the Unix epoch.
    pub capture_unix_ns: u64,
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Bytes per row.
    pub stride: usize,
    /// Layout.
    pub format: PixelFormat,
    /// The pixels.
    pub data: &'a [u8],
    /// The source saw identical content for its configured number of frames in a row (a stale
    /// image; only sources that check, the V4L2 one, set it).
    pub frozen: bool,
}

impl<'a> Frame<'a> {
    /// The frame as an image for the restore kernels.
    pub fn image(&self) -> mirrorview_restore::Result<ImageRef<'a>> {
        ImageRef::new(self.width, self.height, self.stride, self.format, self.data)
    }
}

/// A source of frames, paced by itself (a camera delivers at its rate; file and simulated
/// sources sleep to their configured rate).
pub trait FrameSource: Send {
    /// A short description for status and logs.
    fn describe(&self) -> String;
    /// Frame size.
    fn size(&self) -> (u32, u32);
    /// Nominal frames per second.
    fn fps(&self) -> f64;
    /// Blocks until the next frame and lends it.
    fn next_frame(&mut self) -> Result<Frame<'_>>;
}

pub(crate) fn unix_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// The capture instant on both clocks, taken together.
pub(crate) fn stamp(captured: Instant) -> (Instant, u64) {
    (captured, unix_ns())
}

pub(crate) fn rgb_frame(
    sequence: u64,
    (captured, capture_unix_ns): (Instant, u64),
    w: u32,
    h: u32,
    data: &[u8],
) -> Frame<'_> {
    Frame {
        sequence,
        captured,
        capture_unix_ns,
        width: w,
        height: h,
        stride: 3 * w as usize,
        format: PixelFormat::Rgb8,
        data,
        frozen: false,
    }
}

fn read_rgb(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let img = image::open(path)
        .map_err(|e| Error::Image { path: path.display().to_string(), why: e.to_string() })?
        .into_rgb8();
    let (w, h) = img.dimensions();
    Ok((w, h, img.into_raw()))
}

/// Where frames come from, as written in a config or on the command line:
/// `still:PATH[@FPS][,stall_after=N[,stall_ms=MS]]`, `dir:PATH[@FPS][,…]` (PNG/JPEG files in
/// name order; `stall_after`: a camera that stops after N frames, reporting a stall every
/// `stall_ms`, default 1000 — for tests of what clients see), `sim:SCENE[@prerender][,yuyv][,phase_ms=P]`
/// (`@yuyv` alone too: YUYV frames, as a USB camera delivers; `phase_ms`: where in the frame
/// period its frames fall on the process's shared grid, so that two simulated cameras keep a
/// known phase, default 0: aligned),
/// `v4l2:DEVICE[@KEY=VALUE,...]` (a camera; see [`CameraSpec`]).
#[derive(Clone, Debug, PartialEq)]
pub enum SourceSpec {
    /// One image, looped.
    Still {
        /// Image file.
        path: PathBuf,
        /// Frames per second.
        fps: f64,
        /// Stop after this many frames, as a stalled camera does.
        stall: Option<Stall>,
    },
    /// The images of a directory, in name order, looped.
    Sequence {
        /// Directory.
        dir: PathBuf,
        /// Frames per second.
        fps: f64,
        /// Stop after this many frames, as a stalled camera does.
        stall: Option<Stall>,
    },
    /// A simulated scene at its own fps, looped over its duration.
    Sim {
        /// Scene file.
        scene: PathBuf,
        /// Render every frame once up front (bounded by `MAX_PRELOAD_BYTES`) instead of live.
        prerender: bool,
        /// Deliver YUYV 4:2:2 frames, as a USB camera does (BT.601, the conversion
        /// `mirrorview_restore::color::yuyv_from_rgb`), instead of RGB8.
        yuyv: bool,
        /// Where in the frame period the frames fall (ms, below the period): every simulated
        /// camera's frames are on one grid of the process, shifted by this.
        phase_ms: f64,
    },
    /// A V4L2 camera.
    Camera(CameraSpec),
}

/// A simulated stall of a file source: after `after` frames no more come, and each call reports
/// [`Error::Stalled`] after waiting `ms` (as a V4L2 source's `stall_ms` does).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stall {
    /// Frames delivered before the stall.
    pub after: u64,
    /// How long each call waits before reporting it (ms).
    pub ms: u64,
}

impl SourceSpec {
    /// Parses a source description.
    pub fn parse(spec: &str) -> Result<Self> {
        let bad = |why: &str| Error::BadSpec { spec: spec.to_owned(), why: why.to_owned() };
        let (kind, rest) = spec
            .split_once(':')
            .ok_or_else(|| bad("expected KIND:PATH with KIND still, dir, sim or v4l2"))?;
        if kind == "v4l2" {
            return CameraSpec::parse(rest).map(SourceSpec::Camera);
        }
        let (path, opt) = match rest.rsplit_once('@') {
            Some((p, o)) => (p, Some(o)),
            None => (rest, None),
        };
        if path.is_empty() {
            return Err(bad("the path is empty"));
        }
        // A file source's options: FPS, then stall_after=N and stall_ms=MS.
        let file_opts = |o: Option<&str>| -> Result<(f64, Option<Stall>)> {
            let mut items = o.into_iter().flat_map(|o| o.split(','));
            let fps = match items.next() {
                None => 30.0,
                Some(v) => match v.parse::<f64>() {
                    Ok(f) if f.is_finite() && f > 0.0 && f <= 1000.0 => f,
                    _ => return Err(bad("the frame rate after @ must be a number in (0, 1000]")),
                },
            };
            let (mut after, mut ms) = (None, 1000u64);
            for item in items {
                let int = |v: &str, lo: u64, hi: u64, what: &str| -> Result<u64> {
                    v.parse::<u64>()
                        .ok()
                        .filter(|n| (lo..=hi).contains(n))
                        .ok_or_else(|| bad(&format!("{what} = {v:?}: must be an integer in {lo}..={hi}")))
                };
                match item.split_once('=') {
                    Some(("stall_after", v)) => after = Some(int(v, 0, u64::MAX, "stall_after")?),
                    Some(("stall_ms", v)) => ms = int(v, 50, 60_000, "stall_ms")?,
                    _ => {
                        return Err(bad(&format!(
                        "unknown option {item:?} (a file source takes @FPS[,stall_after=N[,stall_ms=MS]])"
                    )))
                    }
                }
            }
            if after.is_none() && ms != 1000 {
                return Err(bad("stall_ms needs stall_after"));
            }
            Ok((fps, after.map(|after| Stall { after, ms })))
        };
        match kind {
            "still" => {
                let (fps, stall) = file_opts(opt)?;
                Ok(SourceSpec::Still { path: path.into(), fps, stall })
            }
            "dir" => {
                let (fps, stall) = file_opts(opt)?;
                Ok(SourceSpec::Sequence { dir: path.into(), fps, stall })
            }
            "sim" => {
                let (mut prerender, mut yuyv, mut phase_ms) = (false, false, 0.0);
                for o in opt.into_iter().flat_map(|o| o.split(',')) {
                    match o.split_once('=') {
                        None if o == "prerender" => prerender = true,
                        None if o == "yuyv" => yuyv = true,
                        Some(("phase_ms", v)) => match v.parse::<f64>() {
                            Ok(p) if (0.0..=1000.0).contains(&p) => phase_ms = p,
                            _ => return Err(bad(&format!("phase_ms = {v:?}: must be a number of ms in [0, 1000]"))),
                        },
                        _ => {
                            return Err(bad(&format!(
                                "unknown option {o:?} (a sim source takes @prerender, yuyv and phase_ms=P, comma-separated, or nothing)"
                            )))
                        }
                    }
                }
                Ok(SourceSpec::Sim { scene: path.into(), prerender, yuyv, phase_ms })
            }
            _ => Err(bad("KIND must be still, dir, sim or v4l2")),
        }
    }
}

/// Opens a source. `camera_size` is the size the frames must have (the optics config's camera):
/// a V4L2 source asks the camera for it unless its spec names a size.
pub fn open(spec: &SourceSpec, camera_size: Option<(u32, u32)>) -> Result<Box<dyn FrameSource>> {
    Ok(match spec {
        SourceSpec::Still { path, fps, stall } => {
            Box::new(LoopedSource::open(path, *fps)?.with_stall(*stall))
        }
        SourceSpec::Sequence { dir, fps, stall } => {
            Box::new(LoopedSource::open_dir(dir, *fps)?.with_stall(*stall))
        }
        #[cfg(feature = "sim")]
        SourceSpec::Sim { scene, prerender, yuyv, phase_ms } => {
            Box::new(crate::sim_source::SimSource::open_as(scene, *prerender, *yuyv)?.with_phase(*phase_ms)?)
        }
        #[cfg(not(feature = "sim"))]
        SourceSpec::Sim { scene, .. } => return Err(Error::BadSpec {
            spec: format!("sim:{}", scene.display()),
            why: "this build has no simulator (mirrorview-capture's `sim` feature, on in the CLI by default)"
                .into(),
        }),
        SourceSpec::Camera(c) => open_camera(c, camera_size)?,
    })
}

#[cfg(all(target_os = "linux", feature = "v4l2"))]
fn open_camera(c: &CameraSpec, size: Option<(u32, u32)>) -> Result<Box<dyn FrameSource>> {
    Ok(Box::new(crate::v4l2::V4l2Source::open(c, size)?))
}

#[cfg(not(all(target_os = "linux", feature = "v4l2")))]
fn open_camera(c: &CameraSpec, _size: Option<(u32, u32)>) -> Result<Box<dyn FrameSource>> {
    Err(Error::BadSpec {
        spec: c.to_string(),
        why: "V4L2 capture needs Linux and mirrorview-capture's v4l2 feature (on by default)".into(),
    })
}

/// Decoded frames looped at a frame rate: one image (`still:`) or a directory's images (`dir:`).
pub struct LoopedSource {
    desc: String,
    width: u32,
    height: u32,
    frames: Vec<Vec<u8>>,
    pacer: Pacer,
    sequence: u64,
    stall: Option<Stall>,
}

/// One image looped at a frame rate.
pub type StillSource = LoopedSource;
/// The images of a directory (PNG/JPEG, name order), decoded once and looped at a frame rate.
pub type SequenceSource = LoopedSource;

impl LoopedSource {
    fn new(desc: String, width: u32, height: u32, frames: Vec<Vec<u8>>, fps: f64) -> Self {
        LoopedSource { desc, width, height, frames, pacer: Pacer::new(fps), sequence: 0, stall: None }
    }

    /// Stops after `stall.after` frames, as a stalled camera does (`None`: never).
    pub fn with_stall(mut self, stall: Option<Stall>) -> Self {
        self.stall = stall;
        self
    }

    /// One image (PNG/JPEG) looped at `fps`.
    pub fn open(path: &Path, fps: f64) -> Result<Self> {
        if path.is_dir() {
            return Self::open_dir(path, fps);
        }
        let (width, height, rgb) = read_rgb(path)?;
        Ok(Self::new(format!("still:{}", path.display()), width, height, vec![rgb], fps))
    }

    /// Every image of `dir` (all of the first one's size), looped at `fps`.
    pub fn open_dir(dir: &Path, fps: f64) -> Result<Self> {
        let io = |e: std::io::Error| Error::Image { path: dir.display().to_string(), why: e.to_string() };
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(io)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                matches!(
                    p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref(),
                    Some("png" | "jpg" | "jpeg")
                )
            })
            .collect();
        paths.sort();
        let Some(first) = paths.first() else {
            return Err(Error::BadSpec {
                spec: format!("dir:{}", dir.display()),
                why: "no .png/.jpg files in it".into(),
            });
        };
        let (width, height, _) = read_rgb(first)?;
        let mut frames = Vec::with_capacity(paths.len());
        for p in &paths {
            let (w, h, rgb) = read_rgb(p)?;
            if (w, h) != (width, height) {
                return Err(Error::SizeMismatch {
                    path: p.display().to_string(),
                    width: w,
                    height: h,
                    want_w: width,
                    want_h: height,
                });
            }
            if (frames.len() + 1) * rgb.len() > MAX_PRELOAD_BYTES {
                return Err(Error::BadSpec {
                    spec: format!("dir:{}", dir.display()),
                    why: format!("more than {} MiB of decoded frames", MAX_PRELOAD_BYTES >> 20),
                });
            }
            frames.push(rgb);
        }
        let desc = format!("dir:{} ({} frames)", dir.display(), frames.len());
        Ok(Self::new(desc, width, height, frames, fps))
    }

    /// Number of distinct frames before the loop repeats.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// `true` when there are no frames (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
}

impl FrameSource for LoopedSource {
    fn describe(&self) -> String {
        self.desc.clone()
    }
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
    fn fps(&self) -> f64 {
        1.0 / self.pacer.period().as_secs_f64()
    }
    fn next_frame(&mut self) -> Result<Frame<'_>> {
        if let Some(st) = self.stall.filter(|st| self.sequence >= st.after) {
            std::thread::sleep(std::time::Duration::from_millis(st.ms));
            return Err(Error::Stalled { device: self.desc.clone(), ms: st.ms });
        }
        let t = stamp(self.pacer.wait());
        let seq = self.sequence;
        self.sequence += 1;
        let data = &self.frames[(seq % self.frames.len() as u64) as usize];
        Ok(rgb_frame(seq, t, self.width, self.height, data))
    }
}
