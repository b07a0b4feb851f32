//! The filter beside the estimator, per frame: the one place that turns an estimate into
//! a fix and the filter's prediction into the classifier's prior (navd and `bennunet
//! eval` both run frames through it).

use super::{FilterConfig, FilterError, FilterEstimate, Fix, Measurement, NavFilter};
use crate::estimator::{Estimate, Estimator, Status};
use crate::geometry::SECTOR_COUNT;
use nalgebra::Vector3;

/// What the filter made of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterOutput {
    pub measurement: Measurement,
    pub estimate: FilterEstimate,
    /// Rejections in a row after this frame.
    pub rejected_run: u32,
}

/// The filter and its prior buffer (no allocation per frame).
#[derive(Debug, Clone)]
pub struct Navigation {
    filter: NavFilter,
    prior: [f32; SECTOR_COUNT],
}

impl Navigation {
    pub fn new(cfg: &FilterConfig, residuals: Option<&[f64; SECTOR_COUNT]>) -> Result<Navigation, FilterError> {
        Ok(Navigation { filter: NavFilter::new(cfg, residuals)?, prior: [1.0; SECTOR_COUNT] })
    }

    pub fn filter(&self) -> &NavFilter {
        &self.filter
    }

    /// The filter, for a second measurement of the frame (a refinement:
    /// [`NavFilter::refined_update`]).
    pub fn filter_mut(&mut self) -> &mut NavFilter {
        &mut self.filter
    }

    /// The fix an estimate gives: one with status ok is a fix.
    pub fn fix_of(e: &Estimate) -> Option<Fix> {
        (e.status == Status::Ok).then(|| Fix {
            position_b: Vector3::new(e.position_m[0], e.position_m[1], e.position_m[2]),
            sector: e.sector,
            confidence: e.confidence,
        })
    }

    /// A camera restart: the state is rebuilt from the next fixes.
    pub fn restart(&mut self) {
        self.filter.restart();
    }

    /// Before the estimator sees the frame of time `t_ns`: propagate, and give the
    /// classifier the predicted sector (or no prior).
    pub fn before_frame(&mut self, t_ns: u64, est: &mut Estimator) {
        self.filter.time_update(t_ns);
        let has = self.filter.sector_prior(&mut self.prior);
        est.set_sector_prior(has.then_some(&self.prior));
    }

    /// After it: an estimate with status ok is a fix (`None`: a frame refused before the
    /// estimator, which the filter only propagates over).
    pub fn after_frame(&mut self, e: Option<&Estimate>) -> FilterOutput {
        let fix = e.and_then(Navigation::fix_of);
        let measurement = self.filter.measurement_update(fix.as_ref());
        FilterOutput { measurement, estimate: self.filter.estimate(), rejected_run: self.filter.rejected_run() }
    }
}
