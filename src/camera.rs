//! Pinhole camera model and presets.
//!
//! Camera frame C: +Z boresight, +X along increasing sample (column, right), +Y along
//! increasing line (row, down). Square pixels; the full field of view `theta` spans the
//! image width: f_px = (W/2) / tan(theta/2). Continuous pixel coordinates put the centre
//! of pixel (i, j) at (i + 0.5, j + 0.5); the principal point defaults to (W/2, H/2).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::str::FromStr;
use thiserror::Error;

/// Errors of the camera module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum CameraError {
    #[error("field of view {0} deg is not in (0, 179): give the full angle across the image width")]
    BadFov(f64),
    #[error("image size {width}x{height} is not allowed: both sides must be in 8..=4096")]
    BadSize { width: u32, height: u32 },
    #[error("focal length {0} px must be finite and positive")]
    BadFocal(f64),
    #[error("unknown camera preset '{0}': use mapcam, samcam or 2xsamcam")]
    UnknownPreset(String),
}

/// OCAMS camera presets used by the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraPreset {
    /// OCAMS MapCam, 3.97 deg.
    #[serde(rename = "mapcam")]
    MapCam,
    /// OCAMS SamCam, 20.44 deg.
    #[serde(rename = "samcam")]
    SamCam,
    /// An artificial camera with twice SamCam's field of view, 40.88 deg.
    #[serde(rename = "2xsamcam")]
    DoubleSamCam,
}

impl CameraPreset {
    pub const ALL: [CameraPreset; 3] = [CameraPreset::MapCam, CameraPreset::SamCam, CameraPreset::DoubleSamCam];

    pub fn fov_deg(self) -> f64 {
        match self {
            CameraPreset::MapCam => 3.97,
            CameraPreset::SamCam => 20.44,
            CameraPreset::DoubleSamCam => 40.88,
        }
    }

    /// The paper's altitude band for this camera at Bennu (m above its 245 m mean radius;
    /// another body's data-set specs give their own, `camera.altitude_m`):
    /// MapCam 6-20 km, SamCam 1-3 km, 2xSamCam 500-1000 m.
    pub fn altitude_band_m(self) -> [f64; 2] {
        match self {
            CameraPreset::MapCam => [6000.0, 20000.0],
            CameraPreset::SamCam => [1000.0, 3000.0],
            CameraPreset::DoubleSamCam => [500.0, 1000.0],
        }
    }

    /// The camera id a frame header carries for frames of this camera (the replay's,
    /// from the labels; navd's `[[cameras]]` name the ids it serves).
    pub fn id(self) -> u32 {
        match self {
            CameraPreset::MapCam => 1,
            CameraPreset::SamCam => 2,
            CameraPreset::DoubleSamCam => 3,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            CameraPreset::MapCam => "mapcam",
            CameraPreset::SamCam => "samcam",
            CameraPreset::DoubleSamCam => "2xsamcam",
        }
    }
}

impl std::fmt::Display for CameraPreset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CameraPreset {
    type Err = CameraError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "mapcam" => Ok(CameraPreset::MapCam),
            "samcam" => Ok(CameraPreset::SamCam),
            "2xsamcam" | "doublesamcam" | "2x-samcam" => Ok(CameraPreset::DoubleSamCam),
            _ => Err(CameraError::UnknownPreset(s.to_string())),
        }
    }
}

/// Whether two fields of view (deg) are one camera's: labels carry four decimals, and a
/// `Camera` gives its own back through its focal length.
pub fn same_fov(a_deg: f64, b_deg: f64) -> bool {
    (a_deg - b_deg).abs() <= 1e-3
}

/// A pinhole camera with square pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    /// Focal length in pixels.
    pub f_px: f64,
    /// Principal point, continuous pixel coordinates.
    pub cx: f64,
    pub cy: f64,
}

impl Camera {
    /// A camera whose full field of view `fov_deg` spans the image width, principal point
    /// at the image centre.
    pub fn new(fov_deg: f64, width: u32, height: u32) -> Result<Camera, CameraError> {
        if !(fov_deg.is_finite() && fov_deg > 0.0 && fov_deg < 179.0) {
            return Err(CameraError::BadFov(fov_deg));
        }
        check_size(width, height)?;
        let f_px = (width as f64 / 2.0) / (fov_deg.to_radians() / 2.0).tan();
        Ok(Camera { width, height, f_px, cx: width as f64 / 2.0, cy: height as f64 / 2.0 })
    }

    /// A square camera of a preset.
    pub fn from_preset(preset: CameraPreset, size: u32) -> Result<Camera, CameraError> {
        Camera::new(preset.fov_deg(), size, size)
    }

    /// A camera from an explicit focal length and principal point (e.g. a SUMFILE).
    pub fn with_focal(f_px: f64, width: u32, height: u32, cx: f64, cy: f64) -> Result<Camera, CameraError> {
        check_size(width, height)?;
        if !(f_px.is_finite() && f_px > 0.0) {
            return Err(CameraError::BadFocal(f_px));
        }
        Ok(Camera { width, height, f_px, cx, cy })
    }

    /// Full field of view across the width, degrees.
    pub fn fov_deg(&self) -> f64 {
        2.0 * (self.width as f64 / 2.0 / self.f_px).atan().to_degrees()
    }

    /// Image centre in continuous pixel coordinates (the reference of shifts).
    pub fn centre(&self) -> (f64, f64) {
        (self.width as f64 / 2.0, self.height as f64 / 2.0)
    }

    /// Projects a camera-frame point; None behind the camera.
    pub fn project(&self, p_c: &Vector3<f64>) -> Option<(f64, f64)> {
        if p_c.z <= 0.0 {
            return None;
        }
        Some((self.cx + self.f_px * p_c.x / p_c.z, self.cy + self.f_px * p_c.y / p_c.z))
    }

    /// Ray direction (camera frame, z = 1) through continuous pixel coordinates (u, v).
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.f_px, (v - self.cy) / self.f_px, 1.0)
    }

    /// Angle (rad) off the boresight of a pixel offset from the principal point along one axis.
    pub fn pixels_to_angle(&self, offset_px: f64) -> f64 {
        (offset_px / self.f_px).atan()
    }

    /// Pixel offset along one axis of a direction `angle_rad` off the boresight.
    pub fn angle_to_pixels(&self, angle_rad: f64) -> f64 {
        self.f_px * angle_rad.tan()
    }

    /// The same camera with every length scaled by `factor` (for supersampling).
    pub fn scaled(&self, factor: u32) -> Camera {
        let k = factor as f64;
        Camera { width: self.width * factor, height: self.height * factor, f_px: self.f_px * k, cx: self.cx * k, cy: self.cy * k }
    }
}

fn check_size(width: u32, height: u32) -> Result<(), CameraError> {
    if (8..=4096).contains(&width) && (8..=4096).contains(&height) { Ok(()) } else { Err(CameraError::BadSize { width, height }) }
}
