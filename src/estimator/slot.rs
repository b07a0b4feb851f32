//! The net plumbing every stage shares: a bundle net with its tract session and how it is
//! fed and read (`Slot`), what of it moves to the lane's thread (`SlotSpec`), and the
//! centred frame's net input kept for the nets of a frame that share it (`InputCache`).

use super::config::{EstimatorError, Precision};
use super::preprocess::{self, Stats};
use crate::bundle::{Bundle, NetEntry, Normalisation};
use crate::nn::{Net, NnError, Session};
use nalgebra::Vector3;
use std::path::PathBuf;

/// How a net of the bundle is fed and read: its input size and normalisation, and the
/// per-output scale and offset to physical units (from its manifest entry).
#[derive(Debug, Clone, Copy)]
pub(super) struct Io {
    pub(super) input_size: usize,
    pub(super) norm: Normalisation,
    scale: [f64; 3],
    offset: [f64; 3],
}

impl Io {
    /// Physical output k of raw outputs = raw * scale + offset (NaN when missing).
    pub(super) fn physical(&self, raw: &[f32], k: usize) -> f64 {
        let v = raw.get(k).copied().unwrap_or(f32::NAN) as f64;
        v * self.scale[k.min(2)] + self.offset[k.min(2)]
    }

    pub(super) fn position(&self, raw: &[f32]) -> Vector3<f64> {
        Vector3::new(self.physical(raw, 0), self.physical(raw, 1), self.physical(raw, 2))
    }
}

/// A net of the bundle with its session and how to feed it.
#[derive(Debug)]
pub(super) struct Slot {
    pub(super) io: Io,
    pub(super) session: Session,
}

impl Slot {
    /// Loads the net of entry `n` at `precision` and checks its first output's length
    /// against its role's (`Role::outputs`).
    pub(super) fn load(bundle: &Bundle, n: &NetEntry, precision: Precision) -> Result<Slot, EstimatorError> {
        let s = n.input_size as usize;
        let net = Net::load(&net_file(bundle, n, precision)?, &[vec![1, 1, s, s]])?;
        let session = Session::new(net)?;
        let got = session.output(0).len();
        if let Some(want) = n.role.outputs()
            && got != want
        {
            return Err(net_error(bundle, n, format!("{:?} net gives {got} outputs, the estimator needs {want}", n.role)));
        }
        let three = |v: &[f64], d: f64| [v.first().copied().unwrap_or(d), v.get(1).copied().unwrap_or(d), v.get(2).copied().unwrap_or(d)];
        Ok(Slot {
            io: Io { input_size: s, norm: n.normalisation, scale: three(&n.output_scale, 1.0), offset: three(&n.output_offset, 0.0) },
            session,
        })
    }

    pub(super) fn output(&self) -> &[f32] {
        self.session.output(0)
    }

    /// Physical output k = raw * scale + offset.
    pub(super) fn physical(&self, k: usize) -> f64 {
        self.io.physical(self.output(), k)
    }

    /// Runs on a source image, preparing the input in the session's own buffer.
    pub(super) fn feed(&mut self, src: &[u8], s: usize, stats: &Stats) -> Result<(), NnError> {
        let (n, norm) = (self.io.input_size, self.io.norm);
        preprocess::net_input(src, s, n, norm, stats, self.session.input_mut(0)?);
        self.session.run()
    }

    /// Runs on the centred image, whose input for this size and normalisation the
    /// cache computes once per frame for every net that shares it.
    pub(super) fn feed_centred(&mut self, centred: &[u8], s: usize, stats: &Stats, cache: &mut InputCache) -> Result<(), NnError> {
        self.run_on(cache.get(centred, s, self.io.input_size, self.io.norm, stats))
    }

    /// Runs on a prepared input (input_size^2 values); a wrong length is an error, not a
    /// panic.
    pub(super) fn run_on(&mut self, x: &[f32]) -> Result<(), NnError> {
        let want = self.session.input_mut(0)?.len();
        if want != x.len() {
            let net = self.session.net();
            let shape = net.input_shapes.first().cloned().unwrap_or_default();
            return Err(NnError::InputSize { path: net.path.clone(), index: 0, got: x.len(), want, shape });
        }
        self.session.input_mut(0)?.copy_from_slice(x);
        self.session.run()
    }
}

/// The file of entry `n` at `precision`: the bundle's (int8) file or its float twin.
pub(super) fn net_file(bundle: &Bundle, n: &NetEntry, precision: Precision) -> Result<PathBuf, EstimatorError> {
    match precision {
        Precision::Int8 => Ok(bundle.dir.join(&n.file)),
        Precision::Float => {
            let f = n.float_file.as_ref().map(|f| bundle.dir.join(f));
            match f {
                Some(p) if p.exists() => Ok(p),
                _ => Err(EstimatorError::NoFloat { name: n.name.clone(), file: f.unwrap_or_else(|| bundle.dir.join("float")) }),
            }
        }
    }
}

/// A start-up error that names entry `n`'s file.
pub(super) fn net_error(bundle: &Bundle, n: &NetEntry, message: String) -> EstimatorError {
    EstimatorError::Net { file: bundle.dir.join(&n.file), name: n.name.clone(), message }
}

/// Why a frame's nets gave no answer: either way the frame gets an inference fault
/// (start-up has already checked every file, so there is nothing more to name).
#[derive(Debug)]
pub(super) enum RunError {
    /// A net's run failed.
    Net,
    /// The lane's helper thread is gone.
    LaneGone,
}

impl From<NnError> for RunError {
    fn from(_: NnError) -> RunError {
        RunError::Net
    }
}

/// A slot's net and how to feed it, without its session: what moves to another thread
/// (tract's run state stays on the thread that made it).
#[derive(Debug)]
pub(super) struct SlotSpec {
    pub(super) io: Io,
    net: Net,
}

impl SlotSpec {
    pub(super) fn of(slot: &Slot) -> SlotSpec {
        SlotSpec { io: slot.io, net: slot.session.net().clone() }
    }

    pub(super) fn build(self) -> Result<Slot, NnError> {
        Ok(Slot { io: self.io, session: Session::new(self.net)? })
    }
}

/// The centred image's net input, kept for the nets of a frame that share its input size
/// and normalisation (sector, position, roll: the box filter and scaling run once).
#[derive(Debug)]
pub(super) struct InputCache {
    key: Option<(usize, Normalisation)>,
    /// Capacity source_size^2, made at start-up: no allocation per frame.
    data: Vec<f32>,
}

impl InputCache {
    pub(super) fn new(source_size: usize) -> InputCache {
        InputCache { key: None, data: Vec::with_capacity(source_size * source_size) }
    }

    /// Forgets the input (a new frame's centred image).
    pub(super) fn invalidate(&mut self) {
        self.key = None;
    }

    pub(super) fn get(&mut self, centred: &[u8], s: usize, n: usize, norm: Normalisation, stats: &Stats) -> &[f32] {
        if self.key != Some((n, norm)) {
            self.data.resize(n * n, 0.0);
            preprocess::net_input(centred, s, n, norm, stats, &mut self.data);
            self.key = Some((n, norm));
        }
        &self.data
    }
}
