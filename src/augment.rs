//! Image augmentations with their label updates. This first part holds the sensor
//! effects the renderer's CLI uses; the geometric ones join it with the data sets.

use crate::imaging::GrayImage;
use crate::rng::SplitMix64;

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
