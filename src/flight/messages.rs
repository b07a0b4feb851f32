//! The zero-copy messages of the flight services, defined once: `#[repr(C)]`, fixed
//! size, no pointers, shared by navd, the replay bench and any camera process.

use crate::estimator::frame::FrameFault;
use crate::estimator::{AttitudeUse, Estimate, NO_SECTOR, PoseKey, STAGES, Status};
use crate::filter::FilterOutput;
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Format version of every message here and of the telemetry records: a reader refuses
/// another version instead of misreading it (2: the first with a version field; 3: the
/// frame's mission time and the navigation filter's state in the pose; 4: the Sun
/// direction in the frame header; 5: the camera attitude in the frame header).
pub const MESSAGE_FORMAT: u32 = 5;

/// Largest frame the frame service carries: 1024 x 1024 pixels in 16-bit words.
pub const MAX_FRAME_PIXELS: usize = 1024 * 1024;

/// Header of a camera frame; the pixels follow as the sample's `[u16]` payload
/// (row-major, `width * height` words, values below 2^bit_depth).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct FrameHeader {
    /// `MESSAGE_FORMAT` of the camera process that wrote it (navd refuses another).
    pub format: u32,
    /// Camera-side frame counter (strictly increasing per camera run).
    pub sequence: u64,
    /// Capture time, ns since the Unix epoch (navd's latency is measured from it).
    pub capture_time_ns: u64,
    /// The spacecraft clock at capture, ns: the time the navigation filter propagates
    /// to. A flight camera sets the clock's reading (the same instant as capture_time_ns);
    /// the replay sets the labels' time, so a 24 h arc replays at any rate.
    pub mission_time_ns: u64,
    pub camera_id: u32,
    pub width: u32,
    pub height: u32,
    /// 8..=16.
    pub bit_depth: u32,
    pub exposure_us: u32,
    /// CRC-32 (IEEE) of the pixel words as little-endian bytes.
    pub crc32: u32,
    /// 1 when `roll_prior_mdeg` holds the attitude system's roll, 0 when it has none.
    pub roll_prior_valid: u32,
    /// The camera's roll about the boresight from north-up at capture (millidegrees),
    /// from the star tracker and the body's spin axis (`Frame::roll_prior_deg`).
    pub roll_prior_mdeg: i32,
    /// 1 when `sun_cam` holds the Sun direction, 0 when there is none.
    pub sun_valid: u32,
    /// The unit vector to the Sun in the camera frame at capture, in millionths, from
    /// the attitude system and the ephemeris (`Frame::sun_cam`; a trunk bundle's heads
    /// may take it).
    pub sun_cam_e6: [i32; 3],
    /// 1 when `q_bc_e9` holds the camera attitude, 0 when there is none.
    pub attitude_valid: u32,
    /// The camera attitude at capture, the unit quaternion q_BC (w, x, y, z: camera to
    /// body frame) in billionths, from the star tracker and the body's rotation model: a
    /// refinement then holds the pointing to it (`Known::q_bc`).
    pub q_bc_e9: [i32; 4],
}

impl Default for FrameHeader {
    fn default() -> Self {
        FrameHeader {
            format: MESSAGE_FORMAT,
            sequence: 0,
            capture_time_ns: 0,
            mission_time_ns: 0,
            camera_id: 0,
            width: 0,
            height: 0,
            bit_depth: 0,
            exposure_us: 0,
            crc32: 0,
            roll_prior_valid: 0,
            roll_prior_mdeg: 0,
            sun_valid: 0,
            sun_cam_e6: [0; 3],
            attitude_valid: 0,
            q_bc_e9: [0; 4],
        }
    }
}

impl FrameHeader {
    /// The attitude system's roll (deg), if the header carries one.
    pub fn roll_prior_deg(&self) -> Option<f32> {
        (self.roll_prior_valid == 1).then_some(self.roll_prior_mdeg as f32 / 1000.0)
    }

    /// The Sun direction, if the header carries one.
    pub fn sun_cam(&self) -> Option<[f32; 3]> {
        (self.sun_valid == 1).then_some(self.sun_cam_e6.map(|v| v as f32 * 1e-6))
    }

    /// The camera attitude q_BC (w, x, y, z), if the header carries one.
    pub fn q_bc(&self) -> Option<[f64; 4]> {
        (self.attitude_valid == 1).then(|| self.q_bc_e9.map(|v| v as f64 * 1e-9))
    }

    /// The header with a camera attitude q_BC (w, x, y, z; normalised) or none (also for
    /// a zero or non-finite quaternion).
    pub fn with_attitude(self, q_bc: Option<[f64; 4]>) -> FrameHeader {
        let unit = q_bc.map(crate::attitude::quaternion_wxyz).map(|q| crate::attitude::wxyz(&q)).filter(|q| q.iter().all(|v| v.is_finite()));
        match unit {
            Some(q) => FrameHeader { attitude_valid: 1, q_bc_e9: q.map(|c| (c * 1e9).round() as i32), ..self },
            None => FrameHeader { attitude_valid: 0, q_bc_e9: [0; 4], ..self },
        }
    }

    /// The header with a Sun direction (normalised) or none (also for a zero or
    /// non-finite vector).
    pub fn with_sun(self, sun_cam: Option<[f64; 3]>) -> FrameHeader {
        let unit = sun_cam.and_then(|v| {
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            (n.is_finite() && n > 1e-9).then(|| v.map(|x| (x / n * 1e6).round() as i32))
        });
        match unit {
            Some(u) => FrameHeader { sun_valid: 1, sun_cam_e6: u, ..self },
            None => FrameHeader { sun_valid: 0, sun_cam_e6: [0; 3], ..self },
        }
    }

    /// The header with a roll (deg, wrapped to [-180, 180)) or none (also for a
    /// non-finite value).
    pub fn with_roll_prior(self, roll_deg: Option<f64>) -> FrameHeader {
        match roll_deg.filter(|r| r.is_finite()) {
            Some(r) => {
                let mdeg = ((crate::geometry::wrap_lon(r + 180.0) - 180.0) * 1000.0).round() as i32;
                FrameHeader { roll_prior_valid: 1, roll_prior_mdeg: mdeg, ..self }
            }
            None => FrameHeader { roll_prior_valid: 0, roll_prior_mdeg: 0, ..self },
        }
    }
}

/// CRC-32 of pixel words (little-endian bytes), as the frame header carries it.
pub fn pixels_crc32(pixels: &[u16]) -> u32 {
    scan_pixels(pixels).0
}

/// One pass over the pixels: their CRC-32 (as [`pixels_crc32`]) and their largest value,
/// so navd checks a frame's integrity and range without reading it twice.
pub fn scan_pixels(pixels: &[u16]) -> (u32, u16) {
    let mut h = crc32fast::Hasher::new();
    let mut max = 0u16;
    // 256 words a chunk on the stack: no allocation.
    let mut buf = [0u8; 512];
    for chunk in pixels.chunks(256) {
        for (k, v) in chunk.iter().enumerate() {
            buf[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
            max = max.max(*v);
        }
        h.update(&buf[..2 * chunk.len()]);
    }
    (h.finalize(), max)
}

/// Status flag bits of a pose message (beside its status).
pub mod flags {
    /// Processing exceeded the frame deadline.
    pub const DEADLINE_MISS: u32 = 1 << 0;
    /// Older frames were dropped to process this one.
    pub const DROPPED_BEFORE: u32 = 1 << 1;
    /// Two sectors' regressors ran (border case).
    pub const BORDER: u32 = 1 << 2;
    /// The pose blends two sectors.
    pub const BLENDED: u32 = 1 << 3;
    /// The frame's camera attitude gave the line of sight's latitude (`attitude_use`
    /// pole or full).
    pub const LATITUDE_KNOWN: u32 = 1 << 4;
    /// ... and its longitude: the whole line of sight (`attitude_use` full).
    pub const LINE_OF_SIGHT_KNOWN: u32 = 1 << 5;
}

/// The answer to one frame (also the telemetry's pose record).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct PoseMessage {
    /// `MESSAGE_FORMAT` of the navd that wrote it.
    pub format: u32,
    /// Sequence number of the frame this answers.
    pub frame_sequence: u64,
    pub capture_time_ns: u64,
    /// Camera position in the body frame, m.
    pub position_m: [f64; 3],
    /// q_BC (w, x, y, z).
    pub q_bc: [f64; 4],
    pub roll_deg: f64,
    pub shift_px: [f32; 2],
    pub confidence: f32,
    /// `estimator::Status` as u8 (0 ok, 1 low confidence, 2 target not found, 3 invalid frame).
    pub status: u8,
    pub sector: u8,
    /// 255 (`NO_SECTOR`) when only one sector ran.
    pub second_sector: u8,
    /// `FrameFault` as its wire code, 0 = none.
    pub fault: u8,
    pub flags: u32,
    /// Frames that arrived since the previous pose and were released unprocessed.
    pub dropped: u32,
    /// Sequence numbers skipped since the previous pose that never arrived (saturating).
    pub missed: u32,
    /// Per-stage latency, us: preprocess, shift, sector, regressors, pose
    /// (`StageLatency::as_array`).
    pub stage_us: [u32; STAGES],
    /// Capture to publish, us.
    pub total_us: u32,
    /// The navigation filter's state after this frame, body frame (zero unless
    /// `filter_status` is 2, tracking): position (m), velocity relative to the rotating
    /// body (m/s), and their 6 x 6 covariance's upper triangle, row by row (21 values).
    pub filter_position_m: [f64; 3],
    pub filter_velocity_mps: [f64; 3],
    pub filter_covariance: [f32; 21],
    /// This frame's fix against the prediction: normalised innovation squared; -1 when
    /// not compared (no fix, or no state yet). Not NaN, so that messages compare equal.
    pub filter_nis: f32,
    /// `filter::FilterStatus` (0 off, 1 initialising, 2 tracking).
    pub filter_status: u8,
    /// `filter::Gate` of this frame's fix (0 none, 1 accepted, 2 rejected, 3 collected
    /// for an initialisation, 4 initialised).
    pub filter_gate: u8,
    /// Fixes rejected in a row (saturating).
    pub filter_rejected_run: u16,
}

impl Default for PoseMessage {
    fn default() -> Self {
        PoseMessage {
            format: MESSAGE_FORMAT,
            frame_sequence: 0,
            capture_time_ns: 0,
            position_m: [0.0; 3],
            q_bc: [1.0, 0.0, 0.0, 0.0],
            roll_deg: 0.0,
            shift_px: [0.0; 2],
            confidence: 0.0,
            status: Status::InvalidFrame as u8,
            sector: 0,
            second_sector: NO_SECTOR,
            fault: 0,
            flags: 0,
            dropped: 0,
            missed: 0,
            stage_us: [0; STAGES],
            total_us: 0,
            filter_position_m: [0.0; 3],
            filter_velocity_mps: [0.0; 3],
            filter_covariance: [0.0; 21],
            filter_nis: -1.0,
            filter_status: 0,
            filter_gate: 0,
            filter_rejected_run: 0,
        }
    }
}

impl PoseMessage {
    /// The message of a frame refused before the estimator saw it.
    pub fn refused(h: &FrameHeader, fault: FrameFault) -> PoseMessage {
        PoseMessage { frame_sequence: h.sequence, capture_time_ns: h.capture_time_ns, fault: fault as u8, ..PoseMessage::default() }
    }

    /// The message of the estimator's answer to a frame: the one conversion from
    /// `Estimate` (flags for the border and blend cases; timing fields as measured).
    pub fn answer(h: &FrameHeader, e: &Estimate) -> PoseMessage {
        let mut flags = 0;
        if e.second_sector.is_some() {
            flags |= flags::BORDER;
        }
        if e.blended {
            flags |= flags::BLENDED;
        }
        match e.attitude_used {
            AttitudeUse::None => {}
            AttitudeUse::Pole => flags |= flags::LATITUDE_KNOWN,
            AttitudeUse::Full => flags |= flags::LATITUDE_KNOWN | flags::LINE_OF_SIGHT_KNOWN,
        }
        PoseMessage {
            format: MESSAGE_FORMAT,
            frame_sequence: h.sequence,
            capture_time_ns: h.capture_time_ns,
            position_m: e.position_m,
            q_bc: e.q_bc,
            roll_deg: e.roll_deg,
            shift_px: e.shift_px,
            confidence: e.confidence,
            status: e.status as u8,
            sector: e.sector,
            second_sector: e.second_sector.unwrap_or(NO_SECTOR),
            fault: FrameFault::code(e.fault),
            flags,
            dropped: 0,
            missed: 0,
            stage_us: e.latency.as_array(),
            ..PoseMessage::default()
        }
    }

    /// The message with the navigation filter's output of the frame.
    pub fn with_filter(self, f: &FilterOutput) -> PoseMessage {
        let e = &f.estimate;
        let mut cov = [0f32; 21];
        let mut k = 0;
        for i in 0..6 {
            for j in i..6 {
                cov[k] = e.covariance_b[(i, j)] as f32;
                k += 1;
            }
        }
        PoseMessage {
            filter_position_m: [e.position_b.x, e.position_b.y, e.position_b.z],
            filter_velocity_mps: [e.velocity_b.x, e.velocity_b.y, e.velocity_b.z],
            filter_covariance: cov,
            filter_nis: if f.measurement.nis.is_finite() { f.measurement.nis as f32 } else { -1.0 },
            filter_status: e.status as u8,
            filter_gate: f.measurement.gate as u8,
            filter_rejected_run: f.rejected_run.min(u16::MAX as u32) as u16,
            ..self
        }
    }

    /// The filter's position sigma (m, sqrt of the covariance's position trace / 3).
    pub fn filter_sigma_m(&self) -> f64 {
        let c = &self.filter_covariance;
        // Upper-triangle indices of (0,0), (1,1), (2,2).
        ((c[0] as f64 + c[6] as f64 + c[11] as f64) / 3.0).max(0.0).sqrt()
    }

    /// The fields that must be identical for identical frame sequences (timing
    /// excluded): the frame's sequence, `estimator::PoseKey::bits` of the pose, and the
    /// filter's position, status and gate.
    pub fn pose_bits(&self) -> [u64; 16] {
        let p = PoseKey {
            status: self.status,
            fault: self.fault,
            confidence: self.confidence,
            position_m: &self.position_m,
            q_bc: &self.q_bc,
            roll_deg: self.roll_deg,
            shift_px: &self.shift_px,
            sector: self.sector,
            second_sector: self.second_sector,
        }
        .bits();
        let mut out = [0u64; 16];
        out[0] = self.frame_sequence;
        out[1..12].copy_from_slice(&p);
        for (o, v) in out[12..15].iter_mut().zip(&self.filter_position_m) {
            *o = v.to_bits();
        }
        out[15] = (self.filter_status as u64) << 8 | self.filter_gate as u64;
        out
    }

    /// The fault, if the code is one this build knows.
    pub fn frame_fault(&self) -> Option<FrameFault> {
        FrameFault::from_code(self.fault)
    }
}

/// Heartbeat of navd (also the telemetry's health record).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct HealthMessage {
    /// `MESSAGE_FORMAT` of the navd that wrote it.
    pub format: u32,
    pub sequence: u64,
    pub uptime_ms: u64,
    pub frames_received: u64,
    pub frames_processed: u64,
    /// Frames that arrived and were released unprocessed.
    pub frames_dropped: u64,
    /// Sequence numbers that never arrived.
    pub frames_missed: u64,
    pub camera_restarts: u64,
    /// The navigation filter's gated fixes and (re)initialisations since start.
    pub fixes_rejected: u64,
    pub filter_initialisations: u64,
    /// 0 no telemetry configured, 1 writing, 2 failed (a write error: full disk, ...).
    pub telemetry_state: u32,
    pub deadline_misses: u64,
    pub invalid_frames: u64,
    pub last_frame_sequence: u64,
    pub last_total_us: u32,
    /// 0 starting, 1 running, 2 stopping.
    pub state: u32,
}

impl Default for HealthMessage {
    fn default() -> Self {
        HealthMessage {
            format: MESSAGE_FORMAT,
            sequence: 0,
            uptime_ms: 0,
            frames_received: 0,
            frames_processed: 0,
            frames_dropped: 0,
            frames_missed: 0,
            camera_restarts: 0,
            fixes_rejected: 0,
            filter_initialisations: 0,
            telemetry_state: 0,
            deadline_misses: 0,
            invalid_frames: 0,
            last_frame_sequence: 0,
            last_total_us: 0,
            state: 0,
        }
    }
}
