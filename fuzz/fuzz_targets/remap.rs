//! The remap kernels on arbitrary small sources, strides, data lengths and maps: the fastest path
//! (AVX2 where the CPU has it) and the portable one give the scalar oracle's bytes, into RGB8 and
//! into YUV 4:2:0 planes; an image or map assembled by hand with sizes that do not hold is an
//! error. Under AddressSanitizer any read past the source, the maps or the output is a crash.
//!
//! Input: 8 header bytes (format, kernel and map kind; source width and height; stride padding;
//! extra bytes after the last row; output width and height; fill), then 6 bytes per output pixel
//! (x, y, fraction), then the source's bytes (what is left, cycled).
#![no_main]

use libfuzzer_sys::fuzz_target;
use mirrorview_restore::{
    remap_with, remap_yuv420_with, FixedMap, FloatMap, ImageMut, ImageRef, Interp, MapGeometry, MapRef, Path,
    PixelFormat, Yuv420Layout,
};

fuzz_target!(|data: &[u8]| {
    if data.len() < 8 {
        return;
    }
    let (head, rest) = data.split_at(8);
    let format = [PixelFormat::Rgb8, PixelFormat::Gray8, PixelFormat::Yuyv][usize::from(head[0] % 3)];
    let interp = [Interp::Nearest, Interp::Bilinear, Interp::Bicubic][usize::from(head[0] / 3 % 3)];
    let float = head[0] & 0x80 != 0;
    let mut sw = 1 + u32::from(head[1] % 40);
    if format == PixelFormat::Yuyv {
        sw += sw % 2;
    }
    let sh = 1 + u32::from(head[2] % 12);
    let bpp = format.bytes_per_pixel();
    let stride = bpp * sw as usize + usize::from(head[3] % 8);
    let len = stride * (sh as usize - 1) + bpp * sw as usize + usize::from(head[4] % 16);
    let (w, h) = (1 + u32::from(head[5] % 24), 1 + u32::from(head[6] % 5));
    let fill = [head[7], head[7].wrapping_mul(7), head[7] ^ 0x5a];
    let n = (w * h) as usize;
    if rest.len() < 6 * n + 1 {
        return;
    }
    let (cells, pixels) = rest.split_at(6 * n);
    let src_bytes: Vec<u8> = pixels.iter().copied().cycle().take(len).collect();
    let geometry = MapGeometry { width: w, height: h, src_width: sw, src_height: sh };
    // Coordinates over the source and a few pixels around it, where the kernels' bounds lie.
    let span = |b: u8, size: u32| f32::from(b) / 255.0 * (size as f32 + 8.0) - 4.0;
    let (mut mx, mut my, mut xy, mut frac) = (vec![], vec![], vec![], vec![]);
    for c in cells.chunks_exact(6) {
        let (x, y) = (span(c[0], sw) + f32::from(c[1]) / 256.0, span(c[2], sh) + f32::from(c[3]) / 256.0);
        let invalid = c[4] == 0xff;
        mx.push(if invalid { -1.0 } else { x });
        my.push(if invalid { -1.0 } else { y });
        // Fixed cells straight from the bytes: the integer part near the source, any fraction
        // bits (the invalid flag included), as a map file assembled by hand could hold.
        xy.push([i16::from(c[0] as i8) + (sw / 2) as i16, i16::from(c[2] as i8) / 8 + (sh / 2) as i16]);
        frac.push(u16::from_le_bytes([c[4], c[5]]));
    }
    let float_map = FloatMap { geometry, map_x: mx, map_y: my };
    let fixed_map = FixedMap { geometry, xy, frac };
    let map = if float { MapRef::Float(&float_map) } else { MapRef::Fixed(&fixed_map) };
    let src = ImageRef::new(sw, sh, stride, format, &src_bytes).expect("a consistent source");

    let out_format = if format == PixelFormat::Gray8 { PixelFormat::Gray8 } else { PixelFormat::Rgb8 };
    let run = |path: Path| {
        let mut out = vec![0u8; out_format.bytes_per_pixel() * n];
        let mut dst = ImageMut::packed(w, h, out_format, &mut out).expect("output");
        remap_with(&src, map, interp, fill, &mut dst, path).expect("remap of a consistent source");
        out
    };
    let oracle = run(Path::Scalar);
    assert!(run(Path::Portable) == oracle, "portable differs from the oracle");
    assert!(run(Path::Best) == oracle, "best differs from the oracle");
    if format != PixelFormat::Gray8 {
        let planes = |path: Path| {
            let mut p = vec![0u8; Yuv420Layout { width: w, height: h }.len()];
            remap_yuv420_with(&src, map, interp, fill, &mut p, path).expect("planes");
            p
        };
        assert!(planes(Path::Best) == planes(Path::Scalar), "planes: best differs from the oracle");
    }

    // The same bytes as an image assembled by hand with the data cut short, or a stride shorter
    // than a row: an error, not a read past the data.
    let need = stride * (sh as usize - 1) + bpp * sw as usize;
    let cut = need.saturating_sub(1 + usize::from(head[4] % 4));
    for bad in
        [ImageRef { data: &src_bytes[..cut], ..src }, ImageRef { stride: bpp * sw as usize - 1, ..src }]
    {
        let mut out = vec![0u8; out_format.bytes_per_pixel() * n];
        let mut dst = ImageMut::packed(w, h, out_format, &mut out).expect("output");
        for path in [Path::Best, Path::Scalar] {
            assert!(
                remap_with(&bad, map, interp, fill, &mut dst, path).is_err(),
                "inconsistent source accepted"
            );
        }
    }
});
