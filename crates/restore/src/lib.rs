//! Restores the mirror camera's image into natural views: view definitions (Mercator — the
//! paper's eq. 10 —, equirectangular, cylindrical, perspective blind-spot crops, a ground view for
//! reversing), remap maps built from the exact forward model, and fast remap kernels (nearest,
//! bilinear, bicubic; RGB8, GRAY8, and YUYV fused to RGB8), also straight into the YUV 4:2:0
//! planes libjpeg-turbo would compute from the RGB8 view ([`remap_yuv420`]).
//!
//! # Conventions
//! - **Frames**: a view is defined in the `mirror` frame (x across, y camera → mirror, z up, mm) or
//!   the `vehicle` frame (ISO 8855: x forward, y left, z up, metres, ground at z = 0) through the
//!   config's `[mount]`. Both use *azimuth* (0 forward, +90° left; the mirror frame's forward is −y,
//!   so azimuth = longitude) and latitude/elevation (up positive). Degrees in config, radians in code.
//! - **View pixels**: centres at integer coordinates; a range `[min, max]` on `n` pixels puts
//!   pixel `i` at `min + (i + 0.5)(max − min)/n`, rows from the top (max) down, in the projection's
//!   own vertical coordinate (Mercator y, latitude, tan latitude). Columns increase with azimuth
//!   (the mirror's own handedness, like a side mirror) unless `mirror_image = false`.
//! - **Source pixels**: centres at integer coordinates (OpenCV).
//! - **Invalid**: an output pixel the mirror does not see is −1 in both `f32` map coordinates
//!   (OpenCV's convention), flagged in fixed-point maps, and written with the fill colour. No map
//!   ever holds NaN or infinity.
//!
//! # The public surface
//! What a user of the crate needs is at the root: configs and views, maps, images, `remap`. What
//! measures, converts or exposes an internal format lives in a documented module, reachable only
//! there: [`accuracy`] (PSNR, SSIM, geometric error), [`color`] (YUYV / YCbCr ↔ RGB),
//! [`fixed`] (the fixed-point map format), [`cpu`] (which kernels this CPU runs),
//! [`projection`] (the Mercator forms), [`npy`].

pub mod accuracy;
mod config;
mod error;
mod fast;
mod frame;
mod image;
mod kernel;
mod map;
pub mod npy;
mod remap;
mod simd;
mod simd_more;
mod view;
mod yuv420;

pub use config::{Config, Restorer};
pub use error::{Error, Result};
pub use frame::{Mount, MountConfig, Rot3};
pub use image::{ImageMut, ImageRef, PixelFormat};
pub use kernel::Interp;
pub use map::{FixedMap, FloatMap, MapBuilder, MapGeometry, SubMap};
pub use remap::{remap, remap_rgb, remap_with, MapRef, Path};
pub use view::{build_views, Prepared, Projection, View, ViewConfig, ViewFrame, MAX_VIEW_PX};
pub use yuv420::{remap_yuv420, remap_yuv420_with, yuv420_from_rgb, Yuv420Layout};

/// Colour conversions: packed YUYV (4:2:2) and BT.601 YCbCr to and from RGB8, as the capture
/// path and the tests use them.
pub mod color {
    pub use crate::image::{
        rgb_from_yuv_q10, rgb_from_yuv_scaled, rgb_from_yuyv, yuv_from_rgb, yuyv_from_rgb,
    };
}

/// The fixed-point map format ([`crate::FixedMap`]): source coordinates in 1/`FRAC_ONE` pixel,
/// the flags of invalid and interpolated cells, the exact source pixel a cell stands for, and the
/// bicubic weights of its fractions.
pub mod fixed {
    pub use crate::kernel::{BICUBIC_ONE, BICUBIC_W};
    pub use crate::map::{exact_source_pixel, fixed_cell, FRAC_BITS, FRAC_ONE, INTERPOLATED, INVALID};
}

/// Which remap kernels this CPU runs (chosen at run time), for tests and benchmarks that state
/// the path they measured.
pub mod cpu {
    pub use crate::simd::{avx2_available, avx2_groups_run};
    /// 16-pixel steps of the YUV 4:2:0 conversion computed with AVX2 in this process.
    pub use crate::yuv420::avx2_steps_run as yuv420_avx2_steps_run;
}

/// The Mercator projection's forms (latitude ↔ Mercator y), as the views use them.
pub mod projection {
    pub use crate::view::{mercator_lat, mercator_y};
}
