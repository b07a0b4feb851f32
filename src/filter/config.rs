//! The filter's settings (`[filter]` of config/navd.toml), checked once at start-up.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors of the filter module.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FilterError {
    #[error("[filter] {key}: {message}")]
    Config { key: &'static str, message: String },
}

/// `[filter]`. Every key has a default; an unknown key is an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterConfig {
    /// Run the filter after the estimator (the pose message then carries its state).
    pub enabled: bool,
    /// The body's GM (m^3/s^2) and sidereal rotation period (h) about body +Z.
    pub gm_m3_s2: f64,
    pub rotation_period_h: f64,
    /// Power spectral density of the unmodelled acceleration (white, per axis), m^2/s^3:
    /// solar radiation pressure and the field beyond a point mass (~1e-8 m/s^2 at these
    /// ranges, correlated over hours).
    pub accel_psd_m2_s3: f64,
    /// Longest propagation step (s).
    pub max_step_s: f64,
    /// A fix's 1-sigma per-axis error as a fraction of its range, where the bundle
    /// records no per-sector residual; a recorded one (the median 3-D error / range) is
    /// turned into a per-axis sigma (median / 1.54) and multiplied by `fix_sigma_scale`.
    pub fix_sigma_fraction: f64,
    /// Inflation of every fix's sigma: the fixes' errors are correlated from frame to
    /// frame (the same terrain in view), which a white-noise model must not ignore.
    pub fix_sigma_scale: f64,
    /// The fixes' correlated error (a state of the filter): its steady-state sigma per
    /// axis as a fraction of the range, and its correlation time (s). 0: white fixes.
    pub fix_bias_fraction: f64,
    pub fix_bias_time_s: f64,
    /// The refined positions' correlated error (a state of its own: the same terrain
    /// under a slow orbit leads successive refinements astray alike), as the fixes':
    /// steady-state sigma per axis as a fraction of the range, correlation time (s).
    /// 0: white refinements, whose mean then promises more than it holds.
    pub refined_bias_fraction: f64,
    pub refined_bias_time_s: f64,
    /// The share rho of a refined answer's own per-axis sigma (its covariance, from its
    /// match) that successive answers share: the refined bias's steady sigma is at least
    /// rho times the last answer's sigma (the answers' correlated error follows their
    /// size, 0.1 % of range close in, 2 % far out), and the answer enters the filter
    /// with the rest, (1 - rho^2) of its covariance. 0: `refined_bias_fraction` alone.
    pub refined_bias_share: f64,
    /// The share of an answer's model-mismatch variance (the part of its sigma that a
    /// shape model unlike the frames' adds: `RefineConfig::fix_sigma_model_exponent`)
    /// that successive answers share: it goes to the refined bias whole, not split by
    /// `refined_bias_share`. Against another model an answer's error is the view's (the
    /// same terrain read the same wrong way), so it repeats until the view changes.
    /// 0: split like the rest. 1 (the default) on the 218k arc's train split: NEES in band
    /// 0.962 / 0.962 against 0.809 / 0.630 (docs/navd.md).
    pub refined_model_share: f64,
    /// At an answer the refined bias's variance is raised to at least its floor (the
    /// share above; false, the default), or by the floor's growth since the last accepted
    /// answer only (true): the first re-draws the shared error's uncertainty every
    /// answer, the second keeps what the state has learnt of it (docs/navd.md).
    pub refined_bias_raise_on_growth: bool,
    /// The refined bias's floor a share of the answer's own covariance in its own shape
    /// (true: an answer sure across the line of sight and not along it, as with the
    /// camera attitude held, shares little across), or of its mean per-axis variance on
    /// every axis alike (false, the default). The floor is then a matrix: the bias's
    /// covariance is raised by the part of it not yet covered (with
    /// `refined_bias_raise_on_growth` as without it).
    pub refined_bias_in_answer_shape: bool,
    /// How fast the refined answers' covariance is re-scaled from their own normalised
    /// innovations (0: never; the sigma law's covariance as it comes). Each compared
    /// answer moves the variance scale lambda by `gain * (min(nis, gate_chi2) / 3 - 1)` of
    /// itself, so lambda settles where the answers' NIS averages its 3 degrees of
    /// freedom: the sigma law is fitted across arcs and is 0.3-1.0 of the answers' error
    /// on one (docs/navd.md "Where the state's NEES is lost"). It scales the answer's
    /// own part (and the share of it that goes to the refined bias), not its model
    /// mismatch's (`refined_model_share`), which repeats from view to view: successive
    /// NIS cannot show it, and scaled by them the 218k arc turned over-confident.
    pub refined_sigma_adapt_gain: f64,
    /// ... one scale for the whole answer (false, the default), or one along the line of
    /// sight and one across it (true), each from its own part of the innovation: a
    /// render-and-compare answer reads the range from the body's apparent size, which
    /// the answers of seven arcs of eight got 1.3-5x better than the place on the body
    /// (docs/navd.md "Along the line of sight and across it").
    pub refined_sigma_adapt_radial: bool,
    /// ... at a constant gain from the first answer (0, the default), or with the
    /// declared sigma law counted as this many answers: the (n+1)-th compared answer moves
    /// the scale by at least 1 / (this + n + 1) of its miss (the running mean of what
    /// the answers show), never less than the gain. At 0.1 alone the scale needs ~20
    /// answers (3 h at one per 10 min) to leave the declared law.
    pub refined_sigma_adapt_prior_answers: u32,
    /// The scale on the answers' sigma before any answer (1, the default: the sigma law
    /// as declared): where the adaptation starts, or, with a gain of 0, a fixed
    /// calibration of the law on the filter's side. Within the bounds below.
    pub refined_sigma_scale_initial: f64,
    /// A correction of the sigma law's growth with range, on the filter's side: each
    /// answer's own part is scaled by (its range / `refined_sigma_range_ref_m`) to this
    /// power on its sigma (0, the default: the law as it comes), before the learnt scale.
    /// The law is fitted across ranges and under-states how fast the answers' error grows
    /// on one arc (docs/navd.md "The answers' level learnt in flight"); a scale learnt at 6 km
    /// would then be too small at 16 km.
    pub refined_sigma_range_exponent: f64,
    pub refined_sigma_range_ref_m: f64,
    /// The bounds of that scale on the answers' sigma (lambda's square roots).
    pub refined_sigma_scale_min: f64,
    pub refined_sigma_scale_max: f64,
    /// Fixes below this confidence have their sigma divided by it (at most 4x).
    pub full_confidence: f32,
    /// Chi-square gate on a fix's normalised innovation squared (3 degrees of
    /// freedom; 16.27 = 99.9 %): a fix above it is rejected.
    pub gate_chi2: f64,
    /// After this many rejections in a row the state is dropped and rebuilt from the
    /// next fixes (it, not the fixes, was wrong).
    pub reinit_after_rejections: u32,
    /// Fixes collected for a (re)initialisation, and how many of them must agree with
    /// their median within `init_agree_fraction` of the range.
    pub init_fixes: u32,
    pub init_min_agree: u32,
    pub init_agree_fraction: f64,
    /// 1-sigma of the initial velocity (m/s, inertial, per axis).
    pub init_velocity_sigma_mps: f64,
    /// A gap between frames longer than this (s) re-initialises.
    pub max_gap_s: f64,
    /// The predicted sector as a prior of the classifier: when the filter tracks with a
    /// position sigma below `sector_prior_max_sigma_fraction` of the range, sectors whose
    /// extended bounds hold the predicted position keep their probability and the others
    /// are multiplied by `sector_prior_outside` (0: forbidden, 1: no prior).
    pub sector_prior: bool,
    pub sector_prior_max_sigma_fraction: f64,
    pub sector_prior_outside: f32,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            enabled: true,
            gm_m3_s2: crate::geometry::BENNU_GM_M3_S2,
            rotation_period_h: crate::geometry::BENNU_ROTATION_PERIOD_H,
            accel_psd_m2_s3: 1e-12,
            max_step_s: 60.0,
            fix_sigma_fraction: 0.1,
            fix_sigma_scale: 1.0,
            fix_bias_fraction: 0.06,
            fix_bias_time_s: 3600.0,
            refined_bias_fraction: 0.0,
            refined_bias_time_s: 3600.0,
            refined_bias_share: 0.2,
            refined_model_share: 1.0,
            refined_bias_raise_on_growth: false,
            refined_bias_in_answer_shape: false,
            refined_sigma_adapt_gain: 0.0,
            refined_sigma_adapt_radial: false,
            refined_sigma_adapt_prior_answers: 0,
            refined_sigma_scale_initial: 1.0,
            refined_sigma_range_exponent: 0.0,
            refined_sigma_range_ref_m: 10_000.0,
            refined_sigma_scale_min: 0.25,
            refined_sigma_scale_max: 2.0,
            full_confidence: 0.5,
            gate_chi2: 16.27,
            reinit_after_rejections: 15,
            init_fixes: 5,
            init_min_agree: 3,
            init_agree_fraction: 0.25,
            init_velocity_sigma_mps: 0.5,
            max_gap_s: 4.0 * 3600.0,
            sector_prior: true,
            sector_prior_max_sigma_fraction: 0.1,
            sector_prior_outside: 0.2,
        }
    }
}

impl FilterConfig {
    /// Checks every value; the error names the key.
    pub fn validate(&self) -> Result<(), FilterError> {
        let bad = |key: &'static str, message: String| Err(FilterError::Config { key, message });
        for (key, v, lo, hi) in [
            ("gm_m3_s2", self.gm_m3_s2, 1e-12, 1e21),
            ("rotation_period_h", self.rotation_period_h, 1e-3, 1e5),
            ("accel_psd_m2_s3", self.accel_psd_m2_s3, 0.0, 1.0),
            ("max_step_s", self.max_step_s, 1e-3, 3600.0),
            ("fix_sigma_fraction", self.fix_sigma_fraction, 1e-6, 10.0),
            ("fix_sigma_scale", self.fix_sigma_scale, 1e-3, 1e3),
            ("fix_bias_fraction", self.fix_bias_fraction, 0.0, 10.0),
            ("fix_bias_time_s", self.fix_bias_time_s, 1e-3, 1e9),
            ("refined_bias_fraction", self.refined_bias_fraction, 0.0, 10.0),
            ("refined_bias_time_s", self.refined_bias_time_s, 1e-3, 1e9),
            ("refined_bias_share", self.refined_bias_share, 0.0, 0.99),
            ("refined_model_share", self.refined_model_share, 0.0, 1.0),
            ("refined_sigma_adapt_gain", self.refined_sigma_adapt_gain, 0.0, 0.5),
            ("refined_sigma_range_exponent", self.refined_sigma_range_exponent, -4.0, 4.0),
            ("refined_sigma_range_ref_m", self.refined_sigma_range_ref_m, 1.0, 1e9),
            ("refined_sigma_scale_min", self.refined_sigma_scale_min, 1e-3, 1.0),
            ("refined_sigma_scale_max", self.refined_sigma_scale_max, 1.0, 1e3),
            ("full_confidence", self.full_confidence as f64, 0.0, 1.0),
            ("gate_chi2", self.gate_chi2, 0.1, 1e6),
            ("init_agree_fraction", self.init_agree_fraction, 1e-4, 10.0),
            ("init_velocity_sigma_mps", self.init_velocity_sigma_mps, 1e-9, 1e4),
            ("max_gap_s", self.max_gap_s, 1e-3, 1e9),
            ("sector_prior_max_sigma_fraction", self.sector_prior_max_sigma_fraction, 0.0, 10.0),
            ("sector_prior_outside", self.sector_prior_outside as f64, 0.0, 1.0),
        ] {
            if !(v.is_finite() && lo <= v && v <= hi) {
                return bad(key, format!("{v} is not in [{lo}, {hi}]"));
            }
        }
        let (lo, hi) = (self.refined_sigma_scale_min, self.refined_sigma_scale_max);
        let initial = self.refined_sigma_scale_initial;
        if !(initial.is_finite() && lo <= initial && initial <= hi) {
            return bad(
                "refined_sigma_scale_initial",
                format!("{initial} is not within refined_sigma_scale_min..=refined_sigma_scale_max ([{lo}, {hi}])"),
            );
        }
        if self.refined_sigma_adapt_prior_answers > 10_000 {
            return bad(
                "refined_sigma_adapt_prior_answers",
                format!("{} is not in 0..=10000 (0: a constant gain)", self.refined_sigma_adapt_prior_answers),
            );
        }
        if !(1..=super::MAX_INIT_FIXES as u32).contains(&self.init_fixes) {
            return bad("init_fixes", format!("{} is not in 1..={}", self.init_fixes, super::MAX_INIT_FIXES));
        }
        if !(1..=self.init_fixes).contains(&self.init_min_agree) {
            return bad("init_min_agree", format!("{} is not in 1..=init_fixes ({})", self.init_min_agree, self.init_fixes));
        }
        if self.reinit_after_rejections == 0 {
            return bad("reinit_after_rejections", "must be at least 1".into());
        }
        Ok(())
    }
}
