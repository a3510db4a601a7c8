//! Loading the TOML config file: `[mirror]` and `[camera]` (views and the service come later).

use std::path::Path;

use anyhow::Context;
use mirrorview_optics::{OpticsConfig, Rig};

/// Reads and validates the optics part of a config file; the paper's Table 1 without a file.
pub fn load_rig(path: Option<&Path>) -> anyhow::Result<Rig> {
    let cfg = match path {
        None => OpticsConfig::paper_table1(),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading config {}", path.display()))?;
            toml::from_str::<OpticsConfig>(&text)
                .with_context(|| format!("parsing config {}", path.display()))?
        }
    };
    let what = path.map_or_else(
        || "built-in paper Table 1".to_owned(),
        |p| p.display().to_string(),
    );
    cfg.build().with_context(|| format!("config {what}"))
}
