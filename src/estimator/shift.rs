//! Stage 1: the shift net, the target's offset from the image centre on the source image.

use super::config::{EstimatorError, Precision};
use super::preprocess::Stats;
use super::slot::Slot;
use crate::bundle::{Bundle, BundleError, Role};
use crate::nn::NnError;

/// The shift regressor (stateless between frames).
#[derive(Debug)]
pub(super) struct ShiftStage {
    net: Slot,
}

impl ShiftStage {
    pub(super) fn new(bundle: &Bundle, precision: Precision) -> Result<ShiftStage, EstimatorError> {
        let n = bundle
            .net(Role::Shift, None)
            .ok_or(BundleError::Incomplete { path: bundle.dir.join("manifest.toml"), message: "no Shift net".into() })?;
        Ok(ShiftStage { net: Slot::load(bundle, n, precision)? })
    }

    /// The target's offset (dx, dy) from the image centre of the source image `src`
    /// (s x s), px at the source size; NaN when the net gives no finite answer.
    pub(super) fn run(&mut self, src: &[u8], s: usize, st: &Stats) -> Result<[f64; 2], NnError> {
        self.net.feed(src, s, st)?;
        Ok([self.net.physical(0), self.net.physical(1)])
    }
}

#[cfg(all(test, feature = "ground"))]
mod tests {
    use super::*;
    use crate::estimator::{preprocess, testing};

    /// On the committed sample (targets up to ~120 px off centre at 224 px, noise,
    /// erasers), the shift net's answers follow the labels: their error is a fraction of
    /// the shifts themselves.
    #[test]
    fn the_shift_stage_finds_the_labelled_target_offset() {
        let b = testing::bundle();
        let s = b.nets[0].source_size as usize;
        let mut stage = ShiftStage::new(&b, Precision::Int8).unwrap();
        let (mut err, mut size) = (0.0, 0.0);
        let frames = testing::sample(20, s);
        for (row, src) in &frames {
            let got = stage.run(src, s, &preprocess::stats(src)).unwrap();
            let want = [row.shift_px[0] * s as f64 / row.size as f64, row.shift_px[1] * s as f64 / row.size as f64];
            err += (got[0] - want[0]).hypot(got[1] - want[1]);
            size += want[0].hypot(want[1]);
        }
        assert!(err < 0.5 * size, "mean error {:.1} px against mean shift {:.1} px", err / 20.0, size / 20.0);
    }
}
