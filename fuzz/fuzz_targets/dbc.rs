//! The DBC parser (can-dbc) and our decoder on arbitrary files and frames: the first bytes are a
//! frame's data, the rest DBC text; every message is decoded from that data (its declared length
//! and two wrong ones). Errors, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mirrorview_can::{CanMsg, Database, Kind};

fuzz_target!(|data: &[u8]| {
    if data.len() < 64 {
        return;
    }
    let (frame, text) = data.split_at(64);
    let Ok(text) = std::str::from_utf8(text) else { return };
    let Ok(db) = Database::parse(text, "fuzz.dbc") else { return };
    for m in db.messages() {
        for len in [m.size.min(64), m.size.saturating_sub(1).min(64), 8usize] {
            let kind = if len > 8 { Kind::Fd } else { Kind::Data };
            let ext = m.dbc_id & 0x8000_0000 != 0;
            let id = m.dbc_id & if ext { 0x1FFF_FFFF } else { 0x7FF };
            if let Ok(msg) = CanMsg::new(id, ext, kind, &frame[..len]) {
                let _ = m.decode(&msg);
            }
        }
    }
});
