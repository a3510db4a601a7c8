//! A scratch folder for the files a command generates for itself (`demo`'s embedded config, the
//! benches' configs and logs), removed when the command ends — also when it ends early with an
//! error.

use std::path::{Path, PathBuf};

use anyhow::Context;

/// `<temp>/mirrorview-<what>-<pid>`, removed with everything in it on drop.
pub struct Scratch(PathBuf);

impl Scratch {
    /// Creates the folder.
    pub fn new(what: &str) -> anyhow::Result<Self> {
        let dir = std::env::temp_dir().join(format!("mirrorview-{what}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        Ok(Scratch(dir))
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
