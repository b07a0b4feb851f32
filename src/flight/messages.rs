//! The zero-copy messages of the flight services, defined once: `#[repr(C)]`, fixed
//! size, no pointers, shared by navd, the replay bench and any camera process.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Largest frame the frame service carries: 1024 x 1024 pixels in 16-bit words.
pub const MAX_FRAME_PIXELS: usize = 1024 * 1024;

/// Header of a camera frame; the pixels follow as the sample's `[u16]` payload
/// (row-major, `width * height` words, values below 2^bit_depth).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
pub struct FrameHeader {
    /// Camera-side frame counter (strictly increasing per camera run).
    pub sequence: u64,
    /// Capture time, ns since the Unix epoch.
    pub capture_time_ns: u64,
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
}

impl FrameHeader {
    /// The attitude system's roll (deg), if the header carries one.
    pub fn roll_prior_deg(&self) -> Option<f32> {
        (self.roll_prior_valid == 1).then_some(self.roll_prior_mdeg as f32 / 1000.0)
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
}

/// Why a frame was refused (`PoseMessage::fault`), 0 = none.
pub mod fault {
    pub const NONE: u8 = 0;
    pub const SIZE: u8 = 1;
    pub const CRC: u8 = 2;
    pub const EXPOSURE: u8 = 3;
    pub const PIXEL_RANGE: u8 = 4;
    pub const BIT_DEPTH: u8 = 5;
    /// The estimator's own frame faults (empty, not square, saturated, ...).
    pub const ESTIMATOR: u8 = 6;
    /// The header's roll prior is malformed (valid flag not 0/1, beyond +/-180 deg), or
    /// missing while the bundle's nets expect north-up frames.
    pub const ROLL_PRIOR: u8 = 7;
}

/// The answer to one frame (also the telemetry's pose record).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct PoseMessage {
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
    /// 255 when only one sector ran.
    pub second_sector: u8,
    pub fault: u8,
    pub flags: u32,
    /// Frames dropped (not processed) since the previous pose.
    pub dropped: u32,
    /// Per-stage latency, us: preprocess, shift, sector, regressors, pose.
    pub stage_us: [u32; 5],
    /// Capture to publish, us.
    pub total_us: u32,
}

impl PoseMessage {
    /// The fields that must be identical for identical frame sequences (timing excluded).
    pub fn pose_bits(&self) -> [u64; 12] {
        [
            self.frame_sequence,
            self.position_m[0].to_bits(),
            self.position_m[1].to_bits(),
            self.position_m[2].to_bits(),
            self.q_bc[0].to_bits(),
            self.q_bc[1].to_bits(),
            self.q_bc[2].to_bits(),
            self.q_bc[3].to_bits(),
            self.roll_deg.to_bits(),
            ((self.shift_px[0].to_bits() as u64) << 32) | self.shift_px[1].to_bits() as u64,
            self.confidence.to_bits() as u64,
            self.status as u64 | (self.sector as u64) << 8 | (self.second_sector as u64) << 16 | (self.fault as u64) << 24,
        ]
    }
}

/// Heartbeat of navd (also the telemetry's health record).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct HealthMessage {
    pub sequence: u64,
    pub uptime_ms: u64,
    pub frames_received: u64,
    pub frames_processed: u64,
    pub frames_dropped: u64,
    pub deadline_misses: u64,
    pub invalid_frames: u64,
    pub last_frame_sequence: u64,
    pub last_total_us: u32,
    /// 0 starting, 1 running, 2 stopping.
    pub state: u32,
}
