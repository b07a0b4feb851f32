//! Estimator settings (`[estimator]` of config/navd.toml and config/bennunet.toml) and the
//! estimator's start-up errors.

use crate::bundle::BundleError;
use crate::nn::NnError;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use thiserror::Error;

/// Errors of the estimator module (start-up only: frames get a status, not an error).
#[derive(Debug, Error)]
pub enum EstimatorError {
    #[error(transparent)]
    Bundle(#[from] BundleError),
    #[error(transparent)]
    Nn(#[from] NnError),
    #[error("{file}: net '{name}': {message}")]
    Net { file: PathBuf, name: String, message: String },
    #[error("net '{name}' has no float twin in the bundle ({file} missing); evaluate the int8 bundle or export the float models")]
    NoFloat { name: String, file: PathBuf },
    #[error("estimator config: key '{key}': {message}")]
    Config { key: &'static str, message: String },
    #[error("the bundle has no {0} classifier; choose the other one in [estimator] classifier")]
    NoClassifier(&'static str),
}

/// Which sector classifier runs.
#[cfg_attr(feature = "ground", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Classifier {
    /// The single-frame net (`sector`).
    Single,
    /// The time-distributed CNN + GRU over the last `frames` frames (`sector_td_*`); the
    /// single-frame net answers until the window is full, when the bundle has one.
    Sequence,
}

/// Where the reported roll comes from.
#[cfg_attr(feature = "ground", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollSource {
    /// The prior for a north-up bundle (its roll nets are not run), the roll nets for a
    /// free-roll bundle.
    Auto,
    /// The roll nets (north-up: the prior plus the net's residual).
    Nets,
    /// The frame's roll prior alone; a north-up bundle only.
    Prior,
}

/// What the estimator takes from the camera attitude a frame carries (`Frame::q_bc`,
/// the attitude system's q_BC: star tracker and the body's rotation model; issue
/// "Accuracy" lever 4, docs/estimator.md "The attitude known").
#[cfg_attr(feature = "ground", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AttitudeUse {
    /// Nothing: the nets alone place the camera.
    #[default]
    None,
    /// The body's spin axis in the camera frame (the vector whose angle about the
    /// boresight is the roll prior): with the shift net's centre it fixes the line of
    /// sight's latitude, so the sectors of other latitude bands are ruled out and the
    /// nets give the longitude and the range.
    Pole,
    /// The whole attitude (the body's rotation phase too): with the shift net's centre
    /// it fixes the line of sight, the sector follows from it and the nets give the range.
    Full,
}

/// Which weights fly.
#[cfg_attr(feature = "ground", derive(clap::ValueEnum))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// The bundle's files (int8 QOperator).
    Int8,
    /// The float twins under `float/` (ground evaluation).
    Float,
}

/// Estimator settings (`[estimator]` in config/bennunet.toml and config/navd.toml).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Full field of view of the camera across the frame width, degrees.
    pub fov_deg: f64,
    pub classifier: Classifier,
    pub precision: Precision,
    /// Both sectors' regressors run when top-1 minus top-2 probability is below this.
    pub border_margin: f32,
    /// Estimates below this confidence get the low-confidence status.
    pub min_confidence: f32,
    /// A frame whose 99.9th-percentile level is below this (8-bit) has no target.
    pub min_peak_level: u8,
    /// A frame whose neighbouring 4x4 blocks correlate less than this shows no target
    /// (noise, or a body too dark to see): target not found (`preprocess::Structure`).
    pub min_block_correlation: f32,
    /// A frame that varies along one axis only (stripes, a straight-edged half-lit frame)
    /// or not at all: below this two-axis variance ratio, target not found.
    pub min_two_axis_variance: f32,
    /// A frame with more than this fraction of pixels at full scale is invalid.
    pub max_saturated_fraction: f32,
    /// Larger frames are refused (the frame service is sized for 1024 x 1024).
    pub max_frame_side: u32,
    /// A shift beyond this fraction of the frame width puts the target out of view.
    pub max_shift_fraction: f32,
    /// A frame whose border pixels are lit (above `cut_lit_level` of its peak level) over
    /// more than this fraction of the border shows a body closer than the nets' band:
    /// `low_confidence` with the fault `silhouette_cut` (1 turns the check off).
    pub max_cut_border_fraction: f32,
    /// ... the lit level of that test, a fraction of the peak level (the trunk bundles'
    /// lit-mask threshold).
    pub cut_lit_level: f32,
    /// Where the reported roll comes from (north-up bundles: the prior by default).
    pub roll_source: RollSource,
    /// Threads of the estimator: 1 runs every net on the caller's thread; 2 runs the roll
    /// nets on a helper thread beside the position nets (a dual-core flight computer), or,
    /// with the roll from the prior, a border frame's second position net. The estimates
    /// are the same bits either way.
    pub lanes: u8,
    /// What the estimator takes from a frame's camera attitude, where it carries one (a
    /// frame without one is answered by the nets alone).
    pub attitude_use: AttitudeUse,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            fov_deg: 3.97,
            classifier: Classifier::Single,
            precision: Precision::Int8,
            border_margin: 0.15,
            min_confidence: 0.25,
            min_peak_level: 8,
            min_block_correlation: 0.15,
            min_two_axis_variance: 0.05,
            max_saturated_fraction: 0.9,
            max_frame_side: 1024,
            max_shift_fraction: 0.75,
            max_cut_border_fraction: 0.3,
            cut_lit_level: 0.12,
            roll_source: RollSource::Auto,
            lanes: 2,
            attitude_use: AttitudeUse::None,
        }
    }
}

impl EstimatorConfig {
    pub fn validate(&self) -> Result<(), EstimatorError> {
        let bad = |key, message: &str| Err(EstimatorError::Config { key, message: message.to_string() });
        if !(self.fov_deg > 0.0 && self.fov_deg < 170.0) {
            return bad("fov_deg", "must be in (0, 170) degrees");
        }
        if !(0.0..=1.0).contains(&self.border_margin) {
            return bad("border_margin", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return bad("min_confidence", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.min_block_correlation) {
            return bad("min_block_correlation", "must be in [0, 1] (0 turns the check off)");
        }
        if !(0.0..=1.0).contains(&self.min_two_axis_variance) {
            return bad("min_two_axis_variance", "must be in [0, 1] (0 turns the check off)");
        }
        if !(self.max_saturated_fraction > 0.0 && self.max_saturated_fraction <= 1.0) {
            return bad("max_saturated_fraction", "must be in (0, 1]");
        }
        if self.max_frame_side == 0 {
            return bad("max_frame_side", "must be positive");
        }
        if !(0.0..=1.0).contains(&self.max_cut_border_fraction) {
            return bad("max_cut_border_fraction", "must be in [0, 1] (1 turns the check off)");
        }
        if !(self.cut_lit_level > 0.0 && self.cut_lit_level < 1.0) {
            return bad("cut_lit_level", "must be in (0, 1), a fraction of the frame's peak level");
        }
        if !(self.max_shift_fraction > 0.0) {
            return bad("max_shift_fraction", "must be positive");
        }
        if !(1..=2).contains(&self.lanes) {
            return bad("lanes", "must be 1 (one thread) or 2 (regressors on a helper thread too)");
        }
        Ok(())
    }
}
