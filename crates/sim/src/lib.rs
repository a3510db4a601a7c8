//! The scene simulator: renders what the camera sees through the combined mirror by backward ray
//! tracing every pixel through the exact optics (`mirrorview-optics`; no geometry re-derived
//! here), including the cylinder's non-central parallax for near objects, into scenes defined in
//! TOML; adds an effect only when the scene lists it. Also renders ground truth: a view seen
//! directly from the mirror's focus F, the ideal the restoration aims at.
//!
//! # Conventions
//! - **Scene frame**: the vehicle frame, ISO 8855 (x forward, y left, z up, metres), the ground at
//!   `z = 0`; the mirror frame sits there through the mount (the scene's `[mount]` or its optics
//!   file's).
//! - **Pixels**: the camera's, centres at integer coordinates; pixels that see no mirror are black.
//! - **Time**: seconds from the scene's start; objects move linearly with `velocity_mps`.
//! - **Ego motion** (`[ego]`): the road and what stands on it (ground, lane marks, boxes, walls,
//!   poles) move at −speed along x in the vehicle frame — in the road's own frame, which is the
//!   vehicle frame at time 0, they stand still (or move at their `velocity_mps`); vehicles'
//!   `velocity_mps` is relative to the ego.
//! - **Determinism**: every random number is a hash of (seed, frame, pixel): the same bytes for
//!   any thread count.

mod chain;
mod effects;
mod error;
mod render;
mod scene;
mod target;

pub use chain::ChainAccuracy;
pub use effects::{Effect, EffectConfig, KINDS as EFFECT_KINDS};
pub use error::{Error, Result};
pub use render::{Image, Report, Stage};
pub use scene::{
    BoxConfig, EgoMotion, EgoMotionConfig, Ground, GroundConfig, PoleConfig, RenderedCamera, Scene,
    SceneConfig, SkyConfig, TimeConfig, VehicleBox, WallConfig,
};
pub use target::{
    Board, BoardPoseConfig, TargetConfig, Truth, TruthBoard, TruthCamera, TruthFieldStop, TruthFrame,
    TruthPose, TruthSide, TruthVehicle, TruthZones,
};
