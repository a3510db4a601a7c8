//! Writing `f32` arrays as NumPy `.npy` (format 1.0, little-endian, C order), so maps load with
//! `numpy.load` and feed `cv2.remap` directly.

use std::io::Write;

/// Writes a `height × width` `f32` array to `out` in `.npy` format.
pub fn write_npy_f32(out: &mut impl Write, height: usize, width: usize, data: &[f32]) -> std::io::Result<()> {
    if data.len() != height * width {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("npy: {} values for a {height}x{width} array", data.len()),
        ));
    }
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Magic (6) + version (2) + length (2) + header + '\n' must be a multiple of 64.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    out.write_all(b"\x93NUMPY\x01\x00")?;
    out.write_all(&(header.len() as u16).to_le_bytes())?;
    out.write_all(header.as_bytes())?;
    let mut buf = Vec::with_capacity(4 * data.len());
    for v in data {
        buf.extend_from_slice(&v.to_le_bytes());
    }
    out.write_all(&buf)
}

#[cfg(test)]
mod tests {
    #[test]
    fn header_is_aligned() {
        let mut v = Vec::new();
        super::write_npy_f32(&mut v, 2, 3, &[0.0; 6]).unwrap();
        let hlen = u16::from_le_bytes([v[8], v[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        assert_eq!(v.len(), 10 + hlen + 24);
        assert_eq!(v[10 + hlen - 1], b'\n');
    }
}
