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
    /// Mip levels 1.. (each half the size of the one before, 2x2 box filter), so a
    /// render samples a level whose texels match its ground sample distance: less
    /// aliasing, and a working set that fits in cache.
    mips: Vec<MipLevel>,
    /// Longitude (deg) added before looking up the column.
    pub lon_offset_deg: f64,
    /// Mean radius (m) of the body the map wraps: a texel's size on the surface.
    pub body_radius_m: f64,
    pub source: String,
}

impl AlbedoMap {
    /// Loads a grey (or RGB, converted to luma) equirectangular image.
    pub fn load(path: &Path, lon_offset_deg: f64, body_radius_m: f64) -> Result<AlbedoMap, AlbedoError> {
        let img = image::open(path).map_err(|source| AlbedoError::Read { path: path.to_path_buf(), source })?;
        let g = img.to_luma32f();
        let (w, h) = g.dimensions();
        if w != 2 * h {
            return Err(AlbedoError::NotEquirectangular { path: path.to_path_buf(), width: w, height: h });
        }
        let map = AlbedoMap::from_values(w, h, g.into_raw(), lon_offset_deg, body_radius_m, path.display().to_string());
        map.ok_or_else(|| AlbedoError::Black { path: path.to_path_buf() })
    }

    /// Builds a map from row-major values; None if they average to zero.
    pub fn from_values(width: u32, height: u32, mut data: Vec<f32>, lon_offset_deg: f64, body_radius_m: f64, source: String) -> Option<AlbedoMap> {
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
        let mut map = AlbedoMap { width, height, data, mips: Vec::new(), lon_offset_deg, body_radius_m, source };
        map.build_mips();
        Some(map)
    }

    /// A seeded procedural map (mottled regolith with dark and bright patches) for the
    /// procedural asteroid.
    pub fn procedural(seed: u64, width: u32, body_radius_m: f64) -> AlbedoMap {
        let w = width.max(16) & !1;
        let h = w / 2;
        let mut rng = SplitMix64::new(seed ^ 0xA1BE_D0);
        let blobs: Vec<([f64; 3], f64, f64)> = (0..180).map(|_| (rng.unit_vector(), rng.range(0.03, 0.35), rng.range(-0.25, 0.25))).collect();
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
        AlbedoMap::from_values(w, h, data, 0.0, body_radius_m, format!("procedural(seed {seed})"))
            .unwrap_or_else(|| AlbedoMap::uniform_map(body_radius_m))
    }

    fn uniform_map(body_radius_m: f64) -> AlbedoMap {
        AlbedoMap { width: 2, height: 1, data: vec![1.0, 1.0], mips: Vec::new(), lon_offset_deg: 0.0, body_radius_m, source: "uniform".into() }
    }

    /// Texture coordinates (fractions of width and height) of a longitude/latitude.
    pub fn uv(&self, lon_deg: f64, lat_deg: f64) -> (f64, f64) {
        let u = ((lon_deg + self.lon_offset_deg) / 360.0 + 0.5).rem_euclid(1.0);
        let v = (0.5 - lat_deg / 180.0).clamp(0.0, 1.0);
        (u, v)
    }

    /// Number of mip levels including the full-resolution one.
    pub fn levels(&self) -> usize {
        1 + self.mips.len()
    }

    /// The mip level whose texels are no larger than `sample_m` (metres per sample) on a
    /// body of mean radius `body_radius_m`.
    pub fn level_for(&self, sample_m: f64) -> usize {
        let texel0 = std::f64::consts::TAU * self.body_radius_m / self.width as f64;
        let l = (sample_m / texel0).log2().floor();
        if l.is_finite() && l > 0.0 { (l as usize).min(self.mips.len()) } else { 0 }
    }

    /// Size (width, height) of a mip level.
    pub fn level_size(&self, level: usize) -> (u32, u32) {
        match level {
            0 => (self.width, self.height),
            l => {
                let m = &self.mips[(l - 1).min(self.mips.len() - 1)];
                (m.width, m.height)
            }
        }
    }

    /// Bilinear sample of a level at texture coordinates in that level's texels
    /// (u wraps, v clamps).
    #[inline]
    pub fn sample_level(&self, level: usize, u: f32, v: f32) -> f32 {
        match level {
            0 => bilinear(&self.data, self.width as i32, self.height as i32, u, v),
            l => {
                let m = &self.mips[(l - 1).min(self.mips.len() - 1)];
                bilinear(&m.data, m.width as i32, m.height as i32, u, v)
            }
        }
    }

    /// Bilinear sample of the full-resolution map at texture coordinates in texels.
    #[inline]
    pub fn sample_texels(&self, u: f32, v: f32) -> f32 {
        bilinear(&self.data, self.width as i32, self.height as i32, u, v)
    }

    fn build_mips(&mut self) {
        self.mips.clear();
        let (mut w, mut h) = (self.width, self.height);
        let mut src = self.data.clone();
        while w >= 4 && h >= 2 && w % 2 == 0 && h % 2 == 0 {
            let (nw, nh) = (w / 2, h / 2);
            let mut d = vec![0f32; (nw * nh) as usize];
            for j in 0..nh {
                for i in 0..nw {
                    let at = |x: u32, y: u32| src[(y * w + x) as usize];
                    d[(j * nw + i) as usize] = 0.25 * (at(2 * i, 2 * j) + at(2 * i + 1, 2 * j) + at(2 * i, 2 * j + 1) + at(2 * i + 1, 2 * j + 1));
                }
            }
            self.mips.push(MipLevel { width: nw, height: nh, data: d.clone() });
            src = d;
            w = nw;
            h = nh;
        }
    }

    /// Albedo (relative to the mean) at a longitude/latitude.
    pub fn sample(&self, lon_deg: f64, lat_deg: f64) -> f32 {
        let (u, v) = self.uv(lon_deg, lat_deg);
        self.sample_texels((u * self.width as f64) as f32, (v * self.height as f64) as f32)
    }
}

#[derive(Debug, Clone)]
struct MipLevel {
    width: u32,
    height: u32,
    data: Vec<f32>,
}

/// Largest integer not above `x`, without a libm call (x86-64 baseline has no SSE4.1 floor).
#[inline(always)]
pub(crate) fn fast_floor(x: f32) -> i32 {
    let i = x as i32;
    if (i as f32) > x { i - 1 } else { i }
}

#[inline(always)]
fn bilinear(data: &[f32], w: i32, h: i32, u: f32, v: f32) -> f32 {
    let x = u - 0.5;
    let y = (v - 0.5).clamp(0.0, (h - 1) as f32);
    let x0 = fast_floor(x);
    let y0 = fast_floor(y);
    let fx = x - x0 as f32;
    let fy = y - y0 as f32;
    // u stays within a few turns of [0, w): wrap without an integer division.
    let mut xi = x0;
    while xi < 0 {
        xi += w;
    }
    while xi >= w {
        xi -= w;
    }
    let xi1 = if xi + 1 == w { 0 } else { xi + 1 };
    let yi = y0.clamp(0, h - 1);
    let yi1 = (yi + 1).min(h - 1);
    let at = |i: i32, j: i32| data[(j * w + i) as usize];
    let top = at(xi, yi) * (1.0 - fx) + at(xi1, yi) * fx;
    let bot = at(xi, yi1) * (1.0 - fx) + at(xi1, yi1) * fx;
    top * (1.0 - fy) + bot * fy
}

/// The albedo of a scene.
#[derive(Debug, Clone)]
pub enum Albedo {
    /// Plain colour: every surface point has the mean albedo.
    Uniform,
    Map(AlbedoMap),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_is_normalised_and_sampled_by_lon_lat() {
        // Column i holds value i + 1 (a longitude ramp), so lookups reveal the convention.
        let (w, h) = (360u32, 180u32);
        let data: Vec<f32> = (0..w * h).map(|k| (k % w + 1) as f32).collect();
        let m = AlbedoMap::from_values(w, h, data, 0.0, 245.0, "ramp".into()).unwrap();
        let mean = (1..=w).sum::<u32>() as f64 / w as f64;
        // Longitude 0 is the centre column (180), east to the right.
        let at = |lon: f64| m.sample(lon, 10.0) as f64 * mean;
        assert!((at(0.5) - 181.0).abs() < 1e-3, "{}", at(0.5));
        assert!((at(90.5) - 271.0).abs() < 1e-3);
        assert!((at(-89.5) - 91.0).abs() < 1e-3);
        assert!((at(270.5) - 91.0).abs() < 1e-3);
        // Mip levels halve the size and keep the mean.
        assert_eq!(m.level_size(1), (180, 90));
        assert_eq!(m.levels(), 3); // 360x180, 180x90, 90x45 (odd sizes stop the pyramid)
        let l2 = m.level_size(2);
        let mut s = 0.0;
        for j in 0..l2.1 {
            for i in 0..l2.0 {
                s += m.sample_level(2, i as f32 + 0.5, j as f32 + 0.5) as f64;
            }
        }
        assert!((s / (l2.0 * l2.1) as f64 - 1.0).abs() < 1e-5);
        // Level choice: texels no larger than the sample footprint.
        let texel0 = std::f64::consts::TAU * 245.0 / 360.0;
        assert_eq!(m.level_for(texel0 * 0.9), 0);
        assert_eq!(m.level_for(texel0 * 4.5), 2);
        assert!(AlbedoMap::from_values(4, 2, vec![0.0; 8], 0.0, 245.0, "black".into()).is_none());
    }
}
