//! Frame to network inputs, into buffers made at start-up: the 8-bit source image at the
//! bundle's source size, its statistics, the de-shift, and each net's normalisation.
//!
//! Everything up to the nets' float inputs is integer work on 8-bit levels: the source
//! image holds the same kind of values as every training image (8-bit PNGs), and on the
//! flight CPU under emulation each float operation costs a helper call while integer
//! operations run natively. The rules match the training side
//! (`bennunet_train.data.normalise`) for 8-bit frames at the source size.

use super::frame::{Frame, Pixels};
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

/// round(255 * sum / (count * max)), exact in integers (the value sum / count in frame
/// units as an 8-bit level, ties up).
#[inline]
fn level_of(sum: u64, count: u64, max: u64) -> u8 {
    let d = 2 * count * max;
    ((510 * sum + count * max) / d).min(255) as u8
}

/// The checked frame as the `s` x `s` 8-bit source image: a copy (8-bit) or an exact
/// rounding (other depths) at side s, the area average for a side that is a multiple of
/// s, bilinear through `scratch` (s^2 floats) otherwise.
pub fn source_into(frame: &Frame, s: usize, scratch: &mut [f32], out: &mut [u8]) {
    let side = frame.width as usize;
    if s == 0 {
        return;
    }
    let out = &mut out[..s * s];
    if side % s == 0 {
        let k = side / s;
        if k == 1
            && let Pixels::U8(p) = frame.pixels
            && let Some(p) = p.get(..s * s)
        {
            out.copy_from_slice(p);
            return;
        }
        match frame.pixels {
            Pixels::U8(p) => box_levels(|i| p.get(i).map_or(0, |&v| v as u64), 255, side, k, s, out),
            Pixels::U16 { data, max } => box_levels(|i| data.get(i).map_or(0, |&v| v.min(max) as u64), max.max(1) as u64, side, k, s, out),
        }
        return;
    }
    let scratch = &mut scratch[..s * s];
    imaging::resample_into(frame.width, frame.height, |x, y| frame.value(x, y), s as u32, s as u32, scratch);
    for (o, &v) in out.iter_mut().zip(scratch.iter()) {
        *o = imaging::level_u8(v);
    }
}

/// Area average of k x k blocks of a `side` x `side` frame (values up to `max`) as levels.
fn box_levels(get: impl Fn(usize) -> u64, max: u64, side: usize, k: usize, s: usize, out: &mut [u8]) {
    for y in 0..s {
        for x in 0..s {
            let mut sum = 0u64;
            for dy in 0..k {
                let row = (y * k + dy) * side + x * k;
                for dx in 0..k {
                    sum += get(row + dx);
                }
            }
            out[y * s + x] = level_of(sum, (k * k) as u64, max);
        }
    }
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
pub fn stats(src: &[u8]) -> Stats {
    let mut hist = [0u32; 256];
    for &v in src {
        hist[v as usize] += 1;
    }
    let n = src.len().max(1) as f32;
    Stats { peak_level: peak_level(&hist), saturated_fraction: hist[255] as f32 / n }
}

/// How much a source image looks like a lit body rather than noise, a flat field, stripes
/// or a half-saturated frame (docs/estimator.md "Is there a target?").
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Structure {
    /// Correlation of neighbouring 4x4 blocks (the smaller of the horizontal and
    /// vertical ones): near 0 for noise, however strong; 0.4-1 for a body, whose
    /// shading and limb vary smoothly (the block sums average away the sensor noise).
    pub correlation: f32,
    /// The smaller of the mean variance within rows and within columns, over the whole
    /// variance: near 0 when the frame varies along one axis only (stripes, a half-lit
    /// frame split by a straight line) or not at all (flat), 0.25-1 for a body.
    pub two_axis: f32,
}

impl Structure {
    /// Whether the frame may show a lit body: each statistic at or above its threshold
    /// (a threshold of 0 turns its check off).
    pub fn shows_target(&self, min_correlation: f32, min_two_axis: f32) -> bool {
        !(min_correlation > 0.0 && self.correlation < min_correlation) && !(min_two_axis > 0.0 && self.two_axis < min_two_axis)
    }
}

/// Block side of `Structure::correlation`.
const BLOCK: usize = 4;
/// The widest source image whose rows the stack buffers of `structure` hold.
const MAX_SIDE: usize = 1024;

/// The fraction of the source image's border pixels (the 4 s - 4 of the outermost ring)
/// that are lit: above `level` of the peak level (the de-scale's lit rule, unit =
/// min(v / peak, 1)). A body whose silhouette the frame cuts along much of its border
/// is closer than any band the nets were trained on (docs/estimator.md "A silhouette the
/// frame cuts"). Integer comparisons, no buffer.
pub fn cut_border_fraction(src: &[u8], s: usize, peak_level: u8, level: f32) -> f32 {
    if s < 2 || src.len() < s * s {
        return 0.0;
    }
    // v / peak > level  <=>  v > level * peak (v and peak 8-bit levels)
    let above = (level.clamp(0.0, 1.0) * peak_level.max(1) as f32).floor() as u16;
    let lit = |v: u8| (v as u16 > above) as u32;
    let (top, bottom) = (&src[..s], &src[(s - 1) * s..s * s]);
    let mut n: u32 = top.iter().chain(bottom).map(|&v| lit(v)).sum();
    for y in 1..s - 1 {
        n += lit(src[y * s]) + lit(src[y * s + s - 1]);
    }
    n as f32 / (4 * s - 4) as f32
}

/// `Structure` of an `s` x `s` 8-bit source image, in integers but for the last
/// divisions, on fixed stack buffers (no allocation).
pub fn structure(src: &[u8], s: usize) -> Structure {
    if s == 0 || s > MAX_SIDE || src.len() < s * s {
        return Structure::default();
    }
    // Two-axis variance: sums per column, per row, and of squares.
    let mut col = [0u64; MAX_SIDE];
    let (mut sum, mut sq, mut rows_sq) = (0u64, 0u64, 0u128);
    for row in src.chunks_exact(s).take(s) {
        let mut r = 0u64;
        for (c, &v) in col.iter_mut().zip(row) {
            let v = v as u64;
            *c += v;
            r += v;
            sq += v * v;
        }
        sum += r;
        rows_sq += (r as u128) * (r as u128);
    }
    let cols_sq: u128 = col[..s].iter().map(|&c| (c as u128) * (c as u128)).sum();
    let n = (s * s) as f64;
    let mean_sq = sq as f64 / n;
    let total = mean_sq - (sum as f64 / n).powi(2);
    // mean within-row variance = E[x^2] - mean over rows of (row mean)^2; columns alike
    let within_rows = mean_sq - rows_sq as f64 / (n * s as f64);
    let within_cols = mean_sq - cols_sq as f64 / (n * s as f64);
    let two_axis = if total > 0.0 { (within_rows.min(within_cols) / total).max(0.0) as f32 } else { 0.0 };
    // Block correlation: block sums row by row, the previous block row kept.
    let b = s / BLOCK;
    if b < 2 {
        return Structure { correlation: 0.0, two_axis };
    }
    let (mut prev, mut cur) = ([0u64; MAX_SIDE / BLOCK], [0u64; MAX_SIDE / BLOCK]);
    // (sum x, sum y, sum x^2, sum y^2, sum xy, count) per direction
    let mut h = [0u128; 6];
    let mut v = [0u128; 6];
    let add = |acc: &mut [u128; 6], x: u64, y: u64| {
        let (x, y) = (x as u128, y as u128);
        acc[0] += x;
        acc[1] += y;
        acc[2] += x * x;
        acc[3] += y * y;
        acc[4] += x * y;
        acc[5] += 1;
    };
    for by in 0..b {
        cur[..b].fill(0);
        for row in src[by * BLOCK * s..(by + 1) * BLOCK * s].chunks_exact(s) {
            for (bx, c) in cur[..b].iter_mut().enumerate() {
                *c += row[bx * BLOCK..(bx + 1) * BLOCK].iter().map(|&p| p as u64).sum::<u64>();
            }
        }
        for bx in 0..b - 1 {
            add(&mut h, cur[bx], cur[bx + 1]);
        }
        if by > 0 {
            for bx in 0..b {
                add(&mut v, prev[bx], cur[bx]);
            }
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    let corr = |a: &[u128; 6]| {
        let k = a[5] as f64;
        if k == 0.0 {
            return 0.0;
        }
        let (mx, my) = (a[0] as f64 / k, a[1] as f64 / k);
        let (vx, vy) = (a[2] as f64 / k - mx * mx, a[3] as f64 / k - my * my);
        let cxy = a[4] as f64 / k - mx * my;
        if vx > 0.0 && vy > 0.0 { cxy / (vx * vy).sqrt() } else { 0.0 }
    };
    Structure { correlation: corr(&h).min(corr(&v)) as f32, two_axis }
}

/// The whole-pixel translation a shift asks for (round to nearest, within +/- s).
fn whole_pixels(shift_px: [f32; 2], s: usize) -> [i64; 2] {
    let r = |v: f32| if v.is_finite() { (v.round() as i64).clamp(-(s as i64), s as i64) } else { 0 };
    [r(shift_px[0]), r(shift_px[1])]
}

/// Translates the source so that a target seen at (centre + shift) moves to the centre:
/// out(x, y) = src(x + dx, y + dy) with (dx, dy) the shift rounded to whole pixels, black
/// outside. Whole pixels keep every value a training level (no interpolated levels) and
/// cost only copies; the half pixel given up is a quarter pixel at the nets' input size,
/// far below the shift net's error.
pub fn deshift_into(src: &[u8], s: usize, shift_px: [f32; 2], out: &mut [u8]) {
    let [dx, dy] = whole_pixels(shift_px, s);
    let si = s as i64;
    // Columns x with 0 <= x + dx < s.
    let (x0, x1) = ((-dx).max(0), (si - dx).min(si));
    for y in 0..si {
        let row = &mut out[(y * si) as usize..((y + 1) * si) as usize];
        let ys = y + dy;
        if ys < 0 || ys >= si || x0 >= x1 {
            row.fill(0);
            continue;
        }
        row[..x0 as usize].fill(0);
        row[x1 as usize..].fill(0);
        let from = (ys * si + x0 + dx) as usize;
        row[x0 as usize..x1 as usize].copy_from_slice(&src[from..from + (x1 - x0) as usize]);
    }
}

/// A net's input from a source image: box filter `s` -> `n` as integer sums, then one
/// scaling per value: `unit` sum / (255 k^2), `peak` min(sum / (p k^2), 1). An `n` that
/// does not divide `s` (no bundle has one) takes the bilinear float path.
pub fn net_input(src: &[u8], s: usize, n: usize, norm: Normalisation, stats: &Stats, out: &mut [f32]) {
    let out = &mut out[..n * n];
    let full = match norm {
        Normalisation::Unit => 255.0,
        Normalisation::Peak => stats.peak_level.max(1) as f32,
    };
    if n > 0 && s % n == 0 {
        let k = s / n;
        let scale = 1.0 / (full * (k * k) as f32);
        for y in 0..n {
            for x in 0..n {
                let mut sum = 0u32;
                for dy in 0..k {
                    let row = &src[(y * k + dy) * s + x * k..][..k];
                    sum += row.iter().map(|&v| v as u32).sum::<u32>();
                }
                out[y * n + x] = (sum as f32 * scale).min(1.0);
            }
        }
        return;
    }
    imaging::resample_into(s as u32, s as u32, |x, y| src[y as usize * s + x as usize] as f32 / 255.0, n as u32, n as u32, out);
    let gain = 255.0 / full;
    for v in out.iter_mut() {
        *v = (*v * gain).min(1.0);
    }
}

/// De-shift and de-rotation in one pass, for north-up bundles: out(q) = src(R(-roll) q +
/// c + d), with c the image centre and d the shift rounded to whole pixels as
/// [`deshift_into`] takes it, nearest pixel, black outside the frame. That is the
/// de-shifted image turned from camera roll `roll_deg` to roll 0 (north-up) about its
/// centre (the inverse of `augment::rotate` by `roll_deg`), except that corners the
/// de-shift alone would have left black keep the frame's pixels, as in a rendered
/// training frame. Per row two float products set 16.16 fixed-point coordinates; per
/// pixel only integer adds and a copy.
pub fn derotate_into(src: &[u8], s: usize, shift_px: [f32; 2], roll_deg: f32, out: &mut [u8]) {
    const ONE: f64 = 65536.0;
    let [dx, dy] = whole_pixels(shift_px, s);
    let (sn, c) = (-roll_deg as f64).to_radians().sin_cos();
    let (sn, c) = if sn.is_finite() { (sn, c) } else { (0.0, 1.0) };
    let half = s as f64 / 2.0;
    let (step_x, step_y) = ((c * ONE).round() as i64, (sn * ONE).round() as i64);
    let si = s as i64;
    for j in 0..s {
        // Output pixel centre q = (i + 0.5 - half, j + 0.5 - half) samples the input at
        // R(-roll) q + half + d.
        let qy = j as f64 + 0.5 - half;
        let q0 = 0.5 - half;
        let mut px = ((c * q0 - sn * qy + half) * ONE).round() as i64 + (dx << 16);
        let mut py = ((sn * q0 + c * qy + half) * ONE).round() as i64 + (dy << 16);
        let row = &mut out[j * s..(j + 1) * s];
        for o in row.iter_mut() {
            let (x, y) = (px >> 16, py >> 16);
            *o = if x >= 0 && y >= 0 && x < si && y < si { src[(y * si + x) as usize] } else { 0 };
            px += step_x;
            py += step_y;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The border fraction counts the outer ring's 4 s - 4 pixels once each, lit above
    /// the level of the peak: a frame lit on its left half has half its border lit.
    #[test]
    fn the_cut_border_fraction_counts_the_lit_ring_pixels() {
        let s = 8;
        let half: Vec<u8> = (0..s * s).map(|i| if i % s < s / 2 { 200 } else { 0 }).collect();
        // top and bottom rows: 4 lit each; left column without its corners: 6; right: 0
        assert_eq!(cut_border_fraction(&half, s, 200, 0.12), 14.0 / 28.0);
        // every pixel lit, none lit
        assert_eq!(cut_border_fraction(&[200; 64], s, 200, 0.12), 1.0);
        assert_eq!(cut_border_fraction(&[0; 64], s, 200, 0.12), 0.0);
        let dimmer: Vec<u8> = half.iter().map(|&v| v.saturating_sub(1)).collect();
        assert_eq!(cut_border_fraction(&dimmer, s, 200, 0.999), 0.0, "199 is below 0.999 of 200");
        assert_eq!(cut_border_fraction(&half, s, 200, 0.999), 0.5, "the peak level itself is above it");
        // the level is a fraction of the peak: 30 is above 0.12 of 200 (24), not of 255 x 0.2
        assert_eq!(cut_border_fraction(&[30; 64], s, 200, 0.12), 1.0);
        assert_eq!(cut_border_fraction(&[30; 64], s, 200, 0.2), 0.0);
        // a buffer too short for its side answers 0, not a panic
        assert_eq!(cut_border_fraction(&[200; 10], s, 200, 0.12), 0.0);
    }
}
