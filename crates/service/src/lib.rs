//! The mirrorview gRPC service: a capture thread restores every demanded view from each frame once,
//! encodes each demanded (view, encoding, quality) once, and publishes it latest-frame-wins to
//! every client watching it; a slow client skips frames (counted and reported to it) and never
//! slows capture or other clients. `auto` follows the vehicle's selection (one input channel:
//! CAN frames decoded with a DBC, or the programmatic input channel) and `SetViewOverride`.
//! The threads, channels and lock order: docs/ARCHITECTURE.md.
//!
//! # Conventions
//! - **Wire contract**: `proto/mirrorview/v1/mirrorview.proto` (package `mirrorview.v1`), code
//!   generated with protox (no system protoc); health (`grpc.health.v1`) and reflection served.
//! - **Frames**: `sequence` is the capture sequence; `missed` counts frames published to the
//!   client's channel that it did not receive; latency is measured from the capture instant.
//! - **Errors**: an unknown view is `NOT_FOUND`; out-of-range arguments are `INVALID_ARGUMENT`,
//!   with the field and the allowed range in the message.

mod api;
mod assembly;
mod can_link;
mod capture;
mod config;
mod encode;
mod error;
mod follow;
pub mod h264;
mod hub;
mod limits;
mod monitoring;
mod nosignal;
mod notify;
pub mod proto;
mod random;
mod report;
mod selection;
mod server;
mod stats;
mod streams;
mod sync;
mod vehicle;
mod web;

pub use config::{
    H264Section, MonitorSection, Plan, PlannedUnit, ServiceConfig, ServiceSection, TlsFiles, TlsSection,
    UnitConfig, WebSection,
};
pub use error::{Error, Result};
pub use mirrorview_can as can;
pub use selection::{Gear, VehicleInput};
pub use server::{run, Probe, Service};
