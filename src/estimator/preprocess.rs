//! Frame to network inputs, into buffers made at start-up: resampling to the bundle's
//! source size, frame statistics, the de-shift, and each net's normalisation. The rules
//! match the training side (`bennunet_train.data.normalise`) exactly for 8-bit frames
//! at the source size.

use super::frame::Frame;
use crate::bundle::Normalisation;
use crate::imaging;

/// Brightness statistics of a source image.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stats {
    /// 8-bit level at the 99.9th percentile (at least 1).
    pub peak_level: u8,
    /// Fraction of pixels at level 255.
    pub saturated_fraction: f32,
}

/// Resamples a checked frame to `s` x `s` values in [0, 1] (`imaging::resample_into`,
/// reading the borrowed pixels in place).
pub fn resample_into(frame: &Frame, s: usize, out: &mut [f32]) {
    imaging::resample_into(frame.width, frame.height, |x, y| frame.value(x, y), s as u32, s as u32, out);
}

/// The 8-bit level of a value in [0, 1] (round to nearest, saturate).
#[inline]
fn level(v: f32) -> usize {
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as usize
}

/// The level at rank ceil(0.999 n) of a 256-bin histogram (at least 1); integer
/// arithmetic, so Python and Rust agree exactly.
pub fn peak_level(hist: &[u32; 256]) -> u8 {
    let n: u64 = hist.iter().map(|&c| c as u64).sum();
    let rank = (999 * n).div_ceil(1000);
    let mut acc = 0u64;
    for (l, &c) in hist.iter().enumerate() {
        acc += c as u64;
        if acc >= rank && acc > 0 {
            return (l as u8).max(1);
        }
    }
    1
}

/// Histogram statistics of a source image.
pub fn stats(src: &[f32]) -> Stats {
    let mut hist = [0u32; 256];
    for &v in src {
        hist[level(v)] += 1;
    }
    let n = src.len().max(1) as f32;
    Stats { peak_level: peak_level(&hist), saturated_fraction: hist[255] as f32 / n }
}

/// Translates the source so that a target seen at (centre + shift) moves to the centre:
/// out(x, y) = src(x + dx, y + dy), bilinear, black outside.
pub fn deshift_into(src: &[f32], s: usize, shift_px: [f32; 2], out: &mut [f32]) {
    let get = |x: i64, y: i64| -> f32 { if x < 0 || y < 0 || x >= s as i64 || y >= s as i64 { 0.0 } else { src[y as usize * s + x as usize] } };
    let (ix, iy) = (shift_px[0].floor(), shift_px[1].floor());
    let (tx, ty) = (shift_px[0] - ix, shift_px[1] - iy);
    let (ix, iy) = (ix as i64, iy as i64);
    for y in 0..s as i64 {
        for x in 0..s as i64 {
            let (xs, ys) = (x + ix, y + iy);
            let top = get(xs, ys) * (1.0 - tx) + get(xs + 1, ys) * tx;
            let bot = get(xs, ys + 1) * (1.0 - tx) + get(xs + 1, ys + 1) * tx;
            out[y as usize * s + x as usize] = top * (1.0 - ty) + bot * ty;
        }
    }
}

/// A net's input from a source image: box filter `s` -> `n` (n divides s), then the
/// normalisation.
pub fn net_input(src: &[f32], s: usize, n: usize, norm: Normalisation, stats: &Stats, out: &mut [f32]) {
    imaging::resample_into(s as u32, s as u32, |x, y| src[y as usize * s + x as usize], n as u32, n as u32, out);
    if norm == Normalisation::Peak {
        let gain = 255.0 / stats.peak_level.max(1) as f32;
        for v in out[..n * n].iter_mut() {
            *v = (*v * gain).min(1.0);
        }
    }
}
