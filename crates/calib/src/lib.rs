//! Calibrating a real unit of the combined-mirror camera: a checkerboard's corners found in images
//! through the mirror ([`detect`]), then the camera's intrinsics and lens distortion and the
//! mirror's pose relative to the camera estimated, with each board's pose, by a robust
//! Levenberg–Marquardt bundle adjustment on the reprojection error through the exact forward
//! model of the unit ([`calibrate`]), optionally with the lens's image circle from the mirror's
//! outline ([`detect_boundary`]); [`calibrate_images`] runs detection and adjustment in rounds.
//! Without a target, [`calibrate_boundary`] measures what the mirror's outline in one image of
//! any scene determines (the principal point, the image circle's radius, part of the pose).
//!
//! # Conventions
//! The optics crate's: pixels with centres at integers, the nominal (camera-attached) frame in
//! millimetres, `p_nominal = R·p_mirror + d` with `R = Rz·Ry·Rx` for the mirror's pose, the
//! distortion `x_d = x_u (1 + k1 r² + k2 r⁴)` + tangential terms on normalized coordinates. A
//! board's pose is `p_nominal = R_b·p_board + t_b`, its frame as in docs/calibration.md
//! (origin at the first inner corner, x along `cols`, y along `rows`, z out of the printed face).

mod adjust;
mod boundary;
mod covariance;
mod detect;
mod error;
mod linalg;
mod rim;
mod selfcal;
mod unit;

#[doc(hidden)]
pub use adjust::bench_support;
pub use adjust::{
    calibrate, calibrate_images, BoardPose, Calibration, Image, ImageReport, Observation, Outcome,
    ResidualGroup, StopEstimate, StopTest, DETECT_STOP_PRIOR, HUBER_PX, MAX_FIT_RMS_PX, MAX_ROUNDS,
    ROUND_TOL_PX, STOP_TEST_CHI2,
};
pub use boundary::{
    circle_radius, circle_rays, detect_boundary, merge as merge_boundaries, model_radius, stop_radius,
    stop_reference, Boundary, Stop, StopPrior, RAYS as BOUNDARY_RAYS,
};
pub use detect::{detect, min_corners, Checkerboard, Detection, Gray, Panorama, MIN_CORNERS_FRACTION};
pub use error::{Error, Result};
pub use rim::{rim_radius, rim_rays, rim_residuals};
pub use selfcal::{calibrate_boundary, SelfCalibration, UNDETERMINED_DEG, UNDETERMINED_MM};
pub use unit::{parse_fixed, Param, Unit, DEFAULT_FIXED, NPARAMS, PARAMS};
