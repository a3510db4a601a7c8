//! Frame sources for the service: a V4L2 camera (`v4l2` feature, Linux), a still image looped at
//! a frame rate, an image sequence (a directory), and a simulated scene (rendered once and looped,
//! or live). Every source yields timestamped, sequenced frames through one trait shaped for
//! zero-copy capture: a frame borrows its bytes from the source until the next call, as a V4L2
//! mmap buffer is lent until it is re-queued.
//!
//! # Conventions
//! - **Sequence**: starts at 0 and increases by one per frame the source produced; a gap means
//!   the source dropped frames (for V4L2, the driver's own sequence numbers).
//! - **Timestamps**: `captured` is the monotonic instant the frame was produced (what latency is
//!   measured from); `capture_unix_ns` the same instant on the wall clock, for clients.
//! - **Pixels**: rows with a stride, in `mirrorview_restore::PixelFormat`: RGB8, or YUYV straight
//!   from a camera's buffer (restored by the fused YUYV path).
//! - **Faults** (V4L2): a missing camera, a lost one, a stall and a bad frame are errors of their
//!   own kind ([`Error::NoCamera`], [`Error::Lost`], [`Error::Stalled`], [`Error::BadFrame`]); the
//!   source recovers by itself on later calls. A frozen image is a frame with `frozen` set.

mod camera;
mod error;
pub mod negotiate;
mod pacer;
#[cfg(feature = "sim")]
mod sim_source;
mod source;
#[cfg(all(target_os = "linux", feature = "v4l2"))]
pub mod v4l2;

pub use camera::{decode_mjpeg, CameraSpec, CaptureFormat, DeviceSel};
pub use error::{Error, Result};
pub use pacer::Pacer;
#[cfg(feature = "sim")]
pub use sim_source::SimSource;
pub use source::{open, Frame, FrameSource, LoopedSource, SequenceSource, SourceSpec, Stall, StillSource};
