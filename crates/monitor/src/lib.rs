//! Blind-spot monitoring from the mirror camera itself: the zones a production blind-spot system
//! watches (ISO 17387), a classical, explainable detector that reads the road through the unit's
//! exact model (no learned weights), objects tracked over frames, and a per-side warning state
//! with hysteresis that never says `clear` when it cannot see.
//!
//! Sans-IO: [`Monitor::process`] takes a frame, its time and what the vehicle says, and returns
//! the report; the service, the CLI and the tests feed it. No clock, no threads, no I/O.
//!
//! # Conventions
//! - **Frame**: the vehicle frame, ISO 8855 (x forward, y left, z up, metres, ground at z = 0);
//!   the unit's mirror frame sits in it through the config's `[mount]`.
//! - **Velocities** are relative to the ego vehicle (m/s, + forward: a vehicle overtaking).
//! - **Time** is the frame's capture time in seconds, increasing.
//! - **Pixels**: camera pixels, centres at integer coordinates; luma in DN (0–255).
//! - **Unavailable**: a side the unit does not see, or a frame the detector cannot read, gives
//!   `unavailable` with a [`Reason`] — never `clear`.

mod detect;
mod error;
mod frame;
mod grid;
mod monitor;
mod state;
mod track;
mod zones;

pub use detect::{Blind, Blob, Detection, Detector, SpeedSource};
pub use error::{Error, Result};
pub use frame::{Format, FrameRef};
pub use grid::{Grid, CELL_M};
pub use monitor::{
    is_static, Monitor, MonitorConfig, Object, Reason, Report, SideReport, Vehicle, MIN_CLOSING_MPS,
    MIN_COVERAGE, STATIC_MIN_EGO_MPS,
};
pub use state::{SideState, State};
pub use zones::{EgoConfig, Footprint, Occupancy, Rect, Side, SideZones, Zones, ZonesConfig};

/// The detector's and tracker's constants, for docs and tests that state them.
pub mod tuning {
    pub use crate::detect::{
        CAN_AGREE, CLOSE_X_CELLS, CLOSE_Y_CELLS, K_SIGMA, LONG_LAG_S, MAX_ACCEL_MPS2, MAX_MATCH_DN,
        MAX_MEAN_DN, MAX_SPEED_MPS, MIN_BLOB_CELLS, MIN_BLOB_LENGTH_M, MIN_BLOB_WIDTH_M, MIN_CONTRAST_DN,
        MIN_LAG_S, MIN_MEAN_DN, MIN_SHIFT_M, MIN_THRESHOLD_DN,
    };
    pub use crate::grid::{AHEAD_M, MAX_TOLERANCE_CELLS, SUB};
    pub use crate::state::{CLOSING_RELEASE_S, RECOVER_FRAMES, RELEASE_S};
    pub use crate::track::{CONFIRM_HITS, DROP_AFTER_S, GATE_M, SPEED_HITS, WINDOW};
}
