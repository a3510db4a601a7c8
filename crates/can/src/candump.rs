//! CAN frames as mirrorview handles them, and the candump `-L` log format (what `candump -L`
//! and python-can's `.log` writer produce): `(1436509052.249713) vcan0 3E8#0100`.
//!
//! Line forms: `ID#DATA` (classic; 3 hex digits = 11-bit ID, 8 = 29-bit), `ID#R[LEN]` (remote),
//! `ID##FDATA` (CAN FD: one hex flags digit, then up to 64 bytes), and error frames as an 8-digit
//! ID with the error flag (0x20000000) set. Blank lines and `#` comments are skipped.

use std::fmt;

use crate::error::{Error, Result};

/// CAN_EFF_FLAG: a 29-bit identifier.
pub const EFF_FLAG: u32 = 0x8000_0000;
/// CAN_RTR_FLAG: a remote frame.
pub const RTR_FLAG: u32 = 0x4000_0000;
/// CAN_ERR_FLAG: an error frame.
pub const ERR_FLAG: u32 = 0x2000_0000;

/// What a frame is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Classic CAN data frame (≤ 8 bytes).
    Data,
    /// CAN FD data frame (≤ 64 bytes).
    Fd,
    /// Remote request (no data).
    Remote,
    /// Error frame: the controller's error class in `id`, details in the data.
    Error,
}

/// One CAN frame.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct CanMsg {
    /// Identifier (11 or 29 bits, without flags; for an error frame, the error class bits).
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Data, remote, FD or error.
    pub kind: Kind,
    len: u8,
    data: [u8; 64],
}

impl CanMsg {
    /// A frame; `data` longer than 64 bytes (8 for classic) is an error.
    pub fn new(id: u32, extended: bool, kind: Kind, data: &[u8]) -> Result<Self> {
        let max = if kind == Kind::Fd { 64 } else { 8 };
        if data.len() > max {
            return Err(Error::Frame(format!("{} data bytes (at most {max})", data.len())));
        }
        let id_max = if extended { 0x1FFF_FFFF } else { 0x7FF };
        if kind != Kind::Error && id > id_max {
            return Err(Error::Frame(format!(
                "ID {id:#X} does not fit {} bits",
                if extended { 29 } else { 11 }
            )));
        }
        let mut d = [0u8; 64];
        d[..data.len()].copy_from_slice(data);
        Ok(CanMsg { id, extended, kind, len: data.len() as u8, data: d })
    }

    /// The data bytes.
    pub fn data(&self) -> &[u8] {
        &self.data[..usize::from(self.len)]
    }

    /// The identifier as DBC files write it (29-bit IDs with bit 31 set).
    pub fn dbc_id(&self) -> u32 {
        if self.extended {
            self.id | EFF_FLAG
        } else {
            self.id
        }
    }
}

impl fmt::Debug for CanMsg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self}")
    }
}

impl fmt::Display for CanMsg {
    /// candump `-L` form.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let hex: String = self.data().iter().map(|b| format!("{b:02X}")).collect();
        match (self.kind, self.extended) {
            (Kind::Error, _) => write!(f, "{:08X}#{hex}", self.id | ERR_FLAG),
            (Kind::Remote, false) => write!(f, "{:03X}#R", self.id),
            (Kind::Remote, true) => write!(f, "{:08X}#R", self.id),
            (Kind::Fd, false) => write!(f, "{:03X}##0{hex}", self.id),
            (Kind::Fd, true) => write!(f, "{:08X}##0{hex}", self.id),
            (Kind::Data, false) => write!(f, "{:03X}#{hex}", self.id),
            (Kind::Data, true) => write!(f, "{:08X}#{hex}", self.id),
        }
    }
}

/// One line of a candump log.
#[derive(Clone, Debug, PartialEq)]
pub struct LogEntry {
    /// Timestamp (s, as logged: usually the Unix time of reception).
    pub t: f64,
    /// Interface the frame was seen on.
    pub iface: String,
    /// The frame.
    pub msg: CanMsg,
}

fn hex_bytes(s: &str) -> std::result::Result<Vec<u8>, String> {
    if !s.is_ascii() {
        return Err(format!("data {s:?} is not hex"));
    }
    if s.len() % 2 != 0 {
        return Err(format!("data {s:?} has an odd number of hex digits"));
    }
    // Bytes, not `&str` slices: a multi-byte character must be an error, not a panic (fuzzing).
    let digit = |b: u8| char::from(b).to_digit(16).map(|d| d as u8);
    s.as_bytes()
        .chunks_exact(2)
        .map(|p| match (digit(p[0]), digit(p[1])) {
            (Some(h), Some(l)) => Ok(h << 4 | l),
            _ => Err(format!("data {s:?} is not hex")),
        })
        .collect()
}

/// Parses one frame in candump's `ID#DATA` notation (also what `cansend` takes).
pub fn parse_frame(s: &str) -> std::result::Result<CanMsg, String> {
    let (id_s, rest) = s.split_once('#').ok_or_else(|| format!("{s:?}: expected ID#DATA"))?;
    if id_s.is_empty() || id_s.len() > 8 || !id_s.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!("{s:?}: the ID must be 3 (11-bit) or 8 (29-bit) hex digits"));
    }
    let raw = u32::from_str_radix(id_s, 16).map_err(|e| format!("{s:?}: {e}"))?;
    let extended = id_s.len() > 3;
    let frame = |id: u32, kind: Kind, data: &[u8]| {
        CanMsg::new(id, extended, kind, data).map_err(|e| format!("{s:?}: {e}"))
    };
    if extended && raw & ERR_FLAG != 0 {
        return frame(raw & 0x1FFF_FFFF, Kind::Error, &hex_bytes(rest)?);
    }
    if !extended && raw > 0x7FF {
        return Err(format!("{s:?}: a 3-digit ID is 11 bits (at most 7FF)"));
    }
    let id = raw & 0x1FFF_FFFF;
    if let Some(fd) = rest.strip_prefix('#') {
        let mut chars = fd.chars();
        let flags = chars.next().and_then(|c| c.to_digit(16));
        if flags.is_none() {
            return Err(format!("{s:?}: an FD frame is ID##FLAGS DATA with one hex flags digit"));
        }
        return frame(id, Kind::Fd, &hex_bytes(chars.as_str())?);
    }
    if let Some(len) = rest.strip_prefix(['R', 'r']) {
        if !(len.is_empty() || len.parse::<u8>().is_ok_and(|l| l <= 8)) {
            return Err(format!("{s:?}: a remote frame is ID#R or ID#R0..8"));
        }
        return frame(id, Kind::Remote, &[]);
    }
    let data = rest.replace('.', "");
    frame(id, Kind::Data, &hex_bytes(&data)?)
}

/// Parses a whole log; errors name the line.
pub fn parse_log(text: &str) -> Result<Vec<LogEntry>> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        out.push(parse_line(line).map_err(|why| Error::Log { line: n + 1, why })?);
    }
    Ok(out)
}

/// Parses one `(TIME) IFACE FRAME` line.
pub fn parse_line(line: &str) -> std::result::Result<LogEntry, String> {
    let mut parts = line.split_whitespace();
    let (Some(ts), Some(iface), Some(frame)) = (parts.next(), parts.next(), parts.next()) else {
        return Err(format!("{line:?}: expected \"(TIME) IFACE ID#DATA\""));
    };
    let t = ts
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .and_then(|t| t.parse::<f64>().ok())
        .filter(|t| t.is_finite() && *t >= 0.0)
        .ok_or_else(|| format!("{ts:?}: the timestamp must be (SECONDS), e.g. (1436509052.249713)"))?;
    let msg = parse_frame(frame)?;
    Ok(LogEntry { t, iface: iface.to_owned(), msg })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_form_and_prints_it_back() {
        for (text, id, ext, kind, data) in [
            ("3E8#0102", 0x3E8, false, Kind::Data, vec![1, 2]),
            ("3E8#", 0x3E8, false, Kind::Data, vec![]),
            (
                "18FEF100#0011223344556677",
                0x18FE_F100,
                true,
                Kind::Data,
                vec![0, 0x11, 0x22, 0x33, 0x44, 0x55, 0x66, 0x77],
            ),
            ("123#R", 0x123, false, Kind::Remote, vec![]),
            ("123##0112233", 0x123, false, Kind::Fd, vec![0x11, 0x22, 0x33]),
            ("20000004#0004000000000000", 4, true, Kind::Error, vec![0, 4, 0, 0, 0, 0, 0, 0]),
        ] {
            let m = parse_frame(text).unwrap();
            assert_eq!((m.id, m.extended, m.kind, m.data()), (id, ext, kind, &data[..]), "{text}");
            if kind != Kind::Remote {
                assert_eq!(parse_frame(&m.to_string()).unwrap(), m, "{text} round trip");
            }
        }
        let fd64 = format!("7FF##1{}", "AB".repeat(64));
        assert_eq!(parse_frame(&fd64).unwrap().data().len(), 64);
    }

    #[test]
    fn rejects_malformed_frames_saying_why() {
        for (text, why) in [
            ("3E8", "expected ID#DATA"),
            ("#01", "3 (11-bit) or 8 (29-bit) hex digits"),
            ("800#01", "at most 7FF"),
            ("3E8#012", "odd number of hex digits"),
            ("3E8#zz", "not hex"),
            ("3E8#0é", "not hex"), // found by fuzzing: a multi-byte character in the data
            ("3E8##0é", "not hex"),
            ("3E8#010203040506070809", "9 data bytes (at most 8)"),
            ("3E8##", "one hex flags digit"),
            ("3E8#R9", "ID#R0..8"),
            (&format!("7FF##0{}", "00".repeat(65)), "65 data bytes (at most 64)"),
        ] {
            let e = parse_frame(text).unwrap_err();
            assert!(e.contains(why), "{text}: {e}");
        }
    }

    #[test]
    fn logs_name_the_bad_line() {
        let log = "# a comment\n(1.000000) vcan0 3E8#01\n\n(1.5) vcan0 3E8#0\n";
        let e = parse_log(log).unwrap_err().to_string();
        assert!(e.contains("line 4") && e.contains("odd number"), "{e}");
        let ok = parse_log("(1.000000) vcan0 3E8#01\n(1.100000) can1 123#R\n").unwrap();
        assert_eq!(ok.len(), 2);
        assert_eq!((ok[1].t, ok[1].iface.as_str()), (1.1, "can1"));
        assert!(parse_line("(x) vcan0 3E8#01").unwrap_err().contains("timestamp"));
        assert!(parse_line("(-1) vcan0 3E8#01").unwrap_err().contains("timestamp"));
    }
}
