//! Random bytes from the operating system (`getrandom(2)` on Linux): the web display's session
//! ids, which must be unguessable, and the streams' epochs, which must only differ.

/// Fills `buf` from the OS's cryptographic random source.
pub(crate) fn fill_secure(buf: &mut [u8]) -> Result<(), getrandom::Error> {
    getrandom::getrandom(buf)
}

/// Fills `buf` with bytes that differ between calls and between runs: the OS's random bytes, or
/// where it fails (it does not on Linux ≥ 3.17), the clock and a counter. Not for secrets.
pub(crate) fn fill(buf: &mut [u8]) {
    if fill_secure(buf).is_ok() {
        return;
    }
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let t = crate::selection::unix_ns_now();
    let mixed = (t ^ n.rotate_left(32)).wrapping_mul(0x9e37_79b9_7f4a_7c15).to_le_bytes();
    for (k, b) in buf.iter_mut().enumerate() {
        *b = mixed[k % 8] ^ (k as u8);
    }
}
