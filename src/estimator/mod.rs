//! The hybrid onboard estimator: one camera frame in, one pose estimate out, with the
//! model bundle of `models/manifest.toml`.
//!
//! Per frame, in this fixed order, each stage owning its nets and buffers: (1) `shift`:
//! resample the frame to the bundle's source size and estimate the target's pixel shift;
//! (2) de-shift (north-up bundles: and de-rotate by the roll prior) so the target is
//! centred (`preprocess`); (3) `classify`: the sector (single-frame net, or the
//! time-distributed CNN + GRU over the last frames); (4) `regress`: the chosen sector's
//! position and roll regressors, both sectors' when the top two probabilities are close;
//! (5) `compose`: the pose r_B, q_BC = R_nadir(r) Rz(roll) R_off(shift)
//! (docs/conventions.md). Every net is built once at start-up; the per-frame path works
//! in buffers made then and takes the frame borrowed.

mod classify;
mod compose;
mod config;
mod descale;
mod estimate;
pub mod frame;
pub mod preprocess;
mod regress;
mod shift;
mod slot;
#[cfg(all(test, feature = "ground"))]
mod testing;
mod trunk;

pub use classify::MAX_WINDOW;
pub use config::{AttitudeUse, Classifier, EstimatorConfig, EstimatorError, Precision, RollSource};
pub use estimate::{Estimate, NO_SECTOR, PoseKey, STAGES, StageLatency, Status};

use crate::attitude::{Pointing, attitude, line_of_sight_b, pitch_yaw_deg, pointing_of, quaternion, unit_quaternion};
use crate::bundle::Bundle;
use crate::camera::Camera;
use crate::geometry::{LatLon, SECTOR_COUNT, SectorId};
use classify::{ClassifyStage, top2};
use frame::{Frame, FrameFault};
use nalgebra::{UnitQuaternion, Vector3};
use preprocess::Stats;
use regress::RegressStage;
use shift::ShiftStage;
use slot::{InputCache, RunError};
use std::time::Instant;
use trunk::TrunkStage;

/// The nets after the shift net: whole-frame nets (a sector classifier, per-sector
/// regressors) on the de-shifted frame, or a trunk bundle's de-scale, trunk and heads.
// Built once per estimator: the whole-frame variant's size (its sequence window, ~9.7 kB
// inline) costs nothing per frame.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
enum Nets {
    Frame { classify: ClassifyStage, regress: RegressStage },
    Trunk(TrunkStage),
}

/// The estimator. Built once; `estimate` per frame.
#[derive(Debug)]
pub struct Estimator {
    cfg: EstimatorConfig,
    camera: Camera,
    source_size: usize,
    shift: ShiftStage,
    nets: Nets,
    /// The frame as the 8-bit source image (source_size^2).
    src: Vec<u8>,
    /// Float scratch for frames whose side is not a multiple of the source size.
    scratch: Vec<f32>,
    /// The de-shifted (and, north-up, de-rotated) source image.
    centred: Vec<u8>,
    /// The sector and regressor nets expect north-up frames (a roll prior per frame).
    north_up: bool,
    centred_input: InputCache,
    /// Per-sector weights on the classifier's probabilities for the next frames (the
    /// navigation filter's predicted sector), or none.
    sector_prior: Option<[f32; SECTOR_COUNT]>,
    /// The probabilities after the prior (the classifier's own when there is none).
    posterior: [f32; SECTOR_COUNT],
}

fn micros(t: Instant) -> u32 {
    t.elapsed().as_micros().min(u32::MAX as u128) as u32
}

impl Estimator {
    /// Loads and checks the bundle in `dir` and builds every net.
    pub fn load(dir: &std::path::Path, cfg: &EstimatorConfig) -> Result<Estimator, EstimatorError> {
        let bundle = Bundle::load(dir)?;
        Estimator::new(&bundle, cfg)
    }

    /// Builds every net of a checked bundle.
    pub fn new(bundle: &Bundle, cfg: &EstimatorConfig) -> Result<Estimator, EstimatorError> {
        cfg.validate()?;
        let source_size = bundle.nets.first().map_or(0, |n| n.source_size as usize);
        if let Some(n) = bundle.nets.iter().find(|n| n.source_size as usize != source_size) {
            return Err(slot::net_error(bundle, n, format!("source_size {} differs from the bundle's {}", n.source_size, source_size)));
        }
        let camera = Camera::new(cfg.fov_deg, source_size as u32, source_size as u32)
            .map_err(|e| EstimatorError::Config { key: "fov_deg", message: e.to_string() })?;
        let shift = ShiftStage::new(bundle, cfg.precision)?;
        let north_up = bundle.north_up();
        let roll_from_prior = match (cfg.roll_source, north_up) {
            (RollSource::Auto, n) => n,
            (RollSource::Nets, _) => false,
            (RollSource::Prior, true) => true,
            (RollSource::Prior, false) => {
                return Err(EstimatorError::Config {
                    key: "roll_source",
                    message: "\"prior\" needs a north-up bundle; this one's nets take free-roll frames, so its roll nets give the roll: set \"auto\" or \"nets\"".into(),
                });
            }
        };
        let nets = if bundle.is_trunk() {
            if cfg.classifier == Classifier::Sequence {
                return Err(EstimatorError::NoClassifier("sequence (a trunk bundle has the single-frame sector head)"));
            }
            if !roll_from_prior {
                return Err(EstimatorError::Config {
                    key: "roll_source",
                    message: "a trunk bundle has no roll nets: set \"auto\" or \"prior\"".into(),
                });
            }
            Nets::Trunk(TrunkStage::new(bundle, cfg.precision, source_size, &camera)?)
        } else {
            Nets::Frame {
                classify: ClassifyStage::new(bundle, cfg.classifier, cfg.precision)?,
                regress: RegressStage::new(bundle, cfg.precision, roll_from_prior, cfg.lanes, source_size)?,
            }
        };
        Ok(Estimator {
            cfg: cfg.clone(),
            camera,
            source_size,
            shift,
            nets,
            src: vec![0; source_size * source_size],
            scratch: vec![0.0; source_size * source_size],
            centred: vec![0; source_size * source_size],
            north_up,
            centred_input: InputCache::new(source_size),
            sector_prior: None,
            posterior: [0.0; SECTOR_COUNT],
        })
    }

    /// The bundle's source size (frames are resampled to it).
    pub fn source_size(&self) -> usize {
        self.source_size
    }

    /// The camera model at the source size.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Forgets the sequence window (a new, unrelated frame sequence starts).
    pub fn reset(&mut self) {
        if let Nets::Frame { classify, .. } = &mut self.nets {
            classify.reset();
        }
    }

    /// Whether frames need the attitude system's roll (`Frame::roll_prior_deg`): the
    /// bundle's nets were trained on north-up frames.
    pub fn needs_roll_prior(&self) -> bool {
        self.north_up
    }

    /// Whether frames need the Sun direction in the camera frame (`Frame::sun_cam`): the
    /// bundle's heads take it (an onboard assumption, `Bundle::needs_sun`).
    pub fn needs_sun(&self) -> bool {
        matches!(&self.nets, Nets::Trunk(t) if t.needs_sun())
    }

    /// A trunk bundle's de-scaled crop of the last frame (input_size^2, 0..1) and the
    /// target's apparent radius (px at the source size); `None` for whole-frame nets.
    pub fn descaled(&self) -> Option<(&[f32], f32)> {
        match &self.nets {
            Nets::Trunk(t) => Some((t.crop(), t.radius_px())),
            Nets::Frame { .. } => None,
        }
    }

    /// The de-shifted (north-up: and de-rotated) 8-bit source image of the last frame
    /// (for inspection; whole-frame bundles: a trunk bundle crops instead, `descaled`).
    pub fn centred_image(&self) -> &[u8] {
        &self.centred
    }

    /// Class probabilities of the last frame (the classifier's, before any prior).
    pub fn probabilities(&self) -> &[f32; SECTOR_COUNT] {
        match &self.nets {
            Nets::Frame { classify, .. } => classify.probabilities(),
            Nets::Trunk(t) => t.probabilities(),
        }
    }

    /// Weights on the classifier's probabilities for the frames that follow (the
    /// navigation filter's predicted sector, `filter::NavFilter::sector_prior`): the
    /// sector and regressors are chosen from the renormalised product. `None`: the
    /// classifier's own. Non-finite or negative weights, or all zero, count as none.
    pub fn set_sector_prior(&mut self, prior: Option<&[f32; SECTOR_COUNT]>) {
        self.sector_prior = prior.filter(|w| w.iter().all(|x| x.is_finite() && *x >= 0.0) && w.iter().any(|x| *x > 0.0)).copied();
    }

    /// Runs every per-frame path once on a synthetic frame (a lit disc), whatever the
    /// nets make of it: the shift limit is not applied and two sectors' regressors run, so
    /// both threads' nets and the pose composition run; then forgets it (`reset`). The
    /// first real frame then finds its code and memory touched: under emulation each code
    /// path is translated on its first run, on hardware it page-faults in, and either made
    /// navd's first frame tens of milliseconds late. Estimates afterwards are the same bits
    /// as without it. Start-up only (it allocates the frame). Returns its stage times.
    pub fn warm_up(&mut self) -> StageLatency {
        let s = self.source_size;
        let c = s as f32 / 2.0;
        let disc: Vec<u8> = (0..s * s)
            .map(|i| {
                let (x, y) = ((i % s) as f32 - c, (i / s) as f32 - c);
                if x * x + y * y < (0.3 * s as f32).powi(2) { (140.0 + 0.3 * x) as u8 } else { 0 }
            })
            .collect();
        let frame = Frame::u8(s as u32, s as u32, &disc)
            .with_roll_prior(Some(0.0))
            .with_sun(Some([0.0, 0.0, -1.0]))
            .with_attitude(Some([1.0, 0.0, 0.0, 0.0]));
        // A sequence classifier runs its GRU once its window is full.
        let runs = match &self.nets {
            Nets::Frame { classify, .. } => classify.window_frames(),
            Nets::Trunk(_) => 1,
        };
        let mut lat = StageLatency::default();
        for _ in 0..runs {
            lat = match self.try_estimate_as(&frame, true) {
                Ok(e) => e.latency,
                Err(_) => StageLatency::default(),
            };
        }
        self.reset();
        lat
    }

    /// One frame. Never panics on bad input: a frame that cannot be used gets a status.
    pub fn estimate(&mut self, frame: &Frame) -> Estimate {
        match self.try_estimate_as(frame, false) {
            Ok(e) => e,
            // A run error after start-up (which tract does not produce for fixed
            // shapes) is answered like a bad frame.
            Err(_) => Estimate::empty(Status::InvalidFrame, Some(FrameFault::Inference)),
        }
    }

    /// The five stages. `warm_up`: the shift limit is not applied and two sectors'
    /// regressors run, so that every stage runs whatever the nets make of the frame.
    fn try_estimate_as(&mut self, frame: &Frame, warm_up: bool) -> Result<Estimate, RunError> {
        let mut lat = StageLatency::default();
        let Source { stats: st, roll: prior, sun, cut } = match self.source(frame, &mut lat) {
            Ok(v) => v,
            Err(e) => return Ok(e),
        };
        let s = self.source_size;

        // (1) shift
        let t = Instant::now();
        let shift = self.shift.run(&self.src, s, &st)?;
        lat.shift_us = micros(t);
        if !(shift[0].is_finite() && shift[1].is_finite()) {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite)));
        }
        if shift[0].hypot(shift[1]) > self.cfg.max_shift_fraction as f64 * s as f64 && !warm_up {
            let mut e = Estimate::empty(Status::TargetNotFound, None);
            e.shift_px = [shift[0] as f32, shift[1] as f32];
            e.peak_level = st.peak_level;
            e.latency = lat;
            return Ok(e);
        }

        // The line of sight the frame's attitude and that centre fix, where taken.
        let known = self.known_line_of_sight(frame.q_bc, shift);
        let known_sectors = known.as_ref().map(|k| known_sector_weights(self.cfg.attitude_use, &k.ll));

        // (2) de-shift or de-scale, (3) classify
        let t = Instant::now();
        let shift_f = [shift[0] as f32, shift[1] as f32];
        // The de-shifted frame's statistics (whole-frame nets; the trunk's crop has none).
        let mut cst = Stats::default();
        let probs = match &mut self.nets {
            Nets::Frame { classify, .. } => {
                match prior {
                    None => preprocess::deshift_into(&self.src, s, shift_f, &mut self.centred),
                    Some(r) => preprocess::derotate_into(&self.src, s, shift_f, r, &mut self.centred),
                }
                self.centred_input.invalidate();
                cst = preprocess::stats(&self.centred);
                *classify.run(&self.centred, s, &cst, &mut self.centred_input)?
            }
            // Trunk bundles are north-up (Bundle::load), so `prior` is there.
            Nets::Trunk(trunk) => *trunk.classify(&self.src, st.peak_level, shift_f, prior.unwrap_or(0.0), sun)?,
        };
        lat.sector_us = micros(t);
        let Some((a, b, pa, pb, border)) =
            choose(&probs, known_sectors.as_ref(), self.sector_prior.as_ref(), &mut self.posterior, self.cfg.border_margin, warm_up)
        else {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite)));
        };

        // (4) the regressors of the chosen sector(s)
        let t = Instant::now();
        let [mut ca, mut cb] = match &mut self.nets {
            Nets::Frame { regress, .. } => regress.run([a, b], if border { 2 } else { 1 }, &self.centred, s, &cst, &mut self.centred_input)?,
            Nets::Trunk(trunk) => {
                let pa_pos = trunk.position(a)?;
                let pb_pos = if border { trunk.position(b)? } else { pa_pos };
                [(pa_pos, 0.0), (pb_pos, 0.0)]
            }
        };
        lat.regress_us = micros(t);
        if let Some(r) = prior {
            // North-up nets answer the roll left after the de-rotation.
            ca.1 += r as f64;
            cb.1 += r as f64;
        }

        // (5) compose
        let t = Instant::now();
        let (pos, roll, conf, blended) = compose::compose((ca, a, pa), border.then_some((cb, b, pb)));
        let pos = match &known {
            Some(k) => known_position(self.cfg.attitude_use, &pos, k),
            None => pos,
        };
        let roll = crate::geometry::wrap_lon(roll);
        let (q, roll) = match &known {
            // the whole attitude known: it is the pose's attitude, and its roll the pose's
            // (from north-up at the known line of sight; the shift is the net's by construction)
            Some(k) if self.cfg.attitude_use == AttitudeUse::Full => {
                let own = pointing_of(&pos, &k.q.to_rotation_matrix(), &self.camera).ok().flatten();
                (k.q, own.map_or(roll, |p| p.roll_deg))
            }
            _ => match attitude(&pos, &Pointing { roll_deg: roll, shift_px: shift }, &self.camera) {
                Ok(r) => (quaternion(&r), roll),
                Err(_) => return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite))),
            },
        };
        let (pitch, yaw) = pitch_yaw_deg(&self.camera, shift);
        let conf = conf.clamp(0.0, 1.0);
        let finite = pos.iter().all(|v| v.is_finite()) && roll.is_finite() && q.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite)));
        }
        lat.pose_us = micros(t);
        Ok(Estimate {
            status: if conf >= self.cfg.min_confidence && !cut { Status::Ok } else { Status::LowConfidence },
            fault: cut.then_some(FrameFault::SilhouetteCut),
            confidence: conf,
            position_m: [pos.x, pos.y, pos.z],
            q_bc: crate::attitude::wxyz(&q),
            shift_px: shift_f,
            roll_deg: roll,
            pitch_deg: pitch,
            yaw_deg: yaw,
            sector: a as u8,
            sector_probability: pa,
            second_sector: if border { Some(b as u8) } else { None },
            blended,
            peak_level: st.peak_level,
            attitude_used: if known.is_some() { self.cfg.attitude_use } else { AttitudeUse::None },
            latency: lat,
        })
    }

    /// The frame checks and the source image: the frame resampled to the source size, its
    /// statistics, (north-up bundles) its roll prior, and (bundles that take it) the Sun
    /// direction turned north-up; or the estimate of a frame that stops here (invalid,
    /// saturated, too dark, no roll prior, no Sun direction).
    fn source(&mut self, frame: &Frame, lat: &mut StageLatency) -> Result<Source, Estimate> {
        let t0 = Instant::now();
        if let Err(f) = frame.check(self.cfg.max_frame_side) {
            return Err(Estimate::empty(Status::InvalidFrame, Some(f)));
        }
        preprocess::source_into(frame, self.source_size, &mut self.scratch, &mut self.src);
        let st = preprocess::stats(&self.src);
        let with_level = |mut e: Estimate| {
            e.peak_level = st.peak_level;
            e
        };
        if st.saturated_fraction > self.cfg.max_saturated_fraction {
            return Err(with_level(Estimate::empty(Status::InvalidFrame, Some(FrameFault::Saturated))));
        }
        // Too dark, or without the structure of a lit body (docs/estimator.md "Is there
        // a target?"); the structure pass runs only on frames bright enough.
        let no_target = st.peak_level < self.cfg.min_peak_level
            || !preprocess::structure(&self.src, self.source_size).shows_target(self.cfg.min_block_correlation, self.cfg.min_two_axis_variance);
        lat.preprocess_us = micros(t0);
        if no_target {
            let mut e = with_level(Estimate::empty(Status::TargetNotFound, None));
            e.latency = *lat;
            return Err(e);
        }
        // A frame with a target that a north-up bundle cannot use without the roll.
        let roll = match (self.north_up, frame.roll_prior_deg) {
            (false, _) => None,
            (true, Some(r)) if r.is_finite() => Some(r),
            (true, _) => return Err(with_level(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NoRollPrior)))),
        };
        // ... or without the Sun direction its heads take.
        let needs_sun = self.needs_sun();
        let sun = frame.sun_cam.filter(|_| needs_sun).and_then(|v| descale::sun_north_up(v, roll.unwrap_or(0.0)));
        if needs_sun && sun.is_none() {
            return Err(with_level(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NoSunDirection))));
        }
        // A body the frame cuts along much of its border: closer than the nets' band.
        let cut =
            preprocess::cut_border_fraction(&self.src, self.source_size, st.peak_level, self.cfg.cut_lit_level) > self.cfg.max_cut_border_fraction;
        Ok(Source { stats: st, roll, sun, cut })
    }

    /// What the frame's attitude fixes with the shift net's centre `shift` (px at the
    /// source size), where `attitude_use` takes it and the frame carries a unit quaternion.
    fn known_line_of_sight(&self, q_bc: Option<[f64; 4]>, shift: [f64; 2]) -> Option<Known> {
        if self.cfg.attitude_use == AttitudeUse::None {
            return None;
        }
        let q = unit_quaternion(q_bc?, UNIT_TOLERANCE)?;
        let u = line_of_sight_b(&self.camera, &q.to_rotation_matrix(), shift);
        Some(Known { ll: LatLon::of(&u).ok()?, q })
    }

    /// How many nets run in flight (for logs; the lane's copies of the position nets
    /// not counted twice).
    pub fn net_count(&self) -> usize {
        1 + match &self.nets {
            Nets::Frame { classify, regress } => classify.net_count() + regress.net_count(),
            Nets::Trunk(t) => t.net_count(),
        }
    }

    /// Whether the reported roll is the frame's prior alone (the roll nets do not run).
    pub fn roll_from_prior(&self) -> bool {
        match &self.nets {
            Nets::Frame { regress, .. } => regress.roll_from_prior(),
            Nets::Trunk(_) => true,
        }
    }
}

/// A frame attitude further than this from unit norm is none (navd refuses a header's
/// beyond 1e-6 already; frames from elsewhere, tests and ground tools, may round coarser).
const UNIT_TOLERANCE: f64 = 1e-3;

/// What a frame's attitude fixes (`attitude_use`): the line of sight's direction (body
/// origin to camera, in B) and the attitude itself.
struct Known {
    ll: LatLon,
    q: UnitQuaternion<f64>,
}

/// What the frame checks hand on: the source image's statistics, the roll prior
/// (north-up bundles) and the Sun direction turned north-up (bundles whose heads take it).
struct Source {
    stats: Stats,
    roll: Option<f32>,
    sun: Option<[f32; 3]>,
    /// The frame cuts the body's silhouette along more of its border than the band's
    /// frames (`max_cut_border_fraction`).
    cut: bool,
}

/// The sectors a known line of sight `ll` allows (1) and rules out (0): with the whole
/// attitude, the sector it lies in; with the pole, those of its latitude band. The
/// classifier then chooses among them, and the nets trained on that region give the
/// range (and, with the pole, the longitude).
fn known_sector_weights(use_: AttitudeUse, ll: &LatLon) -> [f32; SECTOR_COUNT] {
    let own = ll.sector();
    let mut w = [0.0; SECTOR_COUNT];
    for s in SectorId::all() {
        let allowed = match use_ {
            AttitudeUse::Full => s == own,
            AttitudeUse::Pole => s.lat_bin() == own.lat_bin(),
            AttitudeUse::None => true,
        };
        w[s.index()] = if allowed { 1.0 } else { 0.0 };
    }
    w
}

/// The nets' position `pos` with what the known line of sight fixes: its direction (the
/// whole attitude) or its latitude (the pole), the nets' range (and longitude) kept.
fn known_position(use_: AttitudeUse, pos: &Vector3<f64>, known: &Known) -> Vector3<f64> {
    let range = pos.norm();
    match (use_, LatLon::of(pos)) {
        (AttitudeUse::Full, _) => known.ll.at_range(range),
        (AttitudeUse::Pole, Ok(nets)) => LatLon { lat_deg: known.ll.lat_deg, lon_deg: nets.lon_deg }.at_range(range),
        _ => *pos,
    }
}

/// `p` times the weights `w`, renormalised; false (and `p` not a distribution) where
/// the product is zero everywhere.
fn weigh(p: &mut [f32; SECTOR_COUNT], w: &[f32; SECTOR_COUNT]) -> bool {
    let mut sum = 0.0;
    for (p, w) in p.iter_mut().zip(w) {
        *p *= w;
        sum += *p;
    }
    if sum > 0.0 {
        p.iter_mut().for_each(|p| *p /= sum);
    }
    sum > 0.0
}

/// The sector(s) to regress from the classifier's probabilities, the sectors a known
/// line of sight allows and the navigation filter's prior (written to `posterior`):
/// (top-1, runner-up, their probabilities, a border frame); `None` for non-finite
/// probabilities. Where the classifier sees none of the allowed sectors they count
/// evenly; a prior that rules out every sector left is ignored.
fn choose(
    probs: &[f32; SECTOR_COUNT],
    known: Option<&[f32; SECTOR_COUNT]>,
    prior: Option<&[f32; SECTOR_COUNT]>,
    posterior: &mut [f32; SECTOR_COUNT],
    border_margin: f32,
    warm_up: bool,
) -> Option<(usize, usize, f32, f32, bool)> {
    if probs.iter().any(|p| !p.is_finite()) {
        return None;
    }
    *posterior = *probs;
    if let Some(k) = known {
        if !weigh(posterior, k) {
            *posterior = [1.0; SECTOR_COUNT];
            weigh(posterior, k);
        }
    }
    if let Some(w) = prior {
        let before = *posterior;
        if !weigh(posterior, w) {
            *posterior = before;
        }
    }
    let (a, b) = top2(posterior);
    let (pa, pb) = (posterior[a], posterior[b]);
    Some((a, b, pa, pb, pa - pb < border_margin || warm_up))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// The sector choice before the known line of sight existed (the filter's prior
    /// alone), kept as the reference the default path must match to the bit.
    fn choose_before(probs: &[f32; SECTOR_COUNT], prior: Option<&[f32; SECTOR_COUNT]>) -> [f32; SECTOR_COUNT] {
        let mut posterior = *probs;
        if let Some(w) = prior {
            let mut sum = 0.0;
            for (p, w) in posterior.iter_mut().zip(w) {
                *p *= w;
                sum += *p;
            }
            if sum > 0.0 {
                posterior.iter_mut().for_each(|p| *p /= sum);
            } else {
                posterior = *probs;
            }
        }
        posterior
    }

    fn random_distribution(rng: &mut SplitMix64) -> [f32; SECTOR_COUNT] {
        let mut p = [0f32; SECTOR_COUNT];
        p.iter_mut().for_each(|v| *v = (rng.normal() * 2.0).exp() as f32);
        let sum: f32 = p.iter().sum();
        p.map(|v| v / sum)
    }

    /// Without a known line of sight the posterior is the former one to the bit, with
    /// and without the filter's prior, also one that rules out every sector.
    #[test]
    fn without_a_known_line_of_sight_the_choice_is_the_former_one_to_the_bit() {
        let mut rng = SplitMix64::new(5);
        let mut posterior = [0f32; SECTOR_COUNT];
        for k in 0..200 {
            let probs = random_distribution(&mut rng);
            let mut prior = random_distribution(&mut rng).map(|v| if v < 0.02 { 0.0 } else { v });
            if k % 10 == 0 {
                prior = [0.0; SECTOR_COUNT];
            }
            for p in [None, Some(&prior)] {
                choose(&probs, None, p, &mut posterior, 0.15, false).unwrap();
                assert_eq!(posterior.map(f32::to_bits), choose_before(&probs, p).map(f32::to_bits), "case {k}");
            }
        }
    }

    /// The known sectors rule the others out; where the classifier gives them nothing
    /// they count evenly; a filter prior that rules out every sector left is ignored.
    #[test]
    fn the_known_sectors_rule_out_the_others_and_a_contrary_prior_is_ignored() {
        let ll = LatLon { lat_deg: 30.0, lon_deg: 100.0 };
        let w = known_sector_weights(AttitudeUse::Full, &ll);
        assert_eq!(w.iter().filter(|v| **v == 1.0).count(), 1);
        assert_eq!(w[ll.sector().index()], 1.0);
        let w = known_sector_weights(AttitudeUse::Pole, &ll);
        let band: Vec<usize> = (0..SECTOR_COUNT).filter(|&s| w[s] == 1.0).collect();
        assert_eq!(band, (8 * ll.sector().lat_bin() as usize..8 * ll.sector().lat_bin() as usize + 8).collect::<Vec<_>>());
        let mut posterior = [0f32; SECTOR_COUNT];
        // the classifier sure of a sector outside the band: the band's count evenly
        let mut probs = [0f32; SECTOR_COUNT];
        probs[0] = 1.0;
        let (a, _, pa, _, _) = choose(&probs, Some(&w), None, &mut posterior, 0.15, false).unwrap();
        assert!(band.contains(&a) && (pa - 0.125).abs() < 1e-6, "{a} {pa}");
        // a prior with weight only outside the band is ignored: the band's choice stands
        let probs = random_distribution(&mut SplitMix64::new(9));
        let mut prior = [0f32; SECTOR_COUNT];
        prior[0] = 1.0;
        let (a, ..) = choose(&probs, Some(&w), Some(&prior), &mut posterior, 0.15, false).unwrap();
        let best = *band.iter().max_by(|x, y| probs[**x].total_cmp(&probs[**y])).unwrap();
        assert_eq!(a, best);
    }

    /// The pole takes the latitude and keeps the nets' range and longitude; the whole
    /// attitude takes the direction and keeps the range.
    #[test]
    fn a_known_line_of_sight_replaces_only_what_it_fixes() {
        let nets = LatLon { lat_deg: -10.0, lon_deg: 200.0 }.at_range(9000.0);
        let known = Known { ll: LatLon { lat_deg: 35.0, lon_deg: 190.0 }, q: UnitQuaternion::identity() };
        let p = LatLon::of(&known_position(AttitudeUse::Pole, &nets, &known)).unwrap();
        let range = known_position(AttitudeUse::Pole, &nets, &known).norm();
        assert!((p.lat_deg - 35.0).abs() < 1e-9 && (p.lon_deg - 200.0).abs() < 1e-9 && (range - 9000.0).abs() < 1e-6, "{p:?} {range}");
        let f = known_position(AttitudeUse::Full, &nets, &known);
        let fl = LatLon::of(&f).unwrap();
        assert!((fl.lat_deg - 35.0).abs() < 1e-9 && (fl.lon_deg - 190.0).abs() < 1e-9 && (f.norm() - 9000.0).abs() < 1e-6, "{fl:?}");
        assert_eq!(known_position(AttitudeUse::None, &nets, &known), nets);
    }
}
