//! The frame clients see instead of a stale image: "NO SIGNAL" and why, in large letters on a
//! dark ground with a red border, at the view's size (so a display shows it like any frame).

/// 5×7 capitals, one byte per row, bit 4 = the leftmost column.
const GLYPHS: [[u8; 7]; 26] = [
    [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11], // A
    [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E], // B
    [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E], // C
    [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E], // D
    [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F], // E
    [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10], // F
    [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F], // G
    [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11], // H
    [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E], // I
    [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C], // J
    [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11], // K
    [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F], // L
    [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11], // M
    [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11], // N
    [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E], // O
    [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10], // P
    [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D], // Q
    [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11], // R
    [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E], // S
    [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04], // T
    [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E], // U
    [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04], // V
    [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A], // W
    [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11], // X
    [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04], // Y
    [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F], // Z
];

const GROUND: [u8; 3] = [24, 24, 24];
const BORDER: [u8; 3] = [200, 0, 0];
const INK: [u8; 3] = [255, 255, 255];

/// Draws `text` (capitals and spaces) centred on row `cy` with `scale`-px dots.
fn draw(rgb: &mut [u8], w: u32, h: u32, text: &str, cy: i64, scale: u32) {
    let n = text.chars().count() as i64;
    let (s, w, h) = (i64::from(scale), i64::from(w), i64::from(h));
    // 5 columns and one space per glyph.
    let x0 = (w - (6 * n - 1) * s) / 2;
    let y0 = cy - 7 * s / 2;
    for (k, ch) in text.chars().enumerate() {
        let Some(glyph) = ch.is_ascii_uppercase().then(|| GLYPHS[(ch as u8 - b'A') as usize]) else {
            continue;
        };
        for (gy, bits) in glyph.iter().enumerate() {
            for gx in 0..5 {
                if bits & (0x10 >> gx) == 0 {
                    continue;
                }
                for dy in 0..s {
                    let y = y0 + gy as i64 * s + dy;
                    for dx in 0..s {
                        let x = x0 + (6 * k as i64 + gx) * s + dx;
                        if (0..w).contains(&x) && (0..h).contains(&y) {
                            let i = 3 * (y * w + x) as usize;
                            rgb[i..i + 3].copy_from_slice(&INK);
                        }
                    }
                }
            }
        }
    }
}

/// The no-signal image (packed RGB8) of a `w`×`h` view, saying `why` under "NO SIGNAL".
pub(crate) fn render(w: u32, h: u32, why: &str) -> Vec<u8> {
    let mut rgb: Vec<u8> = GROUND.iter().copied().cycle().take(3 * (w * h) as usize).collect();
    let border = (w.min(h) / 40).max(1);
    for y in 0..h {
        for x in 0..w {
            if x < border || y < border || x >= w - border || y >= h - border {
                let i = 3 * (y * w + x) as usize;
                rgb[i..i + 3].copy_from_slice(&BORDER);
            }
        }
    }
    // "NO SIGNAL" spans about 60 % of the width; the reason line is half as tall.
    let big = ((w * 6 / 10) / (6 * 9)).clamp(1, (h / 4 / 7).max(1));
    let small = (big / 2).max(1);
    let cy = i64::from(h) / 2;
    draw(&mut rgb, w, h, "NO SIGNAL", cy - i64::from(4 * big), big);
    draw(&mut rgb, w, h, why, cy + i64::from(5 * small), small);
    rgb
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ink(rgb: &[u8]) -> usize {
        rgb.chunks_exact(3).filter(|p| *p == INK).count()
    }

    #[test]
    fn glyphs_are_five_columns_wide() {
        for g in GLYPHS {
            assert!(g.iter().all(|&r| r < 0x20), "5 bits per row");
            assert!(g.iter().any(|&r| r != 0), "every glyph has ink");
        }
    }

    #[test]
    fn says_no_signal_and_why_centred_with_a_border() {
        let (w, h) = (640, 360);
        let a = render(w, h, "NO CAMERA");
        let b = render(w, h, "STALLED");
        assert_eq!(a.len(), 3 * 640 * 360);
        assert_ne!(a, b, "the reason is written");
        assert_eq!(&a[..3], &BORDER);
        // "NO SIGNAL" alone: draw it on a blank ground and count its dots.
        let mut only = vec![0u8; a.len()];
        draw(&mut only, w, h, "NO SIGNAL", 100, 4);
        let dots: usize = "NOSIGNAL"
            .chars()
            .map(|c| GLYPHS[(c as u8 - b'A') as usize].iter().map(|r| r.count_ones() as usize).sum::<usize>())
            .sum();
        assert_eq!(ink(&only), dots * 16, "every dot drawn, 4x4 px each");
        // Centred: the ink's columns are symmetric about the middle within one dot.
        let cols: Vec<u32> =
            (0..w).filter(|&x| (0..h).any(|y| only[3 * (y * w + x) as usize] == 255)).collect();
        let (l, r) = (cols[0], w - 1 - cols[cols.len() - 1]);
        assert!(l.abs_diff(r) <= 4, "left margin {l}, right margin {r}");
        // Tiny views still get a frame (no panic, border and ground).
        assert_eq!(render(3, 2, "FROZEN IMAGE").len(), 18);
    }
}
