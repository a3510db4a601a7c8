//! `mirrorview can decode` (candump lines → DBC signals, JSON) and `mirrorview can check` (a
//! config's `[can]` mapping resolved against its DBC).

use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use mirrorview_service::can::parse_line;
use mirrorview_service::can::Database;
use mirrorview_service::ServiceConfig;
use serde_json::json;

#[derive(Subcommand, Debug)]
pub enum CanCmd {
    /// Decodes candump `-L` lines (a log file, or stdin) with a DBC: one JSON line per frame with
    /// every signal present (raw, physical, value-table label); wrong lengths and unknown IDs say so.
    Decode(DecodeArgs),
    /// Resolves a serve config's `[can]` mapping against its DBC and prints what is listened to.
    Check(CheckArgs),
}

#[derive(Args, Debug)]
pub struct DecodeArgs {
    /// The DBC file.
    #[arg(long)]
    dbc: PathBuf,
    /// A candump `-L` log (default: stdin).
    #[arg(long)]
    log: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct CheckArgs {
    /// A serve config with `[can]`.
    #[arg(long)]
    config: PathBuf,
}

pub fn run(cmd: &CanCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        CanCmd::Decode(a) => decode(a),
        CanCmd::Check(a) => check(a),
    }
}

fn decode(a: &DecodeArgs) -> anyhow::Result<ExitCode> {
    let text = std::fs::read_to_string(&a.dbc).with_context(|| format!("reading {}", a.dbc.display()))?;
    let db = Database::parse(&text, &a.dbc.display().to_string())?;
    let input: Box<dyn BufRead> = match &a.log {
        Some(p) => Box::new(std::io::BufReader::new(
            std::fs::File::open(p).with_context(|| format!("opening {}", p.display()))?,
        )),
        None => Box::new(std::io::stdin().lock()),
    };
    let out = std::io::stdout();
    let mut out = out.lock();
    for (n, line) in input.lines().enumerate() {
        let line = line?;
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let v = match parse_line(l) {
            Err(why) => json!({ "line": n + 1, "error": why }),
            Ok(e) => match db.message(e.msg.dbc_id()) {
                None => json!({ "line": n + 1, "t": e.t, "id": e.msg.dbc_id(), "message": null }),
                Some(m) => match m.decode(&e.msg) {
                    Ok(sigs) => json!({
                        "line": n + 1, "t": e.t, "id": e.msg.dbc_id(), "message": m.name,
                        "signals": sigs.iter().map(|d| json!({
                            "name": d.name, "raw": d.raw, "physical": d.physical, "label": d.label,
                        })).collect::<Vec<_>>(),
                    }),
                    Err(mirrorview_service::can::Reject::WrongLength { got, want }) => json!({
                        "line": n + 1, "t": e.t, "id": e.msg.dbc_id(), "message": m.name,
                        "error": format!("{got} data bytes, the DBC says {want}"),
                    }),
                },
            },
        };
        writeln!(out, "{v}")?;
    }
    Ok(ExitCode::SUCCESS)
}

fn check(a: &CheckArgs) -> anyhow::Result<ExitCode> {
    let cfg = ServiceConfig::load(&a.config)?;
    let Some(can) = &cfg.can else { anyhow::bail!("{}: no [can] table", a.config.display()) };
    let mapping = can.resolve(&cfg.base)?;
    println!("source: {}", can.source);
    println!(
        "blink hold {} ms, signal time-out {} ms, lamp signals: {:?}",
        can.blink_hold_ms, can.signal_timeout_ms, mapping.policy.lamp
    );
    for id in &mapping.ids {
        let m = mapping.database().message(*id).map_or("?", |m| m.name.as_str());
        println!("listening to {:#X} {m}", id & 0x1FFF_FFFF);
    }
    for key in mirrorview_service::can::Signal::KEYS {
        match can.signals.get(key) {
            Some(s) if key == "speed" => println!("  {key}: {}.{}", s.message, s.signal),
            Some(s) => println!("  {key}: {}.{} on {:?}", s.message, s.signal, s.on),
            None => println!("  {key}: not mapped"),
        }
    }
    Ok(ExitCode::SUCCESS)
}
