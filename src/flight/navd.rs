//! navd: the flight loop. Wait for a frame (event-driven), take the newest, check it,
//! run the estimator on the pixels in shared memory, publish the pose, account; a
//! heartbeat at a fixed period. One thread, fixed order, bounded buffers; the same
//! frame sequence gives bit-identical poses whatever the timing (`Processor` is the
//! pure part, used in-process by the tests).

use super::messages::{FrameHeader, HealthMessage, PoseMessage, fault, flags, scan_pixels};
use super::services::{self, FramePort, PosePort, ServiceConfig, ServiceError};
use super::telemetry::{self, Record, TelemetryError};
use crate::estimator::frame::{Frame, FrameFault};
use crate::estimator::{Estimator, EstimatorConfig, EstimatorError, Status};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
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
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
}

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    Human,
    Json,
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
}

impl Default for NavdConfig {
    fn default() -> Self {
        NavdConfig {
            models: "models".into(),
            deadline_ms: 83.0,
            heartbeat_ms: 500,
            telemetry: "out/navd/telemetry.bin".into(),
            log_format: LogFormat::Human,
            log_level: "info,tract_linalg=warn".into(),
            node_name: "navd".into(),
            services: ServiceConfig::default(),
            estimator: EstimatorConfig::default(),
        }
    }
}

impl NavdConfig {
    /// Reads and validates a config; errors name the file and the key.
    pub fn load(path: &Path) -> Result<NavdConfig, NavdError> {
        let text = std::fs::read_to_string(path).map_err(|source| NavdError::Read { path: path.to_path_buf(), source })?;
        let c: NavdConfig = toml::from_str(&text).map_err(|e| NavdError::Config { path: path.to_path_buf(), message: e.to_string() })?;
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
        if s.pose_buffer == 0 || s.max_publishers == 0 || s.max_subscribers == 0 || s.max_nodes < 2 {
            return bad("services", "pose_buffer, max_publishers, max_subscribers must be positive and max_nodes at least 2");
        }
        self.estimator.validate().map_err(|e| NavdError::Config { path: path.to_path_buf(), message: format!("[estimator] {e}") })
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// Frame checks and the estimator: one frame in, one pose message out.
pub struct Processor {
    estimator: Estimator,
    deadline_us: u32,
}

impl Processor {
    pub fn new(estimator: Estimator, deadline_ms: f64) -> Processor {
        Processor { estimator, deadline_us: (deadline_ms * 1000.0) as u32 }
    }

    pub fn estimator(&mut self) -> &mut Estimator {
        &mut self.estimator
    }

    /// A frame's problem before the estimator sees it, or None.
    pub fn check(h: &FrameHeader, px: &[u16]) -> Option<u8> {
        if !(8..=16).contains(&h.bit_depth) {
            return Some(fault::BIT_DEPTH);
        }
        if h.width == 0 || h.height == 0 || (h.width as usize).saturating_mul(h.height as usize) != px.len() {
            return Some(fault::SIZE);
        }
        if h.exposure_us == 0 {
            return Some(fault::EXPOSURE);
        }
        if h.roll_prior_valid > 1 || h.roll_prior_mdeg.unsigned_abs() > 180_000 {
            return Some(fault::ROLL_PRIOR);
        }
        let (crc, max) = scan_pixels(px);
        if crc != h.crc32 {
            return Some(fault::CRC);
        }
        if max as u32 > (1u32 << h.bit_depth) - 1 {
            return Some(fault::PIXEL_RANGE);
        }
        None
    }

    /// The pose message of a frame; `received` is when navd took it, `dropped` how many
    /// frames were skipped before it.
    pub fn process(&mut self, h: &FrameHeader, px: &[u16], dropped: u32, received: Instant) -> PoseMessage {
        let mut m = PoseMessage {
            frame_sequence: h.sequence,
            capture_time_ns: h.capture_time_ns,
            q_bc: [1.0, 0.0, 0.0, 0.0],
            second_sector: 255,
            dropped,
            status: Status::InvalidFrame as u8,
            ..PoseMessage::default()
        };
        if dropped > 0 {
            m.flags |= flags::DROPPED_BEFORE;
        }
        if let Some(f) = Processor::check(h, px) {
            m.fault = f;
        } else {
            let e = self.estimator.estimate(&Frame::u16_bits(h.width, h.height, px, h.bit_depth).with_roll_prior(h.roll_prior_deg()));
            m.status = e.status as u8;
            m.fault = match e.fault {
                None => fault::NONE,
                Some(FrameFault::NoRollPrior) => fault::ROLL_PRIOR,
                Some(_) => fault::ESTIMATOR,
            };
            m.position_m = e.position_m;
            m.q_bc = e.q_bc;
            m.roll_deg = e.roll_deg;
            m.shift_px = e.shift_px;
            m.confidence = e.confidence;
            m.sector = e.sector;
            m.second_sector = e.second_sector.unwrap_or(255);
            if e.second_sector.is_some() {
                m.flags |= flags::BORDER;
            }
            if e.blended {
                m.flags |= flags::BLENDED;
            }
            let l = e.latency;
            m.stage_us = [l.preprocess_us, l.shift_us, l.sector_us, l.regress_us, l.pose_us];
        }
        let took = received.elapsed().as_micros().min(u32::MAX as u128) as u32;
        if took > self.deadline_us {
            m.flags |= flags::DEADLINE_MISS;
        }
        m.total_us = (now_ns().saturating_sub(h.capture_time_ns) / 1000).min(u32::MAX as u64) as u32;
        m
    }
}

/// What navd counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    pub received: u64,
    pub processed: u64,
    pub dropped: u64,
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
    pub counters: Counters,
}

impl Navd {
    /// Builds the estimator and opens the services (start-up; allocation allowed).
    pub fn new(cfg: NavdConfig, config_dir: &Path) -> Result<Navd, NavdError> {
        let models = config_dir.join(&cfg.models);
        let mut estimator = Estimator::load(&models, &cfg.estimator)?;
        let t = Instant::now();
        let warm = estimator.warm_up();
        tracing::info!(
            "warm-up frame: {:.1} ms (shift {:.1}, de-shift + sector {:.1}, regressors {:.1}); the first real frame finds every path run",
            t.elapsed().as_secs_f64() * 1e3,
            warm.shift_us as f64 / 1e3,
            warm.sector_us as f64 / 1e3,
            warm.regress_us as f64 / 1e3
        );
        let node = services::node(&cfg.node_name)?;
        let frames = FramePort::open(&node, &cfg.services)?;
        let poses = PosePort::open(&node, &cfg.services)?;
        let telemetry = if cfg.telemetry.is_empty() { None } else { Some(telemetry::Writer::create(&config_dir.join(&cfg.telemetry))?) };
        let processor = Processor::new(estimator, cfg.deadline_ms);
        Ok(Navd { cfg, processor, node, frames, poses, telemetry, counters: Counters::default() })
    }

    fn log(&mut self, r: Record) {
        if let Some(t) = self.telemetry.as_mut()
            && let Err(e) = t.append(&r)
        {
            tracing::error!("telemetry off: {e}");
            self.telemetry = None;
        }
    }

    fn heartbeat(&mut self, seq: u64, start: Instant, last: &PoseMessage, state: u32) {
        let c = self.counters;
        let h = HealthMessage {
            sequence: seq,
            uptime_ms: start.elapsed().as_millis() as u64,
            frames_received: c.received,
            frames_processed: c.processed,
            frames_dropped: c.dropped,
            deadline_misses: c.deadline_misses,
            invalid_frames: c.invalid,
            last_frame_sequence: last.frame_sequence,
            last_total_us: last.total_us,
            state,
        };
        if let Err(e) = self.poses.heartbeat(h) {
            tracing::warn!("heartbeat: {e}");
        }
        self.log(Record::Health(h));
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
            self.processor.estimator.net_count(),
            self.cfg.estimator.classifier,
            self.cfg.estimator.precision,
            if self.processor.estimator.roll_from_prior() { "the frames' prior" } else { "the roll nets" },
            self.cfg.estimator.lanes
        );
        while self.node.wait(Duration::ZERO).is_ok() && !stop() {
            let until_beat = next_beat.saturating_duration_since(Instant::now());
            // At least the shortest real wait: the loop must not spin.
            self.frames.wait(until_beat.max(services::SHORTEST_WAIT))?;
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
                let dropped = match last_seq {
                    Some(l) if h.sequence > l => (h.sequence - l - 1) as u32,
                    Some(l) => {
                        self.counters.camera_restarts += 1;
                        self.processor.estimator.reset();
                        tracing::info!(previous = l, now = h.sequence, "camera sequence restarted");
                        drained - 1
                    }
                    None => drained - 1,
                };
                let pose = self.processor.process(&h, s.payload(), dropped, received);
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
        tracing::info!(
            received = c.received,
            processed = c.processed,
            dropped = c.dropped,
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
        let px = [10u16; 16];
        let h = header(&px);
        assert_eq!(Processor::check(&h, &px), None);
        assert_eq!(Processor::check(&FrameHeader { crc32: h.crc32 ^ 1, ..h }, &px), Some(fault::CRC));
        assert_eq!(Processor::check(&FrameHeader { exposure_us: 0, ..h }, &px), Some(fault::EXPOSURE));
        assert_eq!(Processor::check(&FrameHeader { width: 5, ..h }, &px), Some(fault::SIZE));
        assert_eq!(Processor::check(&FrameHeader { bit_depth: 17, ..h }, &px), Some(fault::BIT_DEPTH));
        assert_eq!(Processor::check(&FrameHeader { roll_prior_valid: 2, ..h }, &px), Some(fault::ROLL_PRIOR));
        assert_eq!(Processor::check(&h.with_roll_prior(Some(-179.5)), &px), None);
        assert_eq!(h.roll_prior_deg(), None);
        assert_eq!(h.with_roll_prior(Some(350.25)).roll_prior_deg(), Some(-9.75));
        assert_eq!(h.with_roll_prior(Some(f64::NAN)).roll_prior_deg(), None);
        assert_eq!(Processor::check(&FrameHeader { roll_prior_mdeg: 180_001, ..h.with_roll_prior(Some(0.0)) }, &px), Some(fault::ROLL_PRIOR));
        let mut hot = px;
        hot[3] = 256;
        assert_eq!(Processor::check(&header(&hot), &hot), Some(fault::PIXEL_RANGE));
        assert_eq!(Processor::check(&FrameHeader { bit_depth: 9, ..header(&hot) }, &hot), None);
    }

    #[test]
    fn pixel_crc_is_crc32_of_the_little_endian_words() {
        let px: Vec<u16> = (0..1000u32).map(|k| (k * 37 % 65536) as u16).collect();
        let bytes: Vec<u8> = px.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(pixels_crc32(&px), crc32fast::hash(&bytes));
        assert_eq!(scan_pixels(&px).1, *px.iter().max().unwrap());
    }

    #[test]
    fn the_committed_navd_config_is_valid_and_equals_the_defaults() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/navd.toml");
        assert_eq!(NavdConfig::load(&p).unwrap(), NavdConfig::default());
        let bad = std::env::temp_dir().join(format!("navd-bad-{}.toml", std::process::id()));
        std::fs::write(&bad, "deadline_ms = -1.0\n").unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("deadline_ms"));
        std::fs::write(&bad, "[services]\nframs = \"x\"\n").unwrap();
        assert!(NavdConfig::load(&bad).unwrap_err().to_string().contains("frams"));
    }
}
