//! Frame sources for the service: a still image looped at a frame rate, an image sequence (a
//! directory), and a simulated scene (rendered once and looped, or live). Every source yields
//! timestamped, sequenced frames through one trait shaped for zero-copy capture: a frame borrows
//! its bytes from the source until the next call, as a V4L2 mmap buffer is lent until it is
//! re-queued (the V4L2 source comes with the capture issue).
//!
//! # Conventions
//! - **Sequence**: starts at 0 and increases by one per frame the source produced; a gap means
//!   the source dropped frames (for V4L2, the driver's own sequence numbers).
//! - **Timestamps**: `captured` is the monotonic instant the frame was produced (what latency is
//!   measured from); `capture_unix_ns` the same instant on the wall clock, for clients.
//! - **Pixels**: packed rows with a stride, in `mirrorview_restore::PixelFormat` (RGB8 here).

mod error;
mod pacer;
mod source;

pub use error::{Error, Result};
pub use pacer::Pacer;
pub use source::{
    open, Frame, FrameSource, LoopedSource, SequenceSource, SimSource, SourceSpec, StillSource,
};
