//! The navigation filter: per-frame fixes in, a continuous state out.
//!
//! An extended Kalman filter whose state is the spacecraft's position and velocity in
//! the inertial frame of [`crate::orbit`] (the body frame frozen at the filter's epoch),
//! propagated between frame times under the body's point-mass gravity, the body rotating
//! beneath it. Each estimate with status ok is a measurement of the body-frame position
//! (`z = R_BI(t) r`), with a sigma from the bundle's per-sector residual, its range and
//! its confidence; a chi-square gate on the normalised innovation rejects fixes that
//! disagree (a wrong sector is the typical one). A (re)initialisation collects a few
//! fixes and starts from the mean of those that agree with their median; too many
//! rejections in a row, a long gap or a camera restart start it again.
//!
//! Per frame, nyx-style: [`NavFilter::time_update`] to the frame's time (then
//! [`NavFilter::sector_prior`] for the classifier), [`NavFilter::measurement_update`]
//! with the frame's fix, [`NavFilter::estimate`] for the state. No allocation after
//! construction (fixed-size matrices, a `heapless` buffer); the same inputs give the same
//! bits.

mod config;
mod step;

pub use config::{FilterConfig, FilterError};
pub use step::{FilterOutput, Navigation};

use crate::geometry::{LatLon, SECTOR_COUNT, along_across, along_across_matrix, extended_sector_mask};
use crate::orbit::{Dynamics, State};
use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3};

/// State size: inertial position and velocity, the fixes' body-frame bias and the
/// refined positions' body-frame bias.
const N: usize = 12;
type StateVector = SVector<f64, N>;
type StateMatrix = SMatrix<f64, N, N>;

/// Where a position measurement comes from: which bias state it carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    /// The estimator's fix (`fix_bias_*`).
    Fix,
    /// A render-and-compare refinement (`refined_bias_*`).
    Refined,
}

impl Source {
    /// The first index of its bias in the state.
    fn bias_at(self) -> usize {
        match self {
            Source::Fix => 6,
            Source::Refined => 9,
        }
    }
}

/// Most fixes a (re)initialisation collects (`init_fixes`).
pub const MAX_INIT_FIXES: usize = 16;

/// Median of |e| for a 3-D isotropic Gaussian, in units of its per-axis sigma.
const MEDIAN_3D_PER_SIGMA: f64 = 1.538;

/// What the filter is doing (wire code in the pose message).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum FilterStatus {
    /// No filter configured.
    Off = 0,
    /// Collecting fixes for a (re)initialisation: no state yet.
    Initialising = 1,
    /// A state, propagated and updated.
    Tracking = 2,
}

/// What became of a frame's fix (wire code in the pose message).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Gate {
    /// No fix this frame (no pose, or a status other than ok).
    NoFix = 0,
    /// Used as a measurement.
    Accepted = 1,
    /// Beyond the chi-square gate: not used.
    Rejected = 2,
    /// Kept for the (re)initialisation.
    Collected = 3,
    /// It completed a (re)initialisation.
    Initialised = 4,
}

/// One frame's fix: the estimator's body-frame position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fix {
    pub position_b: Vector3<f64>,
    /// The sector whose regressor gave it.
    pub sector: u8,
    pub confidence: f32,
}

/// A refined position as the filter takes it ([`NavFilter::refined_update_at`]'s
/// arguments): what navd's refinement lane hands over for a converged answer, and what a
/// replay of the filter alone (`bennunet refilter`) hands over again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefinedInput {
    pub position_b: Vector3<f64>,
    /// Its covariance, body frame, m^2.
    pub covariance_b: Matrix3<f64>,
    /// The per-axis variance within it that a shape model unlike the frames' adds, m^2.
    pub model_m2: f64,
    /// Its own frame's time.
    pub at_ns: u64,
}

/// The result of a measurement update: what became of the fix, and its residual.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub gate: Gate,
    /// Normalised innovation squared (NaN when the fix was not compared with a state).
    pub nis: f64,
    /// Fix minus prediction, body frame, m (zero when not compared).
    pub innovation_b: Vector3<f64>,
}

impl Measurement {
    /// A fix not compared with a state.
    fn uncompared(gate: Gate) -> Measurement {
        Measurement { gate, nis: f64::NAN, innovation_b: Vector3::zeros() }
    }
}

/// The state as published: body frame, velocity relative to the rotating body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterEstimate {
    pub status: FilterStatus,
    pub position_b: Vector3<f64>,
    pub velocity_b: Vector3<f64>,
    /// Covariance of (position, velocity) in the body frame.
    pub covariance_b: Matrix6<f64>,
}

/// Running counts since construction (navd's heartbeat reports them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FilterCounts {
    pub rejected: u64,
    pub initialisations: u64,
    /// Refined positions beyond the gate ([`NavFilter::refined_update`]).
    pub refined_rejected: u64,
}

#[derive(Debug, Clone, Copy)]
struct Collected {
    t_ns: u64,
    r_i: Vector3<f64>,
    sigma: f64,
}

/// The filter. Built once; per frame `time_update`, `measurement_update`, `estimate`.
#[derive(Debug, Clone)]
pub struct NavFilter {
    cfg: FilterConfig,
    dynamics: Dynamics,
    /// Per-axis sigma of a fix as a fraction of its range, per sector.
    sigma_fraction: [f64; SECTOR_COUNT],
    status: FilterStatus,
    /// Time of the inertial frame's definition (the body frame frozen then).
    epoch_ns: u64,
    /// Time of the last time update: of `x` and `p` while tracking, of the frame whose
    /// fix the next measurement update takes in any case.
    t_ns: u64,
    /// (r_I, v_I, b_B, c_B): the fixes' error is correlated from frame to frame (the
    /// same terrain in view, a range bias of the nets), so it is a state of its own, a
    /// first-order Gauss-Markov process (`fix_bias_*`), not white noise; so is the
    /// refined positions' (`refined_bias_*`, c_B), on a scale some sixty times smaller.
    x: StateVector,
    p: StateMatrix,
    collected: heapless::Vec<Collected, MAX_INIT_FIXES>,
    rejected_run: u32,
    counts: FilterCounts,
    /// Steady per-axis sigma (m) of the refined bias from the last accepted answer (0
    /// before the first): `refined_bias_share` of its own sigma and its model mismatch's
    /// part whole (`refined_model_share`), set once an answer, not per frame.
    refined_bias_m: f64,
    /// ... as a matrix (B, m^2) with `refined_bias_in_answer_shape`: the bias's steady
    /// covariance in the last accepted answer's shape.
    refined_bias_floor: Matrix3<f64>,
    /// The refined answers' variance scale lambda (`refined_sigma_adapt_gain`): the
    /// square of `refined_sigma_scale_initial` until answers come, kept through a
    /// re-initialisation (it is the answers' calibration, not the state's).
    refined_scale2: f64,
    /// ... and along the line of sight (`refined_sigma_adapt_radial`; `refined_scale2`
    /// is then the scale across it).
    refined_scale2_radial: f64,
    /// Answers compared so far (what `refined_sigma_adapt_prior_answers` counts from).
    refined_compared: u32,
}

impl NavFilter {
    /// A filter with `cfg`; `residuals`: the bundle's per-sector median 3-D fix error as a
    /// fraction of range (`None`: `fix_sigma_fraction` for every sector).
    pub fn new(cfg: &FilterConfig, residuals: Option<&[f64; SECTOR_COUNT]>) -> Result<NavFilter, FilterError> {
        cfg.validate()?;
        let mut sigma_fraction = [cfg.fix_sigma_fraction; SECTOR_COUNT];
        if let Some(r) = residuals {
            for (s, &m) in sigma_fraction.iter_mut().zip(r) {
                if m.is_finite() && m > 0.0 {
                    *s = m / MEDIAN_3D_PER_SIGMA;
                }
            }
        }
        Ok(NavFilter {
            cfg: cfg.clone(),
            dynamics: Dynamics::new(cfg.gm_m3_s2, cfg.rotation_period_h),
            sigma_fraction,
            status: FilterStatus::Initialising,
            epoch_ns: 0,
            t_ns: 0,
            x: StateVector::zeros(),
            p: StateMatrix::identity(),
            collected: heapless::Vec::new(),
            rejected_run: 0,
            counts: FilterCounts::default(),
            refined_bias_m: 0.0,
            refined_bias_floor: Matrix3::zeros(),
            refined_scale2: cfg.refined_sigma_scale_initial.powi(2),
            refined_scale2_radial: cfg.refined_sigma_scale_initial.powi(2),
            refined_compared: 0,
        })
    }

    pub fn status(&self) -> FilterStatus {
        self.status
    }

    pub fn counts(&self) -> FilterCounts {
        self.counts
    }

    /// The scale on the refined answers' sigma the next answer enters with (1 unless
    /// `refined_sigma_adapt_gain` is set).
    pub fn refined_sigma_scale(&self) -> f64 {
        self.refined_scale2.sqrt()
    }

    /// ... along the line of sight (the same as [`NavFilter::refined_sigma_scale`] unless
    /// `refined_sigma_adapt_radial` is set).
    pub fn refined_sigma_scale_radial(&self) -> f64 {
        match self.cfg.refined_sigma_adapt_radial {
            true => self.refined_scale2_radial.sqrt(),
            false => self.refined_scale2.sqrt(),
        }
    }

    /// Rejections in a row since the last accepted fix.
    pub fn rejected_run(&self) -> u32 {
        self.rejected_run
    }

    /// Drops the state: the next fixes initialise it again (a camera restart).
    pub fn restart(&mut self) {
        self.status = FilterStatus::Initialising;
        self.collected.clear();
        self.rejected_run = 0;
    }

    fn secs(&self, t_ns: u64) -> f64 {
        (t_ns as i128 - self.epoch_ns as i128) as f64 / 1e9
    }

    /// Propagates the state to `t_ns`, the time of the frame whose fix the next
    /// [`NavFilter::measurement_update`] takes. A clock that went back or a gap beyond
    /// `max_gap_s` drops the state.
    pub fn time_update(&mut self, t_ns: u64) {
        let dt = (t_ns as f64 - self.t_ns as f64) / 1e9;
        if self.status == FilterStatus::Tracking && !(0.0..=self.cfg.max_gap_s).contains(&dt) {
            self.restart();
        }
        if self.status == FilterStatus::Tracking && dt > 0.0 {
            let (orbit, phi6) = self.dynamics.propagate(&self.orbit_state(), dt, self.cfg.max_step_s);
            let q = self.cfg.accel_psd_m2_s3;
            let i = Matrix3::<f64>::identity();
            let mut phi = StateMatrix::zeros();
            phi.fixed_view_mut::<6, 6>(0, 0).copy_from(&phi6);
            let mut qm = StateMatrix::zeros();
            qm.fixed_view_mut::<3, 3>(0, 0).copy_from(&(i * (q * dt.powi(3) / 3.0)));
            qm.fixed_view_mut::<3, 3>(0, 3).copy_from(&(i * (q * dt * dt / 2.0)));
            qm.fixed_view_mut::<3, 3>(3, 0).copy_from(&(i * (q * dt * dt / 2.0)));
            qm.fixed_view_mut::<3, 3>(3, 3).copy_from(&(i * (q * dt)));
            let mut x = StateVector::zeros();
            x.fixed_rows_mut::<6>(0).copy_from(&orbit.as_vector());
            // each bias decays toward zero as its Gauss-Markov process
            for source in [Source::Fix, Source::Refined] {
                let k = source.bias_at();
                let decay = (-dt / self.bias_time_s(source)).exp();
                let sb = self.bias_sigma(source, orbit.r.norm());
                phi.fixed_view_mut::<3, 3>(k, k).copy_from(&(i * decay));
                // in the answers' shape: that floor plus the fraction's, isotropic
                let steady = match (source, self.cfg.refined_bias_in_answer_shape) {
                    (Source::Refined, true) => self.refined_bias_floor + i * (orbit.r.norm() * self.cfg.refined_bias_fraction).powi(2),
                    _ => i * (sb * sb),
                };
                qm.fixed_view_mut::<3, 3>(k, k).copy_from(&(steady * (1.0 - decay * decay)));
                x.fixed_rows_mut::<3>(k).copy_from(&(self.bias(source) * decay));
            }
            self.x = x;
            self.p = phi * self.p * phi.transpose() + qm;
            self.p = (self.p + self.p.transpose()) * 0.5;
        }
        self.t_ns = t_ns;
    }

    fn orbit_state(&self) -> State {
        State { r: Vector3::new(self.x[0], self.x[1], self.x[2]), v: Vector3::new(self.x[3], self.x[4], self.x[5]) }
    }

    /// The body-frame bias of `source`'s positions.
    fn bias(&self, source: Source) -> Vector3<f64> {
        self.x.fixed_rows::<3>(source.bias_at()).into_owned()
    }

    /// Steady-state sigma per axis of `source`'s bias at `range` (m).
    fn bias_sigma(&self, source: Source, range: f64) -> f64 {
        match source {
            Source::Fix => range * self.cfg.fix_bias_fraction,
            Source::Refined => (range * self.cfg.refined_bias_fraction).max(self.refined_bias_m),
        }
    }

    /// Correlation time of `source`'s bias (s).
    fn bias_time_s(&self, source: Source) -> f64 {
        match source {
            Source::Fix => self.cfg.fix_bias_time_s,
            Source::Refined => self.cfg.refined_bias_time_s,
        }
    }

    /// The fix's per-axis sigma (m).
    fn sigma_of(&self, fix: &Fix) -> f64 {
        let frac = self.sigma_fraction.get(fix.sector as usize).copied().unwrap_or(self.cfg.fix_sigma_fraction);
        let conf = if self.cfg.full_confidence > 0.0 { (fix.confidence / self.cfg.full_confidence).clamp(0.25, 1.0) } else { 1.0 };
        frac * fix.position_b.norm() * self.cfg.fix_sigma_scale / conf as f64
    }

    /// The fix of the frame last passed to [`NavFilter::time_update`].
    pub fn measurement_update(&mut self, fix: Option<&Fix>) -> Measurement {
        let Some(fix) = fix.filter(|f| f.position_b.iter().all(|v| v.is_finite()) && f.position_b.norm() > 0.0) else {
            return Measurement::uncompared(Gate::NoFix);
        };
        let sigma = self.sigma_of(fix);
        if self.status != FilterStatus::Tracking {
            return self.collect(fix, sigma);
        }
        match self.update(&fix.position_b, &(Matrix3::identity() * (sigma * sigma)), Source::Fix) {
            Ok(m) => {
                self.rejected_run = 0;
                m
            }
            Err((nis, nu)) => self.reject(fix, sigma, nis, nu),
        }
    }

    /// A position of the frame last passed to [`NavFilter::time_update`] that does not
    /// share the fixes' correlated error (it has its own, `refined_bias_*`): a
    /// render-and-compare refinement (issue "Refine") with its covariance (body frame,
    /// m^2). It is gated like a fix; only while tracking (it is no
    /// start: it comes from the state's own prediction), and a rejected one does not
    /// count toward a re-initialisation (the refinement, seeded by the state, is the
    /// likelier one to be wrong).
    pub fn refined_update(&mut self, position_b: &Vector3<f64>, covariance_b: &Matrix3<f64>) -> Measurement {
        self.refined_update_at(position_b, covariance_b, 0.0, self.t_ns)
    }

    /// [`NavFilter::refined_update`] of a position at an earlier time `at_ns` (a
    /// refinement that took frames to compute: navd's refinement lane), within
    /// `max_gap_s` of the state's time. The state is moved back to `at_ns` inside the
    /// measurement (inertial r - v dt + a dt^2 / 2, the body's rotation at `at_ns`): no
    /// update of another frame in between counts twice, which a correction added to the
    /// current state would (the fixes of the frames between move the state too). What the
    /// linearisation leaves, the gravity gradient over the lag, is below a millimetre for
    /// a minute at these ranges.
    ///
    /// `model_m2`: the per-axis variance (m^2) within `covariance_b` that a shape model
    /// unlike the frames' adds (0 on the model's own frames); `refined_model_share` of
    /// it is the bias's whole.
    pub fn refined_update_at(&mut self, position_b: &Vector3<f64>, covariance_b: &Matrix3<f64>, model_m2: f64, at_ns: u64) -> Measurement {
        self.refined_input_update(&RefinedInput { position_b: *position_b, covariance_b: *covariance_b, model_m2, at_ns })
    }

    /// [`NavFilter::refined_update_at`] of one [`RefinedInput`].
    pub fn refined_input_update(&mut self, input: &RefinedInput) -> Measurement {
        let RefinedInput { position_b, covariance_b, model_m2, at_ns } = input;
        let (model_m2, at_ns) = (*model_m2, *at_ns);
        if self.status != FilterStatus::Tracking {
            return Measurement::uncompared(Gate::NoFix);
        }
        let lag_s = (self.t_ns as f64 - at_ns as f64) / 1e9;
        let usable = position_b.iter().chain(covariance_b.iter()).all(|v| v.is_finite())
            && position_b.norm() > 0.0
            && covariance_b.cholesky().is_some()
            && model_m2.is_finite()
            && (0.0..=self.cfg.max_gap_s).contains(&lag_s);
        if !usable {
            return Measurement::uncompared(Gate::NoFix);
        }
        // the share of the answer's error the next answers repeat is the bias state's, the
        // rest this answer's own; the bias process is at least that large now, not only
        // after its correlation time (a positive addition to the diagonal: P stays
        // positive definite), and the gate judges the answer with it. The part a model
        // unlike the frames' adds is the view's, repeated: it goes to the bias whole
        // (with none, the split changes nothing)
        let rho2 = self.cfg.refined_bias_share.powi(2);
        // at most 99 % of it: the answer keeps a white part, its update a regular R
        let given2 = covariance_b.trace() / 3.0;
        let model2 = (self.cfg.refined_model_share * model_m2).clamp(0.0, 0.99 * given2);
        // the answer's own part as this arc's answers have shown it to be (lambda 1: as
        // given, to the bit, the factor exactly 1); the model's part repeats from view to
        // view, which their NIS cannot show, and stays as declared
        let own = (given2 - model2) / given2;
        // ... times the law's range correction (`refined_sigma_range_exponent`; 1 exactly
        // at the exponent 0), so that the level learnt stays one level along an arc whose
        // range changes
        let range2 = self.refined_range_factor2(position_b.norm());
        let scale = 1.0 + (self.refined_scale2 * range2 - 1.0) * own;
        // the line of sight (the answer's own direction from the body's centre)
        let u = position_b / position_b.norm();
        let (covariance_b, sigma2) = match self.cfg.refined_sigma_adapt_radial {
            false => (covariance_b * scale, given2 * scale),
            true => {
                // D C D with D = sqrt(scale) across the line of sight, sqrt(radial) along it
                let radial = 1.0 + (self.refined_scale2_radial * range2 - 1.0) * own;
                let d = along_across_matrix(&u, scale.sqrt(), radial.sqrt());
                let c = d * covariance_b * d;
                (c, c.trace() / 3.0)
            }
        };
        let model2 = model2.min(0.99 * sigma2);
        let bias2 = rho2 * (sigma2 - model2) + model2;
        let k = Source::Refined.bias_at();
        let before: Matrix3<f64> = self.p.fixed_view::<3, 3>(k, k).into_owned();
        // in the answer's shape (`refined_bias_in_answer_shape`): the same split as a matrix
        let floor = covariance_b * (rho2 * (1.0 - model2 / sigma2)) + Matrix3::identity() * model2;
        // at least the floor at every answer, or raised only by the floor's growth since
        // the last accepted one (`refined_bias_raise_on_growth`: what the bias state has
        // learnt of the shared error is kept, a larger one still enters at once)
        if self.cfg.refined_bias_in_answer_shape {
            let short = if self.cfg.refined_bias_raise_on_growth { floor - self.refined_bias_floor } else { floor - before };
            let raised = before + positive_part(&short);
            self.p.fixed_view_mut::<3, 3>(k, k).copy_from(&raised);
        } else {
            let growth = (bias2 - self.refined_bias_m * self.refined_bias_m).max(0.0);
            for i in k..k + 3 {
                self.p[(i, i)] = if self.cfg.refined_bias_raise_on_growth { self.p[(i, i)] + growth } else { self.p[(i, i)].max(bias2) };
            }
        }
        let (result, s) = self.update_at(position_b, &(covariance_b * ((1.0 - rho2) * (1.0 - model2 / sigma2))), Source::Refined, at_ns);
        match result {
            Ok(m) => self.adapt_refined_scale(m.nis, &m.innovation_b, &s, &u),
            Err((nis, nu)) => self.adapt_refined_scale(nis, &nu, &s, &u),
        }
        match result {
            Ok(m) => {
                self.refined_bias_m = bias2.sqrt();
                self.refined_bias_floor = floor;
                m
            }
            Err((nis, nu)) => {
                // a rejected answer changes nothing: neither the bias nor its scale
                self.p.fixed_view_mut::<3, 3>(k, k).copy_from(&before);
                self.counts.refined_rejected += 1;
                Measurement { gate: Gate::Rejected, nis, innovation_b: nu }
            }
        }
    }

    /// The square of the range correction on an answer's sigma at `range` (m):
    /// (range / `refined_sigma_range_ref_m`)^(2 `refined_sigma_range_exponent`), exactly 1
    /// at the exponent 0 (x^0 is 1 for every x).
    fn refined_range_factor2(&self, range: f64) -> f64 {
        (range / self.cfg.refined_sigma_range_ref_m).powf(2.0 * self.cfg.refined_sigma_range_exponent)
    }

    /// One compared answer's NIS moves the answers' variance scale toward where their NIS
    /// averages 3 (a stochastic approximation: `gain` of the relative miss per answer). A
    /// rejected answer counts at the gate's value: it widens the next ones, so the scale
    /// cannot shrink the gate around answers it then refuses.
    ///
    /// With `refined_sigma_adapt_radial` the innovation `nu` is split along the line of
    /// sight `u` and across it, each part against its own share of the innovation
    /// covariance `s` (1 and 2 degrees of freedom), each capped at the gate's ratio.
    fn adapt_refined_scale(&mut self, nis: f64, nu: &Vector3<f64>, s: &Matrix3<f64>, u: &Vector3<f64>) {
        let mut gain = self.cfg.refined_sigma_adapt_gain;
        if gain <= 0.0 || nis.is_nan() {
            return;
        }
        let prior = self.cfg.refined_sigma_adapt_prior_answers;
        if prior > 0 {
            // the running mean of the answers' own estimates, the declared law weighing
            // `prior` of them, until the constant gain takes over
            gain = gain.max(1.0 / (prior as f64 + self.refined_compared as f64 + 1.0));
        }
        self.refined_compared = self.refined_compared.saturating_add(1);
        let (lo, hi) = (self.cfg.refined_sigma_scale_min.powi(2), self.cfg.refined_sigma_scale_max.powi(2));
        let cap = self.cfg.gate_chi2 / 3.0;
        let step = |ratio: f64| 1.0 + gain * (ratio.min(cap) - 1.0);
        if !self.cfg.refined_sigma_adapt_radial {
            self.refined_scale2 = (self.refined_scale2 * step(nis / 3.0)).clamp(lo, hi);
            return;
        }
        // a rejected answer's innovation can be any size: its ratio is capped like the
        // whole NIS's (a non-finite one counts at the cap)
        let (s_along, s_across) = along_across(s, u);
        let nu_along = u.dot(nu);
        let nu_across2 = (nu.norm_squared() - nu_along * nu_along).max(0.0);
        let ratio = |r: f64| if r.is_finite() { r } else { cap };
        if s_along > 0.0 && s_across > 0.0 {
            self.refined_scale2_radial = (self.refined_scale2_radial * step(ratio(nu_along * nu_along / s_along))).clamp(lo, hi);
            self.refined_scale2 = (self.refined_scale2 * step(ratio(nu_across2 / s_across))).clamp(lo, hi);
        }
    }

    /// The EKF update with a body-frame position `z` of covariance `r` (m^2) from
    /// `source` (whose bias it carries); `Err((nis, innovation))` beyond the gate.
    fn update(&mut self, z: &Vector3<f64>, r: &Matrix3<f64>, source: Source) -> Result<Measurement, (f64, Vector3<f64>)> {
        self.update_at(z, r, source, self.t_ns).0
    }

    /// ... of a position at `at_ns` (<= the state's time): the state moved back by the
    /// lag dt, inertial r - v dt + a(r) dt^2 / 2, d/dx = [I, -dt I] (the gradient of the
    /// last term left out).
    /// With the result, the innovation covariance it was judged against (m^2).
    fn update_at(
        &mut self,
        z: &Vector3<f64>,
        r: &Matrix3<f64>,
        source: Source,
        at_ns: u64,
    ) -> (Result<Measurement, (f64, Vector3<f64>)>, Matrix3<f64>) {
        let dt = (self.t_ns as f64 - at_ns as f64) / 1e9;
        let rot = *self.dynamics.body_from_inertial(self.secs(at_ns)).matrix();
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        h.fixed_view_mut::<3, 3>(0, 3).copy_from(&(rot * -dt));
        h.fixed_view_mut::<3, 3>(0, source.bias_at()).copy_from(&Matrix3::identity());
        let ri = Vector3::new(self.x[0], self.x[1], self.x[2]);
        let nu = z - h * self.x - rot * (self.dynamics.accel(&ri) * (0.5 * dt * dt));
        let s = h * self.p * h.transpose() + r;
        let Some(s_inv) = s.try_inverse() else {
            return (Err((f64::INFINITY, nu)), s);
        };
        let nis = (nu.transpose() * s_inv * nu)[0];
        if !(nis.is_finite() && nis <= self.cfg.gate_chi2) {
            return (Err((nis, nu)), s);
        }
        let k = self.p * h.transpose() * s_inv;
        let ikh = StateMatrix::identity() - k * h;
        self.x += k * nu;
        // Joseph form: stays symmetric positive definite whatever the rounding.
        self.p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        (Ok(Measurement { gate: Gate::Accepted, nis, innovation_b: nu }), s)
    }

    fn reject(&mut self, fix: &Fix, sigma: f64, nis: f64, nu: Vector3<f64>) -> Measurement {
        self.counts.rejected += 1;
        self.rejected_run += 1;
        if self.rejected_run >= self.cfg.reinit_after_rejections {
            // The state, not the fixes, is wrong: start again from this fix on.
            self.restart();
            let _ = self.collect(fix, sigma);
        }
        Measurement { gate: Gate::Rejected, nis, innovation_b: nu }
    }

    /// Keeps a fix for the (re)initialisation and initialises once enough agree.
    fn collect(&mut self, fix: &Fix, sigma: f64) -> Measurement {
        let t_ns = self.t_ns;
        // A clock that went back starts the collection again (it stays in time order).
        if self.collected.last().is_some_and(|c| c.t_ns > t_ns) {
            self.collected.clear();
        }
        if self.collected.is_empty() {
            self.epoch_ns = t_ns;
        }
        let r_i = self.dynamics.body_from_inertial(self.secs(t_ns)).inverse() * fix.position_b;
        if self.collected.is_full() {
            self.collected.remove(0);
        }
        let _ = self.collected.push(Collected { t_ns, r_i, sigma });
        if self.collected.len() < self.cfg.init_fixes as usize {
            return Measurement::uncompared(Gate::Collected);
        }
        if self.try_initialise() {
            return Measurement::uncompared(Gate::Initialised);
        }
        self.collected.remove(0);
        Measurement::uncompared(Gate::Collected)
    }

    /// The mean of the collected fixes within `init_agree_fraction` of their
    /// component-wise median, if at least `init_min_agree` are.
    fn try_initialise(&mut self) -> bool {
        let n = self.collected.len();
        let mut med = Vector3::zeros();
        for k in 0..3 {
            let mut v = [0.0f64; MAX_INIT_FIXES];
            for (i, c) in self.collected.iter().enumerate() {
                v[i] = c.r_i[k];
            }
            let v = &mut v[..n];
            v.sort_by(|a, b| a.total_cmp(b));
            med[k] = if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) };
        }
        let tol = self.cfg.init_agree_fraction * med.norm();
        let agrees = |c: &&Collected| (c.r_i - med).norm() <= tol;
        let (mut sum, mut var, mut k) = (Vector3::zeros(), 0.0, 0u32);
        for c in self.collected.iter().filter(agrees) {
            sum += c.r_i;
            var += c.sigma * c.sigma;
            k += 1;
        }
        if k < self.cfg.init_min_agree {
            return false;
        }
        // Collected in time order.
        let (first, last) = (self.collected[0].t_ns, self.collected[n - 1].t_ns);
        let span = (last - first) as f64 / 1e9;
        let sv = self.cfg.init_velocity_sigma_mps;
        let r = sum / k as f64;
        // Not var / k^2: consecutive fixes' errors are correlated (the same terrain, the
        // same net), so their mean is hardly better than one of them; the agreeing fixes'
        // own spread counts when larger; plus what an unknown velocity moves over the span.
        let spread = self.collected.iter().filter(agrees).map(|c| (c.r_i - r).norm_squared()).sum::<f64>() / (3.0 * k as f64);
        let var_r = (var / k as f64).max(spread) + (sv * span).powi(2);
        // Velocity unknown: zero with sigma sv (inertial; a spacecraft hovering in the body
        // frame moves at w x r inertially, within sv at these ranges). The mean of the
        // fixes carries their bias too.
        let sb = self.bias_sigma(Source::Fix, r.norm());
        self.x = StateVector::zeros();
        self.x.fixed_rows_mut::<3>(0).copy_from(&r);
        let mut d = StateVector::zeros();
        d.fixed_rows_mut::<3>(0).fill(var_r + sb * sb);
        d.fixed_rows_mut::<3>(3).fill(sv * sv);
        d.fixed_rows_mut::<3>(Source::Fix.bias_at()).fill(sb * sb);
        d.fixed_rows_mut::<3>(Source::Refined.bias_at()).fill(self.bias_sigma(Source::Refined, r.norm()).powi(2));
        self.p = StateMatrix::from_diagonal(&d);
        // The position and the bias are then equally uncertain and anti-correlated: a
        // fix constrains only their sum.
        let k = Source::Fix.bias_at();
        self.p.fixed_view_mut::<3, 3>(0, k).copy_from(&(Matrix3::identity() * -(sb * sb)));
        self.p.fixed_view_mut::<3, 3>(k, 0).copy_from(&(Matrix3::identity() * -(sb * sb)));
        self.t_ns = last;
        self.status = FilterStatus::Tracking;
        self.rejected_run = 0;
        self.collected.clear();
        self.counts.initialisations += 1;
        true
    }

    /// The time of the last time update, ns.
    pub fn time_ns(&self) -> u64 {
        self.t_ns
    }

    /// The state at the last time update, in the body frame.
    pub fn estimate(&self) -> FilterEstimate {
        if self.status != FilterStatus::Tracking {
            return FilterEstimate {
                status: self.status,
                position_b: Vector3::zeros(),
                velocity_b: Vector3::zeros(),
                covariance_b: Matrix6::zeros(),
            };
        }
        let t = self.secs(self.t_ns);
        let b = self.dynamics.to_body(&self.orbit_state(), t);
        let rot = *self.dynamics.body_from_inertial(t).matrix();
        let w = self.dynamics.spin_rad_s;
        let cross = Matrix3::new(0.0, -w, 0.0, w, 0.0, 0.0, 0.0, 0.0, 0.0);
        // d(r_B, v_B) / d(r_I, v_I): v_B = R (v_I - w x r_I).
        let mut jac = Matrix6::zeros();
        jac.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        jac.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-rot * cross));
        jac.fixed_view_mut::<3, 3>(3, 3).copy_from(&rot);
        let p6: Matrix6<f64> = self.p.fixed_view::<6, 6>(0, 0).into_owned();
        FilterEstimate { status: self.status, position_b: b.r, velocity_b: b.v, covariance_b: jac * p6 * jac.transpose() }
    }

    /// The classifier's prior for the frame last passed to `time_update`: `true` and
    /// `out` filled when the filter tracks precisely enough (`sector_prior_*`).
    pub fn sector_prior(&self, out: &mut [f32; SECTOR_COUNT]) -> bool {
        if !self.cfg.sector_prior || self.status != FilterStatus::Tracking {
            return false;
        }
        let t = self.secs(self.t_ns);
        let r_b = self.dynamics.body_from_inertial(t) * Vector3::new(self.x[0], self.x[1], self.x[2]);
        let sigma = (self.p.fixed_view::<3, 3>(0, 0).trace() / 3.0).sqrt();
        let range = r_b.norm();
        if !(range > 0.0 && sigma <= self.cfg.sector_prior_max_sigma_fraction * range) {
            return false;
        }
        let Ok(ll) = LatLon::of(&r_b) else { return false };
        let mask = extended_sector_mask(ll);
        for (k, w) in out.iter_mut().enumerate() {
            *w = if mask & (1 << k) != 0 { 1.0 } else { self.cfg.sector_prior_outside };
        }
        true
    }
}

/// The positive semi-definite part of a symmetric matrix (its negative eigenvalues set
/// to 0): what a covariance must gain to cover `m` more.
fn positive_part(m: &Matrix3<f64>) -> Matrix3<f64> {
    let e = nalgebra::SymmetricEigen::new((m + m.transpose()) * 0.5);
    let l = Matrix3::from_diagonal(&e.eigenvalues.map(|v| v.max(0.0)));
    let p = e.eigenvectors * l * e.eigenvectors.transpose();
    (p + p.transpose()) * 0.5
}

#[cfg(test)]
mod tests;
