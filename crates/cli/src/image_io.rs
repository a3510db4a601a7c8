//! Reading and writing images for the CLI (PNG/JPEG in, PNG/JPEG out by extension).

use std::path::Path;

use anyhow::{bail, Context};

/// An owned 8-bit RGB image.
pub struct Rgb {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Reads a PNG or JPEG as RGB8.
pub fn read_rgb(path: &Path) -> anyhow::Result<Rgb> {
    let img = image::ImageReader::open(path)
        .with_context(|| format!("opening {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("reading {}", path.display()))?
        .decode()
        .with_context(|| format!("decoding {}", path.display()))?
        .into_rgb8();
    let (width, height) = img.dimensions();
    Ok(Rgb { width, height, data: img.into_raw() })
}

/// Writes RGB8 (3 channels) or GRAY8 (1) as PNG or JPEG (quality 90), chosen by the extension.
pub fn write(path: &Path, width: u32, height: u32, channels: u8, data: &[u8]) -> anyhow::Result<()> {
    let color = match channels {
        3 => image::ExtendedColorType::Rgb8,
        1 => image::ExtendedColorType::L8,
        n => bail!("cannot write {n}-channel images"),
    };
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    match ext.as_str() {
        "png" => image::codecs::png::PngEncoder::new(&mut out)
            .write_image(data, width, height, color)
            .with_context(|| format!("writing {}", path.display()))?,
        "jpg" | "jpeg" => image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
            .encode(data, width, height, color)
            .with_context(|| format!("writing {}", path.display()))?,
        _ => bail!("{}: output must end in .png, .jpg or .jpeg", path.display()),
    }
    Ok(())
}

use image::ImageEncoder as _;
