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
}

/// Why a frame cannot be used (answered with an invalid-frame status).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFault {
    /// Width or height is zero.
    Empty,
    /// Width differs from height (the nets see square frames).
    NotSquare,
    /// Larger than the configured maximum side.
    TooLarge,
    /// The pixel buffer does not hold width x height values.
    PixelCount,
    /// Nearly every pixel at full scale.
    Saturated,
    /// A network produced a non-finite value.
    NonFinite,
    /// A network run failed (not expected after start-up with fixed shapes).
    Inference,
    /// The bundle's nets expect north-up frames and the frame came without the attitude
    /// system's roll (`roll_prior_deg`).
    NoRollPrior,
}

impl<'a> Frame<'a> {
    pub fn u8(width: u32, height: u32, pixels: &'a [u8]) -> Frame<'a> {
        Frame { width, height, pixels: Pixels::U8(pixels), roll_prior_deg: None }
    }

    pub fn u16(width: u32, height: u32, pixels: &'a [u16]) -> Frame<'a> {
        Frame { width, height, pixels: Pixels::U16 { data: pixels, max: u16::MAX }, roll_prior_deg: None }
    }

    /// `bits`-bit pixels (1..=16) in 16-bit words.
    pub fn u16_bits(width: u32, height: u32, pixels: &'a [u16], bits: u32) -> Frame<'a> {
        let max = ((1u32 << bits.clamp(1, 16)) - 1) as u16;
        Frame { width, height, pixels: Pixels::U16 { data: pixels, max }, roll_prior_deg: None }
    }

    /// The same frame with the attitude system's roll (deg); the estimator takes a
    /// non-finite one as none.
    pub fn with_roll_prior(self, roll_deg: Option<f32>) -> Frame<'a> {
        Frame { roll_prior_deg: roll_deg, ..self }
    }

    fn len(&self) -> usize {
        match self.pixels {
            Pixels::U8(p) => p.len(),
            Pixels::U16 { data, .. } => data.len(),
        }
    }

    /// Checks the shape against the buffer and the size limit.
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
