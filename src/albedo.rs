//! Surface albedo: uniform, or an equirectangular grey map sampled by the body-fixed
//! planetocentric longitude/latitude of the surface point.
//!
//! Map convention (verified against the real MapCam frame, docs/renderer.md): column
//! u = (lon_east/360 + 0.5 + lon_offset/360) mod 1 of the width, i.e. longitude 0 at
//! the centre column with the default offset 0, east to the right; row
//! v = 0.5 - lat/180, north up. This is the Celestia texture convention of
//! `bennu_albedo_4096x2048_celestia.jpg`.

use crate::rng::SplitMix64;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the albedo module.
#[derive(Debug, Error)]
pub enum AlbedoError {
    #[error("cannot read albedo map {path}: {source}")]
    Read { path: PathBuf, source: image::ImageError },
    #[error("albedo map {path} is {width}x{height}; an equirectangular map must be twice as wide as high")]
    NotEquirectangular { path: PathBuf, width: u32, height: u32 },
    #[error("albedo map {path} is all zero; it cannot be normalised")]
    Black { path: PathBuf },
}

/// An equirectangular albedo map normalised to a surface-area-weighted mean of 1, so a
/// map changes the pattern of brightness, not the overall exposure.
#[derive(Debug, Clone)]
pub struct AlbedoMap {
    pub width: u32,
    pub height: u32,
    data: Vec<f32>,
    /// Longitude (deg) added before looking up the column.
    pub lon_offset_deg: f64,
    pub source: String,
}

impl AlbedoMap {
    /// Loads a grey (or RGB, converted to luma) equirectangular image.
    pub fn load(path: &Path, lon_offset_deg: f64) -> Result<AlbedoMap, AlbedoError> {
        let img = image::open(path).map_err(|source| AlbedoError::Read { path: path.to_path_buf(), source })?;
        let g = img.to_luma32f();
        let (w, h) = g.dimensions();
        if w != 2 * h {
            return Err(AlbedoError::NotEquirectangular { path: path.to_path_buf(), width: w, height: h });
        }
        let map = AlbedoMap::from_values(w, h, g.into_raw(), lon_offset_deg, path.display().to_string());
        map.ok_or_else(|| AlbedoError::Black { path: path.to_path_buf() })
    }

    /// Builds a map from row-major values; None if they average to zero.
    pub fn from_values(width: u32, height: u32, mut data: Vec<f32>, lon_offset_deg: f64, source: String) -> Option<AlbedoMap> {
        let mut sum = 0.0f64;
        let mut wsum = 0.0f64;
        for j in 0..height as usize {
            let lat = (0.5 - (j as f64 + 0.5) / height as f64) * std::f64::consts::PI;
            let w = lat.cos();
            let row = &data[j * width as usize..(j + 1) * width as usize];
            sum += w * row.iter().map(|&v| v as f64).sum::<f64>();
            wsum += w * width as f64;
        }
        let mean = sum / wsum;
        if !(mean > 0.0) {
            return None;
        }
        for v in &mut data {
            *v = (*v as f64 / mean) as f32;
        }
        Some(AlbedoMap { width, height, data, lon_offset_deg, source })
    }

    /// A seeded procedural map (mottled regolith with dark and bright patches) for the
    /// procedural asteroid.
    pub fn procedural(seed: u64, width: u32) -> AlbedoMap {
        let w = width.max(16) & !1;
        let h = w / 2;
        let mut rng = SplitMix64::new(seed ^ 0xA1BE_D0);
        let blobs: Vec<([f64; 3], f64, f64)> = (0..180)
            .map(|_| (rng.unit_vector(), rng.range(0.03, 0.35), rng.range(-0.25, 0.25)))
            .collect();
        let mut data = vec![0f32; (w * h) as usize];
        for j in 0..h {
            let lat = (0.5 - (j as f64 + 0.5) / h as f64) * std::f64::consts::PI;
            for i in 0..w {
                let lon = ((i as f64 + 0.5) / w as f64 - 0.5) * std::f64::consts::TAU;
                let d = [lat.cos() * lon.cos(), lat.cos() * lon.sin(), lat.sin()];
                let mut a = 1.0;
                for (c, r, amp) in &blobs {
                    let cosd = d[0] * c[0] + d[1] * c[1] + d[2] * c[2];
                    if cosd > (2.5 * r).min(3.0f64).cos() {
                        let x = cosd.clamp(-1.0, 1.0).acos() / r;
                        a += amp * (-x * x).exp();
                    }
                }
                data[(j * w + i) as usize] = (a as f32).max(0.2);
            }
        }
        AlbedoMap::from_values(w, h, data, 0.0, format!("procedural(seed {seed})")).unwrap_or_else(|| AlbedoMap::uniform_map())
    }

    fn uniform_map() -> AlbedoMap {
        AlbedoMap { width: 2, height: 1, data: vec![1.0, 1.0], lon_offset_deg: 0.0, source: "uniform".into() }
    }

    /// Texture coordinates (fractions of width and height) of a longitude/latitude.
    pub fn uv(&self, lon_deg: f64, lat_deg: f64) -> (f64, f64) {
        let u = ((lon_deg + self.lon_offset_deg) / 360.0 + 0.5).rem_euclid(1.0);
        let v = (0.5 - lat_deg / 180.0).clamp(0.0, 1.0);
        (u, v)
    }

    /// Bilinear sample at texture coordinates in texels (u wraps, v clamps).
    #[inline]
    pub fn sample_texels(&self, u: f32, v: f32) -> f32 {
        let w = self.width as i32;
        let h = self.height as i32;
        let x = u - 0.5;
        let y = (v - 0.5).clamp(0.0, (h - 1) as f32);
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = x - x0;
        let fy = y - y0;
        let xi = (x0 as i32).rem_euclid(w);
        let xi1 = (xi + 1) % w;
        let yi = (y0 as i32).clamp(0, h - 1);
        let yi1 = (yi + 1).min(h - 1);
        let at = |i: i32, j: i32| self.data[(j * w + i) as usize];
        let top = at(xi, yi) * (1.0 - fx) + at(xi1, yi) * fx;
        let bot = at(xi, yi1) * (1.0 - fx) + at(xi1, yi1) * fx;
        top * (1.0 - fy) + bot * fy
    }

    /// Albedo (relative to the mean) at a longitude/latitude.
    pub fn sample(&self, lon_deg: f64, lat_deg: f64) -> f32 {
        let (u, v) = self.uv(lon_deg, lat_deg);
        self.sample_texels((u * self.width as f64) as f32, (v * self.height as f64) as f32)
    }
}

/// The albedo of a scene.
#[derive(Debug, Clone)]
pub enum Albedo {
    /// Plain colour: every surface point has the mean albedo.
    Uniform,
    Map(AlbedoMap),
}
