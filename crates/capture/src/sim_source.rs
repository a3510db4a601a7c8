//! The simulated-scene source (`sim` feature): a scene rendered through the mirror at its fps.

use std::path::{Path, PathBuf};
use std::time::Duration;

use mirrorview_restore::color::yuyv_from_rgb;
use mirrorview_restore::PixelFormat;
use mirrorview_sim::{Scene, SceneConfig};

use crate::error::{Error, Result};
use crate::pacer::Pacer;
use crate::source::{rgb_frame, stamp, Frame, FrameSource, MAX_PRELOAD_BYTES};

/// A simulated scene at its fps, looped over its duration: rendered live, or once up front.
pub struct SimSource {
    path: PathBuf,
    scene: Scene,
    width: u32,
    height: u32,
    frames: Vec<Vec<u8>>,
    live: Vec<u8>,
    pacer: Pacer,
    sequence: u64,
    yuyv: bool,
    /// Where in the frame period of the shared grid its frames fall (ms).
    phase_ms: f64,
}

impl SimSource {
    /// Loads the scene; with `prerender`, renders every frame of its duration now. RGB8 frames.
    pub fn open(path: &Path, prerender: bool) -> Result<Self> {
        Self::open_as(path, prerender, false)
    }

    /// [`Self::open`], delivering YUYV frames when `yuyv` (converted once per frame: up front
    /// when prerendered, so a prerendered YUYV source costs what a camera's buffer does).
    pub fn open_as(path: &Path, prerender: bool, yuyv: bool) -> Result<Self> {
        let scene = SceneConfig::load(path)?;
        let cam = scene.restorer.rig.camera();
        let (width, height) = (cam.width(), cam.height());
        let n = scene.frame_count();
        let mut frames = Vec::new();
        if prerender {
            let bytes = n as usize * 3 * (width * height) as usize;
            if bytes > MAX_PRELOAD_BYTES {
                return Err(Error::BadSpec {
                    spec: format!("sim:{}@prerender", path.display()),
                    why: format!(
                        "{n} frames would take {} MiB (at most {}); render live instead",
                        bytes >> 20,
                        MAX_PRELOAD_BYTES >> 20
                    ),
                });
            }
            for k in 0..n {
                let rgb = scene.render(k as f64 / scene.fps, k).0.rgb;
                frames.push(if yuyv { yuyv_from_rgb(&rgb, width as usize) } else { rgb });
            }
        }
        if yuyv && width % 2 != 0 {
            return Err(Error::BadSpec {
                spec: format!("sim:{}@yuyv", path.display()),
                why: format!("YUYV needs an even width; the scene's camera is {width} wide"),
            });
        }
        let pacer = Pacer::on_grid(scene.fps, Duration::ZERO);
        Ok(SimSource {
            path: path.to_owned(),
            scene,
            width,
            height,
            frames,
            live: Vec::new(),
            pacer,
            sequence: 0,
            yuyv,
            phase_ms: 0.0,
        })
    }

    /// Puts the frames `phase_ms` into the frame period of the process's shared grid (every
    /// simulated camera's frames fall on it: at 0, two cameras of one rate deliver together).
    /// `phase_ms` must be in [0, the period).
    pub fn with_phase(mut self, phase_ms: f64) -> Result<Self> {
        let period_ms = 1e3 / self.scene.fps;
        if !(0.0..period_ms).contains(&phase_ms) {
            return Err(Error::BadSpec {
                spec: format!("sim:{}", self.path.display()),
                why: format!(
                    "phase_ms = {phase_ms}: must be in [0, {period_ms:.3}) (below the frame period at the scene's {} fps)",
                    self.scene.fps
                ),
            });
        }
        self.pacer = Pacer::on_grid(self.scene.fps, Duration::from_secs_f64(phase_ms / 1e3));
        self.phase_ms = phase_ms;
        Ok(self)
    }

    /// The scene.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }
}

impl FrameSource for SimSource {
    fn describe(&self) -> String {
        let mode = if self.frames.is_empty() { "live" } else { "prerendered" };
        let format = if self.yuyv { ", YUYV" } else { "" };
        let phase = if self.phase_ms > 0.0 { format!(", phase {} ms", self.phase_ms) } else { String::new() };
        format!(
            "sim:{} ({mode}{format}{phase}, {} frames per loop)",
            self.path.display(),
            self.scene.frame_count()
        )
    }
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
    fn fps(&self) -> f64 {
        self.scene.fps
    }
    fn next_frame(&mut self) -> Result<Frame<'_>> {
        // Stamped when the frame is due, before a live render: latency includes the render.
        let t = stamp(self.pacer.wait());
        let seq = self.sequence;
        self.sequence += 1;
        let k = seq % self.scene.frame_count();
        if self.frames.is_empty() {
            let rgb = self.scene.render(k as f64 / self.scene.fps, seq).0.rgb;
            self.live = if self.yuyv { yuyv_from_rgb(&rgb, self.width as usize) } else { rgb };
        }
        let data = if self.frames.is_empty() { &self.live } else { &self.frames[k as usize] };
        if self.yuyv {
            Ok(Frame {
                stride: 2 * self.width as usize,
                format: PixelFormat::Yuyv,
                ..rgb_frame(seq, t, self.width, self.height, data)
            })
        } else {
            Ok(rgb_frame(seq, t, self.width, self.height, data))
        }
    }
}
