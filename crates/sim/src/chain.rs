//! The whole chain's accuracy: `restore(sim(scene))` against the ground truth rendered from F.

use mirrorview_restore::accuracy::{psnr_rgb, ssim_rgb};
use mirrorview_restore::{remap_rgb, Interp, MapRef, Restorer};

use crate::error::Result;
use crate::render::Image;
use crate::scene::Scene;

/// PSNR and SSIM of a restored view against its ground truth, on the pixels the mirror sees, in
/// all and per section (cylinder: source row above the seam; bowl: below).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ChainAccuracy {
    /// View name.
    pub view: String,
    /// Scene time (s).
    pub time_s: f64,
    /// PSNR over valid pixels (dB).
    pub psnr_db: f64,
    /// Mean SSIM over windows of valid pixels.
    pub ssim: Option<f64>,
    /// PSNR over the pixels restored from the cylinder (dB).
    pub psnr_cylinder_db: f64,
    /// PSNR over the pixels restored from the bowl (dB).
    pub psnr_bowl_db: f64,
    /// Valid pixels.
    pub valid: usize,
}

impl Scene {
    /// Renders the camera image at `t`, restores `view` with `interp` on its fixed-point map,
    /// renders the view's ground truth from F, and compares them. Returns the three images too
    /// (camera, restored, ground truth) for inspection.
    pub fn chain_accuracy(&self, view: &str, t: f64, interp: Interp) -> Result<(ChainAccuracy, [Image; 3])> {
        self.chain_accuracy_from(&self.restorer, view, t, interp)
    }

    /// [`Self::chain_accuracy`] with the camera image restored through `restorer` instead of the
    /// scene's own optics: the scene renders the unit (its config and effects, the truth), the
    /// views come from what a calibration measured (`sim --compare --restore-config`).
    pub fn chain_accuracy_from(
        &self,
        restorer: &Restorer,
        view: &str,
        t: f64,
        interp: Interp,
    ) -> Result<(ChainAccuracy, [Image; 3])> {
        let (cam, _) = self.render(t, 0);
        let b = restorer.builder(view)?;
        let g = b.geometry();
        let fixed = b.fixed_map();
        let float = b.float_map();
        let out = remap_rgb(&cam.rgb, cam.width, cam.height, MapRef::Fixed(&fixed), interp, [0, 0, 0])?;
        let gt = self.render_ground_truth(view, t)?;
        let cy = restorer.rig.camera().cy() as f32;
        let valid: Vec<bool> = float.map_x.iter().map(|&x| x != -1.0).collect();
        let cyl: Vec<bool> = valid.iter().zip(&float.map_y).map(|(&v, &y)| v && y < cy).collect();
        let bowl: Vec<bool> = valid.iter().zip(&cyl).map(|(&v, &c)| v && !c).collect();
        let acc = ChainAccuracy {
            view: view.to_owned(),
            time_s: t,
            psnr_db: psnr_rgb(&out, &gt.rgb, &valid),
            ssim: ssim_rgb(&out, &gt.rgb, g.width as usize, &valid),
            psnr_cylinder_db: psnr_rgb(&out, &gt.rgb, &cyl),
            psnr_bowl_db: psnr_rgb(&out, &gt.rgb, &bowl),
            valid: valid.iter().filter(|&&v| v).count(),
        };
        let restored = Image { width: g.width, height: g.height, rgb: out };
        Ok((acc, [cam, restored, gt]))
    }
}
