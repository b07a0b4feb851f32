//! A camera frame as the estimator takes it: borrowed pixels, never copied whole.

use serde::{Deserialize, Serialize};

/// Pixels of a frame, row-major, full scale = the type's maximum.
#[derive(Debug, Clone, Copy)]
pub enum Pixels<'a> {
    U8(&'a [u8]),
    /// 16-bit storage with `max` as full scale (65535 for 16-bit, 255 for 8-bit data
    /// carried in 16-bit words, 4095 for 12-bit).
    U16 {
        data: &'a [u16],
        max: u16,
    },
}

/// A borrowed grey frame, with what the attitude system knows about it.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    pub width: u32,
    pub height: u32,
    pub pixels: Pixels<'a>,
    /// The camera's roll about the boresight from north-up (deg, the convention of
    /// `attitude::Pointing::roll_deg`) at capture, from the star tracker and the body's
    /// spin axis; `None` when the attitude system gives none. A north-up bundle needs it
    /// (docs/estimator.md), a free-roll bundle ignores it.
    pub roll_prior_deg: Option<f32>,
    /// The unit vector to the Sun in the camera frame at capture, from the attitude
    /// system and the ephemeris; `None` when there is none. A bundle whose heads take
    /// `sun_cam` needs it (`Bundle::needs_sun`), any other ignores it.
    pub sun_cam: Option<[f32; 3]>,
    /// The camera attitude q_BC (w, x, y, z) at capture, from the attitude system (star
    /// tracker and the body's rotation model); `None` when there is none. Read only where
    /// `[estimator] attitude_use` says so; a non-unit or non-finite one counts as none.
    pub q_bc: Option<[f64; 4]>,
}

/// Why a frame cannot be used (answered with an invalid-frame status): the one fault
/// vocabulary of the flight side, whose `repr(u8)` value is the wire code of
/// `PoseMessage::fault` (0 = none). Codes are never reused: 6 was the old catch-all for
/// the estimator's faults, and 1 meant any size mismatch (now `PixelCount`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum FrameFault {
    /// The pixel buffer does not hold width x height values.
    PixelCount = 1,
    /// The pixels do not match the header's CRC-32.
    Crc = 2,
    /// The header's exposure is zero.
    Exposure = 3,
    /// A pixel exceeds the header's bit depth.
    PixelRange = 4,
    /// The header's bit depth is outside 8..=16.
    BitDepth = 5,
    /// The roll prior is malformed (valid flag not 0/1, beyond +/-180 deg), or missing
    /// while the bundle's nets expect north-up frames (`roll_prior_deg`).
    NoRollPrior = 7,
    /// Width or height is zero.
    Empty = 8,
    /// Width differs from height (the nets see square frames).
    NotSquare = 9,
    /// Larger than the configured maximum side.
    TooLarge = 10,
    /// Nearly every pixel at full scale.
    Saturated = 11,
    /// A network produced a non-finite value.
    NonFinite = 12,
    /// A network run failed (not expected after start-up with fixed shapes).
    Inference = 13,
    /// The frame header's format version is not the one this navd reads.
    Format = 14,
    /// The Sun direction is malformed (valid flag not 0/1, not a direction), or missing
    /// while the bundle's heads take it (`sun_cam`).
    NoSunDirection = 15,
    /// The header's camera id is none of navd's `[[cameras]]`.
    UnknownCamera = 16,
    /// The frame cuts the lit body along more of its border than any frame of the
    /// bundles' band (`max_cut_border_fraction`): closer than the nets were trained for,
    /// the silhouette they read range and place from is not whole. Status
    /// `low_confidence`: the pose is kept for the record, the filter does not take it.
    SilhouetteCut = 17,
    /// The camera attitude is malformed (valid flag not 0/1, not a unit quaternion).
    NoAttitude = 18,
}

impl FrameFault {
    pub const ALL: [FrameFault; 17] = [
        FrameFault::PixelCount,
        FrameFault::Crc,
        FrameFault::Exposure,
        FrameFault::PixelRange,
        FrameFault::BitDepth,
        FrameFault::NoRollPrior,
        FrameFault::Empty,
        FrameFault::NotSquare,
        FrameFault::TooLarge,
        FrameFault::Saturated,
        FrameFault::NonFinite,
        FrameFault::Inference,
        FrameFault::Format,
        FrameFault::NoSunDirection,
        FrameFault::UnknownCamera,
        FrameFault::SilhouetteCut,
        FrameFault::NoAttitude,
    ];

    /// The wire code (`PoseMessage::fault`) of an optional fault: 0 for none.
    pub fn code(fault: Option<FrameFault>) -> u8 {
        fault.map_or(0, |f| f as u8)
    }

    /// The fault of a wire code; `None` for 0 and for codes this build does not know.
    pub fn from_code(code: u8) -> Option<FrameFault> {
        FrameFault::ALL.into_iter().find(|f| *f as u8 == code)
    }

    /// The snake_case name (as in configs, logs and CSV).
    pub fn name(self) -> &'static str {
        match self {
            FrameFault::PixelCount => "pixel_count",
            FrameFault::Crc => "crc",
            FrameFault::Exposure => "exposure",
            FrameFault::PixelRange => "pixel_range",
            FrameFault::BitDepth => "bit_depth",
            FrameFault::NoRollPrior => "no_roll_prior",
            FrameFault::Empty => "empty",
            FrameFault::NotSquare => "not_square",
            FrameFault::TooLarge => "too_large",
            FrameFault::Saturated => "saturated",
            FrameFault::NonFinite => "non_finite",
            FrameFault::Inference => "inference",
            FrameFault::Format => "format",
            FrameFault::NoSunDirection => "no_sun_direction",
            FrameFault::UnknownCamera => "unknown_camera",
            FrameFault::SilhouetteCut => "silhouette_cut",
            FrameFault::NoAttitude => "no_attitude",
        }
    }
}

impl<'a> Frame<'a> {
    pub fn u8(width: u32, height: u32, pixels: &'a [u8]) -> Frame<'a> {
        Frame { width, height, pixels: Pixels::U8(pixels), roll_prior_deg: None, sun_cam: None, q_bc: None }
    }

    pub fn u16(width: u32, height: u32, pixels: &'a [u16]) -> Frame<'a> {
        Frame { width, height, pixels: Pixels::U16 { data: pixels, max: u16::MAX }, roll_prior_deg: None, sun_cam: None, q_bc: None }
    }

    /// `bits`-bit pixels (1..=16) in 16-bit words.
    pub fn u16_bits(width: u32, height: u32, pixels: &'a [u16], bits: u32) -> Frame<'a> {
        let max = ((1u32 << bits.clamp(1, 16)) - 1) as u16;
        Frame { width, height, pixels: Pixels::U16 { data: pixels, max }, roll_prior_deg: None, sun_cam: None, q_bc: None }
    }

    /// The same frame with the attitude system's roll (deg); the estimator takes a
    /// non-finite one as none.
    pub fn with_roll_prior(self, roll_deg: Option<f32>) -> Frame<'a> {
        Frame { roll_prior_deg: roll_deg, ..self }
    }

    /// The same frame with the Sun direction in the camera frame (any length; the
    /// estimator normalises it and takes a zero or non-finite one as none).
    pub fn with_sun(self, sun_cam: Option<[f32; 3]>) -> Frame<'a> {
        Frame { sun_cam, ..self }
    }

    /// The same frame with the camera attitude q_BC (w, x, y, z).
    pub fn with_attitude(self, q_bc: Option<[f64; 4]>) -> Frame<'a> {
        Frame { q_bc, ..self }
    }

    fn len(&self) -> usize {
        match self.pixels {
            Pixels::U8(p) => p.len(),
            Pixels::U16 { data, .. } => data.len(),
        }
    }

    /// Checks the shape against the buffer and the size limit: the one frame-size check
    /// (navd's and the estimator's).
    pub fn check(&self, max_side: u32) -> Result<(), FrameFault> {
        if self.width == 0 || self.height == 0 {
            return Err(FrameFault::Empty);
        }
        if self.width != self.height {
            return Err(FrameFault::NotSquare);
        }
        if self.width > max_side {
            return Err(FrameFault::TooLarge);
        }
        if self.len() != self.width as usize * self.height as usize {
            return Err(FrameFault::PixelCount);
        }
        Ok(())
    }

    /// Pixel (x, y) in [0, 1]. The caller has checked the frame.
    #[inline]
    pub fn value(&self, x: u32, y: u32) -> f32 {
        let i = (y * self.width + x) as usize;
        match self.pixels {
            Pixels::U8(p) => p.get(i).map_or(0.0, |&v| v as f32 / 255.0),
            Pixels::U16 { data, max } => data.get(i).map_or(0.0, |&v| v.min(max) as f32 / max as f32),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_codes_are_unique_round_trip_and_keep_the_old_wire_values() {
        let mut seen = std::collections::HashSet::new();
        for f in FrameFault::ALL {
            assert!(seen.insert(f as u8), "{f:?} repeats a code");
            assert_ne!(f as u8, 0, "0 means no fault");
            assert_ne!(f as u8, 6, "6 was the retired catch-all");
            assert_eq!(FrameFault::from_code(f as u8), Some(f));
            // the name is the serde name
            assert_eq!(serde_json::to_string(&f).unwrap(), format!("\"{}\"", f.name()));
        }
        assert_eq!((FrameFault::code(None), FrameFault::from_code(0), FrameFault::from_code(6)), (0, None, None));
        // The codes older navd builds wrote for these faults.
        assert_eq!(
            [
                FrameFault::Crc as u8,
                FrameFault::Exposure as u8,
                FrameFault::PixelRange as u8,
                FrameFault::BitDepth as u8,
                FrameFault::NoRollPrior as u8
            ],
            [2, 3, 4, 5, 7]
        );
    }
}
