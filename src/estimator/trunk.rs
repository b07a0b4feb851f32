//! Stages 2-4 of a trunk bundle (docs/models.md "Trunk bundles"): the de-scale
//! (`descale`), one trunk pass on the crop, the sector head on the trunk's features and
//! the aux inputs, then the chosen sectors' position heads on the same vector. The heads
//! are dense nets of a few ten thousand MACs, so they run on the caller's thread (no lane).

use super::classify::softmax_into;
use super::config::{EstimatorError, Precision};
use super::descale::Descaler;
use super::slot::{Slot, net_error, net_file};
use crate::bundle::{Bundle, BundleError, HEAD_AUX, NetEntry, Role};
use crate::camera::Camera;
use crate::geometry::SECTOR_COUNT;
use crate::nn::{Net, NnError, Session};
use nalgebra::Vector3;

/// The head input's aux values after the features (`HEAD_AUX` gives each one's length).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Aux {
    LogRadius,
    SunCam,
}

impl Aux {
    const ALL: [Aux; 2] = [Aux::LogRadius, Aux::SunCam];

    /// The head input's name in the bundle contract (`bundle::HEAD_AUX`).
    fn name(self) -> &'static str {
        match self {
            Aux::LogRadius => "log_radius",
            Aux::SunCam => "sun_cam",
        }
    }

    fn of(name: &str) -> Option<Aux> {
        Aux::ALL.into_iter().find(|a| a.name() == name)
    }

    fn len(self) -> usize {
        HEAD_AUX.iter().find(|(n, _)| *n == self.name()).map_or(0, |(_, l)| *l)
    }
}

/// Widest aux layout: every `HEAD_AUX` entry once.
const MAX_AUX: usize = HEAD_AUX.len();

/// The trunk bundle's nets and buffers.
#[derive(Debug)]
pub(super) struct TrunkStage {
    descale: Descaler,
    trunk: Slot,
    sector: Session,
    heads: Vec<Session>,
    features: usize,
    aux: heapless::Vec<Aux, MAX_AUX>,
    /// The heads' input: the trunk's features, then the aux values (made at start-up).
    input: Vec<f32>,
    /// The target's apparent radius in the last frame (px at the source size).
    radius_px: f32,
    /// The range base for the estimator's camera (`Descale::range_k_for`).
    range_k_m_px: f64,
    probs: [f32; SECTOR_COUNT],
}

/// A head's aux layout from its manifest `inputs` (`features` first).
fn aux_of(bundle: &Bundle, n: &NetEntry) -> Result<heapless::Vec<Aux, MAX_AUX>, EstimatorError> {
    if n.inputs.first().map(String::as_str) != Some("features") {
        return Err(net_error(bundle, n, format!("inputs {:?}: a head's first input is the trunk's 'features'", n.inputs)));
    }
    let mut aux = heapless::Vec::new();
    for name in &n.inputs[1..] {
        let Some(a) = Aux::of(name) else {
            return Err(net_error(bundle, n, format!("unknown head input '{name}'; known: {:?}", HEAD_AUX.map(|a| a.0))));
        };
        if aux.contains(&a) || aux.push(a).is_err() {
            return Err(net_error(bundle, n, format!("inputs {:?}: each aux input at most once", n.inputs)));
        }
    }
    Ok(aux)
}

/// A head's session on a `[1, len]` vector, its declared input and first output checked.
fn head(bundle: &Bundle, n: &NetEntry, len: usize, precision: Precision) -> Result<Session, EstimatorError> {
    let file = net_file(bundle, n, precision)?;
    let declared = crate::nn::declared_input_shapes(&file)?;
    if declared.len() != 1 || declared[0].iter().product::<usize>() != len {
        return Err(net_error(
            bundle,
            n,
            format!("input shapes {declared:?}: the head takes one vector of {len} (the trunk's features and the aux inputs)"),
        ));
    }
    let session = Session::new(Net::load(&file, &[vec![1, len]])?)?;
    if Some(session.output(0).len()) != n.role.outputs() {
        return Err(net_error(
            bundle,
            n,
            format!("{:?} net gives {} outputs, the estimator needs {:?}", n.role, session.output(0).len(), n.role.outputs()),
        ));
    }
    Ok(session)
}

impl TrunkStage {
    /// `camera`: the frames' camera at the source size (its focal length sets the range
    /// base).
    pub(super) fn new(bundle: &Bundle, precision: Precision, source_size: usize, camera: &Camera) -> Result<TrunkStage, EstimatorError> {
        let incomplete = |message: String| EstimatorError::Bundle(BundleError::Incomplete { path: bundle.dir.join("manifest.toml"), message });
        let t = bundle.net(Role::Trunk, None).ok_or_else(|| incomplete("no trunk net".into()))?;
        let spec = t.descale.ok_or_else(|| net_error(bundle, t, "the trunk needs a [descale] table".into()))?;
        let trunk = Slot::load(bundle, t, precision)?;
        let features = trunk.output().len();
        let sn = bundle.net(Role::SectorHead, None).ok_or_else(|| incomplete("no sector_head net".into()))?;
        let aux = aux_of(bundle, sn)?;
        let len = features + aux.iter().map(|a| a.len()).sum::<usize>();
        let sector = head(bundle, sn, len, precision)?;
        let mut heads = Vec::with_capacity(SECTOR_COUNT);
        for s in 0..SECTOR_COUNT as u32 {
            let n = bundle.net(Role::PositionHead, Some(s)).ok_or_else(|| incomplete(format!("no position_head net for sector {s}")))?;
            if n.inputs != sn.inputs {
                return Err(net_error(
                    bundle,
                    n,
                    format!("inputs {:?} differ from the sector head's {:?}: every head takes one vector", n.inputs, sn.inputs),
                ));
            }
            heads.push(head(bundle, n, len, precision)?);
        }
        Ok(TrunkStage {
            descale: Descaler::new(spec, source_size, t.input_size as usize),
            trunk,
            sector,
            heads,
            features,
            aux,
            input: vec![0.0; len],
            radius_px: 0.0,
            range_k_m_px: spec.range_k_for(camera.f_px, source_size as u32),
            probs: [0.0; SECTOR_COUNT],
        })
    }

    /// Whether the heads take the Sun direction.
    pub(super) fn needs_sun(&self) -> bool {
        self.aux.contains(&Aux::SunCam)
    }

    /// The crop the trunk saw last (input_size^2, 0..1).
    pub(super) fn crop(&self) -> &[f32] {
        self.descale.crop()
    }

    /// The target's apparent radius in the last frame (px at the source size).
    pub(super) fn radius_px(&self) -> f32 {
        self.radius_px
    }

    /// De-scale, trunk and sector head on the source image: the sector probabilities.
    /// `sun_north_up`: the Sun direction turned north-up (`descale::sun_north_up`), there
    /// when `needs_sun` (the caller's frame check).
    pub(super) fn classify(
        &mut self,
        src: &[u8],
        peak: u8,
        shift_px: [f32; 2],
        roll_deg: f32,
        sun_north_up: Option<[f32; 3]>,
    ) -> Result<&[f32; SECTOR_COUNT], NnError> {
        self.radius_px = self.descale.run(src, peak, shift_px, roll_deg);
        self.trunk.run_on(self.descale.crop())?;
        let f = self.features;
        self.input[..f].copy_from_slice(&self.trunk.output()[..f]);
        let mut k = f;
        for a in &self.aux {
            match a {
                Aux::LogRadius => {
                    self.input[k] = (self.radius_px / self.descale.spec().radius_ref_px).ln();
                    k += 1;
                }
                Aux::SunCam => {
                    self.input[k..k + 3].copy_from_slice(&sun_north_up.unwrap_or([0.0; 3]));
                    k += 3;
                }
            }
        }
        self.sector.input_mut(0)?.copy_from_slice(&self.input);
        self.sector.run()?;
        softmax_into(self.sector.output(0), &mut self.probs);
        Ok(&self.probs)
    }

    /// Position (m, B) from sector `s`'s head on the last frame's features: the
    /// direction's unit vector times exp(ln(K / r) + residual).
    pub(super) fn position(&mut self, s: usize) -> Result<Vector3<f64>, NnError> {
        let Some(h) = self.heads.get_mut(s) else { return Ok(Vector3::from_element(f64::NAN)) };
        h.input_mut(0)?.copy_from_slice(&self.input);
        h.run()?;
        let o = h.output(0);
        let d = Vector3::new(o[0] as f64, o[1] as f64, o[2] as f64);
        let range = (self.range_k_m_px / self.radius_px as f64).ln() + o[3] as f64;
        Ok(d.normalize() * range.exp())
    }

    /// The last frame's sector probabilities.
    pub(super) fn probabilities(&self) -> &[f32; SECTOR_COUNT] {
        &self.probs
    }

    pub(super) fn net_count(&self) -> usize {
        2 + self.heads.len()
    }
}
