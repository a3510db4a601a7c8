//! MJPEG frames as UVC cameras send them, decoded by libjpeg-turbo: 4:2:2, with or without the
//! Huffman tables, and the errors for frames that are not what the stream promised.
#![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the report

use mirrorview_capture::decode_mjpeg;

fn test_image(w: usize, h: usize) -> Vec<u8> {
    let mut rgb = vec![0u8; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let i = 3 * (y * w + x);
            rgb[i] = (x * 255 / w) as u8;
            rgb[i + 1] = (y * 255 / h) as u8;
            rgb[i + 2] = if (x / 16 + y / 16) % 2 == 0 { 40 } else { 200 };
        }
    }
    rgb
}

fn encode(rgb: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut c = turbojpeg::Compressor::new().unwrap();
    c.set_quality(92).unwrap();
    c.set_subsamp(turbojpeg::Subsamp::Sub2x1).unwrap(); // 4:2:2, as UVC cameras send
    let img = turbojpeg::Image {
        pixels: rgb,
        width: w,
        pitch: 3 * w,
        height: h,
        format: turbojpeg::PixelFormat::RGB,
    };
    c.compress_to_vec(img).unwrap()
}

/// The JPEG without its DHT segments (many UVC cameras leave them out of MJPEG frames).
fn strip_dht(jpeg: &[u8]) -> Vec<u8> {
    let mut out = jpeg[..2].to_vec();
    let mut i = 2;
    while i + 4 <= jpeg.len() {
        assert_eq!(jpeg[i], 0xFF);
        let marker = jpeg[i + 1];
        if marker == 0xDA {
            out.extend_from_slice(&jpeg[i..]); // start of scan: the rest is entropy-coded data
            return out;
        }
        let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
        if marker != 0xC4 {
            out.extend_from_slice(&jpeg[i..i + 2 + len]);
        }
        i += 2 + len;
    }
    panic!("no start of scan");
}

#[test]
fn decodes_422_frames_with_and_without_huffman_tables() {
    let (w, h) = (320usize, 240usize);
    let rgb = test_image(w, h);
    let jpeg = encode(&rgb, w, h);
    let mut dec = None;
    let mut a = Vec::new();
    decode_mjpeg(&mut dec, &jpeg, w as u32, h as u32, &mut a).unwrap();
    assert_eq!(a.len(), rgb.len());
    // Quality 92: close to the original (mean absolute error below 3 levels of 255).
    let mae = a.iter().zip(&rgb).map(|(x, y)| u64::from(x.abs_diff(*y))).sum::<u64>() as f64 / a.len() as f64;
    assert!(mae < 3.0, "mean abs error {mae}");
    let stripped = strip_dht(&jpeg);
    assert!(stripped.len() < jpeg.len(), "the DHT segments were removed");
    let mut b = Vec::new();
    decode_mjpeg(&mut dec, &stripped, w as u32, h as u32, &mut b).unwrap();
    assert_eq!(a, b, "the standard tables libjpeg-turbo supplies are the ones the encoder used");
}

#[test]
fn rejects_frames_of_another_size_and_corrupt_ones() {
    let (w, h) = (64usize, 48usize);
    let jpeg = encode(&test_image(w, h), w, h);
    let mut dec = None;
    let mut out = Vec::new();
    let e = decode_mjpeg(&mut dec, &jpeg, 640, 480, &mut out).unwrap_err();
    assert!(e.contains("a 64x48 JPEG in a 640x480 stream"), "{e}");
    let e = decode_mjpeg(&mut dec, b"not a jpeg at all", 64, 48, &mut out).unwrap_err();
    assert!(e.contains("not a JPEG frame"), "{e}");
    // Truncated mid-scan (a USB packet lost): an error, not a crash or a silent half frame.
    let cut = &jpeg[..jpeg.len() / 2];
    let r = decode_mjpeg(&mut dec, cut, 64, 48, &mut out);
    assert!(r.is_err(), "a truncated frame is reported");
}
