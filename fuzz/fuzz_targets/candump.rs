//! The candump `-L` log parser on arbitrary text: errors, never a panic; what parses prints back
//! to a frame that parses to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use mirrorview_can::{parse_frame, parse_log};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(entries) = parse_log(text) {
        for e in entries {
            if e.msg.kind != mirrorview_can::Kind::Remote {
                let again = parse_frame(&e.msg.to_string()).expect("a printed frame parses");
                assert_eq!(again, e.msg);
            }
        }
    }
    for line in text.lines() {
        let _ = parse_frame(line);
    }
});
