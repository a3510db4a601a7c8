//! `mirrorview restore` and `mirrorview maps`: one view of one image, and a view's maps as `.npy`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_restore::npy::write_npy_f32;
use mirrorview_restore::{remap_rgb, FixedMap, FloatMap, Interp, MapBuilder, MapRef, Restorer, SubMap};

use crate::config::load;
use crate::image_io::{read_rgb, write, Rgb};

/// Map storage, as given on the command line: `f32`, `fixed`, or `subN` (every Nth pixel).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapKind {
    F32,
    Fixed,
    Sub(u32),
}

impl std::str::FromStr for MapKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "f32" => Ok(MapKind::F32),
            "fixed" => Ok(MapKind::Fixed),
            _ => match s.strip_prefix("sub").and_then(|n| n.parse::<u32>().ok()) {
                Some(n) if (2..=64).contains(&n) => Ok(MapKind::Sub(n)),
                _ => Err(format!("map {s:?}: must be f32, fixed or subN with N in [2, 64] (e.g. sub8)")),
            },
        }
    }
}

/// A built map of any kind.
pub enum BuiltMap {
    F32(FloatMap),
    Fixed(FixedMap),
    Sub(SubMap),
}

impl BuiltMap {
    pub fn build(b: &MapBuilder, kind: MapKind) -> BuiltMap {
        match kind {
            MapKind::F32 => BuiltMap::F32(b.float_map()),
            MapKind::Fixed => BuiltMap::Fixed(b.fixed_map()),
            MapKind::Sub(n) => BuiltMap::Sub(b.sub_map(n)),
        }
    }
    pub fn as_ref(&self) -> MapRef<'_> {
        match self {
            BuiltMap::F32(m) => MapRef::Float(m),
            BuiltMap::Fixed(m) => MapRef::Fixed(m),
            BuiltMap::Sub(m) => MapRef::Sub(m),
        }
    }
    pub fn bytes(&self) -> usize {
        match self {
            BuiltMap::F32(m) => m.bytes(),
            BuiltMap::Fixed(m) => m.bytes(),
            BuiltMap::Sub(m) => m.bytes(),
        }
    }
}

/// Parses `R,G,B`.
pub fn parse_fill(s: &str) -> Result<[u8; 3], String> {
    let v: Vec<u8> = s
        .split(',')
        .map(|c| c.trim().parse::<u8>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("fill {s:?}: {e}"))?;
    <[u8; 3]>::try_from(v).map_err(|_| format!("fill {s:?}: must be R,G,B with each in [0, 255]"))
}

/// The arguments every view-on-an-image command shares.
#[derive(Args, Debug)]
pub struct ViewInput {
    /// Config file with `[mirror]`, `[camera]`, `[mount]`, `[[views]]`.
    #[arg(long)]
    pub config: PathBuf,
    /// The view's name.
    #[arg(long)]
    pub view: String,
    /// Camera image (PNG or JPEG) of the config's camera size.
    #[arg(long)]
    pub input: PathBuf,
}

impl ViewInput {
    /// Loads the config and the image, and checks the image is the camera's size.
    pub fn load(&self) -> anyhow::Result<(Restorer, Rgb)> {
        let r = load(Some(&self.config))?;
        r.view(&self.view)?;
        let img = read_rgb(&self.input)?;
        check_size(&r, img.width, img.height, &self.input)?;
        Ok((r, img))
    }
}

#[derive(Args, Debug)]
pub struct RestoreArgs {
    #[command(flatten)]
    src: ViewInput,
    /// Output image (.png, .jpg).
    #[arg(long)]
    output: PathBuf,
    /// nearest, bilinear or bicubic.
    #[arg(long, default_value = "bilinear")]
    interp: Interp,
    /// Map storage: f32, fixed or subN.
    #[arg(long, default_value = "fixed")]
    map: MapKind,
    /// Colour of pixels the mirror does not see, `R,G,B`.
    #[arg(long, default_value = "0,0,0", value_parser = parse_fill)]
    fill: [u8; 3],
}

/// Checks an input image's size against the camera's.
pub fn check_size(r: &Restorer, w: u32, h: u32, path: &Path) -> anyhow::Result<()> {
    let cam = r.rig.camera();
    if (w, h) != (cam.width(), cam.height()) {
        bail!(
            "{}: image is {w}x{h}, the config's camera is {}x{} (camera.width, camera.height)",
            path.display(),
            cam.width(),
            cam.height()
        );
    }
    Ok(())
}

pub fn run_restore(a: &RestoreArgs) -> anyhow::Result<ExitCode> {
    let (r, img) = a.src.load()?;
    let builder = r.builder(&a.src.view)?;
    let map = BuiltMap::build(&builder, a.map);
    let g = builder.geometry();
    let out = remap_rgb(&img.data, img.width, img.height, map.as_ref(), a.interp, a.fill)?;
    write(&a.output, g.width, g.height, 3, &out)?;
    Ok(ExitCode::SUCCESS)
}

#[derive(Args, Debug)]
pub struct MapsArgs {
    /// Config file.
    #[arg(long)]
    config: PathBuf,
    /// The view's name.
    #[arg(long)]
    view: String,
    /// Output directory for map_x.npy and map_y.npy (created if missing).
    #[arg(long)]
    out: PathBuf,
}

pub fn run_maps(a: &MapsArgs) -> anyhow::Result<ExitCode> {
    let r = load(Some(&a.config))?;
    let map = r.builder(&a.view)?.float_map();
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (h, w) = (map.geometry.height as usize, map.geometry.width as usize);
    for (name, data) in [("map_x.npy", &map.map_x), ("map_y.npy", &map.map_y)] {
        let path = a.out.join(name);
        // Write to a temporary name and rename, so a failure never leaves a truncated map.
        let tmp = a.out.join(format!(".{name}.tmp"));
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?,
        );
        write_npy_f32(&mut f, h, w, data).with_context(|| format!("writing {}", tmp.display()))?;
        std::io::Write::flush(&mut f)?;
        drop(f);
        std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
    }
    println!(
        "{}: {w}x{h}, {} valid pixels; wrote {}/map_x.npy, map_y.npy (float32, OpenCV convention, invalid = -1)",
        a.view,
        map.valid_count(),
        a.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
