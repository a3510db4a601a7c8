//! The camera frames the monitor reads: packed RGB8, packed YUYV (4:2:2) or GRAY8, row-major,
//! no padding. Only luma is used (BT.601: `Y = 0.299 R + 0.587 G + 0.114 B`; YUYV's Y bytes).

use crate::error::{bad, Result};

/// A borrowed camera frame.
#[derive(Clone, Copy, Debug)]
pub struct FrameRef<'a> {
    format: Format,
    width: usize,
    height: usize,
    /// Bytes from one row to the next.
    stride: usize,
    data: &'a [u8],
}

/// Pixel layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// 3 bytes per pixel, R G B.
    Rgb8,
    /// 2 bytes per pixel, Y0 U Y1 V per pixel pair.
    Yuyv,
    /// 1 byte per pixel.
    Gray8,
}

impl Format {
    fn bytes_per_pixel(self) -> usize {
        match self {
            Format::Rgb8 => 3,
            Format::Yuyv => 2,
            Format::Gray8 => 1,
        }
    }
}

impl<'a> FrameRef<'a> {
    /// Wraps `data`: `width × height` pixels of `format`; its length must match exactly (YUYV
    /// needs an even width).
    pub fn new(format: Format, width: u32, height: u32, data: &'a [u8]) -> Result<Self> {
        let (w, h) = (width as usize, height as usize);
        if w < 2 || h < 2 || (format == Format::Yuyv && w % 2 != 0) {
            return Err(bad("frame.size", (width, height), "at least 2 × 2 (an even width for YUYV)"));
        }
        let need = w * h * format.bytes_per_pixel();
        if data.len() != need {
            return Err(bad("frame.bytes", data.len(), format!("{need} for {width}×{height} {format:?}")));
        }
        Ok(FrameRef { format, width: w, height: h, stride: w * format.bytes_per_pixel(), data })
    }

    /// [`Self::new`] with rows `stride` bytes apart (at least a row's bytes; the last row needs
    /// only its own).
    pub fn with_stride(
        format: Format,
        width: u32,
        height: u32,
        stride: usize,
        data: &'a [u8],
    ) -> Result<Self> {
        let (w, h) = (width as usize, height as usize);
        let row = w * format.bytes_per_pixel();
        if w < 2 || h < 2 || (format == Format::Yuyv && w % 2 != 0) {
            return Err(bad("frame.size", (width, height), "at least 2 × 2 (an even width for YUYV)"));
        }
        if stride < row {
            return Err(bad("frame.stride", stride, format!("at least a row's {row} bytes")));
        }
        let need = stride * (h - 1) + row;
        if data.len() < need {
            return Err(bad(
                "frame.bytes",
                data.len(),
                format!("at least {need} for {width}×{height}, stride {stride}"),
            ));
        }
        Ok(FrameRef { format, width: w, height: h, stride, data })
    }

    /// Width (px).
    pub fn width(&self) -> u32 {
        self.width as u32
    }

    /// Height (px).
    pub fn height(&self) -> u32 {
        self.height as u32
    }

    /// The bytes.
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// A restore-side image (a captured frame) as the monitor reads it.
    pub fn from_image(img: &mirrorview_restore::ImageRef<'a>) -> Result<Self> {
        let format = match img.format {
            mirrorview_restore::PixelFormat::Rgb8 => Format::Rgb8,
            mirrorview_restore::PixelFormat::Yuyv => Format::Yuyv,
            mirrorview_restore::PixelFormat::Gray8 => Format::Gray8,
        };
        Self::with_stride(format, img.width, img.height, img.stride, img.data)
    }

    /// Bytes from one row to the next.
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// The pixel layout.
    pub fn format(&self) -> Format {
        self.format
    }

    /// Luma at integer pixel `(x, y)`, in DN (0–255).
    #[inline(always)]
    fn luma(&self, x: usize, y: usize) -> f32 {
        let row = y * self.stride;
        match self.format {
            Format::Rgb8 => {
                let s = &self.data[row + 3 * x..row + 3 * x + 3];
                0.299 * f32::from(s[0]) + 0.587 * f32::from(s[1]) + 0.114 * f32::from(s[2])
            }
            Format::Yuyv => f32::from(self.data[row + 2 * x]),
            Format::Gray8 => f32::from(self.data[row + x]),
        }
    }

    /// Bilinear luma at `(u, v)` (pixel centres at integers); the caller keeps
    /// `0 ≤ u < width − 1`, `0 ≤ v < height − 1` (the grid's cells are built so).
    #[inline]
    pub fn luma_bilinear(&self, u: f32, v: f32) -> f32 {
        let (x, y) = (u.floor().max(0.0) as usize, v.floor().max(0.0) as usize);
        let (x, y) = (x.min(self.width - 2), y.min(self.height - 2));
        let (fx, fy) = (u - x as f32, v - y as f32);
        let top = self.luma(x, y) * (1.0 - fx) + self.luma(x + 1, y) * fx;
        let bottom = self.luma(x, y + 1) * (1.0 - fx) + self.luma(x + 1, y + 1) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_are_checked() {
        assert!(FrameRef::new(Format::Rgb8, 4, 2, &[0; 24]).is_ok());
        let e = FrameRef::new(Format::Rgb8, 4, 2, &[0; 23]).unwrap_err().to_string();
        assert!(e.contains("frame.bytes") && e.contains("24"), "{e}");
        assert!(FrameRef::new(Format::Yuyv, 3, 2, &[0; 12]).is_err());
    }

    #[test]
    fn luma_of_each_format_agrees() {
        // A 2×2 frame: luma 10, 20 / 30, 40 in each layout; bilinear at the middle = 25.
        let gray = [10u8, 20, 30, 40];
        let rgb: Vec<u8> = gray.iter().flat_map(|&g| [g, g, g]).collect();
        let yuyv = [10u8, 128, 20, 128, 30, 128, 40, 128];
        for (f, d) in [(Format::Gray8, &gray[..]), (Format::Rgb8, &rgb[..]), (Format::Yuyv, &yuyv[..])] {
            let fr = FrameRef::new(f, 2, 2, d).unwrap();
            // BT.601 weights sum to 1.0 (f32 rounding: within 1e-4 DN).
            assert!((fr.luma_bilinear(0.5, 0.5) - 25.0).abs() < 1e-4, "{f:?}");
            assert!((fr.luma_bilinear(0.0, 0.0) - 10.0).abs() < 1e-4, "{f:?}");
        }
    }
}
