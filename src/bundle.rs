//! The model bundle: `models/manifest.toml` and the ONNX files it lists (contract in
//! docs/models.md). Loading checks every file's sha256 and that the roles make a
//! complete estimator, and errors name the file and what is wrong.

use crate::geometry::SECTOR_COUNT;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

pub const FORMAT: u32 = 1;

/// Errors of the bundle module.
#[derive(Debug, Error)]
pub enum BundleError {
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: format {got}, this build reads format {FORMAT}")]
    Format { path: PathBuf, got: u32 },
    #[error("{file}: sha256 {got} does not match the manifest's {want}; the file is corrupted or from another bundle")]
    Checksum { file: PathBuf, got: String, want: String },
    #[error("{path}: net '{name}': {message}")]
    Net { path: PathBuf, name: String, message: String },
    #[error("{path}: incomplete bundle: {message}")]
    Incomplete { path: PathBuf, message: String },
}

/// What a network does in the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    Shift,
    Sector,
    SectorTdCnn,
    SectorTdGru,
    Position,
    Roll,
    /// Trunk bundles: the convolutional trunk on the de-scaled crop (features out).
    Trunk,
    /// Trunk bundles: the sector head on the trunk's features (and the aux inputs).
    SectorHead,
    /// Trunk bundles: a sector's position head on the same vector (direction and
    /// log-range residual out).
    PositionHead,
}

/// The table of roles: what each role's net gives and whether there is one per sector.
/// The bundle checks and the estimator's stages read it, so a new role is one row here
/// (and its stage), not edits across the crate.
impl Role {
    pub const ALL: [Role; 9] = [
        Role::Shift,
        Role::Sector,
        Role::SectorTdCnn,
        Role::SectorTdGru,
        Role::Position,
        Role::Roll,
        Role::Trunk,
        Role::SectorHead,
        Role::PositionHead,
    ];

    /// Length of the net's first output: `None` where any length is taken (the
    /// time-distributed CNN's and the trunk's features, which the next net's input must
    /// match).
    pub fn outputs(self) -> Option<usize> {
        match self {
            Role::Shift => Some(2),
            Role::Sector | Role::SectorTdGru | Role::SectorHead => Some(SECTOR_COUNT),
            Role::SectorTdCnn | Role::Trunk => None,
            Role::Position => Some(3),
            Role::Roll => Some(2),
            Role::PositionHead => Some(4),
        }
    }

    /// Whether the role belongs to a trunk bundle (one trunk on the de-scaled crop, its
    /// heads) rather than to a bundle of whole-frame nets; a bundle is one or the other.
    pub fn of_trunk(self) -> bool {
        matches!(self, Role::Trunk | Role::SectorHead | Role::PositionHead)
    }

    /// Whether the manifest's `output_scale` / `output_offset` map each output to physical
    /// units (shift: px; position: m in B).
    pub fn scaled(self) -> bool {
        matches!(self, Role::Shift | Role::Position)
    }

    /// One net per sector (0..SECTOR_COUNT) rather than one for the bundle.
    pub fn per_sector(self) -> bool {
        matches!(self, Role::Position | Role::Roll | Role::PositionHead)
    }
}

/// How a network's weights are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Quantization {
    #[serde(rename = "int8-qoperator")]
    Int8QOperator,
    #[serde(rename = "float32")]
    Float32,
}

/// How a frame becomes a net's input (the same rule as the training side's
/// `bennunet_train.data.normalise`): a box filter from `source_size` to `input_size`, then
/// one of these (`estimator::preprocess::net_input`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// value = pixel / 255
    Unit,
    /// value = min(pixel / p, 1), p = the frame's 8-bit level at the 99.9th percentile
    /// (at least 1): the exposure taken out before the first convolution.
    Peak,
}

/// One `[[net]]` entry (an unknown key is an error: a misspelt key must not be ignored).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetEntry {
    pub name: String,
    pub role: Role,
    pub file: String,
    pub sha256: String,
    #[serde(default)]
    pub float_file: Option<String>,
    #[serde(default)]
    pub float_sha256: Option<String>,
    pub sector: i32,
    pub input_size: u32,
    pub source_size: u32,
    pub normalisation: Normalisation,
    pub inputs: Vec<String>,
    pub outputs: Vec<String>,
    pub output_scale: Vec<f64>,
    pub output_offset: Vec<f64>,
    pub quantization: Quantization,
    pub arch: String,
    /// The architecture's width (channels of its first convolution; 0 when not recorded).
    #[serde(default)]
    pub width: u32,
    pub macs: u64,
    pub params: u64,
    pub dataset: String,
    pub dataset_seed: u64,
    pub seed: u64,
    #[serde(default = "one")]
    pub frames: u32,
    /// Boresight roll range (deg) of the frames the net was trained on: its data set's
    /// `augment.roll_deg`, [0, 0] for a set without rotation. Narrower than a turn: the
    /// net expects frames de-rotated to north-up (docs/estimator.md). Default a turn.
    #[serde(default = "full_turn")]
    pub roll_deg: [f64; 2],
    #[serde(default)]
    pub metrics: BTreeMap<String, f64>,
    /// The trunk's de-scale (trunk bundles: required on the trunk, absent elsewhere).
    #[serde(default)]
    pub descale: Option<Descale>,
}

/// How a trunk bundle's de-scale stage crops the frame (the training side's
/// `levers.lit_mask` / `apparent_radius` / `crop`, docs/models.md): on the source image,
/// peak-normalised, a pixel of the half-size mask is lit when its 2x2 mean exceeds
/// `threshold` and stays lit after a 3x3 erosion; the apparent radius r is the distance
/// from the target's centre to the farthest lit pixel; the crop's half-side is
/// `margin * r`, resampled to the trunk's input size; the range is
/// `exp(ln(range_k_m_px / r) + residual)`, `range_k_m_px` rescaled by the ratio of the
/// focal lengths when the frames' camera is not the training one's (`fov_deg`): the crop
/// makes the nets blind to the scale, so one bundle may serve several cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Descale {
    pub threshold: f32,
    pub margin: f32,
    /// r of the aux input `log_radius` = ln(r / radius_ref_px) (px at the source size).
    pub radius_ref_px: f32,
    /// range (m) times apparent radius (px at the source size): the range base, for
    /// frames of the training camera.
    pub range_k_m_px: f64,
    /// The training frames' field of view across the source image (deg). Absent in
    /// the bundles exported before 2026-12-18, all trained on MapCam frames.
    #[serde(default = "mapcam_fov_deg")]
    pub fov_deg: f64,
    /// The Gaussian blur (sigma, px of the crop) applied to the crop before the trunk:
    /// the nets see the body's shape and large features, not the facets' fine shading,
    /// which differs from one shape model to the next (docs/models.md "The blurred
    /// crop"). 0 (absent in the bundles exported before 2026-12-24): none.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub blur_sigma_px: f64,
}

/// The widest crop blur a manifest may ask for (px of the crop): its kernel, 3 sigma each
/// side, stays a few per cent of the trunk's 112 px input.
pub const MAX_BLUR_SIGMA_PX: f64 = 4.0;

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn mapcam_fov_deg() -> f64 {
    crate::camera::CameraPreset::MapCam.fov_deg()
}

impl Descale {
    /// The range base for frames of a camera with focal length `f_px` at the source
    /// size: K scales with the focal length (r = f R / range).
    pub fn range_k_for(&self, f_px: f64, source_size: u32) -> f64 {
        let f_train = (source_size as f64 / 2.0) / (self.fov_deg.to_radians() / 2.0).tan();
        self.range_k_m_px * f_px / f_train
    }
}

/// The aux inputs a trunk bundle's heads may take after the trunk's features, in this
/// order, each with its length; the names are the manifest's `inputs` entries. `sun_cam`
/// is an onboard assumption (the Sun direction from the attitude system and the
/// ephemeris, `Frame::sun_cam`).
pub const HEAD_AUX: [(&str, usize); 2] = [("log_radius", 1), ("sun_cam", 3)];

fn one() -> u32 {
    1
}

fn full_turn() -> [f64; 2] {
    [0.0, 360.0]
}

impl NetEntry {
    /// Trained on frames whose roll spans less than a turn, i.e. on north-up frames.
    pub fn north_up(&self) -> bool {
        self.roll_deg[1] - self.roll_deg[0] < 359.0
    }
}

#[derive(Debug, Clone, Deserialize)]
struct RawManifest {
    format: u32,
    #[serde(default)]
    net: Vec<NetEntry>,
    #[serde(default)]
    residuals: Option<Residuals>,
}

/// `[residuals]`: the bundle's measured fix errors, for the navigation filter's
/// measurement model (written by `bennunet eval --record-residuals`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Residuals {
    /// Per sector the estimator chose: the median 3-D position error of its fixes with
    /// status ok, as a fraction of the range (int8, full estimator); 0 = not measured.
    pub position_fraction: [f64; SECTOR_COUNT],
    /// Frames behind each value.
    pub frames: [u32; SECTOR_COUNT],
    /// The labelled set (and split) they were measured on.
    pub measured_on: String,
}

/// A checked bundle.
#[derive(Debug, Clone)]
pub struct Bundle {
    pub dir: PathBuf,
    pub nets: Vec<NetEntry>,
    pub residuals: Option<Residuals>,
}

pub fn sha256_file(path: &Path) -> Result<String, BundleError> {
    let bytes = std::fs::read(path).map_err(|source| BundleError::Io { path: path.to_path_buf(), source })?;
    Ok(Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect())
}

impl Bundle {
    /// Reads `<dir>/manifest.toml`, checks format, entries and checksums.
    pub fn load(dir: &Path) -> Result<Bundle, BundleError> {
        let path = dir.join("manifest.toml");
        let text = std::fs::read_to_string(&path).map_err(|source| BundleError::Io { path: path.clone(), source })?;
        let raw: RawManifest = toml::from_str(&text).map_err(|e| BundleError::Parse { path: path.clone(), message: e.to_string() })?;
        if raw.format != FORMAT {
            return Err(BundleError::Format { path, got: raw.format });
        }
        for n in &raw.net {
            let bad = |message: String| BundleError::Net { path: path.clone(), name: n.name.clone(), message };
            if n.role.per_sector() && !(0..SECTOR_COUNT as i32).contains(&n.sector) {
                return Err(bad(format!("a {:?} net needs a sector in 0..={}, got {}", n.role, SECTOR_COUNT - 1, n.sector)));
            }
            if n.descale.is_some() != (n.role == Role::Trunk) {
                return Err(bad(format!(
                    "a {:?} net {} a [descale] table (only the trunk has one)",
                    n.role,
                    if n.descale.is_some() { "must not have" } else { "needs" }
                )));
            }
            if let Some(d) = &n.descale
                && !(d.threshold > 0.0
                    && d.threshold < 1.0
                    && d.margin > 0.0
                    && d.radius_ref_px > 0.0
                    && d.range_k_m_px > 0.0
                    && d.range_k_m_px.is_finite()
                    && d.fov_deg > 0.0
                    && d.fov_deg < 170.0
                    && (0.0..=MAX_BLUR_SIGMA_PX).contains(&d.blur_sigma_px))
            {
                return Err(bad(format!(
                    "descale {d:?}: threshold must be in (0, 1), margin, radius_ref_px, range_k_m_px positive, fov_deg in (0, 170) and blur_sigma_px in [0, {MAX_BLUR_SIGMA_PX}]"
                )));
            }
            if let Some(bad_in) = n.role.of_trunk().then(|| n.inputs.iter().skip(1).find(|i| !HEAD_AUX.iter().any(|(a, _)| a == i))).flatten() {
                return Err(bad(format!("unknown input '{bad_in}': a head takes 'features' then any of {:?}", HEAD_AUX.map(|a| a.0))));
            }
            if n.input_size == 0 || n.source_size == 0 || n.source_size % n.input_size != 0 {
                return Err(bad(format!("input_size {} must divide source_size {}", n.input_size, n.source_size)));
            }
            if let Some(v) = n.output_scale.iter().chain(&n.output_offset).find(|v| !v.is_finite()) {
                return Err(bad(format!("output_scale and output_offset must be finite numbers, found {v}")));
            }
            if let (true, Some(want_out)) = (n.role.scaled(), n.role.outputs())
                && (n.output_scale.len() != want_out || n.output_offset.len() != want_out)
            {
                return Err(bad(format!("output_scale and output_offset need {want_out} values")));
            }
            // The flown file must be there; the float twin (ground evaluation only) is
            // checked when present, since bundles may ship without it.
            let float = n.float_file.as_ref().filter(|f| dir.join(f).exists());
            for (file, sum) in [(Some(&n.file), Some(&n.sha256)), (float, n.float_sha256.as_ref())] {
                if let (Some(f), Some(want)) = (file, sum) {
                    let fp = dir.join(f);
                    let got = sha256_file(&fp)?;
                    if &got != want {
                        return Err(BundleError::Checksum { file: fp, got, want: want.clone() });
                    }
                }
            }
        }
        if let Some(r) = &raw.residuals
            && let Some(v) = r.position_fraction.iter().find(|v| !(v.is_finite() && **v >= 0.0))
        {
            return Err(BundleError::Parse { path, message: format!("[residuals] position_fraction must be finite and non-negative, found {v}") });
        }
        let bundle = Bundle { dir: dir.to_path_buf(), nets: raw.net, residuals: raw.residuals };
        bundle.check_complete(&path)?;
        bundle.check_roll(&path)?;
        Ok(bundle)
    }

    /// Every net after the shift net must expect the same frames: all free roll or all
    /// north-up (the shift net runs before the de-rotation, so it may be either).
    fn check_roll(&self, path: &Path) -> Result<(), BundleError> {
        let mut after_shift = self.nets.iter().filter(|n| n.role != Role::Shift);
        let Some(first) = after_shift.next() else { return Ok(()) };
        match after_shift.find(|n| n.north_up() != first.north_up()) {
            None => Ok(()),
            Some(n) => {
                let (nu, free) = if first.north_up() { (first, n) } else { (n, first) };
                Err(BundleError::Net {
                    path: path.to_path_buf(),
                    name: free.name.clone(),
                    message: format!(
                        "trained on roll {:?} deg (free roll) while {} expects north-up frames (roll {:?} deg): retrain one of them so that every net after the shift net sees the same roll",
                        free.roll_deg, nu.name, nu.roll_deg
                    ),
                })
            }
        }
    }

    /// The nets after the shift net expect north-up frames: each frame needs the attitude
    /// system's roll (docs/estimator.md "North-up bundles"). Uniform across them by `load`.
    pub fn north_up(&self) -> bool {
        self.nets.iter().any(|n| n.role != Role::Shift && n.north_up())
    }

    fn check_complete(&self, path: &Path) -> Result<(), BundleError> {
        let inc = |message: String| Err(BundleError::Incomplete { path: path.to_path_buf(), message });
        let count = |r: Role| self.nets.iter().filter(|n| n.role == r).count();
        if count(Role::Shift) != 1 {
            return inc(format!("{} shift nets, need exactly 1", count(Role::Shift)));
        }
        let trunk = self.is_trunk();
        if let Some(n) = self.nets.iter().find(|n| n.role != Role::Shift && n.role.of_trunk() != trunk) {
            return inc(format!("net '{}' ({:?}) mixes a trunk bundle's nets with whole-frame nets: a bundle is one or the other", n.name, n.role));
        }
        if trunk {
            if count(Role::Trunk) != 1 || count(Role::SectorHead) != 1 {
                return inc(format!("{} trunk and {} sector_head nets, need exactly 1 each", count(Role::Trunk), count(Role::SectorHead)));
            }
            if !self.north_up() {
                return inc(
                    "a trunk bundle's roll is the attitude system's prior: its nets must be trained north-up (roll_deg narrower than a turn)".into(),
                );
            }
        } else {
            if count(Role::Sector) == 0 && count(Role::SectorTdCnn) == 0 {
                return inc("no sector classifier (sector or sector_td_cnn + sector_td_gru)".into());
            }
            if count(Role::SectorTdCnn) != count(Role::SectorTdGru) {
                return inc("sector_td_cnn and sector_td_gru come in pairs".into());
            }
        }
        for role in Role::ALL.into_iter().filter(|r| r.per_sector() && r.of_trunk() == trunk) {
            let mut seen = [0usize; SECTOR_COUNT];
            for n in self.nets.iter().filter(|n| n.role == role) {
                seen[n.sector as usize] += 1;
            }
            let missing: Vec<usize> = (0..SECTOR_COUNT).filter(|&s| seen[s] == 0).collect();
            let dup: Vec<usize> = (0..SECTOR_COUNT).filter(|&s| seen[s] > 1).collect();
            if !missing.is_empty() {
                return inc(format!("{role:?} nets missing for sectors {missing:?}"));
            }
            if !dup.is_empty() {
                return inc(format!("more than one {role:?} net for sectors {dup:?}"));
            }
        }
        Ok(())
    }

    /// One trunk on the de-scaled crop and its heads (`Role::of_trunk`), not whole-frame
    /// nets.
    pub fn is_trunk(&self) -> bool {
        self.nets.iter().any(|n| n.role == Role::Trunk)
    }

    /// Whether the nets take the Sun direction in the camera frame (`Frame::sun_cam`), an
    /// onboard assumption the manifest records as a head input `sun_cam`.
    pub fn needs_sun(&self) -> bool {
        self.nets.iter().any(|n| n.inputs.iter().any(|i| i == "sun_cam"))
    }

    /// The net of a role (and sector, for per-sector roles).
    pub fn net(&self, role: Role, sector: Option<u32>) -> Option<&NetEntry> {
        self.nets.iter().find(|n| n.role == role && sector.is_none_or(|s| n.sector == s as i32))
    }

    /// The per-sector fix residuals as the filter takes them (`[residuals]`).
    pub fn residual_fractions(&self) -> Option<&[f64; SECTOR_COUNT]> {
        self.residuals.as_ref().map(|r| &r.position_fraction)
    }

    /// Total size of the bundle's (quantized) model files, bytes.
    pub fn size_bytes(&self) -> u64 {
        self.nets.iter().filter_map(|n| std::fs::metadata(self.dir.join(&n.file)).ok()).map(|m| m.len()).sum()
    }
}
