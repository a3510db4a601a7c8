//! The camera's blind-spot warning on the bus: `[can.transmit]` names a DBC message and the
//! signals that carry each side's state (and optionally a rolling counter); the service sends
//! that message every `cycle_ms` on a SocketCAN interface with the state as of that cycle.
//!
//! - **Fixed cycle, fresh state**: each cycle encodes the state *now*. A cycle that cannot be
//!   sent (the interface is down, the send queue is full because nobody acknowledges on a real
//!   bus) is counted and skipped, never queued: a late frame would carry an old warning.
//! - **Encoding**: the state's raw value comes from the signal's value table (`VAL_`, names
//!   `clear`, `occupied`, `closing`, `alert`, `unavailable`) or from `values`; each of the five
//!   must fit the signal and differ from the others. Other signals of the message are 0. The
//!   counter signal (unsigned) counts cycles, modulo its range: a receiver tells a frozen sender
//!   from a steady state, and a cycle that could not be sent leaves a gap in the count.
//! - **No loop-back**: the message must not be one the service reads (`[can.signals]`).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use tokio::sync::watch;

use crate::candump::{CanMsg, Kind, EFF_FLAG};
use crate::dbc::{put_raw, Database, MessageSpec, SignalSpec};
use crate::error::{Error, Result};

/// A side's state as sent on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum WarnState {
    /// Watched, nothing there.
    Clear,
    /// A vehicle in the blind-spot zone.
    Occupied,
    /// A vehicle closing fast from behind.
    Closing,
    /// Occupied or closing while that side's turn signal is on.
    Alert,
    /// The monitor cannot see (or has not said): never `clear`.
    Unavailable,
}

impl WarnState {
    /// Every state, in the order of [`WarnState::name`]'s table.
    pub const ALL: [WarnState; 5] =
        [WarnState::Clear, WarnState::Occupied, WarnState::Closing, WarnState::Alert, WarnState::Unavailable];

    /// `clear`, `occupied`, `closing`, `alert`, `unavailable` (the value-table names).
    pub fn name(self) -> &'static str {
        match self {
            WarnState::Clear => "clear",
            WarnState::Occupied => "occupied",
            WarnState::Closing => "closing",
            WarnState::Alert => "alert",
            WarnState::Unavailable => "unavailable",
        }
    }
}

/// `[can.transmit]`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TransmitConfig {
    /// SocketCAN interface to send on (default: `[can] source`'s when it is `socketcan:IFACE`;
    /// needed when the source is a replayed log).
    #[serde(default)]
    pub interface: Option<String>,
    /// The message: its DBC name or ID (`0x4B0`, decimal, or 29-bit as the DBC writes it).
    pub message: String,
    /// The signal carrying the left side's state.
    pub left_signal: String,
    /// The signal carrying the right side's state.
    pub right_signal: String,
    /// An unsigned signal counting cycles (modulo its range; one not sent leaves a gap), optional.
    #[serde(default)]
    pub counter_signal: Option<String>,
    /// Cycle, ms, 10..=1000 (default 100).
    #[serde(default = "default_cycle")]
    pub cycle_ms: u32,
    /// State name → raw value, for signals without a value table (or to override it); a
    /// state left out is taken from the value table.
    #[serde(default)]
    pub values: BTreeMap<String, i64>,
}

fn default_cycle() -> u32 {
    100
}

/// A resolved `[can.transmit]`: what to send, where and how often.
#[derive(Clone, Debug)]
pub struct Transmitter {
    /// The interface.
    pub interface: String,
    /// The cycle.
    pub cycle: Duration,
    message: MessageSpec,
    left: (SignalSpec, [i64; 5]),
    right: (SignalSpec, [i64; 5]),
    counter: Option<SignalSpec>,
    sent: u64,
}

fn fits(s: &SignalSpec, raw: i64) -> bool {
    if s.size >= 64 {
        return s.signed || raw >= 0;
    }
    if s.signed {
        let half = 1i64 << (s.size - 1);
        (-half..half).contains(&raw)
    } else {
        (0..1i64 << s.size).contains(&raw)
    }
}

impl TransmitConfig {
    /// Resolves against the DBC. `source_iface` is `[can] source`'s interface (if SocketCAN);
    /// `read_ids` the DBC IDs the service listens to.
    pub fn resolve(
        &self,
        db: &Database,
        source_iface: Option<&str>,
        read_ids: &[u32],
    ) -> Result<Transmitter> {
        let cfg = |field: &str, why: String| Error::Config { field: format!("transmit.{field}"), why };
        if !(10..=1000).contains(&self.cycle_ms) {
            return Err(cfg("cycle_ms", format!("{}: must be in 10..=1000 ms", self.cycle_ms)));
        }
        let interface = match (&self.interface, source_iface) {
            (Some(i), _) => i.clone(),
            (None, Some(i)) => i.to_owned(),
            (None, None) => return Err(cfg(
                "interface",
                "[can] source is not socketcan:IFACE: name the interface to send on (interface = \"can0\")"
                    .into(),
            )),
        };
        if interface.is_empty() || interface.len() > 15 || interface.contains('/') {
            return Err(cfg("interface", format!("{interface:?}: 1..=15 characters, no '/'")));
        }
        let message = crate::mapping::parse_id(&self.message)
            .and_then(|id| db.message(id))
            .or_else(|| db.message_named(&self.message))
            .ok_or_else(|| {
                let names: Vec<&str> = db.messages().iter().map(|m| m.name.as_str()).collect();
                cfg(
                    "message",
                    format!("{:?} is not in the DBC; its messages: {}", self.message, names.join(", ")),
                )
            })?
            .clone();
        if message.dbc_id & EFF_FLAG == 0 && message.dbc_id > 0x7FF {
            return Err(cfg(
                "message",
                format!(
                    "{}: ID {:#X} does not fit 11 bits (29-bit IDs have bit 31 set in the DBC)",
                    message.name, message.dbc_id
                ),
            ));
        }
        if read_ids.contains(&message.dbc_id) {
            return Err(cfg(
                "message",
                format!(
                    "{} is also read by [can.signals]: the service would read its own warning; send another \
                     message",
                    message.name
                ),
            ));
        }
        let signal = |field: &str, name: &str| -> Result<SignalSpec> {
            let s = message.signals.iter().find(|s| s.name == name).ok_or_else(|| {
                let names: Vec<&str> = message.signals.iter().map(|s| s.name.as_str()).collect();
                cfg(field, format!("{name:?} is not in {}; its signals: {}", message.name, names.join(", ")))
            })?;
            if s.mux.is_some() || s.is_multiplexor {
                return Err(cfg(
                    field,
                    format!("{}.{name} is multiplexed: use a plain signal", message.name),
                ));
            }
            Ok(s.clone())
        };
        if let Some(k) = self.values.keys().find(|k| !WarnState::ALL.iter().any(|w| w.name() == k.as_str())) {
            return Err(cfg(
                &format!("values.{k}"),
                "unknown state; the states are clear, occupied, closing, alert, unavailable".into(),
            ));
        }
        let codes = |field: &str, s: &SignalSpec| -> Result<[i64; 5]> {
            let mut out = [0i64; 5];
            for (o, w) in out.iter_mut().zip(WarnState::ALL) {
                let raw = match self.values.get(w.name()) {
                    Some(&r) => r,
                    None => s.values.iter().find(|(_, n)| n == w.name()).map(|(r, _)| *r).ok_or_else(|| {
                        cfg(
                            field,
                            format!(
                                "{}.{} has no value {:?} in its value table: add it to the DBC (VAL_) or give \
                                 values.{} = RAW",
                                message.name,
                                s.name,
                                w.name(),
                                w.name()
                            ),
                        )
                    })?,
                };
                if !fits(s, raw) {
                    return Err(cfg(
                        field,
                        format!("{}: {raw} does not fit {} ({} bits)", w.name(), s.name, s.size),
                    ));
                }
                *o = raw;
            }
            for i in 0..5 {
                for j in i + 1..5 {
                    if out[i] == out[j] {
                        return Err(cfg(
                            field,
                            format!(
                                "{} and {} are both {} in {}: a receiver could not tell them apart",
                                WarnState::ALL[i].name(),
                                WarnState::ALL[j].name(),
                                out[i],
                                s.name
                            ),
                        ));
                    }
                }
            }
            Ok(out)
        };
        let left = signal("left_signal", &self.left_signal)?;
        let right = signal("right_signal", &self.right_signal)?;
        if left.name == right.name {
            return Err(cfg("right_signal", format!("{}: the same signal as left_signal", right.name)));
        }
        let counter = match &self.counter_signal {
            Some(n) => {
                let c = signal("counter_signal", n)?;
                if c.signed || c.name == left.name || c.name == right.name {
                    return Err(cfg(
                        "counter_signal",
                        format!("{n}: must be an unsigned signal of its own (not a state signal)"),
                    ));
                }
                Some(c)
            }
            None => None,
        };
        let left_codes = codes("left_signal", &left)?;
        let right_codes = codes("right_signal", &right)?;
        let mut t = Transmitter {
            interface,
            cycle: Duration::from_millis(u64::from(self.cycle_ms)),
            message,
            left: (left, left_codes),
            right: (right, right_codes),
            counter,
            sent: 0,
        };
        t.frame(WarnState::Unavailable, WarnState::Unavailable)
            .map_err(|e| cfg("message", format!("{}: {e}", t.message.name)))?;
        t.sent = 0;
        Ok(t)
    }
}

impl Transmitter {
    /// The message's name.
    pub fn message_name(&self) -> &str {
        &self.message.name
    }

    /// The next cycle's frame: the two states, the counter at the number of cycles so far.
    pub fn frame(&mut self, left: WarnState, right: WarnState) -> Result<CanMsg> {
        let mut data = vec![0u8; self.message.size];
        let code =
            |codes: &[i64; 5], w: WarnState| codes[WarnState::ALL.iter().position(|&x| x == w).unwrap_or(4)];
        put_raw(&self.left.0, code(&self.left.1, left), &mut data);
        put_raw(&self.right.0, code(&self.right.1, right), &mut data);
        if let Some(c) = &self.counter {
            let modulus = if c.size >= 64 { u64::MAX } else { 1u64 << c.size };
            put_raw(c, (self.sent % modulus) as i64, &mut data);
        }
        self.sent += 1;
        let extended = self.message.dbc_id & EFF_FLAG != 0;
        let id = self.message.dbc_id & if extended { 0x1FFF_FFFF } else { 0x7FF };
        let kind = if data.len() > 8 { Kind::Fd } else { Kind::Data };
        // Checked once when resolved: a DBC message's length and ID make a frame.
        CanMsg::new(id, extended, kind, &data)
    }
}

/// What the sender reports in `GetStatus`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransmitStatus {
    /// `socketcan:can0`.
    pub interface: String,
    /// The message's name.
    pub message: String,
    /// The cycle, ms.
    pub cycle_ms: u32,
    /// `starting`, `sending`, `down: ...`.
    pub state: String,
    /// Frames handed to the kernel.
    pub sent: u64,
    /// Cycles not sent because the interface was down or the send failed.
    pub failed: u64,
    /// Cycles not sent because the send queue was full (nobody acknowledging on the bus).
    pub queue_full: u64,
    /// When the last frame was sent (ns since the epoch; 0 = none yet).
    pub last_sent_unix_ns: u64,
}

fn unix_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

fn set_state(status: &Mutex<TransmitStatus>, state: String) {
    let mut s = status.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if s.state != state {
        if state.starts_with("down") {
            tracing::warn!("CAN transmit on {}: {state}", s.interface);
        } else {
            tracing::info!("CAN transmit on {}: {state}", s.interface);
        }
        s.state = state;
    }
}

/// Sends `tx`'s message every cycle with `states()` as of that cycle, until `stop` turns true.
/// A down interface is reopened every cycle until it is back (each missed cycle counted).
pub async fn run_transmit<F>(
    mut tx: Transmitter,
    mut states: F,
    status: Arc<Mutex<TransmitStatus>>,
    mut stop: watch::Receiver<bool>,
) where
    F: FnMut() -> [WarnState; 2] + Send,
{
    {
        let mut s = status.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        s.interface = format!("socketcan:{}", tx.interface);
        s.message = tx.message.name.clone();
        s.cycle_ms = tx.cycle.as_millis() as u32;
        s.state = "starting".into();
    }
    tracing::info!(
        "CAN transmit: {} ({:#X}) every {} ms on {}",
        tx.message.name,
        tx.message.dbc_id & 0x1FFF_FFFF,
        tx.cycle.as_millis(),
        tx.interface
    );
    let mut tick = tokio::time::interval(tx.cycle);
    // A late cycle is not made up for with a burst: the next one keeps the grid.
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut sock = None;
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = stop.changed() => return,
        }
        if *stop.borrow() {
            return;
        }
        let [left, right] = states();
        let sent = match tx.frame(left, right) {
            Ok(msg) => send(&tx.interface, &mut sock, &msg),
            Err(e) => Err(Unsent::Down(e.to_string())),
        };
        match sent {
            Ok(()) => {
                let mut s = status.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                s.sent += 1;
                s.last_sent_unix_ns = unix_ns();
                drop(s);
                set_state(&status, "sending".into());
            }
            Err(Unsent::QueueFull) => {
                status.lock().unwrap_or_else(std::sync::PoisonError::into_inner).queue_full += 1;
                set_state(&status, "send queue full (no acknowledgement on the bus?)".into());
            }
            Err(Unsent::Down(why)) => {
                sock = None;
                status.lock().unwrap_or_else(std::sync::PoisonError::into_inner).failed += 1;
                set_state(&status, format!("down: {why}"));
            }
        }
    }
}

enum Unsent {
    QueueFull,
    Down(String),
}

#[cfg(target_os = "linux")]
type Socket = socketcan::CanFdSocket;
#[cfg(not(target_os = "linux"))]
type Socket = ();

#[cfg(target_os = "linux")]
fn send(iface: &str, sock: &mut Option<Socket>, msg: &CanMsg) -> std::result::Result<(), Unsent> {
    use socketcan::{
        CanAnyFrame, CanDataFrame, CanFdFrame, EmbeddedFrame, ExtendedId, Id, Socket as _, StandardId,
    };
    if !crate::bus::iface_up(iface).map_err(Unsent::Down)? {
        return Err(Unsent::Down(format!("{iface} is down")));
    }
    if sock.is_none() {
        let s = socketcan::CanFdSocket::open(iface)
            .map_err(|e| Unsent::Down(format!("cannot open {iface}: {e}")))?;
        s.set_nonblocking(true).map_err(|e| Unsent::Down(format!("{iface}: {e}")))?;
        // Only sending: receive nothing.
        socketcan::SocketOptions::set_filter_drop_all(&s)
            .map_err(|e| Unsent::Down(format!("{iface}: {e}")))?;
        *sock = Some(s);
    }
    let Some(s) = sock.as_ref() else { return Err(Unsent::Down("no socket".into())) };
    let id: Id = if msg.extended {
        ExtendedId::new(msg.id).map(Id::Extended)
    } else {
        StandardId::new(msg.id as u16).map(Id::Standard)
    }
    .ok_or_else(|| Unsent::Down(format!("identifier {:#X} out of range", msg.id)))?;
    let frame: CanAnyFrame = if msg.kind == Kind::Fd {
        CanFdFrame::new(id, msg.data()).map(CanAnyFrame::Fd)
    } else {
        CanDataFrame::new(id, msg.data()).map(CanAnyFrame::Normal)
    }
    .ok_or_else(|| Unsent::Down(format!("{} data bytes do not make a frame", msg.data().len())))?;
    match s.write_frame(&frame) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock || e.raw_os_error() == Some(105) => {
            // EAGAIN, or ENOBUFS (105): the queue toward the controller is full.
            Err(Unsent::QueueFull)
        }
        Err(e) => Err(Unsent::Down(format!("{iface}: {e}"))),
    }
}

#[cfg(not(target_os = "linux"))]
fn send(iface: &str, _sock: &mut Option<Socket>, _msg: &CanMsg) -> std::result::Result<(), Unsent> {
    Err(Unsent::Down(format!("SocketCAN ({iface}) needs Linux")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dbc::raw_value;

    const DBC: &str = r#"VERSION ""
NS_ :
BS_:
BU_: BSM DISPLAY
BO_ 1000 BODY_LIGHTS: 2 BCM
 SG_ TURN_LAMP_LEFT : 0|1@1+ (1,0) [0|1] "" DISPLAY
BO_ 1200 CAMERA_BSM: 4 BSM
 SG_ CAM_BSM_LEFT : 0|3@1+ (1,0) [0|7] "" DISPLAY
 SG_ CAM_BSM_RIGHT : 12|3@0+ (1,0) [0|7] "" DISPLAY
 SG_ CAM_BSM_COUNTER : 24|4@1+ (1,0) [0|15] "" DISPLAY
 SG_ CAM_BSM_SIGNED : 16|3@1- (1,0) [-4|3] "" DISPLAY
BO_ 2566852609 CAMERA_BSM_EXT: 12 BSM
 SG_ EXT_LEFT : 0|3@1+ (1,0) [0|7] "" DISPLAY
 SG_ EXT_RIGHT : 83|3@1+ (1,0) [0|7] "" DISPLAY
VAL_ 1200 CAM_BSM_LEFT 0 "clear" 1 "occupied" 2 "closing" 3 "alert" 7 "unavailable" ;
VAL_ 1200 CAM_BSM_RIGHT 0 "clear" 1 "occupied" 2 "closing" 3 "alert" 7 "unavailable" ;
"#;

    fn db() -> Database {
        Database::parse(DBC, "test.dbc").unwrap()
    }

    fn cfg() -> TransmitConfig {
        TransmitConfig {
            interface: None,
            message: "CAMERA_BSM".into(),
            left_signal: "CAM_BSM_LEFT".into(),
            right_signal: "CAM_BSM_RIGHT".into(),
            counter_signal: Some("CAM_BSM_COUNTER".into()),
            cycle_ms: 100,
            values: BTreeMap::new(),
        }
    }

    #[test]
    fn frames_carry_the_value_table_codes_and_a_rolling_counter() {
        let db = db();
        let mut t = cfg().resolve(&db, Some("vcan0"), &[1000]).unwrap();
        assert_eq!(t.interface, "vcan0");
        let spec = db.message_named("CAMERA_BSM").unwrap();
        let sig = |n: &str| spec.signals.iter().find(|s| s.name == n).unwrap();
        let want = [0i64, 1, 2, 3, 7];
        for k in 0..40u64 {
            let (l, r) = (WarnState::ALL[(k % 5) as usize], WarnState::ALL[((k / 5) % 5) as usize]);
            let msg = t.frame(l, r).unwrap();
            assert_eq!((msg.id, msg.extended, msg.data().len()), (1200, false, 4));
            // Decoded by the receive side's bit arithmetic (Intel left, Motorola right).
            assert_eq!(raw_value(sig("CAM_BSM_LEFT"), msg.data()), Some(want[(k % 5) as usize]));
            assert_eq!(raw_value(sig("CAM_BSM_RIGHT"), msg.data()), Some(want[((k / 5) % 5) as usize]));
            assert_eq!(raw_value(sig("CAM_BSM_COUNTER"), msg.data()), Some((k % 16) as i64));
            assert_eq!(raw_value(sig("CAM_BSM_SIGNED"), msg.data()), Some(0), "other signals stay 0");
        }
        // Bytes by hand: left alert (3) in bits 0..2, right unavailable (7) Motorola from bit 12
        // down (bits 12, 11, 10), counter 40 % 16 = 8 in bits 24..27.
        let msg = t.frame(WarnState::Alert, WarnState::Unavailable).unwrap();
        assert_eq!(msg.data(), [0x03, 0x1C, 0x00, 0x08]);
    }

    #[test]
    fn extended_and_fd_messages_and_explicit_values() {
        let db = db();
        let mut c = cfg();
        c.message = "0x80000000".into(); // not there
        assert!(c.resolve(&db, Some("vcan0"), &[]).unwrap_err().to_string().contains("not in the DBC"));
        c.message = "CAMERA_BSM_EXT".into();
        c.left_signal = "EXT_LEFT".into();
        c.right_signal = "EXT_RIGHT".into();
        c.counter_signal = None;
        let e = c.resolve(&db, Some("vcan0"), &[]).unwrap_err().to_string();
        assert!(e.contains("transmit.left_signal") && e.contains("no value \"clear\""), "{e}");
        c.values = [("clear", 0), ("occupied", 1), ("closing", 2), ("alert", 3), ("unavailable", 6)]
            .into_iter()
            .map(|(k, v)| (k.to_owned(), v))
            .collect();
        let mut t = c.resolve(&db, Some("vcan0"), &[]).unwrap();
        let msg = t.frame(WarnState::Occupied, WarnState::Unavailable).unwrap();
        assert_eq!(
            (msg.id, msg.extended, msg.kind, msg.data().len()),
            (2_566_852_609 - 0x8000_0000, true, Kind::Fd, 12)
        );
        assert_eq!(msg.data()[0], 1);
        assert_eq!(msg.data()[10] >> 3 & 7, 6);
    }

    #[test]
    fn bad_configs_name_the_field_and_what_is_allowed() {
        let db = db();
        type Edit = Box<dyn Fn(&mut TransmitConfig)>;
        let cases: Vec<(Edit, Option<&str>, &[u32], &str)> = vec![
            (Box::new(|c| c.cycle_ms = 5), Some("vcan0"), &[], "transmit.cycle_ms: 5: must be in 10..=1000"),
            (Box::new(|_| {}), None, &[], "transmit.interface"),
            (Box::new(|c| c.interface = Some("a/b".into())), None, &[], "1..=15 characters"),
            (Box::new(|_| {}), Some("vcan0"), &[1200], "would read its own warning"),
            (Box::new(|c| c.left_signal = "NOPE".into()), Some("vcan0"), &[], "its signals: CAM_BSM_LEFT"),
            (Box::new(|c| c.right_signal = "CAM_BSM_LEFT".into()), Some("vcan0"), &[], "the same signal"),
            (Box::new(|c| c.counter_signal = Some("CAM_BSM_SIGNED".into())), Some("vcan0"), &[], "unsigned"),
            (
                Box::new(|c| {
                    c.values.insert("alert".into(), 9);
                }),
                Some("vcan0"),
                &[],
                "alert: 9 does not fit",
            ),
            (
                Box::new(|c| {
                    c.values.insert("alert".into(), 0);
                }),
                Some("vcan0"),
                &[],
                "clear and alert are both 0",
            ),
            (
                Box::new(|c| {
                    c.values.insert("warning".into(), 4);
                }),
                Some("vcan0"),
                &[],
                "values.warning: unknown state",
            ),
        ];
        for (edit, iface, ids, want) in cases {
            let mut c = cfg();
            edit(&mut c);
            let e = c.resolve(&db, iface, ids).unwrap_err().to_string();
            assert!(e.contains(want), "want {want:?} in {e}");
        }
    }

    #[test]
    fn signed_signals_take_negative_codes() {
        let s = SignalSpec {
            name: "S".into(),
            start: 0,
            size: 3,
            little_endian: true,
            signed: true,
            factor: 1.0,
            offset: 0.0,
            unit: String::new(),
            mux: None,
            is_multiplexor: false,
            values: Vec::new(),
        };
        assert!(fits(&s, -4) && fits(&s, 3) && !fits(&s, 4) && !fits(&s, -5));
        let u = SignalSpec { signed: false, ..s };
        assert!(fits(&u, 0) && fits(&u, 7) && !fits(&u, 8) && !fits(&u, -1));
    }
}
