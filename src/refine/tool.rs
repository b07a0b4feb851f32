//! `bennunet refine`: the refinement over a labelled set, from the estimator's fixes or
//! from the truth moved by a given error (the basin of convergence), with the errors
//! before and after, the match, the renders and the time per refinement.

use super::{RefineError, Refined, Refiner, Start};
use crate::dataset::labels::LabelRow;
use crate::eval::{RealCase, Truth, median_p95};
use crate::imaging::GrayImage;
use crate::rng::SplitMix64;
use nalgebra::Vector3;
use serde::Serialize;
use std::fmt::Write as _;

/// Where a refinement starts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum StartFrom {
    /// The estimator's fix (its position, shift and roll).
    Estimator,
    /// The true position moved by this fraction of the range in a random direction
    /// (seeded per frame), the true shift moved by `shift_px` (px of the frame) in a
    /// random direction of its own (0: the true shift), the roll prior.
    Perturbed { fraction: f64, shift_px: f64 },
}

impl StartFrom {
    pub fn name(&self) -> String {
        match self {
            StartFrom::Estimator => "estimator".into(),
            StartFrom::Perturbed { fraction, shift_px } => {
                // as many decimals as the offset needs, at least one (truth+2.0%,
                // truth+0.05%): 0.05 % and 0.1 % are two starts, not one
                let digits = |v: f64| {
                    let s = format!("{v:.4}");
                    let s = s.trim_end_matches('0');
                    if s.ends_with('.') { format!("{s}0") } else { s.to_string() }
                };
                let shift = if *shift_px > 0.0 { format!("+{}px", digits(*shift_px)) } else { String::new() };
                format!("truth+{}%{shift}", digits(100.0 * fraction))
            }
        }
    }
}

/// One frame to refine: the compared image, its truth and what is known onboard.
#[derive(Debug, Clone)]
pub struct Case {
    pub file: String,
    pub index: usize,
    /// The frame at its own size (linear values).
    pub frame: GrayImage,
    pub truth: Truth,
    /// Direction to the Sun in the camera frame (from the labels' Sun in B and q_BC:
    /// what the attitude system and the ephemeris give onboard).
    pub sun_c: Vector3<f64>,
    /// The attitude system's camera attitude, where the pointing is a measurement
    /// (`Start::attitude_bc`; `with_attitude`).
    pub attitude_bc: Option<nalgebra::Rotation3<f64>>,
}

impl Case {
    pub fn of_label(index: usize, r: &LabelRow, frame: GrayImage) -> Case {
        Case { file: r.file.clone(), index, frame, truth: Truth::of_label(r), sun_c: crate::eval::label_sun_cam(r), attitude_bc: None }
    }

    /// The case with the attitude system's camera attitude: its starts hold the pointing to it.
    pub fn with_attitude(self, attitude_bc: Option<nalgebra::Rotation3<f64>>) -> Case {
        Case { attitude_bc, ..self }
    }

    /// A start at `position_m` with the target at `shift_px` (px of the frame) and the
    /// attitude system's roll.
    pub fn start_at(&self, position_m: Vector3<f64>, shift_px: [f64; 2], roll_prior_deg: f64) -> Start {
        Start { position_m, roll_deg: roll_prior_deg, shift_px, sun_c: self.sun_c, attitude_bc: self.attitude_bc }
    }

    /// A real frame (`eval::real_cases`) area-averaged to `side` px, its SUMFILE or SPICE
    /// pose as the truth (shift in px at `side`); an error says why not (a frame that is
    /// not square).
    pub fn of_real(index: usize, c: &RealCase, side: u32) -> Result<Case, String> {
        if c.image.width != c.image.height {
            return Err(format!("{}: {} x {} px: the refiner compares square frames", c.name, c.image.width, c.image.height));
        }
        // the pose's truth with its shift at `side` px
        let k = side as f64 / c.image.width as f64;
        let truth = Truth { shift_px: c.truth.shift_px.map(|v| v * k), ..c.truth.clone() };
        Ok(Case { file: c.name.clone(), index, frame: c.image.resize(side, side), truth, sun_c: c.sun_cam, attitude_bc: None })
    }

    /// The basin's start: the true position moved by `fraction` of the range in the
    /// `draw`-th random direction (seeded per frame; several per frame where there are few
    /// frames, the real ones), the true shift moved by `shift_px` (px of the frame) in a
    /// random direction of its own stream (0: the true shift; the position's direction is
    /// the same either way): a start from the filter's position and the shift net's centre.
    pub fn perturbed(&self, fraction: f64, shift_px: f64, roll_prior_deg: f64, draw: u64) -> Start {
        let mut rng = SplitMix64::stream(0x5EF1_4E00 + draw, self.index as u64);
        let d = Vector3::from(rng.unit_vector());
        let mut shift = self.truth.shift_px;
        if shift_px > 0.0 {
            let angle = std::f64::consts::TAU * SplitMix64::stream(0x5EF1_5F00 + draw, self.index as u64).uniform();
            shift = [shift[0] + shift_px * angle.cos(), shift[1] + shift_px * angle.sin()];
        }
        self.start_at(Vector3::from(self.truth.position_m) + d * fraction * self.truth.range_m, shift, roll_prior_deg)
    }
}

/// One refinement's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub file: String,
    pub start: String,
    pub start_err_pct: f64,
    pub err_pct: f64,
    /// The start's position (B, m): with the answer's and the truth, how much of the
    /// start's error an answer keeps, per direction.
    pub start_m: [f64; 3],
    pub refined: Refined,
    pub ms: f64,
}

pub fn refine_case(refiner: &mut Refiner, case: &Case, from: StartFrom, start: &Start) -> Result<Outcome, RefineError> {
    let t = std::time::Instant::now();
    let refined = refiner.refine(&case.frame, start)?;
    let p = start.position_m;
    Ok(Outcome {
        file: case.file.clone(),
        start: from.name(),
        start_err_pct: case.truth.position_error_pct([p.x, p.y, p.z]),
        err_pct: case.truth.position_error_pct(refined.position_m),
        start_m: [p.x, p.y, p.z],
        refined,
        ms: t.elapsed().as_secs_f64() * 1e3,
    })
}

/// The figures of one start over a set.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub start: String,
    pub frames: usize,
    /// Median and p95 of the start's and the answer's error, % of range.
    pub start_pct: (f64, f64),
    pub refined_pct: (f64, f64),
    pub converged: usize,
    /// Median and p95 of the converged answers' error.
    pub converged_pct: (f64, f64),
    /// Of the answers off by more than 5 % of range, the fraction declared not converged.
    pub bad_declared: Option<f64>,
    /// Fraction of the frames whose answer is within 1 % of range.
    pub within_1pct: f64,
    pub renders_mean: f64,
    pub ms_mean: f64,
}

/// Outcomes off by more than this (% of range) must be declared not converged.
pub const BAD_PCT: f64 = 5.0;

pub fn summarise(start: &str, o: &[Outcome]) -> Summary {
    let n = o.len().max(1) as f64;
    let conv: Vec<&Outcome> = o.iter().filter(|x| x.refined.converged).collect();
    let bad: Vec<&Outcome> = o.iter().filter(|x| x.err_pct > BAD_PCT).collect();
    Summary {
        start: start.to_string(),
        frames: o.len(),
        start_pct: median_p95(o.iter().map(|x| x.start_err_pct)),
        refined_pct: median_p95(o.iter().map(|x| x.err_pct)),
        converged: conv.len(),
        converged_pct: median_p95(conv.iter().map(|x| x.err_pct)),
        bad_declared: (!bad.is_empty()).then(|| bad.iter().filter(|x| !x.refined.converged).count() as f64 / bad.len() as f64),
        within_1pct: o.iter().filter(|x| x.err_pct <= 1.0).count() as f64 / n,
        renders_mean: o.iter().map(|x| x.refined.renders as f64).sum::<f64>() / n,
        ms_mean: o.iter().map(|x| x.ms).sum::<f64>() / n,
    }
}

pub fn table(s: &[Summary]) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<14}{:>7}{:>18}{:>18}{:>11}{:>18}{:>13}{:>10}{:>9}{:>9}",
        "start", "frames", "start % med/p95", "refined med/p95", "converged", "converged med/p95", "bad declared", "<= 1 %", "renders", "ms"
    );
    for x in s {
        let pair = |p: (f64, f64)| format!("{:.2} / {:.2}", p.0, p.1);
        let _ = writeln!(
            t,
            "{:<14}{:>7}{:>18}{:>18}{:>11}{:>18}{:>13}{:>10.3}{:>9.0}{:>9.0}",
            x.start,
            x.frames,
            pair(x.start_pct),
            pair(x.refined_pct),
            format!("{}/{}", x.converged, x.frames),
            pair(x.converged_pct),
            x.bad_declared.map_or("-".into(), |v| format!("{v:.3}")),
            x.within_1pct,
            x.renders_mean,
            x.ms_mean
        );
    }
    t
}

pub const CSV_HEADER: &str = "start,file,start_err_pct,err_pct,ncc_start,ncc,detail_ncc,detail_peak,verify_pct,renders,converged,ms,x_m,y_m,z_m,dx_px,dy_px,roll_deg,start_x_m,start_y_m,start_z_m";

pub fn csv_lines(o: &[Outcome], out: &mut String) {
    for x in o {
        let r = &x.refined;
        let _ = writeln!(
            out,
            "{},{},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5},{:.4},{},{},{:.1},{:.2},{:.2},{:.2},{:.3},{:.3},{:.3},{:.2},{:.2},{:.2}",
            x.start,
            x.file,
            x.start_err_pct,
            x.err_pct,
            r.ncc_start,
            r.ncc,
            r.detail_ncc,
            r.detail_peak,
            r.verify_pct.unwrap_or(f64::NAN),
            r.renders,
            r.converged as u8,
            x.ms,
            r.position_m[0],
            r.position_m[1],
            r.position_m[2],
            r.shift_px[0],
            r.shift_px[1],
            r.roll_deg,
            x.start_m[0],
            x.start_m[1],
            x.start_m[2]
        );
    }
}

#[cfg(test)]
mod tests {
    use super::StartFrom;

    #[test]
    fn each_basin_offset_is_a_start_of_its_own_name() {
        let name = |pct: f64| StartFrom::Perturbed { fraction: pct / 100.0, shift_px: 0.0 }.name();
        assert_eq!(name(2.0), "truth+2.0%");
        assert_eq!(name(0.1), "truth+0.1%");
        assert_eq!(name(0.05), "truth+0.05%");
        assert_eq!(name(0.125), "truth+0.125%");
        assert_eq!(StartFrom::Perturbed { fraction: 0.0005, shift_px: 6.0 }.name(), "truth+0.05%+6.0px");
        assert_eq!(StartFrom::Estimator.name(), "estimator");
    }
}
