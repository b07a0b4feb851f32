//! Test support of the stage tests: the committed bundle and the committed 60-frame sample
//! (`cross/frames`, labelled), each frame as the estimator's 8-bit source image.

use super::preprocess;
use crate::bundle::Bundle;
use crate::dataset::labels::{self, LabelRow};
use std::path::Path;

pub(super) fn bundle() -> Bundle {
    Bundle::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("models")).expect("the committed bundle loads")
}

/// (labels, source image at `s` px) of the first `n` sample frames.
pub(super) fn sample(n: usize, s: usize) -> Vec<(LabelRow, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("cross/frames");
    let rows = labels::read(&dir.join("labels.csv")).expect("cross/frames/labels.csv reads");
    rows.into_iter()
        .take(n)
        .map(|r| {
            let w = crate::imaging::load_words(&dir.join(&r.file)).expect("a sample frame loads");
            let frame = super::frame::Frame::u16_bits(w.width, w.height, &w.pixels, w.bits);
            let (mut scratch, mut src) = (vec![0.0; s * s], vec![0u8; s * s]);
            preprocess::source_into(&frame, s, &mut scratch, &mut src);
            (r, src)
        })
        .collect()
}
