//! Image augmentations with their label updates: boresight rotation, target shift,
//! brightness, Gaussian sensor noise and the shift eraser. The data-set generator
//! applies the photometric ones and the eraser to rendered images; all of them also
//! work on the fly on any labelled image (tests check the geometric ones against
//! re-rendering the same geometry).

use crate::imaging::GrayImage;
use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// What augmentations change in an image's label.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct AugmentLabel {
    /// Roll about the boresight, degrees in [0, 360).
    pub roll_deg: f64,
    /// Projection of the body origin minus the image centre (px).
    pub shift_px: [f64; 2],
    /// Brightness factor (1 + b).
    pub brightness: f64,
    /// Standard deviation of added Gaussian noise (fraction of full scale).
    pub noise_sigma: f64,
    pub eraser: Eraser,
}

impl AugmentLabel {
    pub fn new(roll_deg: f64, shift_px: [f64; 2]) -> AugmentLabel {
        AugmentLabel { roll_deg, shift_px, brightness: 1.0, noise_sigma: 0.0, eraser: Eraser::default() }
    }
}

/// Pixels erased (set to black) from each side of the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Eraser {
    pub left: u32,
    pub top: u32,
    pub right: u32,
    pub bottom: u32,
}

impl Eraser {
    /// Sides with a non-zero extent, as letters L, T, R, B ("" for none).
    pub fn sides(&self) -> String {
        [(self.left, 'L'), (self.top, 'T'), (self.right, 'R'), (self.bottom, 'B')].iter().filter(|(n, _)| *n > 0).map(|(_, c)| *c).collect()
    }

    /// A random shift eraser: one side, or two contiguous sides, each cut by up to
    /// `max_fraction` of the image towards the centre (the paper: up to half).
    pub fn random(rng: &mut SplitMix64, width: u32, height: u32, max_fraction: f64) -> Eraser {
        let side = rng.below(4) as usize;
        let two = rng.below(2) == 1;
        let mut ext = [0u32; 4];
        let cut = |rng: &mut SplitMix64, n: u32| ((rng.range(0.0, max_fraction.clamp(0.0, 0.5)) * n as f64).round() as u32).max(1);
        let dims = [width, height, width, height];
        ext[side] = cut(rng, dims[side]);
        if two {
            let next = (side + 1) % 4;
            ext[next] = cut(rng, dims[next]);
        }
        Eraser { left: ext[0], top: ext[1], right: ext[2], bottom: ext[3] }
    }
}

/// Rotates the camera by `angle_deg` about the boresight (through the image centre):
/// the content turns by -angle_deg. Exact for a pinhole camera whose principal point is
/// the image centre: roll += angle, shift turns by -angle. Bilinear, black outside.
pub fn rotate(img: &GrayImage, angle_deg: f64, label: &mut AugmentLabel) -> GrayImage {
    let (c, s) = (angle_deg.to_radians().cos(), angle_deg.to_radians().sin());
    let (cx, cy) = (img.width as f64 / 2.0, img.height as f64 / 2.0);
    let mut out = GrayImage::new(img.width, img.height);
    for j in 0..img.height {
        for i in 0..img.width {
            // Output offset q maps back to input offset R(+angle) q.
            let (qx, qy) = (i as f64 + 0.5 - cx, j as f64 + 0.5 - cy);
            let (px, py) = (c * qx - s * qy + cx, s * qx + c * qy + cy);
            out.data[(j * img.width + i) as usize] = sample_bilinear(img, px, py);
        }
    }
    let [dx, dy] = label.shift_px;
    label.shift_px = [c * dx + s * dy, -s * dx + c * dy];
    label.roll_deg = crate::geometry::wrap_lon(label.roll_deg + angle_deg);
    out
}

/// Translates the content by (tx, ty) pixels, black where nothing comes in: shift += t.
/// The body origin's projection moves exactly; the implied attitude is the off-pointing
/// of the new shift, exact to first order in the field of view (MapCam: sub-pixel).
pub fn translate(img: &GrayImage, t: [f64; 2], label: &mut AugmentLabel) -> GrayImage {
    let mut out = GrayImage::new(img.width, img.height);
    for j in 0..img.height {
        for i in 0..img.width {
            out.data[(j * img.width + i) as usize] = sample_bilinear(img, i as f64 + 0.5 - t[0], j as f64 + 0.5 - t[1]);
        }
    }
    label.shift_px = [label.shift_px[0] + t[0], label.shift_px[1] + t[1]];
    out
}

/// Multiplies by a brightness factor (1 + b), saturating at full scale.
pub fn brightness(img: &mut GrayImage, factor: f64, label: &mut AugmentLabel) {
    let k = factor.max(0.0) as f32;
    for v in &mut img.data {
        *v = (*v * k).min(1.0);
    }
    label.brightness *= factor.max(0.0);
}

/// Adds zero-mean Gaussian noise of standard deviation `sigma` (full-scale units),
/// seeded, then clamps to [0, 1]. Deterministic for a seed.
pub fn gaussian_noise(img: &mut GrayImage, sigma: f64, seed: u64) {
    if sigma <= 0.0 {
        return;
    }
    let mut rng = SplitMix64::new(seed);
    for v in &mut img.data {
        *v = (*v as f64 + sigma * rng.normal()).clamp(0.0, 1.0) as f32;
    }
}

/// [`gaussian_noise`] with the label update (noise adds in quadrature).
pub fn noise(img: &mut GrayImage, sigma: f64, seed: u64, label: &mut AugmentLabel) {
    gaussian_noise(img, sigma, seed);
    label.noise_sigma = label.noise_sigma.hypot(sigma.max(0.0));
}

/// Blackens the bands of an eraser (as if the target had left the field of view there).
pub fn erase(img: &mut GrayImage, e: Eraser, label: &mut AugmentLabel) {
    let (w, h) = (img.width, img.height);
    for j in 0..h {
        for i in 0..w {
            if i < e.left || j < e.top || i + e.right >= w || j + e.bottom >= h {
                img.data[(j * w + i) as usize] = 0.0;
            }
        }
    }
    let l = &mut label.eraser;
    l.left = l.left.max(e.left);
    l.top = l.top.max(e.top);
    l.right = l.right.max(e.right);
    l.bottom = l.bottom.max(e.bottom);
}

fn sample_bilinear(img: &GrayImage, x: f64, y: f64) -> f32 {
    let (fx, fy) = (x - 0.5, y - 0.5);
    let (x0, y0) = (fx.floor(), fy.floor());
    let (tx, ty) = ((fx - x0) as f32, (fy - y0) as f32);
    let at = |i: f64, j: f64| -> f32 {
        if i < 0.0 || j < 0.0 || i >= img.width as f64 || j >= img.height as f64 { 0.0 } else { img.get(i as u32, j as u32) }
    };
    let top = at(x0, y0) * (1.0 - tx) + at(x0 + 1.0, y0) * tx;
    let bot = at(x0, y0 + 1.0) * (1.0 - tx) + at(x0 + 1.0, y0 + 1.0) * tx;
    top * (1.0 - ty) + bot * ty
}
