//! What the estimator answers per frame: a status, the pose, and the stage times.

use super::AttitudeUse;
use super::frame::FrameFault;
use serde::{Deserialize, Serialize};

/// What an estimate is worth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Status {
    #[default]
    Ok = 0,
    LowConfidence = 1,
    TargetNotFound = 2,
    InvalidFrame = 3,
}

impl Status {
    pub const ALL: [Status; 4] = [Status::Ok, Status::LowConfidence, Status::TargetNotFound, Status::InvalidFrame];

    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::LowConfidence => "low_confidence",
            Status::TargetNotFound => "target_not_found",
            Status::InvalidFrame => "invalid_frame",
        }
    }

    /// Whether the pose fields hold an estimate.
    pub fn has_pose(self) -> bool {
        matches!(self, Status::Ok | Status::LowConfidence)
    }
}

/// Wall time per stage of the last frame, microseconds (not part of the pose: timing
/// varies, the pose does not).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct StageLatency {
    pub preprocess_us: u32,
    pub shift_us: u32,
    pub sector_us: u32,
    pub regress_us: u32,
    pub pose_us: u32,
}

/// Stages timed per frame (`StageLatency::as_array`, `PoseMessage::stage_us`).
pub const STAGES: usize = 5;

impl StageLatency {
    pub fn total_us(&self) -> u32 {
        self.as_array().iter().fold(0u32, |a, &b| a.saturating_add(b))
    }

    /// preprocess, shift, sector, regressors, pose.
    pub fn as_array(&self) -> [u32; STAGES] {
        [self.preprocess_us, self.shift_us, self.sector_us, self.regress_us, self.pose_us]
    }
}

/// One frame's answer. When the status has no pose, position and quaternion are zero
/// and identity, never NaN.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    pub status: Status,
    /// Set with the invalid-frame status.
    pub fault: Option<FrameFault>,
    /// In [0, 1]: probability of the chosen sector(s), halved when the position falls
    /// outside them.
    pub confidence: f32,
    /// Camera position in the body frame, metres.
    pub position_m: [f64; 3],
    /// Attitude q_BC (w, x, y, z).
    pub q_bc: [f64; 4],
    /// Target offset from the image centre at the bundle's source size, px.
    pub shift_px: [f32; 2],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    /// Chosen sector (top-1 of the classifier).
    pub sector: u8,
    pub sector_probability: f32,
    /// Runner-up sector whose regressors also ran (border case), else None.
    pub second_sector: Option<u8>,
    /// Whether the pose blends two sectors' regressors.
    pub blended: bool,
    /// 8-bit peak level of the frame (exposure indicator).
    pub peak_level: u8,
    /// What of the frame's camera attitude placed the camera (`[estimator]
    /// attitude_use` where the frame carried one; `None`: the nets alone).
    pub attitude_used: AttitudeUse,
    pub latency: StageLatency,
}

impl Estimate {
    pub(super) fn empty(status: Status, fault: Option<FrameFault>) -> Estimate {
        Estimate {
            status,
            fault,
            confidence: 0.0,
            position_m: [0.0; 3],
            q_bc: [1.0, 0.0, 0.0, 0.0],
            shift_px: [0.0; 2],
            roll_deg: 0.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
            sector: 0,
            sector_probability: 0.0,
            second_sector: None,
            blended: false,
            peak_level: 0,
            attitude_used: AttitudeUse::None,
            latency: StageLatency::default(),
        }
    }

    /// The pose fields as bits, for determinism checks (latency excluded): the same
    /// function as `PoseMessage::pose_bits` applies to a published pose.
    pub fn pose_bits(&self) -> [u64; 11] {
        PoseKey {
            status: self.status as u8,
            fault: FrameFault::code(self.fault),
            confidence: self.confidence,
            position_m: &self.position_m,
            q_bc: &self.q_bc,
            roll_deg: self.roll_deg,
            shift_px: &self.shift_px,
            sector: self.sector,
            second_sector: self.second_sector.unwrap_or(NO_SECTOR),
        }
        .bits()
    }
}

/// `second_sector` on the wire when only one sector ran.
pub const NO_SECTOR: u8 = 255;

/// The fields of a pose that must be identical for identical frame sequences (timing
/// excluded), named so that no two of them can be swapped: the one definition behind
/// `Estimate::pose_bits` and `PoseMessage::pose_bits`.
#[derive(Debug, Clone, Copy)]
pub struct PoseKey<'a> {
    pub status: u8,
    /// `FrameFault` wire code, 0 = none.
    pub fault: u8,
    pub confidence: f32,
    pub position_m: &'a [f64; 3],
    pub q_bc: &'a [f64; 4],
    pub roll_deg: f64,
    pub shift_px: &'a [f32; 2],
    pub sector: u8,
    /// `NO_SECTOR` when only one sector ran.
    pub second_sector: u8,
}

impl PoseKey<'_> {
    pub fn bits(&self) -> [u64; 11] {
        let (p, q, s) = (self.position_m, self.q_bc, self.shift_px);
        [
            self.status as u64 | (self.fault as u64) << 8 | (self.sector as u64) << 16 | (self.second_sector as u64) << 24,
            self.confidence.to_bits() as u64,
            p[0].to_bits(),
            p[1].to_bits(),
            p[2].to_bits(),
            q[0].to_bits(),
            q[1].to_bits(),
            q[2].to_bits(),
            q[3].to_bits(),
            self.roll_deg.to_bits(),
            ((s[0].to_bits() as u64) << 32) | s[1].to_bits() as u64,
        ]
    }
}
