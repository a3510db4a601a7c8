//! `mirrorview`: the command line of the mirrorview blind-spot camera service.
//!
//! Thin by design: it parses arguments, loads the config and calls the library crates.

mod bench;
#[cfg(feature = "sim")]
mod bench_calibration;
mod bench_can;
mod bench_capture;
#[cfg(feature = "sim")]
mod bench_monitor;
mod bench_pipeline;
mod bench_soak;
#[cfg(all(feature = "sim", feature = "h264"))]
mod bench_video;
mod calibrate_cmd;
mod can_cmd;
mod config;
mod design;
mod devices;
mod image_io;
#[cfg(feature = "sim")]
mod monitor_cmd;
mod restore_cmd;
mod scratch;
mod serve_cmd;
#[cfg(feature = "sim")]
mod sim_cmd;
mod trace;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// mirrorview: restore a combined-hyperbolic-mirror camera's image into natural views.
#[derive(Parser, Debug)]
#[command(name = "mirrorview", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Design figures of a mirror + camera (paper Section V): lens FOV, horizontal and vertical
    /// FOV, and each section's image footprint. Defaults to the paper's Table 1.
    Design {
        /// Config file with `[mirror]` and `[camera]` tables (deploy/paper-table1.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Draw the blind-spot monitor's zones over what the unit sees into this PNG (a top view,
        /// forward up, 20 px per metre): the ego outline, each side's blind-spot zone (amber) and
        /// closing zone (blue), the road cells the unit's camera sees (green), the unit (red);
        /// prints each zone's coverage. The unit: --config's `[mirror]`, `[camera]` and
        /// `[mount]` (a serve config works: its other tables are skipped), its `[monitor]`.
        #[arg(long, value_name = "PNG")]
        zones: Option<PathBuf>,
    },
    /// Trace one ray (or many, one per stdin line with `-`) through the exact imaging model.
    Trace(trace::TraceArgs),
    /// Restore one view of a camera image (PNG/JPEG in, PNG/JPEG out).
    Restore(restore_cmd::RestoreArgs),
    /// Export a view's maps as map_x.npy / map_y.npy (float32, OpenCV's remap convention).
    Maps(restore_cmd::MapsArgs),
    /// Render a scene through the mirror (what the camera sees), a sequence, or a view's ground
    /// truth seen directly from the mirror's focus.
    #[cfg(feature = "sim")]
    Sim(sim_cmd::SimArgs),
    /// The blind-spot monitor offline on a simulated scene: every frame's per-side state
    /// (clear, occupied, closing, alert, unavailable) and tracked objects, beside the truth.
    #[cfg(feature = "sim")]
    Monitor(monitor_cmd::MonitorArgs),
    /// Measure a unit: its lens (focal, principal point, distortion) and mirror pose from images
    /// of a checkerboard seen through the mirror; writes the config with what was measured.
    Calibrate(calibrate_cmd::CalibrateArgs),
    /// Serve corrected views over gRPC (config: optics, views and `[service]`) until SIGINT/SIGTERM.
    Serve(serve_cmd::ServeArgs),
    /// The main job on embedded defaults: the highway-blindspot scene simulated live, a built-in
    /// CAN replay (the example vehicle's DBC: left turn, right turn, reverse) switching `auto`,
    /// served on 127.0.0.1:50051. Nothing to install.
    #[cfg(feature = "sim")]
    Demo(serve_cmd::DemoArgs),
    /// A display client: saves N frames of a view (or `auto`) and prints their metadata and latency.
    View(serve_cmd::ViewArgs),
    /// The V4L2 cameras present: card, driver, bus and every format, size and rate they offer.
    Devices(devices::DevicesArgs),
    /// Frames from a source (a camera, a scene, images): one JSON line of metadata per frame
    /// (sequence, timestamps, format, a content hash, drops), optionally the raw bytes to a file.
    Capture(devices::CaptureArgs),
    /// CAN tools: decode candump lines with a DBC, check a config's `[can]` mapping.
    #[command(subcommand)]
    Can(can_cmd::CanCmd),
    /// Benchmarks that run on the target device, printing JSON.
    #[command(subcommand)]
    Bench(bench::BenchCmd),
}

/// Logs to stderr: `RUST_LOG` filters (default `info`); colour and timestamps only on a terminal
/// (under systemd, stderr goes to the journal, which stamps each line itself).
fn init_logging() {
    use std::io::IsTerminal;
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let terminal = std::io::stderr().is_terminal();
    let builder =
        tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(terminal);
    // JOURNAL_STREAM is set by systemd when stderr is the journal.
    if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.without_time().init();
    } else {
        builder.init();
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let result = match cli.command {
        Command::Design { config, json, zones: Some(png) } => design::zones(config.as_deref(), &png, json),
        Command::Design { config, json, zones: None } => design::run(config.as_deref(), json),
        Command::Trace(args) => trace::run(&args),
        Command::Restore(args) => restore_cmd::run_restore(&args),
        Command::Maps(args) => restore_cmd::run_maps(&args),
        Command::Bench(cmd) => bench::run(&cmd),
        #[cfg(feature = "sim")]
        Command::Sim(args) => sim_cmd::run(&args),
        #[cfg(feature = "sim")]
        Command::Monitor(args) => monitor_cmd::run(&args).map(|()| ExitCode::SUCCESS),
        Command::Calibrate(args) => calibrate_cmd::run(&args),
        Command::Serve(args) => serve_cmd::serve(&args),
        #[cfg(feature = "sim")]
        Command::Demo(args) => serve_cmd::demo(&args),
        Command::View(args) => serve_cmd::view(&args),
        Command::Devices(args) => devices::devices(&args),
        Command::Can(cmd) => can_cmd::run(&cmd),
        Command::Capture(args) => devices::capture(&args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
