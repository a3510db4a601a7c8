//! Vehicle signals for mirrorview's view selection: CAN frames from a SocketCAN interface or a
//! replayed candump log, decoded with a DBC into turn signals, hazard, reverse (and optionally
//! speed and the vehicle's blind-spot warnings), and the time-driven policy that turns them into
//! the view `auto` shows; and the camera's own blind-spot warning sent back on the bus.
//!
//! # Conventions
//! - **Time**: every frame carries its arrival `Instant`; the policy is asked about an instant
//!   and uses exactly the frames that arrived by then ([`Tracker`]).
//! - **IDs**: [`CanMsg::id`] is the bare 11/29-bit identifier; DBC-style IDs (bit 31 set for
//!   29-bit) are [`CanMsg::dbc_id`].
//! - **Counting**: frames of a listened-to message with a length other than the DBC's are not
//!   decoded and are counted; error frames are counted; nothing is dropped silently.

mod bus;
mod candump;
mod dbc;
mod error;
mod mapping;
mod policy;
mod throttle;
mod transmit;

pub use bus::{BusEvent, BusSource, BusStatus, FrameQueue, QUEUE_FRAMES};
pub use candump::{parse_frame, parse_line, parse_log, CanMsg, Kind, LogEntry, EFF_FLAG, ERR_FLAG, RTR_FLAG};
pub use dbc::{put_raw, raw_value, Database, Decoded, MessageSpec, Reject, SignalSpec};
pub use error::{Error, Result};
pub use mapping::{CanConfig, Fed, Mapping, Observation, SignalMap, Value};
pub use policy::{decide, Override, PolicyConfig, Reason, Signal, States, Tracker, Tri, Views, VIEW_SIGNALS};
pub use throttle::Throttle;
pub use transmit::{run_transmit, TransmitConfig, TransmitStatus, Transmitter, WarnState};
