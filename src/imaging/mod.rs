//! Grey images in linear float (1.0 = full scale), PNG input/output, resampling, and
//! the image-similarity metrics used to validate the renderer.

#[cfg(feature = "ground")]
pub mod isis;
pub mod metrics;

#[cfg(feature = "ground")]
use std::path::Path;
use std::path::PathBuf;
use thiserror::Error;

/// Errors of the imaging module.
#[derive(Debug, Error)]
pub enum ImagingError {
    #[cfg(feature = "ground")]
    #[error("cannot read image {path}: {source}")]
    Read { path: PathBuf, source: image::ImageError },
    #[cfg(feature = "ground")]
    #[error("cannot write image {path}: {source}")]
    Write { path: PathBuf, source: image::ImageError },
    #[error("cannot create directory for {path}: {source}")]
    Dir { path: PathBuf, source: std::io::Error },
    #[error("images differ in size: {a:?} vs {b:?}")]
    SizeMismatch { a: (u32, u32), b: (u32, u32) },
    #[error("bit depth {0} is not supported: use 8 or 16")]
    BitDepth(u32),
    #[cfg(feature = "ground")]
    #[error("cannot read ISIS3 cube {path}: {message}")]
    Cube { path: PathBuf, message: String },
}

/// A grey image, row-major, linear values (0 = black, 1 = full scale).
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl GrayImage {
    pub fn new(width: u32, height: u32) -> GrayImage {
        GrayImage { width, height, data: vec![0.0; (width * height) as usize] }
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.data[(y * self.width + x) as usize]
    }

    #[cfg(feature = "ground")]
    /// Loads an 8- or 16-bit (grey or colour, converted to luma) image to [0, 1].
    pub fn load(path: &Path) -> Result<GrayImage, ImagingError> {
        let img = image::open(path).map_err(|source| ImagingError::Read { path: path.to_path_buf(), source })?;
        let g = img.to_luma32f();
        let (width, height) = g.dimensions();
        Ok(GrayImage { width, height, data: g.into_raw() })
    }

    /// 8-bit quantization (round to nearest, saturate: [`level_u8`]).
    pub fn to_u8(&self) -> Vec<u8> {
        self.data.iter().map(|&v| level_u8(v)).collect()
    }

    /// An image of 8-bit levels (value = level / 255; the inverse of `to_u8`).
    pub fn from_u8(width: u32, height: u32, levels: &[u8]) -> GrayImage {
        GrayImage { width, height, data: levels.iter().map(|&v| v as f32 / 255.0).collect() }
    }

    /// 16-bit quantization (round to nearest, saturate).
    pub fn to_u16(&self) -> Vec<u16> {
        self.data.iter().map(|&v| (v.clamp(0.0, 1.0) * 65535.0 + 0.5) as u16).collect()
    }

    #[cfg(feature = "ground")]
    /// Writes an 8- or 16-bit grey PNG.
    pub fn save_png(&self, path: &Path, bits: u32) -> Result<(), ImagingError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| ImagingError::Dir { path: path.to_path_buf(), source })?;
        }
        let werr = |source| ImagingError::Write { path: path.to_path_buf(), source };
        match bits {
            8 => image::GrayImage::from_raw(self.width, self.height, self.to_u8())
                .ok_or(ImagingError::BitDepth(8))?
                .save_with_format(path, image::ImageFormat::Png)
                .map_err(werr),
            16 => image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(self.width, self.height, self.to_u16())
                .ok_or(ImagingError::BitDepth(16))?
                .save_with_format(path, image::ImageFormat::Png)
                .map_err(werr),
            b => Err(ImagingError::BitDepth(b)),
        }
    }

    /// Area-averaging resize to an integer fraction, or bilinear otherwise ([`resample_into`]).
    pub fn resize(&self, width: u32, height: u32) -> GrayImage {
        let mut out = GrayImage::new(width, height);
        self.resize_into(width, height, &mut out.data);
        out
    }

    /// [`GrayImage::resize`] into `out` (`width` x `height` values, row-major).
    pub fn resize_into(&self, width: u32, height: u32, out: &mut [f32]) {
        resample_into(self.width, self.height, |x, y| self.get(x, y), width, height, out);
    }

    /// The image at `width` x `height` by area averaging: each output pixel the mean of
    /// the input area it covers (fractional edges weighted), so a large reduction does not
    /// alias as `resize_into`'s bilinear fallback does at non-integer ratios.
    pub fn area_resized(&self, width: u32, height: u32) -> GrayImage {
        // separable: the weights of one axis, (first source index, weights) per output
        let weights = |n_in: u32, n_out: u32| -> Vec<(usize, Vec<f32>)> {
            let s = n_in as f64 / n_out as f64;
            (0..n_out)
                .map(|o| {
                    let (a, b) = (o as f64 * s, (o as f64 + 1.0) * s);
                    let first = a.floor() as usize;
                    let last = (b.ceil() as usize).min(n_in as usize);
                    let w = (first..last).map(|i| ((b.min(i as f64 + 1.0) - a.max(i as f64)) / s) as f32).collect();
                    (first, w)
                })
                .collect()
        };
        let (wx, wy) = (weights(self.width, width), weights(self.height, height));
        let (w_in, w_out) = (self.width as usize, width as usize);
        let mut rows = vec![0.0f32; w_out * self.height as usize];
        for y in 0..self.height as usize {
            let src = &self.data[y * w_in..(y + 1) * w_in];
            for (x, (first, w)) in wx.iter().enumerate() {
                rows[y * w_out + x] = w.iter().zip(&src[*first..]).map(|(w, v)| w * v).sum();
            }
        }
        let mut out = GrayImage::new(width, height);
        for (y, (first, w)) in wy.iter().enumerate() {
            for x in 0..w_out {
                out.data[y * w_out + x] = w.iter().enumerate().map(|(k, w)| w * rows[(first + k) * w_out + x]).sum();
            }
        }
        out
    }

    /// Mirror top-bottom.
    pub fn flip_vertical(&self) -> GrayImage {
        let mut out = GrayImage::new(self.width, self.height);
        let w = self.width as usize;
        for y in 0..self.height as usize {
            let src = (self.height as usize - 1 - y) * w;
            out.data[y * w..(y + 1) * w].copy_from_slice(&self.data[src..src + w]);
        }
        out
    }

    /// Mirror left-right.
    pub fn flip_horizontal(&self) -> GrayImage {
        let mut out = self.clone();
        for row in out.data.chunks_mut(self.width as usize) {
            row.reverse();
        }
        out
    }

    /// Multiplies every value so that the given percentile maps to `level` (for display).
    pub fn stretched(&self, percentile: f64, level: f32) -> GrayImage {
        let mut v: Vec<f32> = self.data.iter().copied().filter(|&x| x > 0.0).collect();
        if v.is_empty() {
            return self.clone();
        }
        v.sort_by(f32::total_cmp);
        let p = v[((v.len() - 1) as f64 * percentile) as usize].max(1e-12);
        let k = level / p;
        GrayImage { width: self.width, height: self.height, data: self.data.iter().map(|&x| x * k).collect() }
    }
}

/// A grey image file's pixels as stored: 8-bit files as 0..=255 words, 16-bit as 0..=65535.
#[derive(Debug, Clone, PartialEq)]
pub struct Words {
    pub width: u32,
    pub height: u32,
    /// 8 or 16.
    pub bits: u32,
    pub pixels: Vec<u16>,
}

#[cfg(feature = "ground")]
/// Loads a PNG (or any `image` format) as pixel words at its own bit depth (colour is
/// converted to luma), for frames that go to the estimator as they would from a camera.
pub fn load_words(path: &Path) -> Result<Words, ImagingError> {
    let img = image::open(path).map_err(|source| ImagingError::Read { path: path.to_path_buf(), source })?;
    let (width, height) = (img.width(), img.height());
    let sixteen = matches!(img.color(), image::ColorType::L16 | image::ColorType::La16 | image::ColorType::Rgb16 | image::ColorType::Rgba16);
    Ok(if sixteen {
        Words { width, height, bits: 16, pixels: img.to_luma16().into_raw() }
    } else {
        Words { width, height, bits: 8, pixels: img.to_luma8().into_raw().into_iter().map(u16::from).collect() }
    })
}

/// Resamples a `width` x `height` image read through `get` into `out` (`out_w` x
/// `out_h`, row-major): the area average for an integer factor (a copy at factor 1),
/// bilinear otherwise. One rule for the ground tools and the flight estimator, which
/// reads borrowed frames through it without copying them.
pub fn resample_into(width: u32, height: u32, get: impl Fn(u32, u32) -> f32, out_w: u32, out_h: u32, out: &mut [f32]) {
    if width % out_w == 0 && height % out_h == 0 && width / out_w == height / out_h {
        let k = width / out_w;
        let inv = 1.0 / (k * k) as f32;
        for y in 0..out_h {
            for x in 0..out_w {
                let mut acc = 0.0;
                for dy in 0..k {
                    for dx in 0..k {
                        acc += get(x * k + dx, y * k + dy);
                    }
                }
                out[(y * out_w + x) as usize] = acc * inv;
            }
        }
        return;
    }
    let sx = width as f32 / out_w as f32;
    let sy = height as f32 / out_h as f32;
    for y in 0..out_h {
        for x in 0..out_w {
            let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (width - 1) as f32);
            let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (height - 1) as f32);
            let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
            let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
            let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
            let top = get(x0, y0) * (1.0 - tx) + get(x1, y0) * tx;
            let bot = get(x0, y1) * (1.0 - tx) + get(x1, y1) * tx;
            out[(y * out_w + x) as usize] = top * (1.0 - ty) + bot * ty;
        }
    }
}

/// The 8-bit level of a value in [0, 1] (round to nearest, saturate).
#[inline]
pub fn level_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Places images side by side (same height) with a gap, for documentation.
pub fn side_by_side(images: &[&GrayImage], gap: u32) -> GrayImage {
    let h = images.iter().map(|i| i.height).max().unwrap_or(0);
    let w: u32 = images.iter().map(|i| i.width).sum::<u32>() + gap * images.len().saturating_sub(1) as u32;
    let mut out = GrayImage::new(w.max(1), h.max(1));
    let mut x0 = 0;
    for img in images {
        for y in 0..img.height {
            for x in 0..img.width {
                out.data[(y * out.width + x0 + x) as usize] = img.get(x, y);
            }
        }
        x0 += img.width + gap;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resizing_keeps_the_mean_and_does_not_alias_a_fine_pattern() {
        // alternate columns 0 / 1 (the finest pattern a frame holds), 1024 -> 224 px: every
        // output pixel covers 4.57 columns, so it is 0.5 within a column's weight (1/4.57
        // of 1 over 2, at worst 0.11 off); the bilinear fallback samples single columns
        let mut img = GrayImage::new(1024, 1024);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = (i % 2) as f32;
        }
        let small = img.area_resized(224, 224);
        let worst = small.data.iter().map(|v| (v - 0.5).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 0.5 / (1024.0 / 224.0) + 1e-4, "area average off 0.5 by {worst}");
        let mut bilinear = vec![0.0; 224 * 224];
        img.resize_into(224, 224, &mut bilinear);
        assert!(bilinear.iter().any(|v| (v - 0.5).abs() > 0.3), "the bilinear fallback was expected to alias");
        // the mean of any image is kept (each input pixel's weights sum to n_out / n_in)
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut noisy = GrayImage::new(300, 170);
        for v in noisy.data.iter_mut() {
            *v = rng.uniform() as f32;
        }
        let r = noisy.area_resized(112, 64);
        let mean = |d: &[f32]| d.iter().map(|&v| v as f64).sum::<f64>() / d.len() as f64;
        assert!((mean(&r.data) - mean(&noisy.data)).abs() < 1e-5);
    }
}
