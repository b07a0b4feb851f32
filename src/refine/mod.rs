//! Render-and-compare pose refinement (issue "Refine"), the ground reference: from a
//! coarse position (the estimator's fix, the filter's prediction, or a perturbed truth),
//! the frame, the roll and the Sun direction in the camera frame (both known onboard from
//! the attitude system and the ephemeris), find the position and pointing whose rendering
//! best matches the frame.
//!
//! The unknowns are the camera position (two tangent angles about the coarse direction
//! and the log of the range), the pixel shift of the target (two pixels) and a small roll
//! residual about the attitude system's roll: the attitude follows from them exactly as
//! the data sets label it (`attitude::attitude`), and the Sun in the body frame from the
//! attitude. A search at a coarse size finds the place, a second at a finer size (the
//! frame's) the last fraction of a pixel. The score is
//! the normalised cross-correlation of the rendering and the frame over the whole image
//! (the silhouette and the terminator count as much as the surface; gain and offset do
//! not). The search is a pattern search (Hooke-Jeeves): each unknown is moved by plus
//! and minus its step, and so are two "limb moves" (a shift with the direction change
//! that keeps the surface point at the disk's centre where it is: the limb moves, the
//! detail stays), the first improvement is kept, a sweep that improved is followed by a
//! move along its displacement, and the steps halve when none improves, down to the
//! configured resolution. Optionally a grid of directions about the start, compared at
//! a small size, picks where the search starts. It needs no gradient of the renderer and
//! is deterministic. The answer is `converged` only if the coarse search's steps reached
//! their floor within the render budget (the fine search only polishes that answer), the
//! whole-image match is at least `min_ncc`, the match of the surface detail at least
//! `min_detail_ncc` and the answer a peak of that match (`min_detail_peak`), or a second
//! search from the answer moved by `verify_offset_pct` came back to it (against a model
//! unlike the frame's, where the matches of good answers are low): a frame the search
//! could not explain is reported as such, never as a silent bad fix.

pub mod lane;
#[cfg(feature = "ground")]
pub mod tool;

use crate::attitude::{Pointing, attitude, line_of_sight_b};
use crate::camera::Camera;
use crate::geometry::GeometryError;
use crate::imaging::{GrayImage, ImagingError, metrics};
use crate::render::{RenderError, RenderSettings, Renderer, Scene, View};
use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum RefineError {
    #[error("refine: {key} = {value} is out of range: {hint}")]
    Config { key: &'static str, value: f64, hint: &'static str },
    #[error("refine: the frame is {width} x {height} px: give a square frame of at least 16 px")]
    FrameSize { width: u32, height: u32 },
    #[error("refine: the coarse position is not usable")]
    Geometry(#[from] GeometryError),
    #[error("refine: rendering a candidate failed")]
    Render(#[from] RenderError),
    #[error("refine: comparing a candidate with the frame failed")]
    Imaging(#[from] ImagingError),
    #[error("refine: abandoned (the loop no longer waits for it)")]
    Abandoned,
}

/// Refinement settings (config key `[refine]` of config/bennunet.toml).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefineConfig {
    /// Shape model the candidates are rendered from (an alias or a path); a coarser one
    /// than the frames' renders faster.
    pub shape: String,
    /// Side of the compared images, px (the frame is area-resampled to it).
    pub size: u32,
    /// Side of a second, finer search from the first one's answer, from steps of four
    /// times the floors down to half of them (0: none).
    pub fine_size: u32,
    /// A grid of directions about the start's, tried before the search: its widest ring,
    /// deg (0: no grid, the search starts at the start). The pattern search's basin is a
    /// few degrees; a start further off (the estimator's single-frame fix) ends in a wrong
    /// nearby optimum, so the search starts from the grid's best match instead.
    pub grid_radius_deg: f64,
    /// Rings of the grid: ring k (1..=rings) at k / rings of the radius, 6 k directions.
    pub grid_rings: u32,
    /// Side of the grid's compared images, px.
    pub grid_size: u32,
    /// Visibility samples per pixel along each axis of the candidate renders.
    pub supersample: u32,
    /// First and last step of the two direction angles, deg.
    pub step_deg: f64,
    pub min_step_deg: f64,
    /// First and last step of the log range.
    pub range_step: f64,
    pub min_range_step: f64,
    /// First and last step of the target's pixel shift, px at `size`.
    pub shift_step_px: f64,
    pub min_shift_step_px: f64,
    /// First and last step of the roll residual about the start's roll, deg.
    pub roll_step_deg: f64,
    pub min_roll_step_deg: f64,
    /// Renders allowed per search (a refinement with `verify_offset_pct` makes two).
    pub max_renders: u32,
    /// Below this final match the answer is "not converged" (unless the second search
    /// agreed: `verify_offset_pct`).
    pub min_ncc: f64,
    /// Below this final match of the surface detail (`detail_ncc`) too.
    pub min_detail_ncc: f64,
    /// Along a tracked arc, `min_detail_ncc` is this instead: there the filter's gate
    /// tests each answer again, and against a shape model other than the frames' a good
    /// answer's detail match is 0.1-0.5 (calibrated on a third model, docs/refine.md).
    pub loop_min_detail_ncc: f64,
    /// Below this detail peak (`detail_peak`: the detail match at the answer minus the
    /// best of four candidates PEAK_OFFSET_DEG away) too: the answer must be a peak of the
    /// detail match (a wrong place that matches well is flat there); -2, the least
    /// difference of two matches, turns the test off.
    pub min_detail_peak: f64,
    /// Along a tracked arc, `min_detail_peak` is this instead (off: there good answers
    /// against another model are flat too, and the filter's gate tests them again).
    pub loop_min_detail_peak: f64,
    /// A second search from the answer moved by this % of range (in the tangent plane
    /// and the range alike, a fixed direction), after the first: an answer the second
    /// search comes back to within `verify_agree_pct` is `converged` whatever the match
    /// thresholds say (against a model unlike the frames', a good answer's matches are
    /// low, but it is still the place both searches climb to). 0: no second search.
    /// Doubles the renders at most (each search has `max_renders`).
    pub verify_offset_pct: f64,
    /// ... the agreement the second search must reach, % of range.
    pub verify_agree_pct: f64,
    /// ... how many such searches (1-4), each from the first answer moved along its own
    /// fixed direction: the best-matching answer of all the searches that reached their
    /// floor is kept, and it is `converged` when at least half as many others as there are
    /// second searches (one of one, two of three) came back within `verify_agree_pct` of
    /// it. More searches escape more of the wrong optima a crescent leaves (docs/refine.md
    /// "More second searches"), for their renders.
    pub verify_searches: u32,
    /// ... and an answer that passed the match thresholds is `converged` only while the
    /// nearest other search ended within this % of range of it (0: any distance): two
    /// searches from nearby starts that stop this far apart say the place is not pinned
    /// down to better than that, whatever the match (the crescent of a high phase:
    /// docs/refine.md "Where the second search ends"). Not along a tracked arc
    /// ([`RefineConfig::in_loop`]: the filter's gate tests each answer there).
    pub verify_max_apart_pct: f64,
    /// ... and above this phase angle (deg, at the answer: the Sun against the line of
    /// sight) an answer is `converged` only where the searches came back to it (within
    /// `verify_agree_pct`), the match thresholds alone do not vouch for it: a thin crescent
    /// matches well at a wrong place (docs/refine.md "Where the second search ends"). 180:
    /// off. Not along a tracked arc ([`RefineConfig::in_loop`]).
    pub verify_agree_above_phase_deg: f64,
    /// Along a tracked arc, `verify_offset_pct` is this instead (0: one search a
    /// refinement, the filter's gate testing each answer). Against a model unlike the
    /// frames', good answers from the filter's start match the detail below
    /// `loop_min_detail_ncc` for hours; the second search lets them count when it comes
    /// back (docs/refine.md "The second search in the loop"). Doubles the renders.
    pub loop_verify_offset_pct: f64,
    /// Along a tracked arc (`bennunet eval --refine`): the least time between two
    /// refinements of the filter's state, s.
    pub period_s: f64,
    /// ... only while the state's per-axis position sigma is below this fraction of the
    /// range (the start must lie within the basin of convergence, docs/refine.md).
    pub max_start_sigma_fraction: f64,
    /// A converged refinement's measurement noise in the filter, per axis across the line
    /// of sight, in px of the body's apparent radius r: `fix_sigma_px` where r is
    /// `fix_sigma_radius_px` and the answer's whole-image mismatch (1 - ncc) is
    /// `fix_sigma_residual`; times (`fix_sigma_radius_px` / r)^`fix_sigma_exponent` and
    /// (mismatch / `fix_sigma_residual`)^`fix_sigma_residual_exponent` elsewhere; as a
    /// fraction of the range that over r. The answer comes from the surface detail in view
    /// (a smaller body, a worse one) and is as good as the frame and its render agree: on
    /// two train arcs the mismatch alone orders the answers' errors 10x (docs/refine.md
    /// "Onboard"). `answer-law --fit` refits it (docs/refine.md "Across and along the line
    /// of sight": 0.174 px, 1.65, 1.6 and an along ratio of 0.3-0.5, measured and not
    /// adopted).
    pub fix_sigma_px: f64,
    pub fix_sigma_radius_px: f64,
    pub fix_sigma_exponent: f64,
    pub fix_sigma_residual: f64,
    pub fix_sigma_residual_exponent: f64,
    /// ... but never below this, px (the law is fitted to answers of 0.05-2 px).
    pub fix_sigma_min_px: f64,
    /// ... and along the line of sight (the answer's direction from the body's centre)
    /// this times that sigma (1: isotropic, the default): the range comes from the body's
    /// apparent size, the whole limb, and at phases below ~50 deg is read 3-6x better
    /// than the direction, at 55-67 deg hardly better; a fixed ratio fits no set of arcs
    /// (docs/refine.md "Across and along the line of sight").
    pub fix_sigma_along_ratio: f64,
    /// Along a tracked arc, `fix_sigma_residual` is at least the lower quartile of the
    /// mismatches of the last this many converged answers (from 4 of them on; 0: the
    /// configured value alone). A good answer's mismatch is the model's own as much as the
    /// answer's: against a shape model unlike the frames' (the 218k renders, a real body)
    /// every answer has 10-15x the mismatch of a same-model one at about the same error,
    /// and the law, fitted on same-model arcs, gave them a sigma of 25-30 % of range for
    /// errors of 1 % (docs/refine.md "The mismatch a good answer has").
    pub fix_sigma_residual_answers: u32,
    /// ... and where that reference is above `fix_sigma_residual`, the reference answer's
    /// sigma (`fix_sigma_px`) grows as (reference / `fix_sigma_residual`)^this: against a
    /// model unlike the frames' a good answer is itself worse (0.49 px rms per axis on the
    /// 218k arc, 0.29-0.41 on same-model arcs). 0.5: the sigma grows as the root of the
    /// residual's variance; on the 218k model's train arc 0.5 was the more consistent of
    /// 0.3 and 0.5 (docs/refine.md "The mismatch a good answer has").
    pub fix_sigma_model_exponent: f64,
    /// That growth is a variance of its own, (factor^2 - 1) times the square of a
    /// reference sigma with its own law: `fix_sigma_model_px` at `fix_sigma_radius_px`,
    /// times (`fix_sigma_radius_px` / r)^`fix_sigma_model_radius_exponent` (the mismatch
    /// as above), isotropic. The defaults are the answer's own law (the former single
    /// law, to the bit); apart, the own part can be refitted without moving the model's
    /// (with a refitted own exponent applied to both, the 218k train arc went
    /// over-confident: docs/refine.md "Across and along the line of sight").
    pub fix_sigma_model_px: f64,
    pub fix_sigma_model_radius_exponent: f64,
}

/// A converged answer's 1-sigma per axis, as fractions of the range
/// ([`RefineConfig::fix_sigma_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnswerSigma {
    /// Across the line of sight, the whole.
    pub across: f64,
    /// Along it, the whole.
    pub along: f64,
    /// The share of the variance across that a shape model unlike the frames' adds, in
    /// every direction (0 on the model's own frames: a factor of 1).
    pub model_share: f64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        RefineConfig {
            shape: "spo-v054-49k".into(),
            size: 112,
            fine_size: 224,
            grid_radius_deg: 0.0,
            grid_rings: 4,
            grid_size: 56,
            supersample: 2,
            step_deg: 2.0,
            min_step_deg: 0.03,
            range_step: 0.02,
            min_range_step: 0.0005,
            shift_step_px: 1.0,
            min_shift_step_px: 0.05,
            roll_step_deg: 0.5,
            min_roll_step_deg: 0.02,
            max_renders: 600,
            min_ncc: 0.95,
            min_detail_ncc: 0.5,
            loop_min_detail_ncc: 0.26,
            min_detail_peak: 0.0,
            loop_min_detail_peak: -2.0,
            verify_offset_pct: 3.0,
            verify_agree_pct: 0.5,
            verify_searches: 1,
            verify_max_apart_pct: 1.5,
            verify_agree_above_phase_deg: 100.0,
            loop_verify_offset_pct: 3.0,
            period_s: 600.0,
            max_start_sigma_fraction: 0.07,
            fix_sigma_px: 0.23,
            fix_sigma_radius_px: 70.0,
            fix_sigma_exponent: 1.0,
            fix_sigma_residual: 0.002,
            fix_sigma_residual_exponent: 1.75,
            fix_sigma_min_px: 0.05,
            fix_sigma_along_ratio: 1.0,
            fix_sigma_residual_answers: 16,
            fix_sigma_model_exponent: 0.5,
            fix_sigma_model_px: 0.23,
            fix_sigma_model_radius_exponent: 1.0,
        }
    }
}

impl RefineConfig {
    /// The settings along a tracked arc: `loop_min_detail_ncc` and `loop_min_detail_peak`
    /// as the detail thresholds and `loop_verify_offset_pct` as the second search's offset
    /// (3 % by default; 0 for one search a refinement, where renders are the lane's budget
    /// and the filter's gate tests each answer again).
    pub fn in_loop(&self) -> RefineConfig {
        RefineConfig {
            min_detail_ncc: self.loop_min_detail_ncc,
            min_detail_peak: self.loop_min_detail_peak,
            verify_offset_pct: self.loop_verify_offset_pct,
            verify_max_apart_pct: 0.0,
            verify_agree_above_phase_deg: 180.0,
            ..self.clone()
        }
    }

    /// A converged refinement's per-axis 1-sigma as fractions of the range, where the
    /// body's apparent radius is `radius_px` (px of the refined frame) and the answer's
    /// whole-image match is `ncc`.
    pub fn fix_sigma(&self, radius_px: f64, ncc: f64) -> AnswerSigma {
        self.fix_sigma_at(radius_px, ncc, self.fix_sigma_residual)
    }

    /// ... with `residual` as the mismatch of the law's reference answer (at least
    /// `fix_sigma_residual`: [`MismatchReference`]).
    pub fn fix_sigma_at(&self, radius_px: f64, ncc: f64, residual: f64) -> AnswerSigma {
        let r = radius_px.max(1.0);
        let reference = residual.max(self.fix_sigma_residual);
        // a perfect match (1 - ncc = 0) would promise an exact answer: the floor decides
        let mismatch = ((1.0 - ncc).max(1e-9) / reference).powf(self.fix_sigma_residual_exponent);
        let size = self.fix_sigma_radius_px / r;
        let f = self.fix_sigma_model_factor(residual);
        let f2 = f * f;
        // the model's law against the answer's own (exactly 1 where they are one law)
        let q = self.fix_sigma_model_px / self.fix_sigma_px * size.powf(self.fix_sigma_model_radius_exponent - self.fix_sigma_exponent);
        // the whole sigma is the own one times g, g^2 = 1 + (f^2 - 1) q^2 across and
        // ratio^2 + (f^2 - 1) q^2 along, written from f^2 so that g is f to the bit where
        // the laws agree and the ratio is 1 (the former law's numbers, bit for bit)
        let extra = (q * q - 1.0) * (f2 - 1.0);
        let g_across = (f2 + extra).sqrt();
        let g_along = (f2 + extra + (self.fix_sigma_along_ratio.powi(2) - 1.0)).max(0.0).sqrt();
        let px = |g: f64| self.fix_sigma_px * g * size.powf(self.fix_sigma_exponent) * mismatch;
        AnswerSigma {
            across: px(g_across).max(self.fix_sigma_min_px) / r,
            along: px(g_along).max(self.fix_sigma_along_ratio * self.fix_sigma_min_px) / r,
            model_share: 1.0 - 1.0 / (g_across * g_across),
        }
    }

    /// The factor by which the law's reference answer is worse where the reference
    /// mismatch is `residual` (>= 1: (residual / `fix_sigma_residual`)^
    /// `fix_sigma_model_exponent`, 1 at or below the configured reference): the model's
    /// part of an answer's variance is (factor^2 - 1) times `fix_sigma_model_px`'s law's.
    pub fn fix_sigma_model_factor(&self, residual: f64) -> f64 {
        let reference = residual.max(self.fix_sigma_residual);
        (reference / self.fix_sigma_residual).powf(self.fix_sigma_model_exponent)
    }

    /// Renders of the grid (the start's own match at `size` and every direction at
    /// `grid_size`); 0 without a grid.
    pub fn grid_renders(&self) -> u32 {
        match self.grid_radius_deg > 0.0 {
            true => 2 + 3 * self.grid_rings * (self.grid_rings + 1),
            false => 0,
        }
    }

    pub fn validate(&self) -> Result<(), RefineError> {
        let checks: [(&'static str, f64, bool, &'static str); 37] = [
            ("grid_radius_deg", self.grid_radius_deg, (0.0..=45.0).contains(&self.grid_radius_deg), "use [0, 45] deg (0: no grid)"),
            ("grid_rings", self.grid_rings as f64, (1..=12).contains(&self.grid_rings), "use 1..=12"),
            ("grid_size", self.grid_size as f64, (16..=1024).contains(&self.grid_size), "use 16..=1024 px"),
            ("size", self.size as f64, (16..=1024).contains(&self.size), "use 16..=1024 px"),
            (
                "fine_size",
                self.fine_size as f64,
                self.fine_size == 0 || (self.size..=1024).contains(&self.fine_size),
                "use 0 (none) or size..=1024 px",
            ),
            ("roll_step_deg", self.roll_step_deg, self.roll_step_deg > 0.0 && self.roll_step_deg <= 10.0, "use (0, 10] deg"),
            (
                "min_roll_step_deg",
                self.min_roll_step_deg,
                self.min_roll_step_deg > 0.0 && self.min_roll_step_deg <= self.roll_step_deg,
                "use (0, roll_step_deg]",
            ),
            ("supersample", self.supersample as f64, (1..=4).contains(&self.supersample), "use 1..=4"),
            ("step_deg", self.step_deg, self.step_deg > 0.0 && self.step_deg <= 30.0, "use (0, 30] deg"),
            ("min_step_deg", self.min_step_deg, self.min_step_deg > 0.0 && self.min_step_deg <= self.step_deg, "use (0, step_deg]"),
            ("range_step", self.range_step, self.range_step > 0.0 && self.range_step <= 0.5, "use (0, 0.5]"),
            ("min_range_step", self.min_range_step, self.min_range_step > 0.0 && self.min_range_step <= self.range_step, "use (0, range_step]"),
            ("shift_step_px", self.shift_step_px, self.shift_step_px > 0.0 && self.shift_step_px <= 16.0, "use (0, 16] px"),
            (
                "min_shift_step_px",
                self.min_shift_step_px,
                self.min_shift_step_px > 0.0 && self.min_shift_step_px <= self.shift_step_px,
                "use (0, shift_step_px]",
            ),
            ("min_ncc", self.min_ncc, (-1.0..=1.0).contains(&self.min_ncc), "use [-1, 1]"),
            ("min_detail_ncc", self.min_detail_ncc, (-1.0..=1.0).contains(&self.min_detail_ncc), "use [-1, 1]"),
            ("loop_min_detail_ncc", self.loop_min_detail_ncc, (-1.0..=1.0).contains(&self.loop_min_detail_ncc), "use [-1, 1]"),
            ("min_detail_peak", self.min_detail_peak, (-2.0..=2.0).contains(&self.min_detail_peak), "use [-2, 2] (-2: off)"),
            ("loop_min_detail_peak", self.loop_min_detail_peak, (-2.0..=2.0).contains(&self.loop_min_detail_peak), "use [-2, 2] (-2: off)"),
            ("verify_offset_pct", self.verify_offset_pct, (0.0..=20.0).contains(&self.verify_offset_pct), "use [0, 20] % of range (0: off)"),
            (
                "loop_verify_offset_pct",
                self.loop_verify_offset_pct,
                (0.0..=20.0).contains(&self.loop_verify_offset_pct),
                "use [0, 20] % of range (0: off)",
            ),
            ("verify_agree_pct", self.verify_agree_pct, self.verify_agree_pct > 0.0 && self.verify_agree_pct <= 10.0, "use (0, 10] % of range"),
            (
                "verify_max_apart_pct",
                self.verify_max_apart_pct,
                self.verify_max_apart_pct == 0.0 || (self.verify_max_apart_pct >= self.verify_agree_pct && self.verify_max_apart_pct <= 100.0),
                "use 0 (off) or [verify_agree_pct, 100] % of range",
            ),
            (
                "verify_agree_above_phase_deg",
                self.verify_agree_above_phase_deg,
                (0.0..=180.0).contains(&self.verify_agree_above_phase_deg),
                "use [0, 180] deg (180: off)",
            ),
            ("period_s", self.period_s, self.period_s.is_finite() && self.period_s >= 0.0, "use >= 0 s (0: every frame)"),
            (
                "max_start_sigma_fraction",
                self.max_start_sigma_fraction,
                self.max_start_sigma_fraction > 0.0 && self.max_start_sigma_fraction <= 1.0,
                "use (0, 1]",
            ),
            ("fix_sigma_px", self.fix_sigma_px, self.fix_sigma_px > 0.0 && self.fix_sigma_px <= 100.0, "use (0, 100] px"),
            (
                "fix_sigma_radius_px",
                self.fix_sigma_radius_px,
                self.fix_sigma_radius_px > 0.0 && self.fix_sigma_radius_px <= 4096.0,
                "use (0, 4096] px",
            ),
            ("fix_sigma_exponent", self.fix_sigma_exponent, (0.0..=4.0).contains(&self.fix_sigma_exponent), "use [0, 4]"),
            ("fix_sigma_residual", self.fix_sigma_residual, self.fix_sigma_residual > 0.0 && self.fix_sigma_residual <= 2.0, "use (0, 2] (1 - ncc)"),
            (
                "fix_sigma_residual_exponent",
                self.fix_sigma_residual_exponent,
                (0.0..=4.0).contains(&self.fix_sigma_residual_exponent),
                "use [0, 4] (0: the match does not matter)",
            ),
            ("fix_sigma_min_px", self.fix_sigma_min_px, (0.0..=100.0).contains(&self.fix_sigma_min_px), "use [0, 100] px"),
            (
                "fix_sigma_along_ratio",
                self.fix_sigma_along_ratio,
                self.fix_sigma_along_ratio > 0.0 && self.fix_sigma_along_ratio <= 10.0,
                "use (0, 10] (1: as across the line of sight)",
            ),
            ("fix_sigma_model_px", self.fix_sigma_model_px, (0.0..=100.0).contains(&self.fix_sigma_model_px), "use [0, 100] px"),
            (
                "fix_sigma_model_radius_exponent",
                self.fix_sigma_model_radius_exponent,
                (0.0..=4.0).contains(&self.fix_sigma_model_radius_exponent),
                "use [0, 4]",
            ),
            (
                "fix_sigma_model_exponent",
                self.fix_sigma_model_exponent,
                (0.0..=2.0).contains(&self.fix_sigma_model_exponent),
                "use [0, 2] (0: the reference answer's sigma whatever the model)",
            ),
            (
                "fix_sigma_residual_answers",
                self.fix_sigma_residual_answers as f64,
                self.fix_sigma_residual_answers as usize <= MISMATCH_ANSWERS,
                "use 0..=64 answers (0: fix_sigma_residual alone)",
            ),
        ];
        for (key, value, ok, hint) in checks {
            if !ok {
                return Err(RefineError::Config { key, value, hint });
            }
        }
        if !(1..=VERIFY_DIRECTIONS.len() as u32).contains(&self.verify_searches) {
            return Err(RefineError::Config { key: "verify_searches", value: self.verify_searches as f64, hint: "use 1 to 4 second searches" });
        }
        // the one agreement serves the ground's and the loop's second search
        for offset in [self.verify_offset_pct, self.loop_verify_offset_pct] {
            if offset > 0.0 && self.verify_agree_pct > 0.5 * offset {
                return Err(RefineError::Config {
                    key: "verify_agree_pct",
                    value: self.verify_agree_pct,
                    hint: "use at most half of verify_offset_pct and of loop_verify_offset_pct (a second search that did not move would agree)",
                });
            }
        }
        // one round of the search: its entry and the eight moves both ways
        if self.max_renders < 17 + PEAK_RENDERS + self.grid_renders() {
            return Err(RefineError::Config {
                key: "max_renders",
                value: self.max_renders as f64,
                hint: "use at least 22 (one round of the search and the detail peak) plus the grid's renders (2 + 3 rings (rings + 1))",
            });
        }
        Ok(())
    }
}

/// What the refinement starts from: the coarse position and what is known of the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Start {
    /// Coarse camera position in B, m.
    pub position_m: Vector3<f64>,
    /// The roll about the boresight relative to nadir (the attitude system's), deg.
    pub roll_deg: f64,
    /// Coarse target shift, px at the frame's own size.
    pub shift_px: [f64; 2],
    /// Direction to the Sun in the camera frame (any length).
    pub sun_c: Vector3<f64>,
    /// The camera attitude R_BC the attitude system gives, where the pointing is a
    /// measurement: every candidate is rendered with it, so a candidate's position alone
    /// places the body in the image (the shift and roll are not searched; the roll and
    /// shift above are then unused). None: the pointing is searched about the start's.
    pub attitude_bc: Option<Rotation3<f64>>,
}

/// The attitude of candidate `p` at `position_m` (its shift unknowns in px of the frame,
/// `k` px of `camera` each): the start's known attitude, else nadir with the start's roll
/// and shift plus `p`'s residuals.
fn candidate_attitude(camera: &Camera, k: f64, start: &Start, position_m: &Vector3<f64>, p: &Params) -> Result<Rotation3<f64>, RefineError> {
    if let Some(a) = start.attitude_bc {
        return Ok(a);
    }
    let shift_px = [(start.shift_px[0] + p[3]) * k, (start.shift_px[1] + p[4]) * k];
    Ok(attitude(position_m, &Pointing { roll_deg: start.roll_deg + p[5], shift_px }, camera)?)
}

/// The view of a candidate at `position_m` with attitude `r_bc` and the Sun at `sun_c` in
/// the camera frame: what the refiner renders, and whose phase it judges an answer by.
fn candidate_view(camera: &Camera, position_m: &Vector3<f64>, r_bc: Rotation3<f64>, sun_c: &Vector3<f64>) -> View {
    View { camera: *camera, position_b: *position_m, attitude_bc: r_bc, sun_b: r_bc * sun_c, brightness: 1.0 }
}

/// The refined pose and how it was found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Refined {
    pub position_m: [f64; 3],
    /// Target shift, px at the frame's own size.
    pub shift_px: [f64; 2],
    /// Roll about the boresight, deg (the start's plus the refined residual).
    pub roll_deg: f64,
    /// Match of the start (at `size`) and of the answer (at the last stage's size).
    pub ncc_start: f64,
    pub ncc: f64,
    /// Match of the surface detail at the answer (`detail_ncc`).
    pub detail_ncc: f64,
    /// The detail match at the answer minus the best of four candidates PEAK_OFFSET_DEG
    /// away in direction (at the coarse size).
    pub detail_peak: f64,
    /// Renders of both searches.
    pub renders: u32,
    /// With `verify_offset_pct`: how far apart the two searches' answers are, % of range
    /// (the answer is the one that matches better); `None` without a second search.
    pub verify_pct: Option<f64>,
    /// The coarse stage's steps reached their floor within the budget and either both
    /// matches are at least their thresholds and the detail peak at least
    /// `min_detail_peak`, or the second search came back within `verify_agree_pct`.
    pub converged: bool,
}

/// The refiner: the render model, a renderer with its buffers, the compared sizes and
/// every buffer a refinement needs (sized at construction: a refinement allocates
/// nothing once the renderer's buffers have grown to the largest view, which the first
/// refinement, or `Refiner::warm_up`, does).
pub struct Refiner<'a> {
    cfg: RefineConfig,
    scene: Scene<'a>,
    settings: RenderSettings,
    renderer: Renderer,
    fov_deg: f64,
    /// The frame at `size`, at `fine_size` and at `grid_size` (when set).
    coarse: Target,
    fine: Option<Target>,
    grid: Option<Target>,
    /// A candidate's rendering, its detail and the pixels its detail match counts.
    candidate: GrayImage,
    detail: GrayImage,
    lit: Vec<bool>,
    /// Set from another thread: the refinement in progress stops at its next render.
    abandon: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// The body's mean radius, m: the surface point whose image the limb moves keep.
    mean_radius_m: f64,
    /// Busy fraction of the refining thread: after each render it sleeps so that it
    /// renders at most this fraction of the time (1: no pause).
    duty: f64,
}

/// The unknowns: east and north angle about the start's direction (rad), log range,
/// target shift x and y (px at the frame's size), roll offset (deg).
type Params = [f64; 6];

/// A candidate's (whole-image, surface-detail) match with the frame.
type Match = (f64, f64);

/// Which compared size a candidate is rendered at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    Grid,
    Coarse,
    Fine,
}

impl<'a> Refiner<'a> {
    /// `settings`: the renderer's (the project's `[render]`); its supersampling is the
    /// refiner's own.
    pub fn new(cfg: &RefineConfig, scene: Scene<'a>, settings: &RenderSettings, fov_deg: f64) -> Result<Refiner<'a>, RefineError> {
        cfg.validate()?;
        if !(fov_deg > 0.0 && fov_deg < 180.0) {
            return Err(RefineError::Config { key: "fov_deg", value: fov_deg, hint: "use the frame's field of view, (0, 180) deg" });
        }
        let settings = RenderSettings { supersample: cfg.supersample, ..settings.clone() };
        settings.validate()?;
        let camera = |size: u32| {
            Camera::new(fov_deg, size, size).map_err(|_| RefineError::Config {
                key: "fov_deg",
                value: fov_deg,
                hint: "use the frame's field of view, (0, 180) deg",
            })
        };
        let coarse = Target::new(camera(cfg.size)?);
        let fine = if cfg.fine_size > 0 { Some(Target::new(camera(cfg.fine_size)?)) } else { None };
        let grid = if cfg.grid_radius_deg > 0.0 { Some(Target::new(camera(cfg.grid_size)?)) } else { None };
        let largest = cfg.size.max(cfg.fine_size).max(if grid.is_some() { cfg.grid_size } else { 0 });
        let mean_radius_m = scene.model.mean_radius_m();
        let n = (largest * largest) as usize;
        Ok(Refiner {
            cfg: cfg.clone(),
            scene,
            settings,
            renderer: Renderer::new(),
            fov_deg,
            coarse,
            fine,
            grid,
            candidate: GrayImage::new(largest, largest),
            detail: GrayImage::new(largest, largest),
            lit: vec![false; n],
            mean_radius_m,
            abandon: None,
            duty: 1.0,
        })
    }

    /// A flag another thread sets to abandon the refinement in progress (it then
    /// returns `RefineError::Abandoned` at its next render).
    pub fn with_abandon(mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Self {
        self.abandon = Some(flag);
        self
    }

    /// At most `duty` of the thread's time rendering: a pause after each render leaves
    /// the rest to the other work of a core it shares (the same answer, later). Outside
    /// (0, 1): no pause (`[refine] max_duty` is checked by `LaneConfig::validate`).
    pub fn with_duty(mut self, duty: f64) -> Self {
        self.duty = if duty > 0.0 && duty < 1.0 { duty } else { 1.0 };
        self
    }

    /// One render at each compared size from `position_m` (range nearest of the work):
    /// the renderer's buffers grow to their largest here, at start-up, not in flight.
    pub fn warm_up(&mut self, position_m: &Vector3<f64>) -> Result<(), RefineError> {
        let sun_c = Vector3::new(0.3, 0.0, -1.0);
        for stage in [Stage::Grid, Stage::Coarse, Stage::Fine] {
            if let Some(t) = self.target(stage) {
                let camera = t.camera;
                let r_bc = attitude(position_m, &Pointing::default(), &camera)?;
                self.render(&camera, position_m, r_bc, &sun_c)?;
            }
        }
        Ok(())
    }

    /// The field of view the candidates are rendered with, deg (the frames' must match).
    pub fn fov_deg(&self) -> f64 {
        self.fov_deg
    }

    /// The rendering at a candidate pose into `self.candidate`, clamped to full scale.
    fn render(&mut self, camera: &Camera, position_m: &Vector3<f64>, r_bc: Rotation3<f64>, sun_c: &Vector3<f64>) -> Result<(), RefineError> {
        if self.abandon.as_ref().is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed)) {
            return Err(RefineError::Abandoned);
        }
        let view = candidate_view(camera, position_m, r_bc, sun_c);
        let t = (self.duty < 1.0).then(std::time::Instant::now);
        self.renderer.render_into(&self.scene, &view, &self.settings, &mut self.candidate)?;
        if let Some(t) = t {
            std::thread::sleep(t.elapsed().mul_f64((1.0 - self.duty) / self.duty));
        }
        for v in self.candidate.data.iter_mut() {
            *v = v.clamp(0.0, 1.0);
        }
        Ok(())
    }

    /// The frame at a stage's size (None: that stage is not configured).
    fn target(&self, stage: Stage) -> Option<&Target> {
        stage_target(stage, &self.coarse, &self.fine, &self.grid)
    }

    /// The (whole-image, detail) match of the candidate `p` at `position` with the
    /// frame at a stage's size.
    fn score(&mut self, stage: Stage, start: &Start, position: &Vector3<f64>, p: &Params, renders: &mut u32) -> Result<Match, RefineError> {
        *renders += 1;
        let t = self.target(stage).unwrap_or(&self.coarse);
        let (camera, k) = (t.camera, t.k);
        let r_bc = candidate_attitude(&camera, k, start, position, p)?;
        self.render(&camera, position, r_bc, &start.sun_c)?;
        // the fields by name: the target is read while the scratch is written
        let t = stage_target(stage, &self.coarse, &self.fine, &self.grid).unwrap_or(&self.coarse);
        t.score(&self.candidate, &mut self.detail, &mut self.lit)
    }

    /// The grid's best direction about the start (`p`'s first two unknowns, set to it;
    /// the start itself is the grid's centre): the whole-image plus the detail match at
    /// `grid_size` of every direction on `grid_rings` rings out to `grid_radius_deg`.
    fn grid_start(
        &mut self,
        start: &Start,
        position: &dyn Fn(&Params) -> Vector3<f64>,
        p: &mut Params,
        renders: &mut u32,
    ) -> Result<(), RefineError> {
        if self.grid.is_none() {
            return Ok(());
        }
        let (radius, rings) = (self.cfg.grid_radius_deg.to_radians(), self.cfg.grid_rings);
        // the detail counts as much as the whole image here: the Sun is fixed in the
        // camera frame, so every direction of the grid shows nearly the same lit disk
        // (ranked by the whole image's match alone it picked worse starts: docs/refine.md
        // "Limb moves and the grid")
        let sum = |m: Match| m.0 + m.1;
        let mut best = (sum(self.score(Stage::Grid, start, &position(p), p, renders)?), *p);
        for k in 1..=rings {
            let theta = (radius * k as f64 / rings as f64).tan();
            let n = 6 * k;
            for j in 0..n {
                let phi = std::f64::consts::TAU * j as f64 / n as f64;
                let mut q = *p;
                q[0] += theta * phi.cos();
                q[1] += theta * phi.sin();
                let v = sum(self.score(Stage::Grid, start, &position(&q), &q, renders)?);
                if v > best.0 {
                    best = (v, q);
                }
            }
        }
        *p = best.1;
        Ok(())
    }

    /// Refines `start` against `frame` (square, linear values; the start's shift is in
    /// its pixels): with a grid, the start moved to the grid's best direction; a search at
    /// `size`, then, with `fine_size`, one at that size from steps of four times the floors
    /// down to half of them; with `verify_offset_pct`, the same again from the answer
    /// moved by that much (`verify_searches` times, along as many directions), and the
    /// best of the answers.
    pub fn refine(&mut self, frame: &GrayImage, start: &Start) -> Result<Refined, RefineError> {
        if frame.width != frame.height || frame.width < 16 {
            return Err(RefineError::FrameSize { width: frame.width, height: frame.height });
        }
        self.coarse.fill(frame);
        for t in [self.fine.as_mut(), self.grid.as_mut()].into_iter().flatten() {
            t.fill(frame);
        }
        let (first, at_floor) = self.search_from(frame, start, true)?;
        let offset = self.cfg.verify_offset_pct / 100.0;
        if offset <= 0.0 {
            return Ok(first);
        }
        // the second starts: the answer moved along fixed directions mixing both tangent
        // axes and the range (any fixed ones will do: they must only not be the first's
        // path); the first is the direction of a single second search
        let r = Vector3::from(first.position_m);
        let u = r.normalize();
        let (east, north) = tangent_axes(&u);
        let mut answers: [Option<(Refined, bool)>; 1 + VERIFY_DIRECTIONS.len()] = [None; 1 + VERIFY_DIRECTIONS.len()];
        answers[0] = Some((first, at_floor));
        for (k, [a, b, c]) in VERIFY_DIRECTIONS.iter().take(self.cfg.verify_searches as usize).enumerate() {
            let d = (east * *a + north * *b + u * *c) / 3f64.sqrt();
            let again = Start { position_m: r + d * offset * r.norm(), roll_deg: first.roll_deg, shift_px: first.shift_px, ..*start };
            answers[k + 1] = Some(self.search_from(frame, &again, false)?);
        }
        let renders = answers.iter().flatten().map(|a| a.0.renders).sum();
        // the matches compare only between searches that reached their floor (a search
        // out of renders before it ends on the coarse size's match); ties keep the earlier
        let done = || answers.iter().enumerate().filter_map(|(k, a)| a.filter(|a| a.1).map(|a| (k, a.0)));
        let (kb, better) = done()
            .fold(None, |acc: Option<(usize, Refined)>, (k, a)| match acc {
                Some((_, b)) if a.ncc <= b.ncc => acc,
                _ => Some((k, a)),
            })
            .unwrap_or((0, first));
        let at = Vector3::from(better.position_m);
        let apart_of = |a: &Refined| 100.0 * (Vector3::from(a.position_m) - at).norm() / r.norm();
        // how far the nearest other search's answer is, and whether enough of those that
        // reached their floor came back within the agreement: half of the second searches
        // (one of one): with more searches, more chances that one stops at the same wrong
        // place (docs/refine.md "More second searches")
        let apart = answers.iter().enumerate().filter(|(k, _)| *k != kb).filter_map(|(_, a)| a.map(|a| apart_of(&a.0))).fold(f64::INFINITY, f64::min);
        let back = done().filter(|(k, a)| *k != kb && apart_of(a) <= self.cfg.verify_agree_pct).count() as u32;
        let agreed = answers[kb].is_some_and(|a| a.1) && back >= self.cfg.verify_searches.div_ceil(2);
        let pinned = self.cfg.verify_max_apart_pct <= 0.0 || apart <= self.cfg.verify_max_apart_pct;
        // the thresholds vouch for the answer only where the searches ended near each other
        // and, above the phase limit, not at all (the answer's own view's phase: asked only
        // where it decides)
        let vouched = better.converged && pinned && !agreed && {
            let limit = self.cfg.verify_agree_above_phase_deg;
            let (camera, k) = (self.coarse.camera, self.coarse.k);
            let s = Start { roll_deg: better.roll_deg, shift_px: better.shift_px, ..*start };
            limit >= 180.0 || candidate_view(&camera, &at, candidate_attitude(&camera, k, &s, &at, &[0.0; 6])?, &start.sun_c).phase_deg() <= limit
        };
        Ok(Refined { ncc_start: first.ncc_start, renders, verify_pct: Some(apart), converged: vouched || agreed, ..better })
    }

    /// One search (with the grid when `grid`) from `start` against the frame filled in
    /// by `refine`, and whether its coarse stage reached its floor. With a known attitude
    /// two: the pointing searched first (the body's place in the frame is the wide basin:
    /// held from the start, a start a few per cent off across the line of sight puts the
    /// rendered body a hundred pixels from the frame's, where the match leads nowhere),
    /// then from the position that puts the body where that search found it under the
    /// known attitude (at its range), the attitude held.
    fn search_from(&mut self, frame: &GrayImage, start: &Start, grid: bool) -> Result<(Refined, bool), RefineError> {
        let Some(a) = start.attitude_bc else { return self.search_once(frame, start, grid, false) };
        let (found, _) = self.search_once(frame, &Start { attitude_bc: None, ..*start }, grid, false)?;
        let (camera, k) = (self.coarse.camera, self.coarse.k);
        let range = Vector3::from(found.position_m).norm();
        let placed = Start { position_m: line_of_sight_b(&camera, &a, [found.shift_px[0] * k, found.shift_px[1] * k]) * range, ..*start };
        let (held, at_floor) = self.search_once(frame, &placed, false, true)?;
        Ok((Refined { ncc_start: found.ncc_start, renders: found.renders + held.renders, ..held }, at_floor))
    }

    /// `polish`: the coarse stage from four times the floors (a start that is close).
    fn search_once(&mut self, frame: &GrayImage, start: &Start, grid: bool, polish: bool) -> Result<(Refined, bool), RefineError> {
        let r0 = start.position_m;
        let range0 = r0.norm();
        if !(range0.is_finite() && range0 > 0.0) {
            return Err(GeometryError::DegeneratePosition([r0.x, r0.y, r0.z]).into());
        }
        let u0 = r0 / range0;
        let (east, north) = tangent_axes(&u0);
        let position = |p: &Params| (u0 + east * p[0] + north * p[1]).normalize() * range0 * p[2].exp();
        let c = &self.cfg;
        let px = c.size as f64 / frame.width as f64;
        // with a known attitude the pointing's three unknowns are held (no steps)
        let held = if start.attitude_bc.is_some() { 0.0 } else { 1.0 };
        let steps = |deg: f64, range: f64, shift_px: f64, roll_deg: f64| -> Params {
            let d = deg.to_radians();
            [d, d, range, held * shift_px / px, held * shift_px / px, held * roll_deg]
        };
        let floor = steps(c.min_step_deg, c.min_range_step, c.min_shift_step_px, c.min_roll_step_deg);
        let first = if polish { floor.map(|f| 4.0 * f) } else { steps(c.step_deg, c.range_step, c.shift_step_px, c.roll_step_deg) };
        let (min_ncc, min_detail_ncc, min_detail_peak) = (c.min_ncc, c.min_detail_ncc, c.min_detail_peak);
        let (mut p, mut renders) = ([0.0f64; 6], 0u32);
        // the start's own match (the search's entry when there is no grid)
        let before_grid = match (&self.grid, grid) {
            (Some(_), true) => Some(self.score(Stage::Coarse, start, &position(&p), &p, &mut renders)?),
            _ => None,
        };
        if grid {
            self.grid_start(start, &position, &mut p, &mut renders)?;
        }
        let budget = self.cfg.max_renders - PEAK_RENDERS;
        let limb = self.limb_moves(start, &position, &p);
        let (entry, mut best, at_floor) = self.search(Stage::Coarse, start, &position, &mut p, first, floor, limb, budget, &mut renders)?;
        let at_start = before_grid.unwrap_or(entry);
        // the fine stage polishes the coarse answer (it keeps only improvements of the
        // match): ending it on the budget leaves a searched answer, so only the coarse
        // stage must reach its floor for `converged`
        if at_floor && self.fine.is_some() && renders < budget {
            (_, best, _) =
                self.search(Stage::Fine, start, &position, &mut p, floor.map(|f| 4.0 * f), floor.map(|f| 0.5 * f), limb, budget, &mut renders)?;
        }
        // how much the detail match falls a little away from the answer (four candidates
        // PEAK_OFFSET_DEG east, west, north and south at the coarse size): a place the frame
        // shows has a detail peak, a wrong place a flat one, whatever the model's mismatch
        let here = self.score(Stage::Coarse, start, &position(&p), &p, &mut renders)?.1;
        let mut around = f64::NEG_INFINITY;
        for (i, sign) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)] {
            let mut q = p;
            q[i] += sign * PEAK_OFFSET_DEG.to_radians();
            around = around.max(self.score(Stage::Coarse, start, &position(&q), &q, &mut renders)?.1);
        }
        let r = position(&p);
        let (ncc, detail) = best;
        // the answer's pointing: the known attitude's at the answer (shift in px of the frame)
        let (camera, k) = (self.coarse.camera, self.coarse.k);
        let aim = match start.attitude_bc {
            Some(a) => crate::attitude::pointing_of(&r, &a, &camera)?.map(|q| Pointing { shift_px: q.shift_px.map(|v| v / k), ..q }),
            None => None,
        }
        .unwrap_or(Pointing { roll_deg: start.roll_deg + p[5], shift_px: [start.shift_px[0] + p[3], start.shift_px[1] + p[4]] });
        let refined = Refined {
            position_m: [r.x, r.y, r.z],
            shift_px: aim.shift_px,
            roll_deg: aim.roll_deg,
            ncc_start: at_start.0,
            ncc,
            detail_ncc: detail,
            detail_peak: here - around,
            renders,
            verify_pct: None,
            converged: at_floor && ncc >= min_ncc && detail >= min_detail_ncc && here - around >= min_detail_peak,
        };
        Ok((refined, at_floor))
    }

    /// The direction change per px of shift that keeps the surface point at the disk's
    /// centre where it is in the image (`None` if the geometry is degenerate): column i
    /// for shift axis i. A shift alone moves the limb and the surface detail together, a
    /// direction change the detail alone (the Sun is fixed in the camera frame), so an
    /// answer with the detail aligned and the limb a pixel off lies on a ridge no single
    /// unknown climbs; a shift move with this direction change moves the limb alone.
    /// With a known attitude there is no shift to move: None.
    fn limb_moves(&self, start: &Start, position: &dyn Fn(&Params) -> Vector3<f64>, p: &Params) -> Option<[[f64; 2]; 2]> {
        if start.attitude_bc.is_some() {
            return None;
        }
        let (camera, k) = (self.coarse.camera, self.coarse.k);
        let anchor = position(p).try_normalize(1e-12)? * self.mean_radius_m;
        let project = |q: &Params| -> Option<[f64; 2]> {
            let r = position(q);
            let shift = [(start.shift_px[0] + q[3]) * k, (start.shift_px[1] + q[4]) * k];
            let r_bc = attitude(&r, &Pointing { roll_deg: start.roll_deg + q[5], shift_px: shift }, &camera).ok()?;
            let (u, v) = camera.project(&(r_bc.inverse() * (anchor - r)))?;
            Some([u, v])
        };
        let at = project(p)?;
        let column = |i: usize, h: f64| -> Option<[f64; 2]> {
            let mut q = *p;
            q[i] += h;
            let m = project(&q)?;
            Some([(m[0] - at[0]) / h, (m[1] - at[1]) / h])
        };
        // image motion per rad of direction (east, north) and per px of shift (x, y)
        let (d0, d1) = (column(0, 1e-5)?, column(1, 1e-5)?);
        let (s0, s1) = (column(3, 1e-2)?, column(4, 1e-2)?);
        let jd = nalgebra::Matrix2::new(d0[0], d1[0], d0[1], d1[1]);
        let js = nalgebra::Matrix2::new(s0[0], s1[0], s0[1], s1[1]);
        let c = -jd.try_inverse()? * js;
        c.iter().all(|x| x.is_finite()).then(|| [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]])
    }

    /// One pattern search on a stage from `p` (updated), from `step` down to `floor`;
    /// returns the (whole, detail) match at the entry `p` and the best one, and whether
    /// the floor was reached before the refinement's renders reached `budget`. It maximises the whole image's match (a smooth, wide basin);
    /// the detail's decides only whether the answer is trusted (it is the part a
    /// different shape model of the same body renders differently).
    #[allow(clippy::too_many_arguments)]
    fn search(
        &mut self,
        stage: Stage,
        start: &Start,
        position: &dyn Fn(&Params) -> Vector3<f64>,
        p: &mut Params,
        mut step: Params,
        floor: Params,
        limb: Option<[[f64; 2]; 2]>,
        budget: u32,
        renders: &mut u32,
    ) -> Result<(Match, Match, bool), RefineError> {
        let entry = self.score(stage, start, &position(p), p, renders)?;
        let mut best = entry;
        loop {
            let mut improved = false;
            let base = *p;
            // the six unknowns, then (with `limb`) the two shifts that move the limb alone
            let moves = p.len() + if limb.is_some() { 2 } else { 0 };
            for m in 0..moves {
                let i = if m < p.len() { m } else { m - 3 };
                // a held unknown
                if step[i] == 0.0 {
                    continue;
                }
                for sign in [1.0, -1.0] {
                    if *renders >= budget {
                        return Ok((entry, best, false));
                    }
                    let mut q = *p;
                    q[i] += sign * step[i];
                    if let (Some(c), true) = (limb, m >= p.len()) {
                        q[0] += sign * step[i] * c[0][i - 3];
                        q[1] += sign * step[i] * c[1][i - 3];
                    }
                    let v = self.score(stage, start, &position(&q), &q, renders)?;
                    if v.0 > best.0 {
                        (best, *p, improved) = (v, q, true);
                        break;
                    }
                }
            }
            if improved {
                if *renders >= budget {
                    return Ok((entry, best, false));
                }
                // Hooke-Jeeves pattern move: on along the sweep's displacement, which
                // follows a valley coupling the unknowns (roll and direction) faster
                // than moves along one axis at a time
                let q: Params = std::array::from_fn(|i| 2.0 * p[i] - base[i]);
                let v = self.score(stage, start, &position(&q), &q, renders)?;
                if v.0 > best.0 {
                    (best, *p) = (v, q);
                }
            } else {
                if step.iter().zip(&floor).all(|(s, f)| s <= f) {
                    return Ok((entry, best, true));
                }
                for (s, f) in step.iter_mut().zip(&floor) {
                    *s = (*s * 0.5).max(*f);
                }
            }
        }
    }
}

/// Tangent axes (east, north) at the unit direction `u`; near a pole, any orthonormal pair.
fn tangent_axes(u: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let east = Vector3::z().cross(u).try_normalize(1e-9).unwrap_or_else(|| Vector3::x().cross(u).normalize());
    (east, u.cross(&east))
}

/// The most answers [`MismatchReference`] keeps (`fix_sigma_residual_answers`).
pub const MISMATCH_ANSWERS: usize = 64;
/// Answers [`MismatchReference`] needs before it moves the law's reference.
const MISMATCH_MIN_ANSWERS: usize = 4;

/// The mismatch (1 - ncc) of the last converged answers along an arc, and the law's
/// reference from them: their lower quartile, never below `fix_sigma_residual`. A fixed
/// ring (no allocation); the same answers in the same order give the same reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MismatchReference {
    ring: [f64; MISMATCH_ANSWERS],
    len: usize,
    next: usize,
    keep: usize,
    floor: f64,
}

impl MismatchReference {
    pub fn new(cfg: &RefineConfig) -> MismatchReference {
        let keep = (cfg.fix_sigma_residual_answers as usize).min(MISMATCH_ANSWERS);
        MismatchReference { ring: [0.0; MISMATCH_ANSWERS], len: 0, next: 0, keep, floor: cfg.fix_sigma_residual }
    }

    /// A converged answer's whole-image match.
    pub fn push(&mut self, ncc: f64) {
        let m = 1.0 - ncc;
        if self.keep == 0 || !m.is_finite() {
            return;
        }
        self.ring[self.next] = m.max(0.0);
        self.next = (self.next + 1) % self.keep;
        self.len = (self.len + 1).min(self.keep);
    }

    /// The reference mismatch now.
    pub fn residual(&self) -> f64 {
        if self.len < MISMATCH_MIN_ANSWERS {
            return self.floor;
        }
        let mut sorted = [0.0f64; MISMATCH_ANSWERS];
        sorted[..self.len].copy_from_slice(&self.ring[..self.len]);
        sorted[..self.len].sort_unstable_by(f64::total_cmp);
        // the lower quartile, interpolated between order statistics
        let at = 0.25 * (self.len - 1) as f64;
        let (i, f) = (at.floor() as usize, at.fract());
        let q = sorted[i] + f * (sorted[(i + 1).min(self.len - 1)] - sorted[i]);
        q.max(self.floor)
    }
}

/// The frame at a stage's size among the refiner's targets (None: not configured).
fn stage_target<'t>(stage: Stage, coarse: &'t Target, fine: &'t Option<Target>, grid: &'t Option<Target>) -> Option<&'t Target> {
    match stage {
        Stage::Grid => grid.as_ref(),
        Stage::Coarse => Some(coarse),
        Stage::Fine => fine.as_ref(),
    }
}

/// The image minus its 5 x 5 local mean (zero outside the frame's edge rows), into
/// `out`: the surface detail (albedo, boulders, shading) without the disk and
/// terminator that dominate a whole-image correlation.
fn high_pass(img: &GrayImage, out: &mut GrayImage) {
    let (w, h) = (img.width as usize, img.height as usize);
    out.width = img.width;
    out.height = img.height;
    out.data.clear();
    out.data.resize(w * h, 0.0);
    for y in 2..h.saturating_sub(2) {
        for x in 2..w.saturating_sub(2) {
            let mut sum = 0.0f32;
            for dy in 0..5 {
                let row = (y + dy - 2) * w + x - 2;
                sum += img.data[row..row + 5].iter().sum::<f32>();
            }
            out.data[y * w + x] = img.data[y * w + x] - sum / 25.0;
        }
    }
}

/// How far from the answer the detail peak is measured, deg of direction.
pub const PEAK_OFFSET_DEG: f64 = 0.75;
/// Renders of the detail peak (the answer and four around it), within `max_renders`.
const PEAK_RENDERS: u32 = 5;

/// Frame levels at or above this are saturated (the camera clipped them): left out of
/// both matches, since the renders are not clipped alike.
const SATURATED: f32 = 0.98;
/// The second searches' directions from the first answer, (east, north, up) before
/// normalising: the first is the one a single second search takes.
const VERIFY_DIRECTIONS: [[f64; 3]; 4] = [[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, 1.0]];

/// A pixel lit in either image above this takes part in the detail match.
const LIT: f32 = 0.02;

/// The frame as the matches need it at one compared size: the camera of that size, the
/// scale from the frame's pixels to it, the frame there, its detail and the pixels that
/// count (buffers of that size, refilled per refinement).
struct Target {
    camera: Camera,
    k: f64,
    frame: GrayImage,
    detail: GrayImage,
    unsaturated: Vec<bool>,
}

impl Target {
    fn new(camera: Camera) -> Target {
        let (w, h) = (camera.width, camera.height);
        Target { camera, k: 1.0, frame: GrayImage::new(w, h), detail: GrayImage::new(w, h), unsaturated: vec![true; (w * h) as usize] }
    }

    /// The frame (square, any size) at this size.
    fn fill(&mut self, frame: &GrayImage) {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        self.k = w as f64 / frame.width as f64;
        if frame.width as usize == w && frame.height as usize == h {
            self.frame.data.copy_from_slice(&frame.data);
        } else {
            // any ratio (a 1024 px frame to 112 px) by area: sampling would alias the detail
            frame.resize_into(w as u32, h as u32, &mut self.frame.data);
        }
        // a saturated pixel's 5 x 5 neighbourhood has a clipped local mean too
        self.unsaturated.fill(true);
        for (i, &v) in self.frame.data.iter().enumerate() {
            if v >= SATURATED {
                let (x, y) = (i % w, i / w);
                for yy in y.saturating_sub(2)..(y + 3).min(h) {
                    for xx in x.saturating_sub(2)..(x + 3).min(w) {
                        self.unsaturated[yy * w + xx] = false;
                    }
                }
            }
        }
        high_pass(&self.frame, &mut self.detail);
    }

    /// (whole-image NCC, detail NCC) of a rendering, over the unsaturated pixels (the
    /// detail's over those lit in either image); `detail` and `lit` are scratch.
    fn score(&self, img: &GrayImage, detail: &mut GrayImage, lit: &mut Vec<bool>) -> Result<Match, RefineError> {
        let whole = metrics::ncc(img, &self.frame, Some(&self.unsaturated))?;
        lit.clear();
        lit.extend(img.data.iter().zip(&self.frame.data).zip(&self.unsaturated).map(|((a, b), &u)| u && a.max(*b) > LIT));
        high_pass(img, detail);
        let detail = metrics::ncc(detail, &self.detail, Some(lit))?;
        Ok((whole, detail))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::albedo::{Albedo, AlbedoMap};
    use crate::geometry::LatLon;

    /// The procedural asteroid and its albedo map, from flight-build pieces only (the
    /// aarch64 flight unit tests run these without `ground`).
    struct Procedural {
        model: crate::render::RenderModel,
        albedo: Albedo,
        photometry: crate::photometry::Photometry,
        phase_table: crate::photometry::PhaseTable,
    }

    impl Procedural {
        fn new(subdivisions: u32, albedo_side: u32) -> Procedural {
            let spec = crate::shape::procedural::ProceduralSpec { subdivisions, ..Default::default() };
            let mesh = crate::shape::procedural::generate(&spec).unwrap();
            let photometry = crate::photometry::Photometry::default();
            Procedural {
                model: crate::render::RenderModel::new(&mesh),
                albedo: Albedo::Map(AlbedoMap::procedural(spec.seed, albedo_side, crate::geometry::BENNU_MEAN_RADIUS_M)),
                phase_table: photometry.table(),
                photometry,
            }
        }

        fn scene(&self) -> Scene<'_> {
            Scene { model: &self.model, albedo: &self.albedo, photometry: &self.photometry, phase_table: &self.phase_table }
        }
    }

    #[test]
    fn a_limb_move_turns_the_view_by_the_shift_over_the_disk_centre_s_distance() {
        let body = Procedural::new(3, 64);
        let scene = body.scene();
        let fov = 3.97;
        let mut refiner = Refiner::new(&RefineConfig::default(), scene, &RenderSettings::default(), fov).unwrap();
        // a 224 px frame: the coarse compare size is half of it
        refiner.coarse.fill(&GrayImage::new(224, 224));
        let d = 9000.0;
        let r0 = LatLon { lat_deg: 25.0, lon_deg: 130.0 }.at_range(d);
        let start = Start { position_m: r0, roll_deg: 10.0, shift_px: [6.0, -4.0], sun_c: Vector3::z(), attitude_bc: None };
        let u0 = r0.normalize();
        let east = Vector3::z().cross(&u0).normalize();
        let north = u0.cross(&east);
        let position = |p: &Params| (u0 + east * p[0] + north * p[1]).normalize() * d * p[2].exp();
        let c = refiner.limb_moves(&start, &position, &[0.0; 6]).unwrap();
        // a shift of one frame pixel moves the surface point at the disk's centre (radius
        // rho, d - rho from the camera) by one pixel; turning the view by delta moves it by
        // f rho delta / (d - rho) pixels: the limb move turns by (d - rho) / (f rho) per px,
        // along orthogonal directions for the two image axes
        let rho = refiner.mean_radius_m;
        let f_224 = 112.0 / (fov.to_radians() / 2.0).tan();
        let want = (d - rho) / (f_224 * rho);
        let col = |i: usize| nalgebra::Vector2::new(c[0][i], c[1][i]);
        for i in 0..2 {
            let got = col(i).norm();
            assert!((got / want - 1.0).abs() < 0.03, "axis {i}: {got} rad/px, want {want}");
        }
        assert!(col(0).dot(&col(1)).abs() < 0.03 * want * want, "{c:?}");
        // and the sign: a shift of +1 px along an image axis moves the disk that way, so the
        // camera moves along that camera axis (the body, and its centre point, then slide
        // back across the boresight)
        let camera = refiner.coarse.camera;
        let r_bc = attitude(&r0, &Pointing { roll_deg: 10.0, shift_px: [3.0, -2.0] }, &camera).unwrap();
        for (i, axis) in [Vector3::x(), Vector3::y()].into_iter().enumerate() {
            let t = east * c[0][i] + north * c[1][i];
            let cos = t.normalize().dot(&(r_bc * axis));
            assert!(cos > 0.99, "axis {i}: the limb move turns the view along {t}, cos {cos} with the camera axis");
        }
    }

    #[test]
    fn a_frame_larger_than_the_compared_size_is_reduced_by_area_as_a_render_at_that_size() {
        // a 1024 px frame compared at 112 px (9.14 frame pixels each, navd's MapCam frame in
        // the lane): the target must hold what a 112 px camera would have seen, which the
        // renderer gives independently (coverage-weighted pixels)
        let body = Procedural::new(4, 256);
        let scene = body.scene();
        // shadows off: their maps' resolution follows the pixel size, not the scene; the
        // 112 px reference shades 16 samples a pixel, so each pixel is its area's mean
        let frame_settings = RenderSettings { shadows: false, ..RenderSettings::default() };
        let reference_settings = RenderSettings { supersample: 4, antialias: crate::render::Antialias::Full, ..frame_settings };
        let fov = 3.97;
        let r0 = LatLon { lat_deg: -20.0, lon_deg: 40.0 }.at_range(6500.0);
        let sun_c = Vector3::new(0.6, 0.2, 0.77).normalize();
        let render = |side: u32, settings: &RenderSettings| {
            let camera = Camera::new(fov, side, side).unwrap();
            let r_bc = attitude(&r0, &Pointing { roll_deg: 10.0, shift_px: [0.0, 0.0] }, &camera).unwrap();
            let view = View { camera, position_b: r0, attitude_bc: r_bc, sun_b: r_bc * sun_c, brightness: 1.0 };
            Renderer::new().render(&scene, &view, settings).unwrap().image
        };
        let (frame, at_112) = (render(1024, &frame_settings), render(112, &reference_settings));
        let mut target = Target::new(Camera::new(fov, 112, 112).unwrap());
        target.fill(&frame);
        let area = metrics::ncc(&target.frame, &at_112, None).unwrap();
        // measured: 0.99957; bilinear sampling, which this reduction was before, 0.98812
        assert!(area > 0.999, "the 1024 px frame reduced by area matches a 112 px render to NCC {area}");
        assert!((target.k - 112.0 / 1024.0).abs() < 1e-12);
    }

    #[test]
    fn the_law_s_reference_is_the_lower_quartile_of_the_last_answers_never_below_the_configured_one() {
        let cfg = RefineConfig { fix_sigma_residual: 0.002, fix_sigma_residual_answers: 8, ..RefineConfig::default() };
        let mut m = MismatchReference::new(&cfg);
        // fewer than four answers: the configured reference
        for ncc in [0.97, 0.96, 0.95] {
            m.push(ncc);
            assert_eq!(m.residual(), 0.002);
        }
        // mismatches 0.03, 0.04, 0.05, 0.01: the lower quartile 0.75 of the way from the 1st
        // to the 2nd order statistic (numpy's default), 0.01 + 0.75 x 0.02
        m.push(0.99);
        assert!((m.residual() - 0.025).abs() < 1e-12, "{}", m.residual());
        // eight more same-model answers push the ring's eight out: back at the floor
        for _ in 0..8 {
            m.push(0.9995);
        }
        assert_eq!(m.residual(), 0.002);
        // only the last eight count: four bad answers among them leave the quartile low
        for ncc in [0.9, 0.9, 0.9, 0.9] {
            m.push(ncc);
        }
        assert_eq!(m.residual(), 0.002, "half the ring at 0.1 and half at 0.0005: the quartile is the floor");
        // off: the configured value whatever came
        let mut off = MismatchReference::new(&RefineConfig { fix_sigma_residual_answers: 0, ..cfg.clone() });
        for _ in 0..10 {
            off.push(0.9);
        }
        assert_eq!(off.residual(), 0.002);
        // the law divides the mismatch by the reference: 15x the mismatch at 15x the
        // reference is the configured answer's own sigma, and beside it the model's part,
        // sqrt(15^(2 x fix_sigma_model_exponent) - 1) = sqrt(14) times fix_sigma_model_px
        let (a, b) = (cfg.fix_sigma(70.0, 1.0 - 0.002), cfg.fix_sigma_at(70.0, 1.0 - 0.03, 0.03));
        assert!((a.across - 0.23 / 70.0).abs() < 1e-12 && a.along == a.across && a.model_share == 0.0, "{a:?}");
        let narrow = RefineConfig { fix_sigma_along_ratio: 0.5, ..cfg.clone() }.fix_sigma(70.0, 1.0 - 0.002);
        assert!(narrow.across == a.across && (narrow.along - 0.5 * a.across).abs() < 1e-15, "{narrow:?}");
        assert!((b.across - a.across * 15f64.sqrt()).abs() < 1e-12 && b.along == b.across, "{a:?} {b:?}");
        assert!((b.model_share - 14.0 / 15.0).abs() < 1e-12, "{b:?}");
        // the model's own law twice the answer's: its part 4x the variance, 1 + 14 x 4
        let twice = RefineConfig { fix_sigma_model_px: 0.46, ..cfg.clone() }.fix_sigma_at(70.0, 1.0 - 0.03, 0.03);
        assert!((twice.across - a.across * 57f64.sqrt()).abs() < 1e-12 && (twice.model_share - 56.0 / 57.0).abs() < 1e-12, "{twice:?}");
        let flat = RefineConfig { fix_sigma_model_exponent: 0.0, ..cfg.clone() };
        assert_eq!(flat.fix_sigma_at(70.0, 1.0 - 0.03, 0.03), a, "no model factor: the answer's own sigma alone");
        // a reference below the configured one is the configured one
        assert_eq!(cfg.fix_sigma_at(50.0, 0.99, 0.0005), cfg.fix_sigma(50.0, 0.99));
        assert!(RefineConfig { fix_sigma_residual_answers: 65, ..cfg }.validate().is_err());
    }
}
