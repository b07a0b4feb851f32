//! Image similarity: normalised cross-correlation and SSIM over a mask.

use super::{GrayImage, ImagingError};

fn check(a: &GrayImage, b: &GrayImage) -> Result<(), ImagingError> {
    if a.width != b.width || a.height != b.height {
        return Err(ImagingError::SizeMismatch { a: (a.width, a.height), b: (b.width, b.height) });
    }
    Ok(())
}

/// Normalised cross-correlation (Pearson) over the pixels where `mask` is true (all if
/// None). 1 = identical up to gain and offset; 0 when either side is constant.
pub fn ncc(a: &GrayImage, b: &GrayImage, mask: Option<&[bool]>) -> Result<f64, ImagingError> {
    check(a, b)?;
    let (mut n, mut sa, mut sb) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..a.data.len() {
        if mask.is_none_or(|m| m[i]) {
            n += 1.0;
            sa += a.data[i] as f64;
            sb += b.data[i] as f64;
        }
    }
    if n < 2.0 {
        return Ok(0.0);
    }
    let (ma, mb) = (sa / n, sb / n);
    let (mut cab, mut caa, mut cbb) = (0.0, 0.0, 0.0);
    for i in 0..a.data.len() {
        if mask.is_none_or(|m| m[i]) {
            let (da, db) = (a.data[i] as f64 - ma, b.data[i] as f64 - mb);
            cab += da * db;
            caa += da * da;
            cbb += db * db;
        }
    }
    if caa <= 0.0 || cbb <= 0.0 {
        return Ok(0.0);
    }
    Ok(cab / (caa * cbb).sqrt())
}

/// Mean SSIM (Wang et al. 2004: 11x11 Gaussian window, sigma 1.5, K1 = 0.01,
/// K2 = 0.03, dynamic range 1) over window centres where `mask` is true. Both images
/// are first scaled to a common mean over the mask, since a render and a real frame
/// differ by an unknown exposure.
pub fn ssim(a: &GrayImage, b: &GrayImage, mask: Option<&[bool]>) -> Result<f64, ImagingError> {
    check(a, b)?;
    let (w, h) = (a.width as usize, a.height as usize);
    let mean_of = |img: &GrayImage| {
        let (mut s, mut n) = (0.0f64, 0.0f64);
        for i in 0..img.data.len() {
            if mask.is_none_or(|m| m[i]) {
                s += img.data[i] as f64;
                n += 1.0;
            }
        }
        if n > 0.0 { s / n } else { 0.0 }
    };
    let (ma, mb) = (mean_of(a), mean_of(b));
    // Common scale: both means to 0.4 of full scale.
    let ka = if ma > 0.0 { 0.4 / ma } else { 1.0 };
    let kb = if mb > 0.0 { 0.4 / mb } else { 1.0 };
    let x: Vec<f64> = a.data.iter().map(|&v| v as f64 * ka).collect();
    let y: Vec<f64> = b.data.iter().map(|&v| v as f64 * kb).collect();
    let radius = 5usize;
    let sigma = 1.5f64;
    let g: Vec<f64> = (0..=2 * radius).map(|k| (-((k as f64 - radius as f64).powi(2)) / (2.0 * sigma * sigma)).exp()).collect();
    let gs: f64 = g.iter().sum();
    let g: Vec<f64> = g.iter().map(|v| v / gs).collect();
    // Separable Gaussian filtering of x, y, x^2, y^2, xy (border: clamp).
    let blur = |src: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let mut tmp = vec![0.0; w * h];
        for j in 0..h {
            for i in 0..w {
                let mut acc = 0.0;
                for (k, gk) in g.iter().enumerate() {
                    let ii = (i as i64 + k as i64 - radius as i64).clamp(0, w as i64 - 1) as usize;
                    acc += gk * src(j * w + ii);
                }
                tmp[j * w + i] = acc;
            }
        }
        let mut out = vec![0.0; w * h];
        for j in 0..h {
            for i in 0..w {
                let mut acc = 0.0;
                for (k, gk) in g.iter().enumerate() {
                    let jj = (j as i64 + k as i64 - radius as i64).clamp(0, h as i64 - 1) as usize;
                    acc += gk * tmp[jj * w + i];
                }
                out[j * w + i] = acc;
            }
        }
        out
    };
    let mx = blur(&|i| x[i]);
    let my = blur(&|i| y[i]);
    let mxx = blur(&|i| x[i] * x[i]);
    let myy = blur(&|i| y[i] * y[i]);
    let mxy = blur(&|i| x[i] * y[i]);
    let (c1, c2) = ((0.01f64).powi(2), (0.03f64).powi(2));
    let (mut s, mut n) = (0.0, 0.0);
    for i in 0..w * h {
        if mask.is_none_or(|m| m[i]) {
            let vx = (mxx[i] - mx[i] * mx[i]).max(0.0);
            let vy = (myy[i] - my[i] * my[i]).max(0.0);
            let cxy = mxy[i] - mx[i] * my[i];
            let v = ((2.0 * mx[i] * my[i] + c1) * (2.0 * cxy + c2)) / ((mx[i] * mx[i] + my[i] * my[i] + c1) * (vx + vy + c2));
            s += v;
            n += 1.0;
        }
    }
    Ok(if n > 0.0 { s / n } else { 0.0 })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn noise_image(seed: u64, w: u32, h: u32) -> GrayImage {
        let mut r = SplitMix64::new(seed);
        GrayImage { width: w, height: h, data: (0..w * h).map(|_| r.uniform() as f32).collect() }
    }

    #[test]
    fn ncc_is_invariant_to_gain_and_offset() {
        let a = noise_image(1, 32, 32);
        let b = GrayImage { data: a.data.iter().map(|v| 0.3 * v + 0.1).collect(), ..a.clone() };
        let c = GrayImage { data: a.data.iter().map(|v| 1.0 - v).collect(), ..a.clone() };
        assert!((ncc(&a, &b, None).unwrap() - 1.0).abs() < 1e-9);
        assert!((ncc(&a, &c, None).unwrap() + 1.0).abs() < 1e-9);
        let d = noise_image(2, 32, 32);
        assert!(ncc(&a, &d, None).unwrap().abs() < 0.1);
        assert!(ncc(&a, &noise_image(3, 8, 8), None).is_err());
        // The mask restricts the pixels: identical where true, anything elsewhere.
        let mut e = a.clone();
        let mask: Vec<bool> = (0..a.data.len()).map(|i| i % 2 == 0).collect();
        for i in (1..e.data.len()).step_by(2) {
            e.data[i] = 0.5;
        }
        assert!((ncc(&a, &e, Some(&mask)).unwrap() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn ssim_is_one_for_identical_and_falls_with_noise() {
        let a = noise_image(4, 48, 48);
        assert!((ssim(&a, &a, None).unwrap() - 1.0).abs() < 1e-9);
        // Exposure differences are normalised away.
        let b = GrayImage { data: a.data.iter().map(|v| 0.5 * v).collect(), ..a.clone() };
        assert!((ssim(&a, &b, None).unwrap() - 1.0).abs() < 1e-9);
        let mut r = SplitMix64::new(9);
        let noisy =
            |s: f64, r: &mut SplitMix64| GrayImage { data: a.data.iter().map(|v| (*v as f64 + s * r.normal()) as f32).collect(), ..a.clone() };
        let s1 = ssim(&a, &noisy(0.05, &mut r), None).unwrap();
        let s2 = ssim(&a, &noisy(0.2, &mut r), None).unwrap();
        assert!(1.0 > s1 && s1 > s2, "{s1} {s2}");
    }
}
