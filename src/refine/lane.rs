//! The onboard refinement lane (issue "Refine"): render-and-compare refinements of
//! navd's frames on a second thread, seeded by the navigation filter, their answers
//! measurements of the filter.
//!
//! Every `period_s` while the filter tracks with a per-axis sigma below
//! `max_start_sigma_fraction` of the range, the loop copies the frame into the lane's one
//! job buffer and hands it over with the filter's position, the roll prior, the shift
//! net's centre and the Sun direction. The loop never waits for the worker except where
//! configured (`wait`): `lag_frames` frames later it takes the answer if there is one,
//! else abandons the refinement (the worker stops at its next render) and counts it
//! late. So the answer enters the filter at a fixed frame of the sequence, whatever the
//! worker's speed, and the poses are the same for the same frames as long as no
//! refinement is late (with `wait`, always).
//!
//! The answer is a position at the refined frame's time; the filter has moved on by
//! `lag_frames` frames (and taken their fixes), so it is a measurement of the state moved
//! back to that time (`NavFilter::refined_update_at`). Adding the answer's correction of
//! its start to the current state instead counted the fixes between twice: through
//! navd at a one-frame lag on the 24 h arc that left the state 9 % of range off.
//!
//! One job buffer, one bounded channel each way: nothing is allocated per refinement
//! after start-up (the worker's renderer grows its buffers in a warm-up refinement).

use super::{MismatchReference, RefineConfig, RefineError, Refiner, Start};
use crate::albedo::{Albedo, AlbedoError, AlbedoMap};
use crate::estimator::frame::Frame;
use crate::filter::{FilterEstimate, FilterStatus, Gate, Measurement, NavFilter, RefinedInput};
use crate::geometry::{along_across, along_across_matrix};
use crate::imaging::GrayImage;
use crate::photometry::{PhaseTable, Photometry};
use crate::render::{RenderModel, RenderSettings, Scene};
use crate::shape::{LengthUnit, Mesh, ShapeError};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use thiserror::Error;

/// Errors of the refinement lane (start-up only: in flight a failed refinement is an
/// outcome, not an error).
#[derive(Debug, Error)]
pub enum LaneError {
    #[error("[refine] {key}: {message}")]
    Config { key: &'static str, message: String },
    #[error("[refine] shape {path}: cannot load it (give an OBJ or PLY shape model, or \"procedural\")")]
    Shape {
        path: PathBuf,
        #[source]
        source: ShapeError,
    },
    #[error("[refine] albedo {path}: cannot load it (give an equirectangular grey map, or \"\" for a uniform albedo)")]
    Albedo {
        path: PathBuf,
        #[source]
        source: AlbedoError,
    },
    #[error("[refine] the refiner")]
    Refine(#[from] RefineError),
    #[error("[refine] cannot start the refinement thread")]
    Thread(#[source] std::io::Error),
    #[error("[refine] the refinement thread ended at start-up: {0}")]
    Startup(String),
}

/// navd's `[refine]` (config/navd.toml): the lane, its assets and the search
/// (`[refine.search]`, the keys of the project config's `[refine]`; the lane runs them as
/// `RefineConfig::in_loop`: the `loop_*` thresholds and the loop's second search;
/// `bennunet eval --refine` runs the same lane).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaneConfig {
    /// Run refinements beside the loop (needs the filter on).
    pub enabled: bool,
    /// Shape model of the candidates (OBJ or PLY), relative to the directory navd
    /// resolves its paths against (its working directory), or "procedural" (the
    /// embedded asteroid).
    pub shape: String,
    /// Equirectangular albedo map, relative as `shape` ("": uniform).
    pub albedo: String,
    pub albedo_lon_offset_deg: f64,
    /// The body's mean radius, m (the albedo map's texel size; a refinement's sigma
    /// follows the body's apparent radius).
    pub body_radius_m: f64,
    /// The frames' field of view, deg (square frames; MapCam 3.97).
    pub fov_deg: f64,
    /// Frames after a refinement's frame at which its answer enters the filter (or it is
    /// abandoned as late); 0 (with `wait`): at its own frame (`bennunet eval --refine`).
    pub lag_frames: u32,
    /// Wait for the answer at `lag_frames` instead of abandoning it: replays and tests,
    /// where every refinement must count; never in flight.
    pub wait: bool,
    /// A start-up refinement from this range (m), the nearest of the mission phase: the
    /// renderer's buffers grow to their largest there, not in flight.
    pub warm_up_range_m: f64,
    /// Run the worker in the scheduler's idle class (Linux `SCHED_IDLE`): it gets a core
    /// only when the loop's threads leave it, so it cannot delay a frame there.
    pub idle_priority: bool,
    /// At most this fraction of the worker's time rendering (a pause after each
    /// render), for where the scheduler cannot keep it off the loop: an emulator's
    /// vCPUs sharing host cores, a shared memory bus; 1: no pause.
    pub max_duty: f64,
    /// Answers refined with the camera attitude held (`Known::q_bc`): their sigma
    /// is the law's times `held_along_scale` along the line of sight (the range: the
    /// body's apparent size, as for a searched pointing) and times `held_across_scale`
    /// across it (the body's place in the frame, not the surface detail, now fixes the
    /// direction: docs/refine.md "The pointing held"), plus across it the range times
    /// `attitude_sigma_deg`, the attitude system's per-axis error.
    pub held_along_scale: f64,
    pub held_across_scale: f64,
    pub attitude_sigma_deg: f64,
    pub search: RefineConfig,
    /// The candidates' renderer (the data sets' `[render]` of config/bennunet.toml).
    pub render: RenderSettings,
}

impl Default for LaneConfig {
    fn default() -> Self {
        LaneConfig {
            enabled: false,
            shape: String::new(),
            albedo: String::new(),
            albedo_lon_offset_deg: 0.0,
            body_radius_m: crate::geometry::BENNU_MEAN_RADIUS_M,
            fov_deg: 3.97,
            lag_frames: 24,
            wait: false,
            warm_up_range_m: 6000.0,
            idle_priority: true,
            max_duty: 1.0,
            // docs/refine.md "The pointing held": the image's part across ~0.02 of the law's,
            // a star tracker's few arcseconds
            held_along_scale: 1.0,
            held_across_scale: 0.02,
            attitude_sigma_deg: 0.002,
            search: RefineConfig::default(),
            render: RenderSettings::default(),
        }
    }
}

impl LaneConfig {
    pub fn validate(&self) -> Result<(), LaneError> {
        let bad = |key: &'static str, message: &str| Err(LaneError::Config { key, message: message.into() });
        if self.enabled && self.shape.is_empty() {
            return bad("shape", NO_SHAPE);
        }
        if !(self.fov_deg > 0.0 && self.fov_deg < 180.0) {
            return bad("fov_deg", "use the frames' field of view, (0, 180) deg");
        }
        if !(self.body_radius_m > 0.0 && self.body_radius_m.is_finite()) {
            return bad("body_radius_m", "use the body's mean radius, > 0 m");
        }
        if self.lag_frames > 10_000 || (self.lag_frames == 0 && !self.wait) {
            return bad("lag_frames", "use 1..=10000 frames (0 only with wait = true: the answer at its own frame)");
        }
        if !(self.warm_up_range_m > self.body_radius_m && self.warm_up_range_m.is_finite()) {
            return bad("warm_up_range_m", "use a range beyond the body's radius, m");
        }
        if !(self.max_duty > 0.0 && self.max_duty <= 1.0) {
            return bad("max_duty", "use (0, 1] (1: no pause between renders)");
        }
        for (key, v) in [("held_along_scale", self.held_along_scale), ("held_across_scale", self.held_across_scale)] {
            if !(v > 0.0 && v <= 10.0) {
                return bad(key, "use (0, 10] (1: the law as for a searched pointing)");
            }
        }
        if !(self.attitude_sigma_deg >= 0.0 && self.attitude_sigma_deg <= 1.0) {
            return bad("attitude_sigma_deg", "use [0, 1] deg, the attitude system's per-axis error");
        }
        self.search.validate().map_err(|e| LaneError::Config { key: "search", message: e.to_string() })
    }

    /// The measurement covariance (B, m^2) of a refined position at `position_m` in a
    /// frame of `size_px`, and the per-axis variance within it that a shape model unlike
    /// the frames' adds (`RefinedInput::model_m2`, m^2; 0 on the model's own frames; its
    /// share of the variance across, of the mean per-axis variance: exact where
    /// isotropic): `RefineConfig::fix_sigma_at` of the range at the body's apparent
    /// radius, the law's reference answer at mismatch `residual`; across the line of
    /// sight (the answer's own direction from the body's centre) and along it. `held`: an
    /// answer with the attitude held (`held_along_scale`, `held_across_scale`,
    /// `attitude_sigma_deg`).
    pub fn covariance(&self, position_m: &Vector3<f64>, size_px: u32, ncc: f64, residual: f64, held: bool) -> (Matrix3<f64>, f64) {
        let range = position_m.norm();
        let radius_px = (self.body_radius_m / range).atan() / (self.fov_deg.to_radians() / size_px as f64);
        let s = self.search.fix_sigma_at(radius_px, ncc, residual);
        let (ka, kx) = if held { (self.held_along_scale, self.held_across_scale) } else { (1.0, 1.0) };
        let (across, along) = (kx * range * s.across, ka * range * s.along);
        let pointing = if held { range * self.attitude_sigma_deg.to_radians() } else { 0.0 };
        let across2 = across * across + pointing * pointing;
        let c = along_across_matrix(&(position_m / range), across2, along * along);
        // the model's share is of the image's part (without an attitude, all of it: the former bits)
        let image = if held { 2.0 * across * across + along * along } else { c.trace() };
        (c, s.model_share * (image / 3.0))
    }
}

/// What `[refine] shape = ""` is told.
const NO_SHAPE: &str = "give the candidates' shape model (a path relative to navd's working directory, or \"procedural\")";

/// What the lane needs to render: the model, albedo and photometry (owned: they move to
/// the worker thread).
pub struct LaneAssets {
    model: RenderModel,
    albedo: Albedo,
    photometry: Photometry,
    table: PhaseTable,
}

impl LaneAssets {
    pub fn new(mesh: &Mesh, albedo: Albedo, photometry: Photometry) -> LaneAssets {
        let table = photometry.table();
        LaneAssets { model: RenderModel::new(mesh), albedo, photometry, table }
    }

    /// The config's shape and albedo, paths relative to `dir`.
    pub fn load(cfg: &LaneConfig, dir: &Path) -> Result<LaneAssets, LaneError> {
        if cfg.shape.is_empty() {
            return Err(LaneError::Config { key: "shape", message: NO_SHAPE.into() });
        }
        let mesh = if cfg.shape == "procedural" {
            crate::shape::procedural::generate(&crate::shape::procedural::ProceduralSpec::default())
                .map_err(|source| LaneError::Shape { path: PathBuf::from("procedural"), source })?
        } else {
            let path = dir.join(&cfg.shape);
            crate::shape::load(&path, LengthUnit::Auto).map_err(|source| LaneError::Shape { path, source })?
        };
        let albedo = if cfg.albedo.is_empty() {
            Albedo::Uniform
        } else {
            let path = dir.join(&cfg.albedo);
            Albedo::Map(AlbedoMap::load(&path, cfg.albedo_lon_offset_deg, cfg.body_radius_m).map_err(|source| LaneError::Albedo { path, source })?)
        };
        Ok(LaneAssets::new(&mesh, albedo, Photometry::default()))
    }
}

/// What became of a refinement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[repr(u8)]
pub enum LaneOutcome {
    /// Converged, inside the filter's gate: a measurement.
    Accepted = 1,
    /// Converged, beyond the filter's gate.
    Rejected = 2,
    NotConverged = 3,
    /// Not done at `lag_frames`: abandoned.
    Late = 4,
    /// The refiner failed (a degenerate start): counted, nothing applied.
    Failed = 5,
    /// The filter was re-initialised since the refinement started: dropped.
    Stale = 6,
}

impl LaneOutcome {
    pub const ALL: [LaneOutcome; 6] =
        [LaneOutcome::Accepted, LaneOutcome::Rejected, LaneOutcome::NotConverged, LaneOutcome::Late, LaneOutcome::Failed, LaneOutcome::Stale];

    /// The outcome of a wire / CSV code (None: no such code).
    pub fn from_code(code: u8) -> Option<LaneOutcome> {
        LaneOutcome::ALL.into_iter().find(|o| *o as u8 == code)
    }
}

/// The lane's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LaneCounts {
    pub started: u64,
    pub accepted: u64,
    pub rejected: u64,
    pub not_converged: u64,
    pub late: u64,
    pub failed: u64,
    pub stale: u64,
}

/// One frame's part in the lane.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LaneStep {
    /// A refinement started on this frame.
    pub started: bool,
    /// The refinement whose answer was due at this frame, and its answer (position in B,
    /// m, at its own frame's time; matches) where the refiner answered (converged or not).
    pub outcome: Option<LaneOutcome>,
    pub refined: Option<super::Refined>,
    /// What the filter made of a converged answer it compared with its state.
    pub fit: Option<AnswerFit>,
    /// Its time on the worker, us.
    pub worker_us: u64,
    /// The measurement a converged answer gave the filter (what a replay of the filter
    /// alone takes again), whatever the filter made of it.
    pub input: Option<RefinedInput>,
}

/// A converged answer against the filter (`LaneStep::fit`): the filter's measurement
/// (gate, NIS, innovation against the state moved back to the answer's frame) and the
/// answer's per-axis sigma (m) from its match, and the scale the filter put on it
/// (`refined_sigma_adapt_gain`; 1 when off), across the line of sight and along it
/// (the same unless `refined_sigma_adapt_radial`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnswerFit {
    pub measurement: Measurement,
    /// The answer's declared sigma, m: rms per axis, along its line of sight (its own
    /// direction from the body's centre) and across it per axis.
    pub sigma_m: f64,
    pub sigma_along_m: f64,
    pub sigma_across_m: f64,
    pub sigma_scale: f64,
    pub sigma_scale_radial: f64,
}

impl AnswerFit {
    /// A converged answer handed to the filter: the one way the lane and a replay of the
    /// filter alone (`eval::track::replay`) do it. The filter's measurement, and where it
    /// compared the answer, what it made of it (the scales as they were before it, the
    /// answer's declared per-axis sigma).
    pub fn apply(filter: &mut NavFilter, input: &RefinedInput) -> (Measurement, Option<AnswerFit>) {
        let (sigma_scale, sigma_scale_radial) = (filter.refined_sigma_scale(), filter.refined_sigma_scale_radial());
        let m = filter.refined_input_update(input);
        let c = &input.covariance_b;
        let (along2, across2) = along_across(c, &input.position_b.normalize());
        let (sigma_m, sigma_along_m, sigma_across_m) = ((c.trace() / 3.0).sqrt(), along2.max(0.0).sqrt(), (across2.max(0.0) / 2.0).sqrt());
        (m, (m.gate != Gate::NoFix).then_some(AnswerFit { measurement: m, sigma_m, sigma_along_m, sigma_across_m, sigma_scale, sigma_scale_radial }))
    }
}

/// What the loop knows of a frame beside its pixels (for the refinement's start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Known {
    /// The frame's time, s (any origin).
    pub time_s: f64,
    pub roll_deg: f64,
    /// The shift net's target centre, px of the frame.
    pub shift_px: [f64; 2],
    pub sun_c: Vector3<f64>,
    /// The attitude system's camera attitude q_BC (w, x, y, z, as the frame header
    /// carries it), where the pointing is a measurement (`Start::attitude_bc`, made of it
    /// only when a refinement starts).
    pub q_bc: Option<[f64; 4]>,
}

/// The one job, handed to the worker and back.
struct Job {
    frame: GrayImage,
    start: Start,
    answer: Result<super::Refined, RefineError>,
    worker_us: u64,
}

/// A job with the worker.
struct InFlight {
    frames: u32,
    /// The refined frame's time (the filter's state time then).
    t_ns: u64,
    initialisations: u64,
    abandoned: bool,
}

/// The lane: the loop's side.
pub struct RefineLane {
    cfg: LaneConfig,
    to_worker: SyncSender<Box<Job>>,
    from_worker: Receiver<Box<Job>>,
    /// The job buffer while no refinement runs.
    idle: Option<Box<Job>>,
    in_flight: Option<InFlight>,
    abandon: Arc<AtomicBool>,
    last_start_s: Option<f64>,
    counts: LaneCounts,
    /// The converged answers' mismatches: the sigma law's reference (kept across
    /// re-initialisations: it belongs to the model and the body, not to the state).
    mismatch: MismatchReference,
    /// The largest frame side the job buffer holds.
    max_side: u32,
    priority: Priority,
    #[cfg(all(test, target_os = "linux"))]
    worker_tid: i32,
    _worker: std::thread::JoinHandle<()>,
}

/// The worker's scheduling class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Priority {
    /// As the loop's threads (`idle_priority = false`).
    Normal,
    /// The idle class: a core only when nothing else wants it.
    Idle,
    /// Asked for the idle class, refused (the worker runs as `Normal`): why.
    Refused(String),
}

impl Priority {
    /// The calling thread into the idle class.
    #[cfg(target_os = "linux")]
    fn lower_this_thread() -> Priority {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: on Linux pid 0 names the calling thread only; `param` lives across
        // the call, and SCHED_IDLE takes priority 0.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
        if rc == 0 { Priority::Idle } else { Priority::Refused(std::io::Error::last_os_error().to_string()) }
    }

    #[cfg(not(target_os = "linux"))]
    fn lower_this_thread() -> Priority {
        Priority::Refused("the idle class is Linux's (SCHED_IDLE)".into())
    }
}

impl RefineLane {
    /// Starts the worker (start-up: allocation allowed), with a warm-up refinement; its
    /// frames are at most `max_side` px square.
    pub fn spawn(cfg: &LaneConfig, assets: LaneAssets, max_side: u32) -> Result<RefineLane, LaneError> {
        cfg.validate()?;
        let (to_worker, jobs) = sync_channel::<Box<Job>>(1);
        let (answers, from_worker) = sync_channel::<Box<Job>>(1);
        let abandon = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = sync_channel::<Result<Priority, String>>(1);
        let (search, render, fov, flag, warm) = (cfg.search.in_loop(), cfg.render.clone(), cfg.fov_deg, abandon.clone(), cfg.warm_up_range_m);
        let (idle, duty) = (cfg.idle_priority, cfg.max_duty);
        #[cfg(all(test, target_os = "linux"))]
        let (tid_tx, tid_rx) = sync_channel::<i32>(1);
        let worker = std::thread::Builder::new()
            .name("refine".into())
            .spawn(move || {
                let priority = if idle { Priority::lower_this_thread() } else { Priority::Normal };
                #[cfg(all(test, target_os = "linux"))]
                // SAFETY: gettid has no preconditions.
                let _ = tid_tx.send(unsafe { libc::gettid() });
                let scene = Scene { model: &assets.model, albedo: &assets.albedo, photometry: &assets.photometry, phase_table: &assets.table };
                let built = Refiner::new(&search, scene, &render, fov).map(|r| r.with_abandon(flag).with_duty(duty));
                let mut refiner = match built {
                    Ok(mut r) => match r.warm_up(&Vector3::new(warm, 0.0, 0.0)) {
                        Ok(()) => r,
                        Err(e) => {
                            let _ = ready_tx.send(Err(e.to_string()));
                            return;
                        }
                    },
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.to_string()));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok(priority));
                while let Ok(mut job) = jobs.recv() {
                    let t = std::time::Instant::now();
                    job.answer = refiner.refine(&job.frame, &job.start);
                    job.worker_us = t.elapsed().as_micros() as u64;
                    if answers.send(job).is_err() {
                        return;
                    }
                }
            })
            .map_err(LaneError::Thread)?;
        let priority = match ready_rx.recv() {
            Ok(Ok(p)) => p,
            Ok(Err(e)) => return Err(LaneError::Startup(e)),
            Err(_) => return Err(LaneError::Startup("it stopped before saying why".into())),
        };
        let side = max_side.max(16);
        let job = Box::new(Job {
            frame: GrayImage::new(side, side),
            start: Start { position_m: Vector3::zeros(), roll_deg: 0.0, shift_px: [0.0; 2], sun_c: Vector3::z(), attitude_bc: None },
            answer: Err(RefineError::Abandoned),
            worker_us: 0,
        });
        #[cfg(all(test, target_os = "linux"))]
        let worker_tid = tid_rx.recv().unwrap_or(-1);
        Ok(RefineLane {
            #[cfg(all(test, target_os = "linux"))]
            worker_tid,
            cfg: cfg.clone(),
            to_worker,
            from_worker,
            idle: Some(job),
            in_flight: None,
            abandon,
            last_start_s: None,
            counts: LaneCounts::default(),
            mismatch: MismatchReference::new(&cfg.search),
            max_side: side,
            priority,
            _worker: worker,
        })
    }

    /// The scheduling class the worker runs in (`idle_priority`).
    pub fn priority(&self) -> &Priority {
        &self.priority
    }

    pub fn counts(&self) -> LaneCounts {
        self.counts
    }

    /// A new camera run: the next tracked frame may start a refinement at once (one in
    /// flight finishes as before; its answer is dropped if the filter re-initialised).
    pub fn restart(&mut self) {
        self.last_start_s = None;
    }

    /// The candidates' field of view, deg.
    pub fn fov_deg(&self) -> f64 {
        self.cfg.fov_deg
    }

    /// Whether a frame at `time_s` with the filter's state `e` starts a refinement.
    fn due(&self, time_s: f64, e: &FilterEstimate) -> bool {
        if self.in_flight.is_some() || self.idle.is_none() || e.status != FilterStatus::Tracking {
            return false;
        }
        if self.last_start_s.is_some_and(|t| time_s - t < self.cfg.search.period_s && time_s >= t) {
            return false;
        }
        let sigma = (e.covariance_b.fixed_view::<3, 3>(0, 0).trace() / 3.0).max(0.0).sqrt();
        sigma <= self.cfg.search.max_start_sigma_fraction * e.position_b.norm()
    }

    /// One frame, after the filter's update with its fix: the answer due at this frame
    /// enters the filter (or is abandoned), then a refinement of `frame` (the estimator's,
    /// checked) starts when due; `known` None: this frame cannot be refined (refused, no
    /// pose, no Sun or roll). The frame's pixels are copied (`Frame::value`, the
    /// estimator's rule) only when a refinement starts.
    pub fn step(&mut self, filter: &mut NavFilter, known: Option<&Known>, frame: &Frame) -> LaneStep {
        let mut out = LaneStep::default();
        if let Some(f) = self.in_flight.as_mut() {
            f.frames += 1;
            if f.frames >= self.cfg.lag_frames || f.abandoned {
                self.collect(filter, &mut out);
            }
        }
        // the one frame-size check (square, within the job buffer), and the refiner's least side
        let side = frame.width;
        let Some(k) = known.filter(|_| frame.check(self.max_side).is_ok() && side >= 16) else { return out };
        let e = filter.estimate();
        if !self.due(k.time_s, &e) {
            return out;
        }
        let Some(mut job) = self.idle.take() else { return out };
        job.frame.width = side;
        job.frame.height = side;
        // within the capacity of max_side^2: no allocation
        job.frame.data.resize((side * side) as usize, 0.0);
        for (i, d) in job.frame.data.iter_mut().enumerate() {
            *d = frame.value(i as u32 % side, i as u32 / side);
        }
        let attitude_bc = k.q_bc.map(|q| crate::attitude::quaternion_wxyz(q).to_rotation_matrix());
        job.start = Start { position_m: e.position_b, roll_deg: k.roll_deg, shift_px: k.shift_px, sun_c: k.sun_c, attitude_bc };
        self.abandon.store(false, Ordering::Relaxed);
        match self.to_worker.try_send(job) {
            Ok(()) => {
                self.in_flight =
                    Some(InFlight { frames: 0, t_ns: filter.time_ns(), initialisations: filter.counts().initialisations, abandoned: false });
                self.last_start_s = Some(k.time_s);
                self.counts.started += 1;
                out.started = true;
                if self.cfg.lag_frames == 0 {
                    self.collect(filter, &mut out);
                }
            }
            // the worker is gone (it cannot be busy: the one job was here)
            Err(std::sync::mpsc::TrySendError::Full(job)) | Err(std::sync::mpsc::TrySendError::Disconnected(job)) => {
                self.idle = Some(job);
                self.counts.failed += 1;
            }
        }
        out
    }

    /// The answer due now: applied, or the refinement abandoned (its job comes back
    /// later and is dropped).
    fn collect(&mut self, filter: &mut NavFilter, out: &mut LaneStep) {
        let Some(f) = self.in_flight.as_mut() else { return };
        let got =
            if self.cfg.wait && !f.abandoned { self.from_worker.recv().map_err(|_| TryRecvError::Disconnected) } else { self.from_worker.try_recv() };
        match got {
            Ok(mut job) => {
                let f = self.in_flight.take();
                let answer = std::mem::replace(&mut job.answer, Err(RefineError::Abandoned));
                out.worker_us = job.worker_us;
                let side = job.frame.width;
                let held = job.start.attitude_bc.is_some();
                self.idle = Some(job);
                let Some(f) = f else { return };
                if f.abandoned {
                    // a late answer: already counted
                    return;
                }
                if let Ok(a) = &answer {
                    out.refined = Some(*a);
                }
                let outcome = match answer {
                    _ if filter.counts().initialisations != f.initialisations || filter.status() != FilterStatus::Tracking => LaneOutcome::Stale,
                    Ok(a) if a.converged => {
                        let z = Vector3::from(a.position_m);
                        // the reference from the answers before this one, then this one joins them
                        let residual = self.mismatch.residual();
                        let (r, model) = self.cfg.covariance(&z, side, a.ncc, residual, held);
                        self.mismatch.push(a.ncc);
                        // a position at its own frame's time, the filter's state moved back to it
                        let input = RefinedInput { position_b: z, covariance_b: r, model_m2: model, at_ns: f.t_ns };
                        out.input = Some(input);
                        let (m, fit) = AnswerFit::apply(filter, &input);
                        out.fit = fit;
                        if m.gate == Gate::Accepted { LaneOutcome::Accepted } else { LaneOutcome::Rejected }
                    }
                    Ok(_) => LaneOutcome::NotConverged,
                    Err(_) => LaneOutcome::Failed,
                };
                self.count(outcome);
                out.outcome = Some(outcome);
            }
            Err(TryRecvError::Empty) => {
                if !f.abandoned {
                    f.abandoned = true;
                    self.abandon.store(true, Ordering::Relaxed);
                    self.count(LaneOutcome::Late);
                    out.outcome = Some(LaneOutcome::Late);
                }
            }
            Err(TryRecvError::Disconnected) => {
                // the worker ended (it cannot panic on data: a refinement error is an
                // answer); no more refinements
                if !f.abandoned {
                    self.count(LaneOutcome::Failed);
                    out.outcome = Some(LaneOutcome::Failed);
                }
                self.in_flight = None;
            }
        }
    }

    fn count(&mut self, o: LaneOutcome) {
        let c = &mut self.counts;
        match o {
            LaneOutcome::Accepted => c.accepted += 1,
            LaneOutcome::Rejected => c.rejected += 1,
            LaneOutcome::NotConverged => c.not_converged += 1,
            LaneOutcome::Late => c.late += 1,
            LaneOutcome::Failed => c.failed += 1,
            LaneOutcome::Stale => c.stale += 1,
        }
    }
}

/// The lane's test scene, shared with the eval's tests of it.
#[cfg(test)]
pub(crate) mod fixtures {
    use super::*;
    use crate::attitude::{Pointing, attitude};
    use crate::camera::{Camera, CameraPreset};
    use crate::filter::{FilterConfig, Fix};
    use crate::geometry::LatLon;
    use crate::render::{Renderer, View};
    use crate::shape::procedural::{ProceduralSpec, generate};

    /// The embedded asteroid (with its albedo map), a 224 px MapCam frame of it at a
    /// known pose (16-bit words, as a camera gives them), the truth and what is known
    /// onboard of it.
    pub(crate) fn scene_and_frame() -> (LaneAssets, Vec<u16>, Vector3<f64>, Known) {
        let spec = ProceduralSpec { subdivisions: 5, ..ProceduralSpec::default() };
        let mesh = generate(&spec).unwrap();
        let albedo = Albedo::Map(AlbedoMap::procedural(spec.seed, 512, crate::geometry::BENNU_MEAN_RADIUS_M));
        let assets = LaneAssets::new(&mesh, albedo, Photometry::default());
        let cam = Camera::from_preset(CameraPreset::MapCam, 224).unwrap();
        let r = LatLon { lat_deg: -20.0, lon_deg: 40.0 }.at_range(8000.0);
        let p = Pointing { roll_deg: -15.0, shift_px: [-5.0, 3.0] };
        let att = attitude(&r, &p, &cam).unwrap();
        let sun_b = LatLon { lat_deg: -5.0, lon_deg: 70.0 }.unit_vector();
        let v = View { camera: cam, position_b: r, attitude_bc: att, sun_b, brightness: 1.0 };
        let scene = Scene { model: &assets.model, albedo: &assets.albedo, photometry: &assets.photometry, phase_table: &assets.table };
        let img = Renderer::new().render(&scene, &v, &RenderSettings::default()).unwrap().image.to_u16();
        let known = Known { time_s: 0.0, roll_deg: p.roll_deg, shift_px: p.shift_px, sun_c: att.inverse() * sun_b, q_bc: None };
        (assets, img, r, known)
    }

    /// A filter tracking 3 % of range off the truth (five fixes sharing that error).
    pub(crate) fn filter_off(truth: &Vector3<f64>) -> NavFilter {
        let fcfg = FilterConfig { fix_sigma_fraction: 0.03, fix_bias_fraction: 0.03, ..FilterConfig::default() };
        let mut filter = NavFilter::new(&fcfg, None).unwrap();
        let off = truth.normalize().cross(&Vector3::z()).normalize() * 0.03 * truth.norm();
        for k in 0..fcfg.init_fixes as u64 {
            filter.time_update(k);
            filter.measurement_update(Some(&Fix { position_b: truth + off, sector: 0, confidence: 1.0 }));
        }
        assert_eq!(filter.status(), FilterStatus::Tracking);
        filter
    }
}

#[cfg(test)]
mod tests {
    use super::fixtures::{filter_off, scene_and_frame};
    use super::*;
    use crate::camera::CameraPreset;
    use crate::filter::FilterConfig;

    /// At the loop's priority: beside the other tests an idle-class worker waits for them
    /// (the idle class has a test of its own).
    fn lane_config(lag_frames: u32, wait: bool) -> LaneConfig {
        LaneConfig {
            enabled: true,
            shape: "procedural".into(),
            fov_deg: CameraPreset::MapCam.fov_deg(),
            lag_frames,
            wait,
            idle_priority: false,
            ..LaneConfig::default()
        }
    }

    /// Frames after the refined one: propagated a millisecond each, no fix.
    fn run(lane: &mut RefineLane, filter: &mut NavFilter, img: &[u16], known: &Known, frames: u64) -> Vec<LaneStep> {
        (0..frames)
            .map(|k| {
                filter.time_update(10 + k * 1_000_000);
                filter.measurement_update(None);
                let kn = Known { time_s: known.time_s + k as f64 * 1e-3, ..*known };
                lane.step(filter, Some(&kn), &Frame::u16(224, 224, img))
            })
            .collect()
    }

    #[test]
    fn the_answer_enters_the_filter_at_its_lag_and_pulls_the_state_to_the_frame() {
        let (assets, img, truth, known) = scene_and_frame();
        let mut filter = filter_off(&truth);
        let before = (filter.estimate().position_b - truth).norm() / truth.norm();
        let mut lane = RefineLane::spawn(&lane_config(3, true), assets, 256).unwrap();
        let steps = run(&mut lane, &mut filter, &img, &known, 5);
        assert!(steps[0].started && steps[0].outcome.is_none(), "{:?}", steps[0]);
        assert!(steps[1..3].iter().all(|s| s.outcome.is_none() && !s.started), "nothing due before the lag: {steps:?}");
        assert_eq!(steps[3].outcome, Some(LaneOutcome::Accepted), "{:?}", steps[3]);
        // the loop's second search is `loop_verify_offset_pct`'s (3 % by default), whatever
        // the ground keys' `verify_offset_pct` says: two searches, each within its renders
        let cfg = lane_config(3, true);
        assert!(cfg.search.loop_verify_offset_pct > 0.0);
        let answer = steps[3].refined.expect("the answer");
        assert!(answer.verify_pct.is_some() && answer.renders <= 2 * cfg.search.max_renders, "{answer:?}");
        let one = LaneConfig { search: RefineConfig { loop_verify_offset_pct: 0.0, verify_offset_pct: 3.0, ..cfg.search.clone() }, ..cfg.clone() };
        assert_eq!(one.search.in_loop().verify_offset_pct, 0.0, "0: one search a refinement");
        // the next frames are within period_s: no second refinement
        assert!(!steps[4].started);
        let after = (filter.estimate().position_b - truth).norm() / truth.norm();
        assert!(before > 0.025 && after < 0.01, "state {:.2} % of range off before, {:.2} % after", 100.0 * before, 100.0 * after);
        assert_eq!(lane.counts(), LaneCounts { started: 1, accepted: 1, ..LaneCounts::default() });
    }

    #[test]
    fn an_answer_s_sigma_takes_its_reference_from_the_answers_before_it() {
        let (assets, img, truth, known) = scene_and_frame();
        // a reference floor below any answer's mismatch, so that the answers set it
        let mut cfg = lane_config(2, true);
        cfg.search.fix_sigma_residual = 1e-7;
        let mut lane = RefineLane::spawn(&cfg, assets, 224).unwrap();
        let mut answers = Vec::new();
        for _ in 0..5 {
            // a fresh state each time (the frames' clock starts again); the lane keeps the
            // answers' mismatches, which belong to the model, not to the state
            let mut filter = filter_off(&truth);
            lane.restart();
            let steps = run(&mut lane, &mut filter, &img, &known, 3);
            let step = steps.iter().find(|s| s.outcome.is_some()).expect("an answer within the lag");
            let (a, fit) = (step.refined.expect("answered"), step.fit.expect("compared with the state"));
            answers.push((a, fit.sigma_m));
        }
        assert!(answers.iter().all(|(a, _)| a.converged && 1.0 - a.ncc > 1e-6), "{answers:?}");
        // the first four answers' sigmas use the floor; the fifth the lower quartile of the
        // four mismatches before it (numpy's interpolation, by hand)
        let sigma_at = |a: &crate::refine::Refined, reference: f64| {
            (cfg.covariance(&Vector3::from(a.position_m), 224, a.ncc, reference, false).0.trace() / 3.0).sqrt()
        };
        for (a, sigma) in &answers[..4] {
            assert!((sigma - sigma_at(a, 0.0)).abs() <= 1e-9 * sigma, "{sigma} against the floor's {}", sigma_at(a, 0.0));
        }
        let mut m: Vec<f64> = answers[..4].iter().map(|(a, _)| 1.0 - a.ncc).collect();
        m.sort_by(f64::total_cmp);
        let quartile = m[0] + 0.75 * (m[1] - m[0]);
        let (fifth, sigma) = &answers[4];
        assert!((sigma - sigma_at(fifth, quartile)).abs() <= 1e-9 * sigma, "{sigma} against {}", sigma_at(fifth, quartile));
        // far below the floor's law, which takes the model's own mismatch for the answer's
        assert!(*sigma < 0.1 * sigma_at(fifth, 0.0), "{sigma} against the floor's {}", sigma_at(fifth, 0.0));
    }

    #[test]
    fn the_same_frames_give_the_same_bits() {
        let (assets, img, truth, known) = scene_and_frame();
        let mut lane = RefineLane::spawn(&lane_config(2, true), assets, 224).unwrap();
        let mut states = Vec::new();
        for _ in 0..2 {
            let mut filter = filter_off(&truth);
            lane.restart();
            run(&mut lane, &mut filter, &img, &known, 3);
            let e = filter.estimate();
            states.push((e.position_b, e.velocity_b, e.covariance_b));
        }
        assert_eq!(lane.counts().accepted, 2);
        assert_eq!(states[0], states[1], "bit-identical states from the same frames");
    }

    #[test]
    fn a_late_answer_is_abandoned_and_the_lane_recovers() {
        let (assets, img, truth, known) = scene_and_frame();
        let mut filter = filter_off(&truth);
        let mut lane = RefineLane::spawn(&lane_config(1, false), assets, 224).unwrap();
        let mut alone = filter.clone();
        // the next frame comes at once: a refinement (hundreds of renders) is not done
        let steps = run(&mut lane, &mut filter, &img, &known, 2);
        assert!(steps[0].started);
        assert_eq!(steps[1].outcome, Some(LaneOutcome::Late));
        for k in 0..2u64 {
            alone.time_update(10 + k * 1_000_000);
            alone.measurement_update(None);
        }
        assert_eq!(filter.estimate(), alone.estimate(), "an abandoned refinement changes nothing");
        // the worker stops at its next render and hands the job back; a frame after
        // period_s then starts a new refinement
        let later = Known { time_s: known.time_s + 2.0 * lane.cfg.search.period_s, ..known };
        let mut started = false;
        for _ in 0..200 {
            std::thread::sleep(std::time::Duration::from_millis(20));
            if lane.step(&mut filter, Some(&later), &Frame::u16(224, 224, &img)).started {
                started = true;
                break;
            }
        }
        assert!(started, "the lane started again: {:?}", lane.counts());
        assert_eq!(lane.counts().late, 1);
    }

    #[test]
    fn a_frame_that_cannot_be_refined_starts_nothing() {
        let (assets, img, truth, known) = scene_and_frame();
        let mut filter = filter_off(&truth);
        let mut lane = RefineLane::spawn(&lane_config(1, true), assets, 224).unwrap();
        // no Sun or roll (None), a frame larger than the buffer, a frame too small
        assert!(!lane.step(&mut filter, None, &Frame::u16(224, 224, &img)).started);
        assert!(!lane.step(&mut filter, Some(&known), &Frame::u16(512, 512, &img)).started);
        assert!(!lane.step(&mut filter, Some(&known), &Frame::u16(8, 8, &img)).started);
        // a state not tracking
        let mut cold = NavFilter::new(&FilterConfig::default(), None).unwrap();
        assert!(!lane.step(&mut cold, Some(&known), &Frame::u16(224, 224, &img)).started);
        assert_eq!(lane.counts(), LaneCounts::default());
    }

    /// The scheduling policy of thread `tid` of this process, as the kernel reports it
    /// (field 41 of /proc/self/task/TID/stat; SCHED_IDLE is 5).
    #[cfg(target_os = "linux")]
    fn policy_of(tid: i32) -> i64 {
        let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).unwrap();
        // the name in parentheses may hold spaces: count the fields after it
        let after = &stat[stat.rfind(')').unwrap() + 2..];
        after.split(' ').nth(41 - 3).unwrap().parse().unwrap()
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn the_worker_runs_in_the_idle_class_and_a_paused_one_gives_the_same_answer() {
        let (assets, img, truth, known) = scene_and_frame();
        let mut lane = RefineLane::spawn(&LaneConfig { max_duty: 0.5, idle_priority: true, ..lane_config(2, true) }, assets, 224).unwrap();
        assert_eq!(lane.priority(), &Priority::Idle);
        assert_eq!(policy_of(lane.worker_tid), libc::SCHED_IDLE as i64, "the kernel has the worker in the idle class");
        let mut paused = filter_off(&truth);
        run(&mut lane, &mut paused, &img, &known, 3);
        let (assets, ..) = scene_and_frame();
        let mut normal = RefineLane::spawn(&lane_config(2, true), assets, 224).unwrap();
        assert_eq!(normal.priority(), &Priority::Normal);
        assert_eq!(policy_of(normal.worker_tid), libc::SCHED_OTHER as i64);
        let mut full = filter_off(&truth);
        run(&mut normal, &mut full, &img, &known, 3);
        assert_eq!((lane.counts().accepted, normal.counts().accepted), (1, 1));
        assert_eq!(paused.estimate(), full.estimate(), "the pause changes when the answer comes, not what it is");
    }

    #[test]
    fn the_covariance_follows_the_apparent_size_and_the_match_down_to_its_floor() {
        let search = RefineConfig {
            fix_sigma_px: 0.5,
            fix_sigma_radius_px: 70.0,
            fix_sigma_exponent: 2.0,
            fix_sigma_residual: 0.002,
            fix_sigma_residual_exponent: 1.5,
            fix_sigma_min_px: 0.1,
            fix_sigma_along_ratio: 0.25,
            ..RefineConfig::default()
        };
        let cfg = LaneConfig { search, ..LaneConfig::default() };
        // the range at which the body's apparent radius is r px of a 224 px frame
        let at = |r: f64| cfg.body_radius_m / (r * cfg.fov_deg.to_radians() / 224.0).tan();
        // (r px, ncc, the per-axis sigma across the line of sight in px of r, by hand)
        for (r, ncc, px) in [
            (70.0, 0.998, 0.5),
            (50.0, 0.998, 0.5 * 1.4 * 1.4),
            (70.0, 0.992, 0.5 * 8.0), // 4x the mismatch: 4^1.5
            (120.0, 0.9995, 0.1),     // 0.5 (7/12)^2 (1/4)^1.5 = 0.02: the floor
        ] {
            let range = at(r);
            // the line of sight along +y: x and z across it
            let (c, model) = cfg.covariance(&Vector3::new(0.0, range, 0.0), 224, ncc, 0.0, false);
            let (across, along) = (c[(0, 0)].sqrt(), c[(1, 1)].sqrt());
            assert!((across - px / r * range).abs() < 1e-6 * range, "r {r}, ncc {ncc}: sigma {across} m, want {px} px of r");
            assert!((along - 0.25 * across).abs() < 1e-9 * range, "r {r}: along {along} m, want a quarter of {across}");
            assert_eq!((c[(2, 2)], c[(0, 1)], c[(0, 2)], c[(1, 2)], model), (c[(0, 0)], 0.0, 0.0, 0.0, 0.0));
        }
        // any line of sight: its eigenvalues, the direction the along one's
        let z = Vector3::new(3000.0, -5000.0, 7000.0);
        let (c, _) = cfg.covariance(&z, 224, 0.998, 0.0, false);
        let u = z / z.norm();
        let across = c * Vector3::new(7.0, 0.0, -3.0); // a vector across z
        assert!((c * u - u * (u.transpose() * c * u)[0]).norm() < 1e-9 * c.norm() && across.dot(&u).abs() < 1e-9 * c.norm());
        assert!(((u.transpose() * c * u)[0] - 0.0625 * (c.trace() - (u.transpose() * c * u)[0]) / 2.0).abs() < 1e-9 * c.norm());
    }

    #[test]
    fn a_held_answer_declares_the_law_scaled_and_the_attitude_s_error_across() {
        let free = LaneConfig::default();
        let held = LaneConfig { held_along_scale: 0.5, held_across_scale: 0.25, attitude_sigma_deg: 0.01, ..LaneConfig::default() };
        let z = Vector3::new(0.0, 12_000.0, 0.0);
        let (c0, m0) = free.covariance(&z, 224, 0.99, 0.004, false);
        // without an attitude the two keys change nothing
        assert_eq!(held.covariance(&z, 224, 0.99, 0.004, false), (c0, m0));
        let (c, m) = held.covariance(&z, 224, 0.99, 0.004, true);
        // along +y: half the law's sigma; across (x, z): a quarter of the law's, and 12 km x 0.01 deg
        let att = 12_000.0 * 0.01f64.to_radians();
        assert!((c[(1, 1)].sqrt() - 0.5 * c0[(1, 1)].sqrt()).abs() < 1e-9, "{c} against {c0}");
        for i in [0, 2] {
            let want = (c0[(i, i)] / 16.0 + att * att).sqrt();
            assert!((c[(i, i)].sqrt() - want).abs() < 1e-9, "axis {i}: {} m, want {want} m", c[(i, i)].sqrt());
        }
        // the model's share is of the image's part only: (2 / 16 + 1 / 4) / 3 of the free
        // answer's (an isotropic law: the default along ratio 1)
        assert!((m - m0 * (2.0 / 16.0 + 0.25) / 3.0).abs() <= 1e-9 * m0.max(1e-12), "{m} against {m0}");
        assert!(LaneConfig { held_along_scale: 0.0, ..LaneConfig::default() }.validate().unwrap_err().to_string().contains("held_along_scale"));
        assert!(LaneConfig { held_across_scale: 11.0, ..LaneConfig::default() }.validate().unwrap_err().to_string().contains("held_across_scale"));
        assert!(LaneConfig { attitude_sigma_deg: -1.0, ..LaneConfig::default() }.validate().unwrap_err().to_string().contains("attitude_sigma_deg"));
    }

    #[test]
    fn the_model_s_part_of_an_answer_s_variance_is_what_its_exponent_adds() {
        // the same answer with the model's factor off (exponent 0) has the variance that
        // is left when the model's share is taken out; at or below the configured
        // reference there is no share, and 4x the reference at exponent 0.5 doubles the
        // sigma: a share of 3/4. With the model's own law twice the answer's
        // (`fix_sigma_model_px`), its part is 4x: (1 + 3 x 4) the own variance, by hand
        let cfg = LaneConfig::default();
        let flat = LaneConfig { search: RefineConfig { fix_sigma_model_exponent: 0.0, ..cfg.search.clone() }, ..cfg.clone() };
        let twice = LaneConfig { search: RefineConfig { fix_sigma_model_px: 2.0 * cfg.search.fix_sigma_px, ..cfg.search.clone() }, ..cfg.clone() };
        let floor = cfg.search.fix_sigma_residual;
        let z = Vector3::new(0.0, 9000.0, 0.0);
        for (residual, share) in [(0.0, 0.0), (floor, 0.0), (4.0 * floor, 0.75), (15.0 * floor, 1.0 - 1.0 / 15.0)] {
            let ((full, model), (own, none)) = (cfg.covariance(&z, 224, 0.97, residual, false), flat.covariance(&z, 224, 0.97, residual, false));
            let got = model / (full.trace() / 3.0);
            assert!((got - share).abs() < 1e-12 && none == 0.0, "reference {residual}: share {got}, want {share}");
            assert!((full * (1.0 - share) - own).norm() < 1e-9 * own.norm(), "reference {residual}: {full} m^2 less its share is not {own}");
            let f2 = 1.0 / (1.0 - share);
            let (more, _) = twice.covariance(&z, 224, 0.97, residual, false);
            assert!((more - own * (1.0 + 4.0 * (f2 - 1.0))).norm() < 1e-9 * more.norm(), "reference {residual}: {more} against {own}");
        }
    }

    #[test]
    fn configs_that_cannot_run_are_refused_with_the_key() {
        let duty = LaneConfig { max_duty: 0.0, ..LaneConfig::default() };
        assert!(matches!(duty.validate(), Err(LaneError::Config { key: "max_duty", .. })));
        let no_shape = LaneConfig { enabled: true, ..LaneConfig::default() };
        assert!(matches!(LaneAssets::load(&no_shape, Path::new(".")), Err(LaneError::Config { key: "shape", .. })));
        let lag = LaneConfig { lag_frames: 0, ..LaneConfig::default() };
        assert!(matches!(lag.validate(), Err(LaneError::Config { key: "lag_frames", .. })));
        // the ground keys' second search is no error: the lane runs the loop's settings
        let twice = LaneConfig { search: RefineConfig { verify_offset_pct: 3.0, ..LaneConfig::default().search }, ..LaneConfig::default() };
        assert!(twice.validate().is_ok() && twice.search.in_loop().verify_offset_pct == twice.search.loop_verify_offset_pct);
        let agree = LaneConfig { search: RefineConfig { loop_verify_offset_pct: 0.5, ..LaneConfig::default().search }, ..LaneConfig::default() };
        assert!(matches!(agree.validate(), Err(LaneError::Config { key: "search", .. })), "an offset below twice verify_agree_pct");
        assert!(LaneConfig::default().validate().is_ok());
        let missing = LaneConfig { enabled: true, shape: "no/such/model.obj".into(), ..LaneConfig::default() };
        let e = LaneAssets::load(&missing, Path::new("/nonexistent")).err().expect("a missing shape model is an error");
        assert!(e.to_string().contains("no/such/model.obj"), "{e}");
    }
}
