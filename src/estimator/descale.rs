//! Stage 2 of a trunk bundle: the de-scale. Around the target's centre (the shift net's),
//! the frame is cropped to a square of half-side `margin * r`, r the target's apparent
//! radius, and resampled to the trunk's input size, de-rotated by the roll prior; so a
//! 6 km and a 20 km frame look alike to the trunk, and the range follows from r plus the
//! heads' residual. The same rule as the training side's `levers.lit_mask`,
//! `apparent_radius` and `crop` (bilinear, zeros outside the frame), on the same
//! peak-normalised 8-bit image; `tests/estimator.rs` checks it against an independent
//! reading of the rule.

use crate::bundle::Descale;

/// The de-scale's buffers, made at start-up for one source size and crop size.
#[derive(Debug)]
pub(super) struct Descaler {
    spec: Descale,
    s: usize,
    n: usize,
    /// The peak-normalised source image, 8-bit (s^2).
    norm: Vec<u8>,
    /// The lit mask at half size before and after the erosion ((s/2)^2).
    lit: Vec<bool>,
    eroded: Vec<bool>,
    /// The crop, the trunk's input (n^2).
    crop: Vec<f32>,
    /// The crop blur's normalised Gaussian taps (2R + 1; empty: no blur) and the
    /// horizontal pass's output (n^2).
    taps: Vec<f32>,
    pass: Vec<f32>,
}

/// The crop blur's taps for sigma (px): `exp(-k^2 / (2 sigma^2))` for k in -R..=R, R =
/// ceil(3 sigma), normalised to sum 1 (in f64, then f32); empty for sigma <= 0. The
/// training side's `levers.gaussian_taps` is the same rule.
fn gaussian_taps(sigma: f64) -> Vec<f32> {
    if sigma.is_nan() || sigma <= 0.0 {
        return Vec::new();
    }
    let r = (3.0 * sigma).ceil() as i64;
    let w: Vec<f64> = (-r..=r).map(|k| (-((k * k) as f64) / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f64 = w.iter().sum();
    w.iter().map(|v| (v / sum) as f32).collect()
}

impl Descaler {
    pub(super) fn new(spec: Descale, source_size: usize, crop_size: usize) -> Descaler {
        let h = source_size / 2;
        let taps = gaussian_taps(spec.blur_sigma_px);
        // the blur's second buffer exactly when there is a blur
        let pass = vec![0.0; if taps.is_empty() { 0 } else { crop_size * crop_size }];
        Descaler {
            spec,
            s: source_size,
            n: crop_size,
            norm: vec![0; source_size * source_size],
            lit: vec![false; h * h],
            eroded: vec![false; h * h],
            crop: vec![0.0; crop_size * crop_size],
            taps,
            pass,
        }
    }

    pub(super) fn spec(&self) -> &Descale {
        &self.spec
    }

    /// The crop of the last `run` (the trunk's input).
    pub(super) fn crop(&self) -> &[f32] {
        &self.crop
    }

    /// De-scales the source image `src` (s^2, peak level `peak`) around the target at
    /// `shift_px` from the frame centre, de-rotated by `roll_deg` (north-up bundles); the
    /// target's apparent radius (px at the source size).
    pub(super) fn run(&mut self, src: &[u8], peak: u8, shift_px: [f32; 2], roll_deg: f32) -> f32 {
        let s = self.s;
        let p = peak.max(1) as f32 / 255.0;
        // The training side's float image x = min((v / 255) / p, 1); its mask is made from
        // x, its crop from x quantised to 8 bits.
        let unit = |v: u8| (v as f32 / 255.0 / p).min(1.0);
        for (o, &v) in self.norm.iter_mut().zip(src) {
            *o = (unit(v) * 255.0 + 0.5) as u8;
        }
        let h = s / 2;
        for j in 0..h {
            for i in 0..h {
                let at = |x: usize, y: usize| unit(src[y * s + x]);
                let m = (at(2 * i, 2 * j) + at(2 * i + 1, 2 * j) + at(2 * i, 2 * j + 1) + at(2 * i + 1, 2 * j + 1)) / 4.0;
                self.lit[j * h + i] = m > self.spec.threshold;
            }
        }
        // 3x3 erosion over the neighbours inside the image (max-pool padding).
        for j in 0..h {
            for i in 0..h {
                let mut keep = true;
                for y in j.saturating_sub(1)..(j + 2).min(h) {
                    for x in i.saturating_sub(1)..(i + 2).min(h) {
                        keep &= self.lit[y * h + x];
                    }
                }
                self.eroded[j * h + i] = keep;
            }
        }
        let centre = [s as f32 / 2.0 + shift_px[0], s as f32 / 2.0 + shift_px[1]];
        let mut r2 = 0f32;
        for j in 0..h {
            let dy = (j as f32 + 0.5) * 2.0 - centre[1];
            for i in 0..h {
                if self.eroded[j * h + i] {
                    let dx = (i as f32 + 0.5) * 2.0 - centre[0];
                    r2 = r2.max(dx * dx + dy * dy);
                }
            }
        }
        let r = r2.sqrt();
        let radius_px = if r > 4.0 { r } else { s as f32 / 4.0 };
        self.crop_into(centre, self.spec.margin * radius_px, roll_deg);
        self.blur_crop();
        radius_px
    }

    /// The separable Gaussian of `taps` over the crop, rows then columns, zeros beyond
    /// its edges (the training side's two `conv2d` passes with zero padding).
    fn blur_crop(&mut self) {
        if self.taps.is_empty() {
            return;
        }
        convolve_rows(&self.crop, &mut self.pass, self.n, &self.taps);
        convolve_columns(&self.pass, &mut self.crop, self.n, &self.taps);
    }

    /// Bilinear resample of the square of half-side `half` around `centre`, rotated by
    /// R(-roll) as `preprocess::derotate_into` de-rotates, to n x n (zeros outside).
    fn crop_into(&mut self, centre: [f32; 2], half: f32, roll_deg: f32) {
        let (s, n) = (self.s, self.n);
        let (sn, c) = (-roll_deg).to_radians().sin_cos();
        let (sn, c) = if sn.is_finite() { (sn, c) } else { (0.0, 1.0) };
        let px = |x: i64, y: i64| -> f32 {
            if x >= 0 && y >= 0 && (x as usize) < s && (y as usize) < s { self.norm[y as usize * s + x as usize] as f32 / 255.0 } else { 0.0 }
        };
        for j in 0..n {
            let v = ((j as f32 + 0.5) / n as f32 * 2.0 - 1.0) * half;
            for i in 0..n {
                let u = ((i as f32 + 0.5) / n as f32 * 2.0 - 1.0) * half;
                // pixel-index coordinates: pixel k's centre is at k (grid_sample,
                // align_corners = false)
                let x = centre[0] + c * u - sn * v - 0.5;
                let y = centre[1] + sn * u + c * v - 0.5;
                let (x0, y0) = (x.floor(), y.floor());
                let (fx, fy) = (x - x0, y - y0);
                let (xi, yi) = (x0 as i64, y0 as i64);
                let top = px(xi, yi) * (1.0 - fx) + px(xi + 1, yi) * fx;
                let bottom = px(xi, yi + 1) * (1.0 - fx) + px(xi + 1, yi + 1) * fx;
                self.crop[j * n + i] = top * (1.0 - fy) + bottom * fy;
            }
        }
    }
}

/// The crop blur along rows: `dst` at each pixel is the sum over t of `taps[t]` times the
/// pixel t - R along its row of `src`, zeros beyond the row, added in the order of t (tap
/// t moves the whole row by t - R, over the pixels it lands on).
fn convolve_rows(src: &[f32], dst: &mut [f32], n: usize, taps: &[f32]) {
    let r = taps.len() / 2;
    for (row, out) in src.chunks_exact(n).zip(dst.chunks_exact_mut(n)) {
        out.iter_mut().for_each(|o| *o = 0.0);
        for (t, w) in taps.iter().enumerate() {
            // out[i] takes row[i + t - r] for i in lo..hi
            let (lo, hi) = (r.saturating_sub(t), (n + r).saturating_sub(t).min(n));
            if lo >= hi {
                continue;
            }
            for (o, v) in out[lo..hi].iter_mut().zip(&row[lo + t - r..hi + t - r]) {
                *o += w * v;
            }
        }
    }
}

/// The crop blur down columns, as `convolve_rows` across: each output row is the sum
/// over t of `taps[t]` times the source row t - R away (zeros beyond the image), added in
/// the order of t, a whole row at a time.
fn convolve_columns(src: &[f32], dst: &mut [f32], n: usize, taps: &[f32]) {
    let r = taps.len() / 2;
    for (j, out) in dst.chunks_exact_mut(n).enumerate() {
        out.iter_mut().for_each(|o| *o = 0.0);
        for (t, w) in taps.iter().enumerate() {
            let Some(y) = (j + t).checked_sub(r).filter(|&y| y < n) else { continue };
            for (o, v) in out.iter_mut().zip(&src[y * n..(y + 1) * n]) {
                *o += w * v;
            }
        }
    }
}

/// The Sun direction of the camera frame in the de-rotated (north-up) frame the trunk
/// sees: the image rotation q = R(roll) p of `preprocess::derotate_into` applied to the
/// vector's image-plane components; normalised; `None` for a zero or non-finite one.
pub(super) fn sun_north_up(sun_cam: [f32; 3], roll_deg: f32) -> Option<[f32; 3]> {
    let norm = sun_cam.iter().map(|v| v * v).sum::<f32>().sqrt();
    if !(norm.is_finite() && norm > 1e-6 && roll_deg.is_finite()) {
        return None;
    }
    let [x, y, z] = sun_cam.map(|v| v / norm);
    let (sn, c) = roll_deg.to_radians().sin_cos();
    Some([c * x - sn * y, sn * x + c * y, z])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::{Pointing, attitude};
    use crate::camera::Camera;
    use nalgebra::Vector3;

    fn spec() -> Descale {
        Descale { threshold: 0.12, margin: 1.15, radius_ref_px: 64.0, range_k_m_px: 1.0, fov_deg: 3.97, blur_sigma_px: 0.0 }
    }

    /// A lit disc of radius `r` around (cx, cy) (pixel-centre coordinates, pixel k's
    /// centre at k + 0.5), brighter to the right, on a dark frame.
    fn disc(s: usize, cx: f32, cy: f32, r: f32) -> Vec<u8> {
        (0..s * s)
            .map(|k| {
                let (x, y) = ((k % s) as f32 + 0.5 - cx, (k / s) as f32 + 0.5 - cy);
                if x * x + y * y <= r * r { (150.0 + 0.5 * x).clamp(0.0, 255.0) as u8 } else { 3 }
            })
            .collect()
    }

    /// The crop blur spreads one lit crop pixel as the outer product of a Gaussian's
    /// taps (written here from its formula, not from `gaussian_taps`), keeps the crop's
    /// sum away from its edges, and loses to the zero padding what falls beyond them.
    #[test]
    fn the_crop_blur_spreads_a_point_as_a_gaussian() {
        let n = 112;
        for sigma in [0.5f64, 0.8, 1.7] {
            let mut d = Descaler::new(Descale { blur_sigma_px: sigma, ..spec() }, 224, n);
            let r = (3.0 * sigma).ceil() as i64;
            let z: f64 = (-r..=r).map(|k| (-(k * k) as f64 / (2.0 * sigma.powi(2))).exp()).sum();
            let g = |k: i64| if k.abs() > r { 0.0 } else { (-(k * k) as f64 / (2.0 * sigma.powi(2))).exp() / z };
            for (px, py) in [(56usize, 40usize), (1, 60)] {
                d.crop.iter_mut().for_each(|v| *v = 0.0);
                d.crop[py * n + px] = 1.0;
                d.blur_crop();
                for j in 0..n {
                    for i in 0..n {
                        let want = g(i as i64 - px as i64) * g(j as i64 - py as i64);
                        let got = d.crop[j * n + i] as f64;
                        assert!((got - want).abs() < 1e-6, "sigma {sigma}, point ({px}, {py}): at ({i}, {j}) {got}, want {want}");
                    }
                }
                let sum: f64 = d.crop.iter().map(|&v| v as f64).sum();
                let inside: f64 = (-r..=r).filter(|k| px as i64 + k >= 0).map(g).sum();
                assert!((sum - inside).abs() < 1e-5, "sigma {sigma}, point ({px}, {py}): sum {sum}, want {inside}");
            }
        }
        assert!(gaussian_taps(0.0).is_empty() && gaussian_taps(f64::NAN).is_empty());
    }

    /// The apparent radius is the disc's (to the half-size mask's 2 px and the
    /// erosion's pixel), whatever its size and place.
    #[test]
    fn the_apparent_radius_is_the_discs() {
        let s = 224;
        for (cx, cy, r) in [(112.0, 112.0, 40.0), (130.0, 95.0, 70.0), (112.0, 112.0, 100.0), (60.0, 150.0, 25.0)] {
            let src = disc(s, cx, cy, r);
            let peak = crate::estimator::preprocess::stats(&src).peak_level;
            let mut d = Descaler::new(spec(), s, 112);
            let radius = d.run(&src, peak, [cx - 112.0, cy - 112.0], 0.0);
            // The 3x3 erosion of the half-size mask takes its outer ring (2 px).
            assert!(radius <= r + 1.0 && radius >= r - 4.0, "disc r {r} at ({cx}, {cy}): apparent radius {radius}");
        }
    }

    /// The crop shows the disc at one scale: lit out to (n / 2) r / (margin r_apparent) px
    /// from its centre and dark beyond, for a small and a large disc alike.
    #[test]
    fn the_crop_shows_every_disc_at_one_scale() {
        let (s, n) = (224, 112);
        for r in [30.0f32, 90.0] {
            let src = disc(s, 112.0, 112.0, r);
            let peak = crate::estimator::preprocess::stats(&src).peak_level;
            let mut d = Descaler::new(spec(), s, n);
            let radius = d.run(&src, peak, [0.0, 0.0], 0.0);
            let want = n as f32 / 2.0 * r / (1.15 * radius);
            assert!(want > 45.0 && want < 55.0, "disc r {r}: apparent radius {radius}");
            let row = &d.crop()[(n / 2) * n..(n / 2 + 1) * n];
            let lit: Vec<usize> = (0..n).filter(|&i| row[i] > 0.2).collect();
            let width = (lit.last().unwrap() - lit.first().unwrap() + 1) as f32;
            assert!((width / 2.0 - want).abs() < 2.0, "disc r {r}: lit half-width {} px in the crop, want {want}", width / 2.0);
        }
    }

    /// A roll prior turns the crop as `preprocess::derotate_into` turns the frame: the
    /// disc's bright side (right in the frame) lands where the de-rotation puts it.
    #[test]
    fn the_crop_is_de_rotated_like_the_frame() {
        let (s, n) = (224, 112);
        let src = disc(s, 112.0, 112.0, 60.0);
        let peak = crate::estimator::preprocess::stats(&src).peak_level;
        let mut rotated = vec![0u8; s * s];
        crate::estimator::preprocess::derotate_into(&src, s, [0.0, 0.0], 90.0, &mut rotated);
        let mut a = Descaler::new(spec(), s, n);
        a.run(&src, peak, [0.0, 0.0], 90.0);
        let mut b = Descaler::new(spec(), s, n);
        b.run(&rotated, peak, [0.0, 0.0], 0.0);
        let diff: f32 = a.crop().iter().zip(b.crop()).map(|(x, y)| (x - y).abs()).sum::<f32>() / (n * n) as f32;
        let mean: f32 = a.crop().iter().sum::<f32>() / (n * n) as f32;
        assert!(diff < 0.05 * mean, "mean |crop(roll 90) - crop(de-rotated frame)| {diff} vs mean {mean}");
    }

    /// The Sun direction de-rotated by the roll is the one of the north-up camera: the
    /// attitude of the same position at roll r and at roll 0 (an independent rotation).
    #[test]
    fn the_sun_is_de_rotated_to_the_north_up_camera() {
        let cam = Camera::new(4.0, 224, 224).unwrap();
        let r = Vector3::new(3000.0, -8000.0, 4000.0);
        let sun_b = Vector3::new(0.3, 0.9, -0.2).normalize();
        let at = |roll: f64| attitude(&r, &Pointing { roll_deg: roll, shift_px: [0.0, 0.0] }, &cam).unwrap().inverse() * sun_b;
        let north_up = at(0.0);
        for roll in [17.0, 90.0, 200.0, 333.0] {
            let c = at(roll);
            let got = sun_north_up([c.x as f32, c.y as f32, c.z as f32], roll as f32).unwrap();
            for k in 0..3 {
                assert!((got[k] as f64 - north_up[k]).abs() < 1e-5, "roll {roll}: {got:?} vs {north_up:?}");
            }
        }
        assert_eq!(sun_north_up([0.0; 3], 10.0), None);
        assert_eq!(sun_north_up([f32::NAN, 0.0, 1.0], 10.0), None);
    }
}
