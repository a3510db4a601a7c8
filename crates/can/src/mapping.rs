//! `[can]` in a service config: where frames come from, the DBC, and which message / signal /
//! values mean "left turn", "right turn", "hazard", "reverse" (and optionally the speed and the
//! vehicle's own blind-spot warnings), resolved against the DBC at start-up.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::candump::CanMsg;
use crate::dbc::{Database, Decoded, MessageSpec};
use crate::error::{Error, Result};
use crate::policy::{PolicyConfig, Signal};

/// `[can]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CanConfig {
    /// `socketcan:IFACE` (a real or virtual bus) or `candump:FILE[@fast]` (a replayed log, in real
    /// time or as fast as possible; paths relative to the config).
    pub source: String,
    /// The DBC file (relative to the config).
    pub dbc: PathBuf,
    /// A lamp signal stays "on" this long after it was last seen on, through the blinker's off
    /// phase (ms, 0..=5000; default 800: lamps blink at about 1–2 Hz).
    #[serde(default = "default_hold")]
    pub blink_hold_ms: u32,
    /// A signal not heard for this long becomes unknown (ms, 50..=60000; default 1000).
    #[serde(default = "default_timeout")]
    pub signal_timeout_ms: u32,
    /// Show a side's blind-spot view while the vehicle's own blind-spot warning for it is on.
    #[serde(default)]
    pub switch_on_blind_spot_warning: bool,
    /// The mapping, by vehicle signal: any of `turn_left`, `turn_right`, `hazard`, `reverse`,
    /// `speed`, `blind_spot_left`, `blind_spot_right` — at least one that can switch the view.
    /// A signal left out is `not mapped` (never unknown, never a `signal_timeout`): without
    /// `hazard`, both lamps on together count as hazard.
    pub signals: BTreeMap<String, SignalMap>,
    /// The camera's blind-spot warning sent on the bus (`[can.transmit]`, optional).
    #[serde(default)]
    pub transmit: Option<crate::transmit::TransmitConfig>,
}

fn default_hold() -> u32 {
    800
}
fn default_timeout() -> u32 {
    1000
}

/// One vehicle signal's source in the DBC.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SignalMap {
    /// Message name, or its ID (`0x3E8`, decimal, or 29-bit as the DBC writes it).
    pub message: String,
    /// Signal name.
    pub signal: String,
    /// Raw values (integers) or value-table names (strings) meaning "on". Not for `speed`.
    #[serde(default)]
    pub on: Vec<Value>,
    /// `lamp` (the blinking lamp: held through the off phase) or `stalk` (a switch or a state:
    /// taken as is). Default: `lamp` for turn signals, `stalk` for the others.
    #[serde(default)]
    pub kind: Option<String>,
}

/// A raw value or a value-table name.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(untagged)]
pub enum Value {
    /// Raw integer.
    Raw(i64),
    /// Name in the signal's value table.
    Name(String),
}

/// A resolved mapping entry.
#[derive(Clone, Debug)]
struct Watch {
    signal: Signal,
    dbc_id: u32,
    name: String,
    on: Vec<i64>,
}

/// What one frame said.
#[derive(Clone, Debug, PartialEq)]
pub enum Observation {
    /// A boolean vehicle signal is on or off.
    Flag(Signal, bool),
    /// The speed (km/h or whatever the DBC's unit is).
    Speed(f64),
}

/// The outcome of feeding one frame.
#[derive(Clone, Debug, PartialEq)]
pub enum Fed {
    /// Not a message we listen to.
    Ignored,
    /// A listened-to message with the wrong length: not decoded.
    WrongLength {
        /// Message name.
        message: String,
        /// Bytes received.
        got: usize,
        /// Bytes the DBC declares.
        want: usize,
    },
    /// Decoded; what it says about the mapped signals.
    Observed(Vec<Observation>),
}

/// The mapping resolved against a DBC: turns frames into observations.
#[derive(Clone, Debug)]
pub struct Mapping {
    db: Database,
    watches: Vec<Watch>,
    /// The policy's timing.
    pub policy: PolicyConfig,
    /// Message IDs listened to (for kernel filters), DBC form.
    pub ids: Vec<u32>,
}

pub(crate) fn parse_id(s: &str) -> Option<u32> {
    let s = s.trim();
    match s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        Some(h) => u32::from_str_radix(h, 16).ok(),
        None => s.parse().ok(),
    }
}

impl CanConfig {
    /// Reads `[can]` from TOML text (a whole config; other tables ignored).
    pub fn resolve(&self, base: &Path) -> Result<Mapping> {
        let path = base.join(&self.dbc);
        let text = std::fs::read_to_string(&path)
            .map_err(|source| Error::Io { path: path.display().to_string(), source })?;
        self.resolve_with(&Database::parse(&text, &path.display().to_string())?)
    }

    /// Resolves the mapping against an already parsed DBC.
    pub fn resolve_with(&self, db: &Database) -> Result<Mapping> {
        let cfg = |field: &str, why: String| Error::Config { field: field.to_owned(), why };
        if self.blink_hold_ms > 5000 {
            return Err(cfg("blink_hold_ms", format!("{}: must be in 0..=5000", self.blink_hold_ms)));
        }
        if !(50..=60_000).contains(&self.signal_timeout_ms) {
            return Err(cfg(
                "signal_timeout_ms",
                format!("{}: must be in 50..=60000", self.signal_timeout_ms),
            ));
        }
        let mut watches = Vec::new();
        for (key, m) in &self.signals {
            let signal = Signal::from_key(key).ok_or_else(|| {
                cfg(
                    &format!("signals.{key}"),
                    format!("unknown vehicle signal; known: {}", Signal::KEYS.join(", ")),
                )
            })?;
            let field = |f: &str| format!("signals.{key}.{f}");
            let msg: &MessageSpec = parse_id(&m.message)
                .and_then(|id| db.message(id))
                .or_else(|| db.message_named(&m.message))
                .ok_or_else(|| {
                    let names: Vec<&str> = db.messages().iter().map(|m| m.name.as_str()).collect();
                    cfg(
                        &field("message"),
                        format!("{:?} is not in the DBC; its messages: {}", m.message, names.join(", ")),
                    )
                })?;
            let sig = msg.signals.iter().find(|s| s.name == m.signal).ok_or_else(|| {
                let names: Vec<&str> = msg.signals.iter().map(|s| s.name.as_str()).collect();
                cfg(
                    &field("signal"),
                    format!("{:?} is not in {}; its signals: {}", m.signal, msg.name, names.join(", ")),
                )
            })?;
            let mut on = Vec::new();
            for v in &m.on {
                on.push(match v {
                    Value::Raw(r) => *r,
                    Value::Name(n) => {
                        sig.values.iter().find(|(_, name)| name == n).map(|(r, _)| *r).ok_or_else(|| {
                            let names: Vec<String> =
                                sig.values.iter().map(|(r, n)| format!("{n} ({r})")).collect();
                            cfg(
                                &field("on"),
                                if names.is_empty() {
                                    format!(
                                        "{n:?}: {}.{} has no value table; give raw integers",
                                        msg.name, sig.name
                                    )
                                } else {
                                    format!(
                                        "{n:?} is not in {}.{}'s value table: {}",
                                        msg.name,
                                        sig.name,
                                        names.join(", ")
                                    )
                                },
                            )
                        })?
                    }
                });
            }
            if signal == Signal::Speed {
                if !on.is_empty() {
                    return Err(cfg(&field("on"), "speed is a number; it takes no on values".into()));
                }
            } else if on.is_empty() {
                return Err(cfg(
                    &field("on"),
                    "at least one raw value or value-table name meaning on".into(),
                ));
            }
            let lamp = match m.kind.as_deref() {
                None => matches!(signal, Signal::TurnLeft | Signal::TurnRight),
                Some("lamp") => true,
                Some("stalk") => false,
                Some(other) => return Err(cfg(&field("kind"), format!("{other:?}: must be lamp or stalk"))),
            };
            if lamp && !matches!(signal, Signal::TurnLeft | Signal::TurnRight | Signal::Hazard) {
                return Err(cfg(
                    &field("kind"),
                    "lamp (blink hold) applies to turn_left, turn_right and hazard".into(),
                ));
            }
            watches.push((Watch { signal, dbc_id: msg.dbc_id, name: sig.name.clone(), on }, lamp));
        }
        let switches = |s: Signal| {
            matches!(s, Signal::TurnLeft | Signal::TurnRight | Signal::Hazard | Signal::Reverse)
                || (self.switch_on_blind_spot_warning
                    && matches!(s, Signal::BlindSpotLeft | Signal::BlindSpotRight))
        };
        if !watches.iter().any(|(w, _)| switches(w.signal)) {
            return Err(cfg(
                "signals",
                format!(
                    "{}: map at least one of turn_left, turn_right, hazard, reverse (or \
                     blind_spot_left/right with switch_on_blind_spot_warning = true)",
                    if watches.is_empty() {
                        "no signal mapped".to_string()
                    } else {
                        let keys: Vec<&str> = watches.iter().map(|(w, _)| w.signal.key()).collect();
                        format!("only {} mapped", keys.join(", "))
                    }
                ),
            ));
        }
        let mut ids: Vec<u32> = watches.iter().map(|(w, _)| w.dbc_id).collect();
        ids.sort_unstable();
        ids.dedup();
        let policy = PolicyConfig {
            blink_hold: std::time::Duration::from_millis(u64::from(self.blink_hold_ms)),
            timeout: Some(std::time::Duration::from_millis(u64::from(self.signal_timeout_ms))),
            lamp: watches.iter().filter(|(_, l)| *l).map(|(w, _)| w.signal).collect(),
            blind_spot_switch: self.switch_on_blind_spot_warning,
            // Set by the service from `[monitor] switch_view`.
            camera_switch: false,
            mapped: watches.iter().map(|(w, _)| w.signal).filter(|&s| s != Signal::Speed).collect(),
        };
        Ok(Mapping { db: db.clone(), watches: watches.into_iter().map(|(w, _)| w).collect(), policy, ids })
    }
}

impl Mapping {
    /// What a frame says about the mapped signals.
    pub fn feed(&self, msg: &CanMsg) -> Fed {
        let id = msg.dbc_id();
        if !self.ids.contains(&id) {
            return Fed::Ignored;
        }
        let Some(spec) = self.db.message(id) else { return Fed::Ignored };
        let decoded: Vec<Decoded> = match spec.decode(msg) {
            Ok(d) => d,
            Err(crate::dbc::Reject::WrongLength { got, want }) => {
                return Fed::WrongLength { message: spec.name.clone(), got, want }
            }
        };
        let mut obs = Vec::new();
        for w in self.watches.iter().filter(|w| w.dbc_id == id) {
            // Absent (a multiplexed signal for another multiplexor value): says nothing.
            let Some(d) = decoded.iter().find(|d| d.name == w.name) else { continue };
            obs.push(match w.signal {
                Signal::Speed => Observation::Speed(d.physical),
                s => Observation::Flag(s, w.on.contains(&d.raw)),
            });
        }
        Fed::Observed(obs)
    }

    /// The DBC.
    pub fn database(&self) -> &Database {
        &self.db
    }

    /// The unit of the mapped speed signal as the DBC writes it ("km/h"), if speed is mapped.
    pub fn speed_unit(&self) -> Option<&str> {
        let w = self.watches.iter().find(|w| w.signal == Signal::Speed)?;
        let msg = self.db.message(w.dbc_id)?;
        msg.signals.iter().find(|s| s.name == w.name).map(|s| s.unit.as_str())
    }

    /// Whether the mapping has `signal`.
    pub fn is_mapped(&self, signal: Signal) -> bool {
        self.watches.iter().any(|w| w.signal == signal)
    }
}
