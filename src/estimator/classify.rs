//! Stage 3: the sector classifier on the centred frame, the single-frame net or the
//! time-distributed CNN + GRU over a window of the last frames.

use super::config::{Classifier, EstimatorError, Precision};
use super::preprocess::Stats;
use super::slot::{InputCache, Slot, net_error, net_file};
use crate::bundle::{Bundle, NetEntry, Role};
use crate::geometry::SECTOR_COUNT;
use crate::nn::{Net, NnError, Session};

/// Longest sequence window of a time-distributed classifier.
pub const MAX_WINDOW: usize = 8;
/// Widest feature vector and GRU state the window holds (checked at start-up).
const MAX_FEATURES: usize = 256;

/// The time-distributed classifier: per-frame CNN, GRU step, and a window of features.
#[derive(Debug)]
struct WindowClassifier {
    cnn: Slot,
    gru: Session,
    frames: usize,
    features: usize,
    /// GRU state width (<= MAX_FEATURES, checked at start-up).
    hidden: usize,
    window: heapless::Deque<[f32; MAX_FEATURES], MAX_WINDOW>,
}

impl WindowClassifier {
    fn new(bundle: &Bundle, c: &NetEntry, g: &NetEntry, precision: Precision) -> Result<WindowClassifier, EstimatorError> {
        let cnn = Slot::load(bundle, c, precision)?;
        let features = cnn.output().len();
        let gfile = net_file(bundle, g, precision)?;
        let declared = crate::nn::declared_input_shapes(&gfile)?;
        let hidden = declared.get(1).and_then(|s| s.last().copied()).unwrap_or(0);
        if features == 0
            || features > MAX_FEATURES
            || hidden == 0
            || hidden > MAX_FEATURES
            || declared.first().and_then(|s| s.last().copied()) != Some(features)
        {
            return Err(net_error(
                bundle,
                g,
                format!("GRU step inputs {declared:?} do not fit the CNN's {features} features (1..={MAX_FEATURES} supported)"),
            ));
        }
        let gru = Session::new(Net::load(&gfile, &[vec![1, features], vec![1, hidden]])?)?;
        if Some(gru.output(0).len()) != Role::SectorTdGru.outputs() || gru.output(1).len() != hidden {
            return Err(net_error(bundle, g, format!("GRU step outputs must be {SECTOR_COUNT} logits and a {hidden}-state")));
        }
        let frames = (c.frames.max(g.frames) as usize).clamp(1, MAX_WINDOW);
        Ok(WindowClassifier { cnn, gru, frames, features, hidden, window: heapless::Deque::new() })
    }

    /// Adds the centred frame's features to the window; when the window is full (or
    /// `always`), runs the GRU over it from a zero state, as in training, and returns
    /// the logits.
    fn run(&mut self, centred: &[u8], s: usize, st: &Stats, cache: &mut InputCache, always: bool) -> Result<Option<&[f32]>, NnError> {
        self.cnn.feed_centred(centred, s, st, cache)?;
        let mut f = [0f32; MAX_FEATURES];
        let n = self.features;
        f[..n].copy_from_slice(&self.cnn.output()[..n]);
        if self.window.len() == self.frames {
            self.window.pop_front();
        }
        // Cannot fail: the window was just made room in.
        let _ = self.window.push_back(f);
        if self.window.len() < self.frames && !always {
            return Ok(None);
        }
        self.gru.input_mut(1)?.fill(0.0);
        for feats in self.window.iter() {
            self.gru.input_mut(0)?.copy_from_slice(&feats[..n]);
            self.gru.run()?;
            // next_state -> state, through a stack copy (both live in the session).
            let h = self.hidden.min(MAX_FEATURES);
            let mut next = [0f32; MAX_FEATURES];
            next[..h].copy_from_slice(&self.gru.output(1)[..h]);
            self.gru.input_mut(1)?[..h].copy_from_slice(&next[..h]);
        }
        Ok(Some(self.gru.output(0)))
    }
}

/// The classifier stage: which classifier runs, and the last frame's probabilities.
#[derive(Debug)]
pub(super) struct ClassifyStage {
    classifier: Classifier,
    single: Option<Slot>,
    window: Option<WindowClassifier>,
    probs: [f32; SECTOR_COUNT],
}

impl ClassifyStage {
    /// The bundle's classifiers; the one `classifier` names must be there.
    pub(super) fn new(bundle: &Bundle, classifier: Classifier, precision: Precision) -> Result<ClassifyStage, EstimatorError> {
        let single = match bundle.net(Role::Sector, None) {
            Some(n) => Some(Slot::load(bundle, n, precision)?),
            None => None,
        };
        let window = match (bundle.net(Role::SectorTdCnn, None), bundle.net(Role::SectorTdGru, None)) {
            (Some(c), Some(g)) => Some(WindowClassifier::new(bundle, c, g, precision)?),
            _ => None,
        };
        match classifier {
            Classifier::Single if single.is_none() => return Err(EstimatorError::NoClassifier("single-frame (sector)")),
            Classifier::Sequence if window.is_none() => return Err(EstimatorError::NoClassifier("sequence (sector_td_cnn + sector_td_gru)")),
            _ => {}
        }
        Ok(ClassifyStage { classifier, single, window, probs: [0.0; SECTOR_COUNT] })
    }

    /// Sector probabilities of the centred frame. The windowed classifier answers once
    /// its window is full; before, the single-frame net does (a sequence-only bundle: no
    /// preference yet, uniform).
    pub(super) fn run(&mut self, centred: &[u8], s: usize, st: &Stats, cache: &mut InputCache) -> Result<&[f32; SECTOR_COUNT], NnError> {
        if self.classifier == Classifier::Sequence
            && let Some(w) = self.window.as_mut()
            && let Some(logits) = w.run(centred, s, st, cache, self.single.is_none())?
        {
            softmax_into(logits, &mut self.probs);
            return Ok(&self.probs);
        }
        match self.single.as_mut() {
            Some(net) => {
                net.feed_centred(centred, s, st, cache)?;
                softmax_into(net.output(), &mut self.probs);
            }
            None => self.probs = [1.0 / SECTOR_COUNT as f32; SECTOR_COUNT],
        }
        Ok(&self.probs)
    }

    /// Forgets the window (a new, unrelated frame sequence starts).
    pub(super) fn reset(&mut self) {
        if let Some(w) = self.window.as_mut() {
            w.window.clear();
        }
    }

    /// The last frame's probabilities.
    pub(super) fn probabilities(&self) -> &[f32; SECTOR_COUNT] {
        &self.probs
    }

    /// Frames the windowed classifier needs before it answers (1 without one).
    pub(super) fn window_frames(&self) -> usize {
        self.window.as_ref().map_or(1, |w| w.frames.max(1))
    }

    pub(super) fn net_count(&self) -> usize {
        self.single.iter().count() + 2 * self.window.iter().count()
    }
}

pub(super) fn softmax_into(logits: &[f32], out: &mut [f32; SECTOR_COUNT]) {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, &l) in out.iter_mut().zip(logits) {
        *o = (l - m).exp();
        sum += *o;
    }
    for o in out.iter_mut() {
        *o /= sum;
    }
}

/// The two most probable sectors (top-1 first; the lower index wins a tie).
pub(super) fn top2(p: &[f32; SECTOR_COUNT]) -> (usize, usize) {
    let (mut a, mut b) = (0usize, 1usize);
    if p[b] > p[a] {
        std::mem::swap(&mut a, &mut b);
    }
    for k in 2..SECTOR_COUNT {
        if p[k] > p[a] {
            b = a;
            a = k;
        } else if p[k] > p[b] {
            b = k;
        }
    }
    (a, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softmax_sums_to_one_and_keeps_the_order() {
        let mut logits = [0f32; SECTOR_COUNT];
        for (k, l) in logits.iter_mut().enumerate() {
            *l = (k as f32 * 0.37).sin() * 4.0;
        }
        let mut p = [0f32; SECTOR_COUNT];
        softmax_into(&logits, &mut p);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        // Softmax of a reference: exp(l_k) / sum exp(l_j), in f64.
        let z: f64 = logits.iter().map(|&l| (l as f64).exp()).sum();
        for k in 0..SECTOR_COUNT {
            assert!((p[k] as f64 - (logits[k] as f64).exp() / z).abs() < 1e-6);
        }
    }

    #[test]
    fn top2_matches_a_sort() {
        let mut p = [0f32; SECTOR_COUNT];
        for (k, v) in p.iter_mut().enumerate() {
            *v = ((k * 7919) % 101) as f32;
        }
        let mut idx: Vec<usize> = (0..SECTOR_COUNT).collect();
        // stable sort by descending value: ties keep the lower index first
        idx.sort_by(|&i, &j| p[j].partial_cmp(&p[i]).unwrap());
        assert_eq!(top2(&p), (idx[0], idx[1]));
        let flat = [0.5f32; SECTOR_COUNT];
        assert_eq!(top2(&flat), (0, 1));
    }
}

#[cfg(all(test, feature = "ground"))]
mod bundle_tests {
    use super::*;
    use crate::estimator::{preprocess, testing};

    /// The windowed classifier answers with the single-frame net's bits until its window
    /// is full, then with its own; `reset` empties the window again.
    #[test]
    fn the_window_answers_once_full_and_the_single_net_before() {
        let b = testing::bundle();
        let s = b.nets[0].source_size as usize;
        let frames = testing::sample(8, s);
        let mut single = ClassifyStage::new(&b, Classifier::Single, Precision::Int8).unwrap();
        let mut seq = ClassifyStage::new(&b, Classifier::Sequence, Precision::Int8).unwrap();
        let n = seq.window_frames();
        assert!(n > 1, "the committed bundle's window is {n} frames");
        for round in 0..2 {
            for (k, (_, src)) in frames.iter().enumerate().take(n + 1) {
                let st = preprocess::stats(src);
                let p1 = *single.run(src, s, &st, &mut InputCache::new(s)).unwrap();
                let p2 = *seq.run(src, s, &st, &mut InputCache::new(s)).unwrap();
                assert!((p2.iter().sum::<f32>() - 1.0).abs() < 1e-4);
                if k + 1 < n {
                    assert_eq!(p1, p2, "round {round}, frame {k}: the window is not full yet");
                } else {
                    assert_ne!(p1, p2, "round {round}, frame {k}: the GRU answers");
                }
            }
            seq.reset();
        }
    }
}
