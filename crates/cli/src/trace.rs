//! `mirrorview trace`: one ray through the exact model, or one per stdin line with `-`.

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::Args;
use mirrorview_optics::{lon_lat, Rig, Vec3};
use serde_json::{json, Value};

use crate::config::load;

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("input").required(true).multiple(false)))]
pub struct TraceArgs {
    /// Config file with `[mirror]` and `[camera]` (default: the paper's Table 1).
    #[arg(long)]
    config: Option<PathBuf>,
    /// A camera ray from F' in the mirror frame, `DX,DY,DZ` (any length), or `-` for stdin lines.
    #[arg(long, group = "input", value_name = "DX,DY,DZ|-", allow_hyphen_values = true)]
    camera_ray: Option<String>,
    /// A pixel `U,V` (pixel centres at integers), or `-`.
    #[arg(long, group = "input", value_name = "U,V|-", allow_hyphen_values = true)]
    pixel: Option<String>,
    /// A world direction (object at infinity) in the mirror frame, `X,Y,Z`, or `-`.
    #[arg(long, group = "input", value_name = "X,Y,Z|-", allow_hyphen_values = true)]
    world_dir: Option<String>,
    /// A world point in mm in the mirror frame, `X,Y,Z`, or `-`.
    #[arg(long, group = "input", value_name = "X,Y,Z|-", allow_hyphen_values = true)]
    world_point: Option<String>,
    /// Print JSON (one object per line). Without it, the same fields as `key=value` text.
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy)]
enum Kind {
    CameraRay,
    Pixel,
    WorldDir,
    WorldPoint,
}

impl Kind {
    fn arity(self) -> usize {
        match self {
            Kind::Pixel => 2,
            _ => 3,
        }
    }
    fn flag(self) -> &'static str {
        match self {
            Kind::CameraRay => "--camera-ray",
            Kind::Pixel => "--pixel",
            Kind::WorldDir => "--world-dir",
            Kind::WorldPoint => "--world-point",
        }
    }
}

pub fn run(args: &TraceArgs) -> anyhow::Result<ExitCode> {
    let rig = load(args.config.as_deref())?.rig;
    let (kind, value) = match (&args.camera_ray, &args.pixel, &args.world_dir, &args.world_point) {
        (Some(v), _, _, _) => (Kind::CameraRay, v),
        (_, Some(v), _, _) => (Kind::Pixel, v),
        (_, _, Some(v), _) => (Kind::WorldDir, v),
        (_, _, _, Some(v)) => (Kind::WorldPoint, v),
        _ => bail!("give one of --camera-ray, --pixel, --world-dir, --world-point"),
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if value != "-" {
        let nums = parse_numbers(value, kind)?;
        emit(&mut out, &trace_one(&rig, kind, &nums), args.json)?;
        return Ok(ExitCode::SUCCESS);
    }
    // Stream mode: one value per line; a bad line reports an error object and the rest go on.
    let mut bad = 0_u64;
    for (i, line) in std::io::stdin().lock().lines().enumerate() {
        let line = line.context("reading stdin")?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let obj = match parse_numbers(line, kind) {
            Ok(nums) => trace_one(&rig, kind, &nums),
            Err(err) => {
                bad += 1;
                json!({ "line": i + 1, "input": line, "error": format!("{err:#}") })
            }
        };
        emit(&mut out, &obj, args.json)?;
    }
    if bad > 0 {
        eprintln!("error: {bad} input line(s) could not be parsed (reported in place)");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

fn emit(out: &mut impl Write, obj: &Value, as_json: bool) -> anyhow::Result<()> {
    if as_json {
        writeln!(out, "{obj}")?;
    } else if let Value::Object(map) = obj {
        let fields: Vec<String> = map.iter().map(|(k, v)| format!("{k}={v}")).collect();
        writeln!(out, "{}", fields.join(" "))?;
    }
    out.flush()?;
    Ok(())
}

fn parse_numbers(text: &str, kind: Kind) -> anyhow::Result<Vec<f64>> {
    let nums = text
        .split(',')
        .map(|s| {
            let s = s.trim();
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| format!("{}: {s:?} is not a finite number", kind.flag()))
        })
        .collect::<anyhow::Result<Vec<f64>>>()?;
    if nums.len() != kind.arity() {
        bail!(
            "{}: expected {} comma-separated numbers, got {} in {text:?}",
            kind.flag(),
            kind.arity(),
            nums.len()
        );
    }
    Ok(nums)
}

fn arr(v: Vec3) -> Value {
    json!(v.to_array())
}

fn trace_one(rig: &Rig, kind: Kind, n: &[f64]) -> Value {
    match kind {
        Kind::CameraRay | Kind::Pixel => {
            let t = match kind {
                Kind::Pixel => rig.trace_pixel(n[0], n[1]),
                _ => rig.trace_camera_ray(Vec3::new(n[0], n[1], n[2])),
            };
            match t {
                Some(t) => {
                    let (lon, lat) = lon_lat(t.world_dir);
                    json!({
                        "section": t.section.as_str(),
                        "hit_mm": arr(t.hit_mm),
                        "world_dir": arr(t.world_dir),
                        "world_origin_mm": arr(t.world_origin_mm),
                        "lon_deg": lon.to_degrees(),
                        "lat_deg": lat.to_degrees(),
                    })
                }
                None => json!({
                    "section": "none", "hit_mm": null, "world_dir": null,
                    "world_origin_mm": null, "lon_deg": null, "lat_deg": null,
                }),
            }
        }
        Kind::WorldDir | Kind::WorldPoint => {
            let p = Vec3::new(n[0], n[1], n[2]);
            let t = match kind {
                Kind::WorldDir => rig.project_direction(p),
                _ => rig.project_point(p),
            };
            match t {
                Some(t) => json!({
                    "section": t.section.as_str(),
                    "hit_mm": arr(t.hit_mm),
                    "camera_ray": arr(t.camera_ray),
                    "pixel": t.pixel,
                }),
                None => {
                    json!({ "section": "none", "hit_mm": null, "camera_ray": null, "pixel": null })
                }
            }
        }
    }
}
