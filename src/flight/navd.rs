//! navd: the flight loop. Wait for a frame (event-driven), take the newest, check it,
//! run the estimator on the pixels in shared memory, publish the pose, account; a
//! heartbeat at a fixed period. One thread, fixed order, bounded buffers; the same
//! frame sequence gives bit-identical poses whatever the timing (`Processor` is the
//! pure part, used in-process by the tests).

use super::messages::{FrameHeader, HealthMessage, MESSAGE_FORMAT, PoseMessage, flags, scan_pixels};
use super::services::{self, FramePort, PosePort, ServiceConfig, ServiceError};
use super::telemetry::{self, Record, TelemetryError};
use crate::estimator::frame::{Frame, FrameFault};
use crate::estimator::{Estimator, EstimatorConfig, EstimatorError, Status};
use crate::filter::Navigation;
use crate::refine::lane::{Known, LaneAssets, LaneConfig, LaneCounts, RefineLane};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum NavdError {
    #[error("cannot read navd config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("navd config {path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error(transparent)]
    Estimator(#[from] EstimatorError),
    #[error("navd config: {0}")]
    Filter(#[from] crate::filter::FilterError),
    #[error("navd config {path}: the refinement lane")]
    Refine {
        path: PathBuf,
        #[source]
        source: Box<crate::refine::lane::LaneError>,
    },
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    #[error("cannot install navd's SIGTERM/SIGINT handler")]
    Signal(#[source] std::io::Error),
    #[error("another navd already serves frame service '{service}' (it holds {lock}); stop it first, or give this one other [services] names")]
    AlreadyRunning { service: String, lock: PathBuf },
    #[error("cannot create navd's instance lock {lock}")]
    Lock {
        lock: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// navd's stop request: set by SIGTERM or SIGINT, and by nothing else (SIGCONT, which
/// systemd sends right after SIGTERM, cannot clear it).
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Registers the handlers (once, at start-up).
    pub fn install() -> Result<StopFlag, NavdError> {
        let f = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            signal_hook::flag::register(sig, f.clone()).map_err(NavdError::Signal)?;
        }
        Ok(StopFlag(f))
    }

    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Longest wait between two checks of the stop request, whatever the heartbeat period.
const STOP_CHECK: Duration = Duration::from_millis(100);
/// A forward jump of the frame sequence beyond this many frames (a day at 12 frames/s) is
/// a camera restart or a corrupted counter, not frames lost.
pub const MAX_SEQUENCE_GAP: u64 = 1 << 20;

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    Human,
    Json,
}

/// Most cameras one navd serves (an estimator each).
pub const MAX_CAMERAS: usize = 4;

/// One `[[cameras]]` entry of config/navd.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraEntry {
    /// The frame header's `camera_id` (the replay's: `CameraPreset::id`, MapCam 1,
    /// SamCam 2, 2xSamCam 3).
    pub id: u32,
    /// For logs.
    pub name: String,
    /// Field of view across the frame width (deg).
    pub fov_deg: f64,
    /// The bundle this camera's frames go through (a path resolved as `models` is);
    /// absent: `models`. The filter keeps `models`' per-sector residuals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub models: Option<String>,
}

/// config/navd.toml.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavdConfig {
    /// Model bundle directory.
    pub models: String,
    /// Processing deadline per frame, ms (83 = 12 frames/s).
    pub deadline_ms: f64,
    /// Heartbeat period, ms; also the longest wait between stop-request checks.
    pub heartbeat_ms: u64,
    /// Telemetry file ("" = none).
    pub telemetry: String,
    pub log_format: LogFormat,
    /// tracing filter (e.g. "info", "debug" for per-frame lines); RUST_LOG overrides.
    pub log_level: String,
    pub node_name: String,
    pub services: ServiceConfig,
    pub estimator: EstimatorConfig,
    /// The cameras navd serves, by the frame header's camera id, each through an
    /// estimator of its field of view and the entry's bundle (`models` where it names
    /// none: a trunk bundle's de-scale makes its nets blind to the scale, docs/models.md
    /// "One bundle, three cameras"). Empty: one camera, `[estimator] fov_deg`, whatever
    /// id a frame carries.
    pub cameras: Vec<CameraEntry>,
    pub filter: crate::filter::FilterConfig,
    /// The onboard refinement lane (off unless `enabled`; needs the filter).
    pub refine: LaneConfig,
}

impl Default for NavdConfig {
    fn default() -> Self {
        NavdConfig {
            models: "models/trunk".into(),
            deadline_ms: 83.0,
            heartbeat_ms: 500,
            telemetry: "out/navd/telemetry.bin".into(),
            log_format: LogFormat::Human,
            log_level: "info,tract_linalg=warn".into(),
            node_name: "navd".into(),
            services: ServiceConfig::default(),
            estimator: EstimatorConfig::default(),
            cameras: Vec::new(),
            filter: crate::filter::FilterConfig::default(),
            refine: LaneConfig::default(),
        }
    }
}

impl NavdConfig {
    /// The bundle `camera`'s frames go through: its own, else `models`.
    pub fn bundle_of<'a>(&'a self, camera: &'a CameraEntry) -> &'a str {
        camera.models.as_deref().unwrap_or(&self.models)
    }

    /// The `[[cameras]]` entry that serves a camera of header id `id`, or (no id, or no
    /// entry of it: labels of an older set) of that field of view; None: none listed.
    pub fn camera_entry(&self, id: Option<u32>, fov_deg: f64) -> Option<&CameraEntry> {
        let by_id = id.and_then(|id| self.cameras.iter().find(|c| c.id == id));
        by_id.or_else(|| self.cameras.iter().find(|c| crate::camera::same_fov(c.fov_deg, fov_deg)))
    }

    /// Reads and validates a config; errors name the file and the key.
    pub fn load(path: &Path) -> Result<NavdConfig, NavdError> {
        NavdConfig::load_with(path, &[])
    }

    /// ... with `KEY=VALUE` overrides applied to its TOML first ([`crate::overrides`]:
    /// `filter.refined_bias_share=0.1`), validated with them.
    pub fn load_with(path: &Path, sets: &[String]) -> Result<NavdConfig, NavdError> {
        let bad = |message: String| NavdError::Config { path: path.to_path_buf(), message };
        let text = std::fs::read_to_string(path).map_err(|source| NavdError::Read { path: path.to_path_buf(), source })?;
        let mut table: toml::Table = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        crate::overrides::apply(&mut table, sets).map_err(bad)?;
        let c: NavdConfig = toml::Value::Table(table).try_into().map_err(|e: toml::de::Error| bad(e.to_string()))?;
        c.validate(path)?;
        Ok(c)
    }

    pub fn validate(&self, path: &Path) -> Result<(), NavdError> {
        let bad = |key: &str, m: &str| Err(NavdError::Config { path: path.to_path_buf(), message: format!("key '{key}': {m}") });
        if !(self.deadline_ms > 0.0 && self.deadline_ms < 60_000.0) {
            return bad("deadline_ms", "must be in (0, 60000)");
        }
        if self.heartbeat_ms == 0 || self.heartbeat_ms > 60_000 {
            return bad("heartbeat_ms", "must be in 1..=60000");
        }
        let s = &self.services;
        if s.frame_buffer == 0 || s.frame_buffer > 64 {
            return bad("services.frame_buffer", "must be in 1..=64 (each slot holds a 2 MiB frame)");
        }
        // Each quota sizes shared memory iceoryx2 makes at start-up: bounded so that a
        // typo cannot fill /dev/shm.
        if !(1..=4096).contains(&s.pose_buffer) {
            return bad("services.pose_buffer", "must be in 1..=4096");
        }
        if !(1..=16).contains(&s.max_publishers) {
            return bad("services.max_publishers", "must be in 1..=16");
        }
        if !(1..=16).contains(&s.max_subscribers) {
            return bad("services.max_subscribers", "must be in 1..=16");
        }
        if !(2..=64).contains(&s.max_nodes) {
            return bad("services.max_nodes", "must be in 2..=64");
        }
        self.estimator.validate().map_err(|e| NavdError::Config { path: path.to_path_buf(), message: format!("[estimator] {e}") })?;
        if self.cameras.len() > MAX_CAMERAS {
            return bad("cameras", &format!("{} cameras, at most {MAX_CAMERAS} (an estimator each)", self.cameras.len()));
        }
        for (k, c) in self.cameras.iter().enumerate() {
            if c.models.as_deref().is_some_and(|m| m.trim().is_empty()) {
                return bad("cameras.models", &format!("camera {} ('{}'): an empty bundle path (leave the key out for `models`)", c.id, c.name));
            }
            if self.cameras[..k].iter().any(|o| o.id == c.id) {
                return bad("cameras.id", &format!("camera id {} twice: each id names one camera", c.id));
            }
            if !(c.fov_deg > 0.0 && c.fov_deg < 170.0) {
                return bad("cameras.fov_deg", &format!("camera {} ('{}'): {} deg, must be in (0, 170)", c.id, c.name, c.fov_deg));
            }
        }
        self.filter.validate().map_err(|e| NavdError::Config { path: path.to_path_buf(), message: e.to_string() })?;
        if self.refine.enabled && !self.filter.enabled {
            return bad("refine.enabled", "the refinement lane is seeded by the filter: set [filter] enabled = true, or [refine] enabled = false");
        }
        // the lane renders one camera's frames: one navd serves
        let served: Vec<f64> = if self.cameras.is_empty() { vec![self.estimator.fov_deg] } else { self.cameras.iter().map(|c| c.fov_deg).collect() };
        if self.refine.enabled && !served.iter().any(|&f| crate::camera::same_fov(f, self.refine.fov_deg)) {
            return bad(
                "refine.fov_deg",
                &format!("{} deg is no served camera's ({served:?} deg): the lane would never refine a frame", self.refine.fov_deg),
            );
        }
        self.refine.validate().map_err(|source| NavdError::Refine { path: path.to_path_buf(), source: Box::new(source) })
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// One camera navd serves.
struct Served {
    /// The frame header's camera id; `None`: the only camera, whatever id a frame carries.
    id: Option<u32>,
    /// An estimator of its field of view.
    estimator: Estimator,
    /// The refinement lane renders frames of this field of view (set with the lane).
    refinable: bool,
}

/// Frame checks, the estimator and the navigation filter: one frame in, one pose
/// message out.
pub struct Processor {
    /// Never empty: one entry without `[[cameras]]`, else one per entry.
    cameras: Vec<Served>,
    /// The filter (`[filter] enabled`), or none.
    navigation: Option<Navigation>,
    deadline_us: u32,
    /// The estimator's frame-size limit (`[estimator] max_frame_side`).
    max_frame_side: u32,
    /// The refinement lane (`[refine] enabled`, with the filter), or none.
    lane: Option<RefineLane>,
}

impl Processor {
    /// One camera: every frame goes to `estimator`.
    pub fn new(estimator: Estimator, navigation: Option<Navigation>, deadline_ms: f64, max_frame_side: u32) -> Processor {
        let one = Served { id: None, estimator, refinable: true };
        Processor { cameras: vec![one], navigation, deadline_us: (deadline_ms * 1000.0) as u32, max_frame_side, lane: None }
    }

    /// With a refinement lane beside the filter (none without a filter); it refines the
    /// frames of the cameras of its field of view.
    pub fn with_lane(mut self, lane: RefineLane) -> Processor {
        for c in self.cameras.iter_mut() {
            c.refinable = crate::camera::same_fov(c.estimator.camera().fov_deg(), lane.fov_deg());
        }
        if self.navigation.is_some() {
            self.lane = Some(lane);
        }
        self
    }

    /// The refinement worker's scheduling class (none without a lane).
    pub fn lane_priority(&self) -> Option<&crate::refine::lane::Priority> {
        self.lane.as_ref().map(|l| l.priority())
    }

    /// The refinement lane's counts (zero without one).
    pub fn refine_counts(&self) -> LaneCounts {
        self.lane.as_ref().map(|l| l.counts()).unwrap_or_default()
    }

    /// The processor of a navd config: its estimator settings, deadline, `[filter]` (with
    /// the bundle's per-sector residuals) and `[refine]` (its paths relative to
    /// `config_dir`).
    pub fn of_config(cfg: &NavdConfig, models: &Path, config_dir: &Path) -> Result<Processor, NavdError> {
        let bundle = crate::bundle::Bundle::load(models).map_err(EstimatorError::from)?;
        let navigation = if cfg.filter.enabled { Some(Navigation::new(&cfg.filter, bundle.residual_fractions())?) } else { None };
        let mut p = Processor::new(Estimator::new(&bundle, &cfg.estimator)?, navigation, cfg.deadline_ms, cfg.estimator.max_frame_side);
        if !cfg.cameras.is_empty() {
            p.cameras = Vec::with_capacity(cfg.cameras.len());
            for c in &cfg.cameras {
                let own = match &c.models {
                    Some(m) => Some(crate::bundle::Bundle::load(&config_dir.join(m)).map_err(EstimatorError::from)?),
                    None => None,
                };
                let estimator = Estimator::new(own.as_ref().unwrap_or(&bundle), &EstimatorConfig { fov_deg: c.fov_deg, ..cfg.estimator.clone() })?;
                p.cameras.push(Served { id: Some(c.id), estimator, refinable: true });
            }
        }
        if !(cfg.refine.enabled && cfg.filter.enabled) {
            return Ok(p);
        }
        let err = |source| NavdError::Refine { path: config_dir.to_path_buf(), source: Box::new(source) };
        let assets = LaneAssets::load(&cfg.refine, config_dir).map_err(err)?;
        let lane = RefineLane::spawn(&cfg.refine, assets, cfg.estimator.max_frame_side).map_err(err)?;
        Ok(p.with_lane(lane))
    }

    /// A warm-up frame through every camera's estimator (start-up: the first real frame
    /// of each then finds every path run); the first camera's stage times.
    pub fn warm_up(&mut self) -> crate::estimator::StageLatency {
        let mut first = None;
        for c in self.cameras.iter_mut() {
            let l = c.estimator.warm_up();
            first.get_or_insert(l);
        }
        first.unwrap_or_default()
    }

    /// The first camera's estimator (the start-up log's net count and roll source; every
    /// camera's has the same settings but its field of view, and its bundle is named in
    /// the log line of its camera).
    fn first_estimator(&self) -> Option<&Estimator> {
        self.cameras.first().map(|c| &c.estimator)
    }

    /// A new camera run: the sequence window and the filter's state start again.
    pub fn camera_restart(&mut self) {
        for c in self.cameras.iter_mut() {
            c.estimator.reset();
        }
        if let Some(n) = self.navigation.as_mut() {
            n.restart();
        }
        if let Some(l) = self.lane.as_mut() {
            l.restart();
        }
    }

    /// The filter's counts (zero without a filter).
    pub fn filter_counts(&self) -> crate::filter::FilterCounts {
        self.navigation.as_ref().map(|n| n.filter().counts()).unwrap_or_default()
    }

    /// A frame's problem before the estimator sees it, or None. The size is
    /// `Frame::check`'s (the estimator's own check, with its limit).
    pub fn check(h: &FrameHeader, px: &[u16], max_frame_side: u32) -> Option<FrameFault> {
        if h.format != MESSAGE_FORMAT {
            return Some(FrameFault::Format);
        }
        if !(8..=16).contains(&h.bit_depth) {
            return Some(FrameFault::BitDepth);
        }
        if let Err(f) = Frame::u16_bits(h.width, h.height, px, h.bit_depth).check(max_frame_side) {
            return Some(f);
        }
        if h.exposure_us == 0 {
            return Some(FrameFault::Exposure);
        }
        if h.roll_prior_valid > 1 || h.roll_prior_mdeg.unsigned_abs() > 180_000 {
            return Some(FrameFault::NoRollPrior);
        }
        // A valid Sun direction is a unit vector (to the millionths' rounding).
        let sun_norm = h.sun_cam_e6.iter().map(|&v| (v as f64 * 1e-6).powi(2)).sum::<f64>().sqrt();
        if h.sun_valid > 1 || (h.sun_valid == 1 && (sun_norm - 1.0).abs() > 1e-3) {
            return Some(FrameFault::NoSunDirection);
        }
        // a valid attitude is a unit quaternion (to the billionths' rounding)
        let unit = crate::attitude::unit_quaternion(h.q_bc_e9.map(|v| v as f64 * 1e-9), 1e-6).is_some();
        if h.attitude_valid > 1 || (h.attitude_valid == 1 && !unit) {
            return Some(FrameFault::NoAttitude);
        }
        let (crc, max) = scan_pixels(px);
        if crc != h.crc32 {
            return Some(FrameFault::Crc);
        }
        if max as u32 > (1u32 << h.bit_depth) - 1 {
            return Some(FrameFault::PixelRange);
        }
        None
    }

    /// The pose message of a frame; `received` is when navd took it, `dropped` how many
    /// frames were skipped before it.
    pub fn process(&mut self, h: &FrameHeader, px: &[u16], dropped: u32, received: Instant) -> PoseMessage {
        let t = h.mission_time_ns;
        // the frame's camera; an id not served is refused, the filter still propagating
        // (the first camera's estimator takes its prior and does not run)
        let served = self.cameras.iter().position(|c| c.id.is_none_or(|id| id == h.camera_id));
        let Some(cam) = self.cameras.get_mut(served.unwrap_or(0)) else { return PoseMessage::refused(h, FrameFault::UnknownCamera) };
        if let Some(n) = self.navigation.as_mut() {
            n.before_frame(t, &mut cam.estimator);
        }
        let frame =
            Frame::u16_bits(h.width, h.height, px, h.bit_depth).with_roll_prior(h.roll_prior_deg()).with_sun(h.sun_cam()).with_attitude(h.q_bc());
        let fault = Processor::check(h, px, self.max_frame_side).or(served.is_none().then_some(FrameFault::UnknownCamera));
        let (mut m, estimate) = match fault {
            Some(f) => (PoseMessage::refused(h, f), None),
            None => {
                let e = cam.estimator.estimate(&frame);
                (PoseMessage::answer(h, &e), Some(e))
            }
        };
        let (source_size, refinable) = (cam.estimator.source_size(), cam.refinable);
        if let Some(n) = self.navigation.as_mut() {
            let mut f = n.after_frame(estimate.as_ref());
            if let Some(lane) = self.lane.as_mut() {
                // a refinable frame: checked and posed, with the roll and the Sun, and
                // of the camera the lane renders
                let scale = h.width as f64 / source_size.max(1) as f64;
                let known = match (&estimate, h.roll_prior_deg(), h.sun_cam()) {
                    (Some(e), Some(roll), Some(sun)) if e.status.has_pose() && refinable => Some(Known {
                        time_s: t as f64 * 1e-9,
                        roll_deg: roll as f64,
                        shift_px: [e.shift_px[0] as f64 * scale, e.shift_px[1] as f64 * scale],
                        sun_c: nalgebra::Vector3::new(sun[0] as f64, sun[1] as f64, sun[2] as f64),
                        // with the camera attitude the pointing is held to it, else searched
                        q_bc: h.q_bc(),
                    }),
                    _ => None,
                };
                let step = lane.step(n.filter_mut(), known.as_ref(), &frame);
                if step.outcome.is_some() {
                    f.estimate = n.filter().estimate();
                }
            }
            m = m.with_filter(&f);
        }
        m.dropped = dropped;
        if dropped > 0 {
            m.flags |= flags::DROPPED_BEFORE;
        }
        let took = received.elapsed().as_micros().min(u32::MAX as u128) as u32;
        if took > self.deadline_us {
            m.flags |= flags::DEADLINE_MISS;
        }
        m.total_us = (now_ns().saturating_sub(h.capture_time_ns) / 1000).min(u32::MAX as u64) as u32;
        m
    }
}

/// What one newest frame says about the frames before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequenceStep {
    /// Frames that arrived with it and were released unprocessed.
    pub dropped: u32,
    /// Sequence numbers between the last processed frame and it that never arrived.
    pub missed: u64,
    /// The sequence went back, or jumped beyond `MAX_SEQUENCE_GAP`: a new camera run.
    pub restart: bool,
}

impl SequenceStep {
    /// From the last processed sequence number, this frame's, and how many frames the
    /// drain took (this one included). Drops are counted from what arrived, sequence gaps
    /// apart, saturating: no wrap or jump can make either huge.
    pub fn of(last: Option<u64>, sequence: u64, drained: u32) -> SequenceStep {
        let dropped = drained.saturating_sub(1);
        match last {
            Some(l) if sequence > l && sequence - l <= MAX_SEQUENCE_GAP => {
                SequenceStep { dropped, missed: (sequence - l - 1).saturating_sub(dropped as u64), restart: false }
            }
            Some(_) => SequenceStep { dropped, missed: 0, restart: true },
            None => SequenceStep { dropped, missed: 0, restart: false },
        }
    }
}

/// What navd counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Frames taken from the frame service.
    pub received: u64,
    pub processed: u64,
    /// Frames that arrived and were released unprocessed (a newer one was waiting).
    pub dropped: u64,
    /// Sequence numbers that never arrived (lost before navd: the camera, or the frame
    /// buffer overwritten while navd was busy), counted between consecutive frames.
    pub missed: u64,
    pub deadline_misses: u64,
    pub invalid: u64,
    pub camera_restarts: u64,
}

/// The daemon.
pub struct Navd {
    cfg: NavdConfig,
    processor: Processor,
    node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    frames: FramePort,
    poses: PosePort,
    telemetry: Option<telemetry::Writer>,
    /// 0 none configured, 1 writing, 2 failed (reported in every heartbeat from then on).
    telemetry_state: u32,
    /// Held while navd runs: a second navd on the same frame service refuses to start.
    _instance: std::fs::File,
    pub counters: Counters,
}

impl Navd {
    /// Builds the estimator and opens the services (start-up; allocation allowed).
    pub fn new(cfg: NavdConfig, config_dir: &Path) -> Result<Navd, NavdError> {
        let models = config_dir.join(&cfg.models);
        let mut processor = Processor::of_config(&cfg, &models, config_dir)?;
        let t = Instant::now();
        let warm = processor.warm_up();
        tracing::info!(
            "warm-up frame: {:.1} ms (shift {:.1}, de-shift + sector {:.1}, regressors {:.1}); the first real frame finds every path run",
            t.elapsed().as_secs_f64() * 1e3,
            warm.shift_us as f64 / 1e3,
            warm.sector_us as f64 / 1e3,
            warm.regress_us as f64 / 1e3
        );
        let instance = Navd::lock_instance(&cfg.services.frames)?;
        let node = services::flight_node(&cfg.node_name)?;
        let frames = FramePort::open(&node, &cfg.services)?;
        let poses = PosePort::open(&node, &cfg.services)?;
        let telemetry = if cfg.telemetry.is_empty() {
            None
        } else {
            let path = config_dir.join(&cfg.telemetry);
            let (w, resumed) = telemetry::Writer::append(&path)?;
            match resumed {
                telemetry::Resumed::New => tracing::info!("telemetry: new record {}", path.display()),
                telemetry::Resumed::Appended { records, dropped_bytes } => {
                    tracing::info!(
                        "telemetry: appending to {} ({records} records kept, {dropped_bytes} bytes of an unfinished record dropped)",
                        path.display()
                    )
                }
                telemetry::Resumed::Rotated { kept } => {
                    tracing::warn!("telemetry: {} was of another format; kept as {}, new record started", path.display(), kept.display())
                }
            }
            Some(w)
        };
        let telemetry_state = if telemetry.is_some() { 1 } else { 0 };
        Ok(Navd { cfg, processor, node, frames, poses, telemetry, telemetry_state, _instance: instance, counters: Counters::default() })
    }

    /// An exclusive lock named after the frame service, in the temporary directory: held
    /// for the process's life and freed by the kernel however it ends (kill -9 included).
    fn lock_instance(service: &str) -> Result<std::fs::File, NavdError> {
        let name: String = service.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
        let lock = std::env::temp_dir().join(format!("bennunet-navd-{name}.lock"));
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock)
            .map_err(|source| NavdError::Lock { lock: lock.clone(), source })?;
        match f.try_lock() {
            Ok(()) => Ok(f),
            Err(std::fs::TryLockError::WouldBlock) => Err(NavdError::AlreadyRunning { service: service.to_string(), lock }),
            Err(std::fs::TryLockError::Error(source)) => Err(NavdError::Lock { lock, source }),
        }
    }

    fn log(&mut self, r: Record) {
        if let Some(t) = self.telemetry.as_mut()
            && let Err(e) = t.append_record(&r)
        {
            self.telemetry_failed(e);
        }
    }

    fn telemetry_failed(&mut self, e: TelemetryError) {
        tracing::error!("telemetry off: {}", services::chain(&e));
        self.telemetry = None;
        self.telemetry_state = 2;
    }

    fn heartbeat(&mut self, seq: u64, start: Instant, last: &PoseMessage, state: u32) {
        let (c, filter) = (self.counters, self.processor.filter_counts());
        let h = HealthMessage {
            format: MESSAGE_FORMAT,
            sequence: seq,
            uptime_ms: start.elapsed().as_millis() as u64,
            frames_received: c.received,
            frames_processed: c.processed,
            frames_dropped: c.dropped,
            frames_missed: c.missed,
            camera_restarts: c.camera_restarts,
            fixes_rejected: filter.rejected,
            filter_initialisations: filter.initialisations,
            telemetry_state: self.telemetry_state,
            deadline_misses: c.deadline_misses,
            invalid_frames: c.invalid,
            last_frame_sequence: last.frame_sequence,
            last_total_us: last.total_us,
            state,
        };
        if let Err(e) = self.poses.heartbeat(h) {
            tracing::warn!("heartbeat: {}", services::chain(&e));
        }
        self.log(Record::Health(h));
        // Bounded loss on a crash: the record is on disk up to the last heartbeat.
        if let Some(t) = self.telemetry.as_mut()
            && let Err(e) = t.flush()
        {
            self.telemetry_failed(e);
        }
    }

    /// Runs until SIGINT/SIGTERM (or `stop` returns true); flushes telemetry.
    pub fn run(&mut self, stop: impl Fn() -> bool) -> Result<Counters, NavdError> {
        let start = Instant::now();
        let period = Duration::from_millis(self.cfg.heartbeat_ms);
        let mut next_beat = start;
        let mut beat = 0u64;
        let mut last_seq: Option<u64> = None;
        let mut last = PoseMessage::default();
        tracing::info!(
            frames = %self.cfg.services.frames, poses = %self.cfg.services.poses, deadline_ms = self.cfg.deadline_ms,
            "navd ready: {} nets, classifier {:?}, precision {:?}, roll from {}, {} lane(s)",
            self.processor.first_estimator().map_or(0, |e| e.net_count()),
            self.cfg.estimator.classifier,
            self.cfg.estimator.precision,
            if self.processor.first_estimator().is_some_and(|e| e.roll_from_prior()) { "the frames' prior" } else { "the roll nets" },
            self.cfg.estimator.lanes
        );
        for c in &self.cfg.cameras {
            tracing::info!(id = c.id, fov_deg = c.fov_deg, models = self.cfg.bundle_of(c), "camera '{}' served", c.name);
        }
        if let Some(p) = self.processor.lane_priority() {
            match p {
                crate::refine::lane::Priority::Refused(why) => {
                    tracing::warn!("refinement lane: the idle scheduling class was refused ({why}); the worker runs at the loop's priority")
                }
                p => tracing::info!(priority = ?p, max_duty = self.cfg.refine.max_duty, "refinement lane ready"),
            }
        }
        while self.node.wait(Duration::ZERO).is_ok() && !stop() {
            let until_beat = next_beat.saturating_duration_since(Instant::now());
            // At least the shortest real wait (the loop must not spin), at most STOP_CHECK
            // (a stop request is seen within it).
            self.frames.wait(until_beat.min(STOP_CHECK).max(services::SHORTEST_WAIT))?;
            // Newest frame only: the older ones are released unprocessed and counted.
            let mut newest = None;
            let mut drained = 0u32;
            while let Some(s) = self.frames.receive()? {
                drained += 1;
                newest = Some(s);
            }
            if let Some(s) = newest {
                let received = Instant::now();
                let h = *s.user_header();
                self.counters.received += drained as u64;
                let step = SequenceStep::of(last_seq, h.sequence, drained);
                let (dropped, missed) = (step.dropped, step.missed);
                if step.restart {
                    self.counters.camera_restarts += 1;
                    self.processor.camera_restart();
                    tracing::info!(previous = last_seq.unwrap_or(0), now = h.sequence, "camera sequence restarted");
                }
                self.counters.missed = self.counters.missed.saturating_add(missed);
                let mut pose = self.processor.process(&h, s.payload(), dropped, received);
                pose.missed = missed.min(u32::MAX as u64) as u32;
                drop(s);
                last_seq = Some(h.sequence);
                self.counters.processed += 1;
                self.counters.dropped += dropped as u64;
                if pose.flags & flags::DEADLINE_MISS != 0 {
                    self.counters.deadline_misses += 1;
                }
                if pose.status == Status::InvalidFrame as u8 {
                    self.counters.invalid += 1;
                }
                if let Err(e) = self.poses.publish(pose) {
                    tracing::error!(seq = h.sequence, "pose not published: {e}");
                }
                tracing::debug!(seq = h.sequence, status = pose.status, sector = pose.sector, total_us = pose.total_us, dropped, "frame");
                self.log(Record::Pose(pose));
                last = pose;
            }
            if Instant::now() >= next_beat {
                self.heartbeat(beat, start, &last, 1);
                beat += 1;
                next_beat += period;
                if next_beat < Instant::now() {
                    next_beat = Instant::now() + period;
                }
                // A camera that died leaves stale ports; clean them so its successor connects.
                let _ = self.node.try_cleanup_dead_nodes();
            }
        }
        self.heartbeat(beat, start, &last, 2);
        if let Some(t) = self.telemetry.as_mut() {
            t.flush()?;
        }
        let c = self.counters;
        let r = self.processor.refine_counts();
        if r.started > 0 {
            tracing::info!(
                started = r.started,
                accepted = r.accepted,
                rejected = r.rejected,
                not_converged = r.not_converged,
                late = r.late,
                failed = r.failed,
                stale = r.stale,
                "refinement lane"
            );
        }
        tracing::info!(
            received = c.received,
            processed = c.processed,
            dropped = c.dropped,
            missed = c.missed,
            deadline_misses = c.deadline_misses,
            invalid = c.invalid,
            camera_restarts = c.camera_restarts,
            "navd stopped"
        );
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight::messages::pixels_crc32;

    fn header(px: &[u16]) -> FrameHeader {
        FrameHeader {
            sequence: 1,
            capture_time_ns: 1,
            camera_id: 1,
            width: 4,
            height: 4,
            bit_depth: 8,
            exposure_us: 10,
            crc32: pixels_crc32(px),
            ..FrameHeader::default()
        }
    }

    #[test]
    fn frame_checks_name_the_fault() {
        use FrameFault as F;
        let px = [10u16; 16];
        let h = header(&px);
        let check = |h: &FrameHeader, px: &[u16]| Processor::check(h, px, 1024);
        assert_eq!(check(&h, &px), None);
        assert_eq!(check(&FrameHeader { crc32: h.crc32 ^ 1, ..h }, &px), Some(F::Crc));
        assert_eq!(check(&FrameHeader { exposure_us: 0, ..h }, &px), Some(F::Exposure));
        assert_eq!(check(&FrameHeader { width: 5, ..h }, &px), Some(F::NotSquare));
        assert_eq!(check(&FrameHeader { width: 5, height: 5, ..h }, &px), Some(F::PixelCount));
        assert_eq!(check(&FrameHeader { width: 0, ..h }, &px), Some(F::Empty));
        assert_eq!(Processor::check(&h, &px, 3), Some(F::TooLarge));
        assert_eq!(check(&FrameHeader { bit_depth: 17, ..h }, &px), Some(F::BitDepth));
        assert_eq!(check(&FrameHeader { format: MESSAGE_FORMAT + 1, ..h }, &px), Some(F::Format));
        assert_eq!(check(&FrameHeader { roll_prior_valid: 2, ..h }, &px), Some(F::NoRollPrior));
        assert_eq!(check(&h.with_roll_prior(Some(-179.5)), &px), None);
        assert_eq!(h.roll_prior_deg(), None);
        assert_eq!(h.with_roll_prior(Some(350.25)).roll_prior_deg(), Some(-9.75));
        assert_eq!(h.with_roll_prior(Some(f64::NAN)).roll_prior_deg(), None);
        assert_eq!(check(&FrameHeader { roll_prior_mdeg: 180_001, ..h.with_roll_prior(Some(0.0)) }, &px), Some(F::NoRollPrior));
        // the camera attitude: carried to the billionths of its quaternion, a malformed one named
        let q = nalgebra::UnitQuaternion::from_euler_angles(0.3, -1.1, 2.5);
        let with = h.with_attitude(Some(crate::attitude::wxyz(&q)));
        assert_eq!(check(&with, &px), None);
        let back = crate::attitude::quaternion_wxyz(with.q_bc().unwrap());
        assert!(back.angle_to(&q) < 1e-8, "{} rad apart", back.angle_to(&q));
        assert_eq!((h.q_bc(), with.with_attitude(None).q_bc(), h.with_attitude(Some([0.0; 4])).q_bc()), (None, None, None));
        assert_eq!(check(&FrameHeader { attitude_valid: 2, ..with }, &px), Some(F::NoAttitude));
        assert_eq!(check(&FrameHeader { q_bc_e9: [500_000_000, 0, 0, 0], ..with }, &px), Some(F::NoAttitude));
        let mut hot = px;
        hot[3] = 256;
        assert_eq!(check(&header(&hot), &hot), Some(F::PixelRange));
        assert_eq!(check(&FrameHeader { bit_depth: 9, ..header(&hot) }, &hot), None);
    }

    #[test]
    fn drops_count_what_arrived_and_gaps_and_restarts_stay_bounded() {
        let step = SequenceStep::of;
        // consecutive; two frames waiting (one dropped); a gap of 3 of which 1 arrived
        assert_eq!(step(Some(4), 5, 1), SequenceStep { dropped: 0, missed: 0, restart: false });
        assert_eq!(step(Some(4), 6, 2), SequenceStep { dropped: 1, missed: 0, restart: false });
        assert_eq!(step(Some(4), 8, 2), SequenceStep { dropped: 1, missed: 2, restart: false });
        // the case: a jump of 2^33 is a restart, not 8.6e9 drops
        assert_eq!(step(Some(17), 17 + (1 << 33), 1), SequenceStep { dropped: 0, missed: 0, restart: true });
        // a wrap and a repeat are restarts; the first frame has no history
        assert_eq!(step(Some(u64::MAX), 0, 1).restart, true);
        assert_eq!(step(Some(9), 9, 1).restart, true);
        assert_eq!(step(None, 123_456, 3), SequenceStep { dropped: 2, missed: 0, restart: false });
        // never more drops than frames drained, even with a zero drain
        assert_eq!(step(Some(1), 2, 0).dropped, 0);
        assert_eq!(step(Some(1), 1 + MAX_SEQUENCE_GAP, 1).missed, MAX_SEQUENCE_GAP - 1);
    }

    #[test]
    fn quotas_out_of_range_are_refused_with_their_key() {
        let p = Path::new("navd.toml");
        for (key, f) in [
            ("services.max_subscribers", (|c: &mut NavdConfig| c.services.max_subscribers = 100_000_000) as fn(&mut NavdConfig)),
            ("services.pose_buffer", |c| c.services.pose_buffer = 100_000_000),
            ("services.max_publishers", |c| c.services.max_publishers = 0),
            ("services.max_nodes", |c| c.services.max_nodes = 1_000),
        ] {
            let mut c = NavdConfig::default();
            f(&mut c);
            let e = c.validate(p).unwrap_err().to_string();
            assert!(e.contains(key), "{key}: {e}");
        }
        assert!(NavdConfig::default().validate(p).is_ok());
    }

    #[test]
    fn pixel_crc_is_crc32_of_the_little_endian_words() {
        let px: Vec<u16> = (0..1000u32).map(|k| (k * 37 % 65536) as u16).collect();
        let bytes: Vec<u8> = px.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(pixels_crc32(&px), crc32fast::hash(&bytes));
        assert_eq!(scan_pixels(&px).1, *px.iter().max().unwrap());
    }

    #[test]
    fn the_committed_navd_config_is_valid_and_equals_the_defaults_but_its_cameras() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut committed = NavdConfig::load(&root.join("config/navd.toml")).unwrap();
        // the committed config maps the three cameras to their bundles (the code's default
        // serves one camera and names no bundle beyond `models`); each bundle is in the tree
        let cameras: Vec<(u32, Option<&str>)> = committed.cameras.iter().map(|c| (c.id, c.models.as_deref())).collect();
        assert_eq!(cameras, [(1, None), (2, Some("models/cameras")), (3, Some("models/2xsamcam"))]);
        for m in cameras.iter().filter_map(|c| c.1) {
            assert!(root.join(m).join("manifest.toml").is_file(), "{m}: no manifest.toml");
        }
        committed.cameras.clear();
        assert_eq!(committed, NavdConfig::default());
        let bad = std::env::temp_dir().join(format!("navd-bad-{}.toml", std::process::id()));
        std::fs::write(&bad, "deadline_ms = -1.0\n").unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("deadline_ms"));
        std::fs::write(&bad, "[services]\nframs = \"x\"\n").unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("frams"));
        // the refinement lane is seeded by the filter, and needs a shape model
        std::fs::write(&bad, "[filter]\nenabled = false\n[refine]\nenabled = true\nshape = \"procedural\"\n").unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("refine.enabled"));
        std::fs::write(&bad, "[refine]\nenabled = true\n").unwrap();
        let e = NavdConfig::load(&bad).unwrap_err();
        assert!(services::chain(&e).contains("shape"), "{}", services::chain(&e));
        std::fs::write(&bad, "[refine.search]\nsize = 4\n").unwrap();
        assert!(services::chain(&NavdConfig::load(&bad).unwrap_err()).contains("size"));
        // a [refine.search] table leaves the rest to the ground defaults, and the lane still
        // runs the loop's settings (the loop's second search and detail threshold)
        std::fs::write(&bad, "[refine.search]\nsize = 112\nloop_verify_offset_pct = 0.0\n").unwrap();
        let search = NavdConfig::load(&bad).unwrap().refine.search.in_loop();
        assert!(search.verify_offset_pct == 0.0 && search.min_detail_ncc == search.loop_min_detail_ncc, "{search:?}");
        // cameras: one id each, a field of view in range
        let cam = |id: u32, fov: f64| format!("[[cameras]]\nid = {id}\nname = \"c{id}\"\nfov_deg = {fov}\n");
        std::fs::write(&bad, cam(1, 3.97) + &cam(2, 20.44)).unwrap();
        assert_eq!(NavdConfig::load(&bad).unwrap().cameras.len(), 2);
        std::fs::write(&bad, cam(1, 3.97) + &cam(1, 20.44)).unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("camera id 1 twice"));
        std::fs::write(&bad, cam(3, 0.0)).unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("cameras.fov_deg"));
        // the lane's camera must be one navd serves
        std::fs::write(&bad, "[refine]\nenabled = true\nshape = \"procedural\"\nfov_deg = 20.44\n").unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("refine.fov_deg"));
        std::fs::write(&bad, cam(2, 20.44) + "[refine]\nenabled = true\nshape = \"procedural\"\nfov_deg = 20.44\n").unwrap();
        assert_eq!(NavdConfig::load(&bad).unwrap().refine.fov_deg, 20.44);
    }
}
