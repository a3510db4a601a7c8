//! The config file as far as restoring goes: `[mirror]`, `[camera]`, `[mount]`, `[[views]]`.

use mirrorview_optics::{CameraConfig, MirrorConfig, OpticsConfig, Rig};

use crate::error::{Error, Result};
use crate::frame::{Mount, MountConfig};
use crate::map::MapBuilder;
use crate::view::{build_views, View, ViewConfig};

/// A config file: the optics, the mount and the views. Unknown keys are errors naming the key.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The mirror (paper Table 1 parameters).
    pub mirror: MirrorConfig,
    /// The camera intrinsics.
    pub camera: CameraConfig,
    /// Where the mirror frame sits in the vehicle frame (default: aligned, 1 m above the ground).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mount: Option<MountConfig>,
    /// The views; names unique.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub views: Vec<ViewConfig>,
}

impl Config {
    /// The paper's Table 1 system without views.
    pub fn paper_table1() -> Self {
        let o = OpticsConfig::paper_table1();
        Config { mirror: o.mirror, camera: o.camera, mount: None, views: Vec::new() }
    }

    /// Validates everything into a [`Restorer`].
    pub fn build(&self) -> Result<Restorer> {
        let rig = OpticsConfig { mirror: self.mirror, camera: self.camera }.build()?;
        let mount = self.mount.unwrap_or_default().build()?;
        let views = build_views(&self.views)?;
        Ok(Restorer { rig, mount, views })
    }
}

/// A validated config: the imaging system, the mount and the views.
#[derive(Clone, Debug)]
pub struct Restorer {
    /// The mirror + camera.
    pub rig: Rig,
    /// The mount.
    pub mount: Mount,
    /// The views, in config order.
    pub views: Vec<View>,
}

impl Restorer {
    /// The view called `name`.
    pub fn view(&self, name: &str) -> Result<&View> {
        self.views.iter().find(|v| v.name == name).ok_or_else(|| Error::UnknownView {
            name: name.to_owned(),
            known: self.views.iter().map(|v| v.name.as_str()).collect::<Vec<_>>().join(", "),
        })
    }

    /// A map builder for the view called `name`.
    pub fn builder(&self, name: &str) -> Result<MapBuilder<'_>> {
        Ok(MapBuilder::new(&self.rig, self.view(name)?, &self.mount))
    }
}
