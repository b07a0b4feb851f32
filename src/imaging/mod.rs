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

    /// The image at `width` x `height` by [`resample_into`]'s rule (the area average for
    /// any reduction, bilinear for an enlargement).
    pub fn resize(&self, width: u32, height: u32) -> GrayImage {
        let mut out = GrayImage::new(width, height);
        self.resize_into(width, height, &mut out.data);
        out
    }

    /// [`GrayImage::resize`] into `out` (`width` x `height` values, row-major).
    pub fn resize_into(&self, width: u32, height: u32, out: &mut [f32]) {
        resample_into(self.width, self.height, |x, y| self.get(x, y), width, height, out);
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
/// `out_h`, row-major): the k x k block mean for an integer factor (a copy at factor 1;
/// the rule `bennunet_train.data.box_downscale` matches), the area average for any other
/// reduction (1024 -> 224 px: each output pixel the mean of the 4.57 x 4.57 input pixels
/// it covers; sampling a few of them, as bilinear does, aliases the detail), bilinear for
/// an enlargement. One rule for the ground tools, the flight estimator (which reads
/// borrowed frames through it without copying them) and the refinement; allocates nothing.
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
    if width >= out_w && height >= out_h {
        return area_into(width, height, get, out_w, out_h, out);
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

/// The area average (`resample_into`'s reduction at a non-integer ratio): output pixel
/// (x, y) covers input [x sx, (x + 1) sx) x [y sy, (y + 1) sy), edge pixels weighted by
/// the part of them it covers.
fn area_into(width: u32, height: u32, get: impl Fn(u32, u32) -> f32, out_w: u32, out_h: u32, out: &mut [f32]) {
    let (sx, sy) = (width as f64 / out_w as f64, height as f64 / out_h as f64);
    // output index o along an axis of n input pixels covers [o s, (o + 1) s): its first
    // and one-past-last input pixel, and the covered parts of the first and the last
    // (the pixels between are covered whole)
    let span = |o: u32, s: f64, n: u32| {
        let (a, b) = (o as f64 * s, (o as f64 + 1.0) * s);
        let (first, end) = (a.floor() as u32, (b.ceil() as u32).clamp(a.floor() as u32 + 1, n));
        let (w_first, w_last) =
            if end - first == 1 { (b.min(n as f64) - a, 0.0) } else { (first as f64 + 1.0 - a, b.min(n as f64) - (end - 1) as f64) };
        (first, end, w_first as f32, w_last as f32)
    };
    let norm = (1.0 / (sx * sy)) as f32;
    for oy in 0..out_h {
        let (y0, y1, wy0, wy1) = span(oy, sy, height);
        for ox in 0..out_w {
            let (x0, x1, wx0, wx1) = span(ox, sx, width);
            let row = |y: u32| {
                let inner: f32 = (x0 + 1..x1.saturating_sub(1).max(x0 + 1)).map(|x| get(x, y)).sum();
                let last = if x1 - x0 > 1 { wx1 * get(x1 - 1, y) } else { 0.0 };
                wx0 * get(x0, y) + inner + last
            };
            let inner: f32 = (y0 + 1..y1.saturating_sub(1).max(y0 + 1)).map(row).sum();
            let last = if y1 - y0 > 1 { wy1 * row(y1 - 1) } else { 0.0 };
            out[(oy * out_w + ox) as usize] = (wy0 * row(y0) + inner + last) * norm;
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
    fn a_reduction_at_any_ratio_keeps_the_mean_and_does_not_alias_a_fine_pattern() {
        // alternate columns 0 / 1 (the finest pattern a frame holds), 1024 -> 224 px: every
        // output pixel covers 4.57 columns, so it is 0.5 within a column's weight (1/4.57
        // of 1 over 2, at worst 0.11 off); sampling 2 columns (bilinear) gives 0 to 1
        let mut img = GrayImage::new(1024, 1024);
        for (i, v) in img.data.iter_mut().enumerate() {
            *v = (i % 2) as f32;
        }
        let small = img.resize(224, 224);
        let worst = small.data.iter().map(|v| (v - 0.5).abs()).fold(0.0f32, f32::max);
        assert!(worst <= 0.5 / (1024.0 / 224.0) + 1e-4, "area average off 0.5 by {worst}");
        // the mean of any image is kept (each input pixel's weights sum to n_out / n_in)
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut noisy = GrayImage::new(300, 170);
        for v in noisy.data.iter_mut() {
            *v = rng.uniform() as f32;
        }
        let r = noisy.resize(112, 64);
        let mean = |d: &[f32]| d.iter().map(|&v| v as f64).sum::<f64>() / d.len() as f64;
        assert!((mean(&r.data) - mean(&noisy.data)).abs() < 1e-5);
        // at an integer factor the area average is the block mean (the integer path)
        let blocks = noisy.resize(150, 85);
        let mut area = vec![0.0; 150 * 85];
        area_into(300, 170, |x, y| noisy.get(x, y), 150, 85, &mut area);
        assert!(blocks.data.iter().zip(&area).all(|(a, b)| (a - b).abs() < 1e-6));
        // a constant stays itself, and a left-right ramp stays a ramp through the same
        // pixel centres: output x is the mean of input [x s, (x + 1) s), centred on the
        // input coordinate (x + 0.5) s
        let mut ramp = GrayImage::new(1000, 700);
        for (i, v) in ramp.data.iter_mut().enumerate() {
            *v = (i % 1000) as f32 + 0.5;
        }
        let r = ramp.resize(224, 160);
        let s = 1000.0 / 224.0;
        for x in 0..224 {
            let want = (x as f32 + 0.5) * s;
            // (the input is a staircase, not a line: its mean over a span of 4.46 px that
            // starts and ends part-way into a step is within 0.25 / 4.46 of the line's)
            assert!((r.get(x, 80) - want).abs() < 0.25 / s + 1e-3, "x {x}: {} against {want}", r.get(x, 80));
        }
    }
}
