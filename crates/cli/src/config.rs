//! Loading the TOML config file: `[mirror]`, `[camera]`, `[mount]`, `[[views]]`.

use std::path::Path;

use anyhow::Context;
use mirrorview_restore::{Config, Restorer};

/// Reads and validates a config file; the paper's Table 1 (no views) without one.
pub fn load(path: Option<&Path>) -> anyhow::Result<Restorer> {
    let cfg = match path {
        None => Config::paper_table1(),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading config {}", path.display()))?;
            toml::from_str::<Config>(&text).with_context(|| format!("parsing config {}", path.display()))?
        }
    };
    let what = path.map_or_else(|| "built-in paper Table 1".to_owned(), |p| p.display().to_string());
    cfg.build().with_context(|| format!("config {what}"))
}
