//! DBC signals: the file parsed by `can-dbc`, the decoding written here — Intel (little-endian)
//! and Motorola (big-endian) bit layouts, signed values, factor and offset, value tables, and
//! simple multiplexing (one multiplexor switch, signals selected by its value).
//!
//! Bit numbering is the DBC's: bit `8·k + b` is bit `b` (0 = least significant) of byte `k`. An
//! Intel signal's start bit is its least significant bit, and it grows toward higher bit numbers;
//! a Motorola signal's start bit is its most significant bit, and it continues toward lower bits
//! of the same byte, then bit 7 of the next byte (the "sawtooth").

use std::collections::HashMap;

use can_dbc::{ByteOrder, MultiplexIndicator, ValueDescription, ValueType};

use crate::candump::CanMsg;
use crate::error::{Error, Result};

/// One signal of a message.
#[derive(Clone, Debug, PartialEq)]
pub struct SignalSpec {
    /// Name.
    pub name: String,
    /// DBC start bit.
    pub start: u32,
    /// Length (bits, 1..=64).
    pub size: u32,
    /// Intel (little-endian) layout; else Motorola.
    pub little_endian: bool,
    /// Two's-complement signed raw value.
    pub signed: bool,
    /// physical = raw · factor + offset.
    pub factor: f64,
    /// See `factor`.
    pub offset: f64,
    /// Unit, as written.
    pub unit: String,
    /// The multiplexor value this signal is present for (`None`: always present).
    pub mux: Option<u64>,
    /// The message's multiplexor switch.
    pub is_multiplexor: bool,
    /// Value table: raw value → name.
    pub values: Vec<(i64, String)>,
}

/// One message.
#[derive(Clone, Debug, PartialEq)]
pub struct MessageSpec {
    /// Name.
    pub name: String,
    /// Identifier as DBC writes it (bit 31 set for 29-bit IDs).
    pub dbc_id: u32,
    /// Data length (bytes) the DBC declares.
    pub size: usize,
    /// Signals.
    pub signals: Vec<SignalSpec>,
}

/// A decoded signal.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded {
    /// Signal name.
    pub name: String,
    /// Raw value (sign-extended when signed).
    pub raw: i64,
    /// raw · factor + offset.
    pub physical: f64,
    /// Its value-table name, if any.
    pub label: Option<String>,
}

/// The messages of a DBC file, by identifier.
#[derive(Clone, Debug, Default)]
pub struct Database {
    messages: Vec<MessageSpec>,
    by_id: HashMap<u32, usize>,
}

impl Database {
    /// Parses DBC text (`what` names it in errors).
    pub fn parse(text: &str, what: &str) -> Result<Self> {
        let dbc = can_dbc::Dbc::try_from(text)
            .map_err(|e| Error::Dbc { file: what.to_owned(), why: format!("{e:?}") })?;
        let mut messages = Vec::new();
        for m in &dbc.messages {
            // CAN FD frames carry at most 64 bytes; checked first, so the bit arithmetic below
            // stays far from overflow whatever the file says.
            if m.size > MAX_MESSAGE_BYTES {
                return Err(Error::Dbc {
                    file: what.to_owned(),
                    why: format!("{}: length {} bytes (0..={MAX_MESSAGE_BYTES})", m.name, m.size),
                });
            }
            let mut signals = Vec::new();
            for s in &m.signals {
                let bad = |why: String| Error::Dbc {
                    file: what.to_owned(),
                    why: format!("{}.{}: {why}", m.name, s.name),
                };
                if !(1..=64).contains(&s.size) {
                    return Err(bad(format!("length {} bits (1..=64)", s.size)));
                }
                if s.start_bit >= 8 * MAX_MESSAGE_BYTES {
                    return Err(bad(format!(
                        "start bit {} (0..={})",
                        s.start_bit,
                        8 * MAX_MESSAGE_BYTES - 1
                    )));
                }
                let (start, size) = (s.start_bit as u32, s.size as u32); // < 512 and ≤ 64: checked
                                                                         // Intel signals count up from the start bit, Motorola ones down (then on into
                                                                         // the next byte): the span must stay inside 64 bytes.
                let fits = if s.byte_order == ByteOrder::LittleEndian {
                    start + size <= 8 * MAX_MESSAGE_BYTES as u32
                } else {
                    let (byte, bit) = (start / 8, start % 8);
                    size <= bit + 1
                        || byte * 8 + (size - bit - 1).div_ceil(8) * 8 < 8 * MAX_MESSAGE_BYTES as u32
                };
                if !fits {
                    return Err(bad(format!(
                        "start bit {start}, {size} bits: reaches past {MAX_MESSAGE_BYTES} bytes"
                    )));
                }
                let little_endian = s.byte_order == ByteOrder::LittleEndian;
                let spec = SignalSpec {
                    name: s.name.clone(),
                    start,
                    size,
                    little_endian,
                    signed: s.value_type == ValueType::Signed,
                    factor: s.factor,
                    offset: s.offset,
                    unit: s.unit.clone(),
                    mux: match s.multiplexer_indicator {
                        MultiplexIndicator::MultiplexedSignal(v)
                        | MultiplexIndicator::MultiplexorAndMultiplexedSignal(v) => Some(v),
                        _ => None,
                    },
                    is_multiplexor: matches!(
                        s.multiplexer_indicator,
                        MultiplexIndicator::Multiplexor
                            | MultiplexIndicator::MultiplexorAndMultiplexedSignal(_)
                    ),
                    values: Vec::new(),
                };
                // Every bit must lie inside the declared length.
                let last = bits(&spec).max().unwrap_or(0);
                if last as u64 >= 8 * m.size.max(1) && m.size > 0 {
                    return Err(bad(format!("bits reach bit {last}, past the message's {} bytes", m.size)));
                }
                signals.push(spec);
            }
            messages.push(MessageSpec {
                name: m.name.clone(),
                dbc_id: m.id.raw(),
                size: m.size as usize,
                signals,
            });
        }
        for vd in &dbc.value_descriptions {
            if let ValueDescription::Signal { message_id, name, value_descriptions } = vd {
                if let Some(sig) = messages
                    .iter_mut()
                    .find(|m| m.dbc_id == message_id.raw())
                    .and_then(|m| m.signals.iter_mut().find(|s| &s.name == name))
                {
                    sig.values = value_descriptions.iter().map(|v| (v.id, v.description.clone())).collect();
                }
            }
        }
        let by_id = messages.iter().enumerate().map(|(i, m)| (m.dbc_id, i)).collect();
        Ok(Database { messages, by_id })
    }

    /// Every message.
    pub fn messages(&self) -> &[MessageSpec] {
        &self.messages
    }

    /// The message with this DBC identifier.
    pub fn message(&self, dbc_id: u32) -> Option<&MessageSpec> {
        self.by_id.get(&dbc_id).map(|&i| &self.messages[i])
    }

    /// The message of this name.
    pub fn message_named(&self, name: &str) -> Option<&MessageSpec> {
        self.messages.iter().find(|m| m.name == name)
    }
}

/// The longest CAN (FD) payload, bytes.
const MAX_MESSAGE_BYTES: u64 = 64;

/// The bit numbers of a signal, most significant first.
fn bits(s: &SignalSpec) -> impl Iterator<Item = u32> + '_ {
    let mut pos = if s.little_endian { s.start + s.size - 1 } else { s.start };
    (0..s.size).map(move |_| {
        let here = pos;
        pos = if s.little_endian {
            pos.wrapping_sub(1)
        } else if pos % 8 == 0 {
            pos + 15
        } else {
            pos - 1
        };
        here
    })
}

/// The raw value of `s` in `data` (sign-extended when signed); `None` when a bit lies past the
/// data.
pub fn raw_value(s: &SignalSpec, data: &[u8]) -> Option<i64> {
    let mut v: u64 = 0;
    for b in bits(s) {
        let byte = *data.get((b / 8) as usize)?;
        v = (v << 1) | u64::from((byte >> (b % 8)) & 1);
    }
    Some(if s.signed && s.size < 64 && v >> (s.size - 1) & 1 == 1 {
        (v | !0u64 << s.size) as i64
    } else {
        v as i64
    })
}

/// Encodes `raw` (low `size` bits) into `data` (tests, log generation).
pub fn put_raw(s: &SignalSpec, raw: i64, data: &mut [u8]) {
    let v = raw as u64;
    for (k, b) in bits(s).enumerate() {
        let bit = (v >> (s.size as usize - 1 - k)) & 1;
        let byte = &mut data[(b / 8) as usize];
        *byte = (*byte & !(1 << (b % 8))) | ((bit as u8) << (b % 8));
    }
}

/// Why a frame of a known message was not decoded.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Reject {
    /// The frame's length differs from the DBC's.
    WrongLength {
        /// Bytes received.
        got: usize,
        /// Bytes declared.
        want: usize,
    },
}

impl MessageSpec {
    /// Decodes every signal present in `msg` (multiplexed ones only for the multiplexor's value).
    pub fn decode(&self, msg: &CanMsg) -> std::result::Result<Vec<Decoded>, Reject> {
        let data = msg.data();
        if data.len() != self.size {
            return Err(Reject::WrongLength { got: data.len(), want: self.size });
        }
        let mux = self.signals.iter().find(|s| s.is_multiplexor).and_then(|s| raw_value(s, data));
        let mut out = Vec::with_capacity(self.signals.len());
        for s in &self.signals {
            if let Some(want) = s.mux {
                if mux.map(|m| m as u64) != Some(want) {
                    continue;
                }
            }
            let Some(raw) = raw_value(s, data) else { continue };
            let label = s.values.iter().find(|(v, _)| *v == raw).map(|(_, n)| n.clone());
            out.push(Decoded {
                name: s.name.clone(),
                raw,
                physical: raw as f64 * s.factor + s.offset,
                label,
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sig(start: u32, size: u32, le: bool, signed: bool) -> SignalSpec {
        SignalSpec {
            name: "S".into(),
            start,
            size,
            little_endian: le,
            signed,
            factor: 1.0,
            offset: 0.0,
            unit: String::new(),
            mux: None,
            is_multiplexor: false,
            values: vec![],
        }
    }

    #[test]
    fn intel_and_motorola_layouts_by_hand() {
        // Intel 12 bits from bit 4: the high nibble of byte 0 and all of byte 1.
        let data = [0xA0, 0xBC, 0, 0, 0, 0, 0, 0];
        assert_eq!(raw_value(&sig(4, 12, true, false), &data), Some(0xBCA));
        // Motorola 12 bits from bit 7 (MSB of byte 0): byte 0, then the high nibble of byte 1.
        assert_eq!(raw_value(&sig(7, 12, false, false), &data), Some(0xA0B));
        // Motorola 16 bits from bit 23 (byte 2 MSB): bytes 2, 3 as a big-endian word.
        let d = [0, 0, 0x12, 0x34, 0, 0, 0, 0];
        assert_eq!(raw_value(&sig(23, 16, false, false), &d), Some(0x1234));
        // Signed: 8 bits 0xFE = -2.
        assert_eq!(raw_value(&sig(0, 8, true, true), &[0xFE]), Some(-2));
        assert_eq!(raw_value(&sig(0, 8, true, false), &[0xFE]), Some(254));
        // 64-bit signals and bits past the data.
        assert_eq!(raw_value(&sig(0, 64, true, true), &[0xFF; 8]), Some(-1));
        assert_eq!(raw_value(&sig(56, 16, true, false), &[0; 8]), None);
    }

    #[test]
    fn put_then_get_is_identity() {
        for (start, size, le) in
            [(0, 1, true), (3, 7, true), (7, 4, false), (12, 20, false), (0, 64, true), (7, 64, false)]
        {
            for raw in [0i64, 1, 5, -1, i64::MIN >> (64 - size)] {
                let s = sig(start, size, le, true);
                let mut d = [0u8; 8];
                put_raw(&s, raw, &mut d);
                let mask = if size == 64 { u64::MAX } else { (1u64 << size) - 1 };
                let want = raw_value(&s, &d).unwrap() as u64 & mask;
                assert_eq!(want, raw as u64 & mask, "{start}|{size}@{le} {raw}");
            }
        }
    }
}
