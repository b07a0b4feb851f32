//! Renderer validation against a real frame: the MapCam image of 2019-03-14 with its
//! SPC SUMFILE, and three renders of the same geometry made by another tool.

use crate::imaging::{GrayImage, ImagingError, metrics};
use crate::render::{RenderError, RenderSettings, Renderer, Rendering, View};
use crate::scene::SceneAssets;
use crate::sumfile::{SumFile, SumFileError};
use serde::Serialize;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Folder of the real MapCam frame, relative to the data directory.
pub const MAPCAM_DIR: &str = "bennu/real_images/terrasaur_mapcam_20190314";
pub const MAPCAM_SUMFILE: &str = "M605862153F5.SUM";
pub const MAPCAM_FRAME: &str = "ocams20190314t190123s972_map_iofl2pan_77236.png";
/// The reference renders (label, file) in the same folder.
pub const REFERENCE_RENDERS: [(&str, &str); 3] = [
    ("terrasaur-12.57m", "simulated_renders_by_terrasaur/M605862153F5_12570.png"),
    ("terrasaur-3.24m", "simulated_renders_by_terrasaur/M605862153F5_03240.png"),
    ("terrasaur-0.87m", "simulated_renders_by_terrasaur/M605862153F5_00870.png"),
];
/// A real-frame pixel belongs to the lit area when above this fraction of the frame's
/// 99th percentile.
pub const LIT_THRESHOLD: f32 = 0.05;

#[derive(Debug, Error)]
pub enum ValidateError {
    #[error(transparent)]
    SumFile(#[from] SumFileError),
    #[error(transparent)]
    Imaging(#[from] ImagingError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("{path} is {got:?} but the SUMFILE says {want:?}")]
    FrameSize { path: PathBuf, got: (u32, u32), want: (u32, u32) },
}

/// The real frame, its geometry and the reference renders.
#[derive(Debug, Clone)]
pub struct RealFrame {
    pub sumfile: SumFile,
    pub frame: GrayImage,
    pub references: Vec<(String, GrayImage)>,
    pub view: View,
    /// Lit area of the real frame.
    pub mask: Vec<bool>,
}

impl RealFrame {
    /// Loads the MapCam validation frame from the data directory.
    pub fn load_mapcam(data_dir: &Path) -> Result<RealFrame, ValidateError> {
        let dir = data_dir.join(MAPCAM_DIR);
        let sum_path = dir.join(MAPCAM_SUMFILE);
        let sumfile = SumFile::load(&sum_path)?;
        let frame_path = dir.join(MAPCAM_FRAME);
        let frame = GrayImage::load(&frame_path)?;
        let want = (sumfile.npx, sumfile.nln);
        if (frame.width, frame.height) != want {
            return Err(ValidateError::FrameSize { path: frame_path, got: (frame.width, frame.height), want });
        }
        let mut references = Vec::new();
        for (label, file) in REFERENCE_RENDERS {
            let img = GrayImage::load(&dir.join(file))?;
            references.push((label.to_string(), img));
        }
        let camera = sumfile.camera(&sum_path)?;
        let view = View { camera, position_b: sumfile.position_b(), attitude_bc: sumfile.attitude_bc(), sun_b: sumfile.sz, brightness: 1.0 };
        let mask = lit_mask(&frame, LIT_THRESHOLD);
        Ok(RealFrame { sumfile, frame, references, view, mask })
    }

    /// Renders the frame's geometry.
    pub fn render(&self, assets: &SceneAssets, settings: &RenderSettings) -> Result<Rendering, ValidateError> {
        Ok(Renderer::new().render(&assets.scene(), &self.view, settings)?)
    }
}

/// Pixels above `fraction` of the image's 99th percentile.
pub fn lit_mask(img: &GrayImage, fraction: f32) -> Vec<bool> {
    let mut v = img.data.clone();
    v.sort_by(f32::total_cmp);
    let p99 = v[(v.len() - 1) * 99 / 100];
    let t = fraction * p99;
    img.data.iter().map(|&x| x > t).collect()
}

/// NCC and SSIM of one image against another over a mask.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Similarity {
    pub ncc: f64,
    pub ssim: f64,
}

pub fn similarity(a: &GrayImage, b: &GrayImage, mask: &[bool]) -> Result<Similarity, ImagingError> {
    Ok(Similarity { ncc: metrics::ncc(a, b, Some(mask))?, ssim: metrics::ssim(a, b, Some(mask))? })
}

/// Scales an image so its mean over the mask is `level` (for side-by-side display).
pub fn display_scaled(img: &GrayImage, mask: &[bool], level: f32) -> GrayImage {
    let (mut s, mut n) = (0.0f64, 0usize);
    for (v, &m) in img.data.iter().zip(mask) {
        if m {
            s += *v as f64;
            n += 1;
        }
    }
    let mean = if n > 0 { (s / n as f64) as f32 } else { 1.0 };
    let k = if mean > 0.0 { level / mean } else { 1.0 };
    GrayImage { width: img.width, height: img.height, data: img.data.iter().map(|v| v * k).collect() }
}

/// The convention checks of `bennunet validate-render --convention-checks`: the NCC with
/// the real frame of a render (`img`, of `assets`) as rendered and mirrored each way, and
/// of re-renders with the albedo map turned by a range of longitude offsets and without
/// it. The conventions hold where the unmirrored, unturned render correlates best.
pub fn convention_checks(
    real: &RealFrame,
    mut assets: SceneAssets,
    img: &GrayImage,
    settings: &RenderSettings,
) -> Result<Vec<(String, f64)>, ValidateError> {
    use crate::albedo::Albedo;
    let ncc = |im: &GrayImage| metrics::ncc(im, &real.frame, Some(&real.mask));
    let mut rows = vec![
        ("as rendered (lines along +CY)".to_string(), ncc(img)?),
        ("flipped top-bottom (lines along -CY)".to_string(), ncc(&img.flip_vertical())?),
        ("flipped left-right".to_string(), ncc(&img.flip_horizontal())?),
    ];
    if let Albedo::Map(m) = assets.albedo.clone() {
        let base = m.lon_offset_deg;
        for off in [-6.0, -3.0, -1.0, 0.0, 1.0, 3.0, 6.0, 90.0, 180.0, 270.0] {
            let mut m2 = m.clone();
            m2.lon_offset_deg = base + off;
            let saved = std::mem::replace(&mut assets.albedo, Albedo::Map(m2));
            let out = real.render(&assets, settings)?;
            assets.albedo = saved;
            rows.push((format!("albedo longitude offset {:>5.1} deg", base + off), ncc(&out.image)?));
        }
        let out = real.render(&SceneAssets { albedo: Albedo::Uniform, ..assets }, settings)?;
        rows.push(("no albedo map".to_string(), ncc(&out.image)?));
    }
    Ok(rows)
}
