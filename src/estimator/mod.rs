//! The hybrid onboard estimator: one camera frame in, one pose estimate out, with the
//! model bundle of `models/manifest.toml`.
//!
//! Per frame, in this fixed order: (1) resample the frame to the bundle's source size
//! and estimate the target's pixel shift with the shift net; (2) de-shift the frame so
//! the target is centred; (3) classify the sector (single-frame net, or the
//! time-distributed CNN + GRU over the last frames); (4) run the chosen sector's
//! position and roll regressors, both sectors' when the top two probabilities are
//! close; (5) compose the pose r_B, q_BC = R_nadir(r) Rz(roll) R_off(shift)
//! (docs/conventions.md). Every net is built once at start-up; the per-frame path works
//! in buffers made then and takes the frame borrowed.

pub mod frame;
mod lane;
pub mod preprocess;

use crate::attitude::{Pointing, attitude, pitch_yaw_deg, quaternion};
use crate::bundle::{Bundle, BundleError, NetEntry, Normalisation, Role};
use crate::camera::Camera;
use crate::geometry::{LatLon, SECTOR_COUNT, SectorId};
use crate::nn::{Net, NnError, Session};
use frame::{Frame, FrameFault};
use lane::Lane;
use nalgebra::Vector3;
use preprocess::Stats;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;
use thiserror::Error;

/// Longest sequence window of a time-distributed classifier.
pub const MAX_WINDOW: usize = 8;

/// Errors of the estimator module (start-up only: frames get a status, not an error).
#[derive(Debug, Error)]
pub enum EstimatorError {
    #[error(transparent)]
    Bundle(#[from] BundleError),
    #[error(transparent)]
    Nn(#[from] NnError),
    #[error("{file}: net '{name}': {message}")]
    Net { file: PathBuf, name: String, message: String },
    #[error("net '{name}' has no float twin in the bundle ({file} missing); evaluate the int8 bundle or export the float models")]
    NoFloat { name: String, file: PathBuf },
    #[error("estimator config: key '{key}': {message}")]
    Config { key: &'static str, message: String },
    #[error("the bundle has no {0} classifier; choose the other one in [estimator] classifier")]
    NoClassifier(&'static str),
}

/// Which sector classifier runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Classifier {
    /// The single-frame net (`sector`).
    Single,
    /// The time-distributed CNN + GRU over the last `frames` frames (`sector_td_*`); the
    /// single-frame net answers until the window is full, when the bundle has one.
    Sequence,
}

/// Where the reported roll comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RollSource {
    /// The prior for a north-up bundle (its roll nets are not run), the roll nets for a
    /// free-roll bundle.
    Auto,
    /// The roll nets (north-up: the prior plus the net's residual).
    Nets,
    /// The frame's roll prior alone; a north-up bundle only.
    Prior,
}

/// Which weights fly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    /// The bundle's files (int8 QOperator).
    Int8,
    /// The float twins under `float/` (ground evaluation).
    Float,
}

/// Estimator settings (`[estimator]` in config/bennunet.toml and config/navd.toml).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Full field of view of the camera across the frame width, degrees.
    pub fov_deg: f64,
    pub classifier: Classifier,
    pub precision: Precision,
    /// Both sectors' regressors run when top-1 minus top-2 probability is below this.
    pub border_margin: f32,
    /// Estimates below this confidence get the low-confidence status.
    pub min_confidence: f32,
    /// A frame whose 99.9th-percentile level is below this (8-bit) has no target.
    pub min_peak_level: u8,
    /// A frame with more than this fraction of pixels at full scale is invalid.
    pub max_saturated_fraction: f32,
    /// Larger frames are refused (the frame service is sized for 1024 x 1024).
    pub max_frame_side: u32,
    /// A shift beyond this fraction of the frame width puts the target out of view.
    pub max_shift_fraction: f32,
    /// Where the reported roll comes from (north-up bundles: the prior by default).
    pub roll_source: RollSource,
    /// Threads of the estimator: 1 runs every net on the caller's thread; 2 runs the roll
    /// nets on a helper thread beside the position nets (a dual-core flight computer), or,
    /// with the roll from the prior, a border frame's second position net. The estimates
    /// are the same bits either way.
    pub lanes: u8,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            fov_deg: 3.97,
            classifier: Classifier::Single,
            precision: Precision::Int8,
            border_margin: 0.15,
            min_confidence: 0.25,
            min_peak_level: 8,
            max_saturated_fraction: 0.9,
            max_frame_side: 1024,
            max_shift_fraction: 0.75,
            roll_source: RollSource::Auto,
            lanes: 2,
        }
    }
}

impl EstimatorConfig {
    pub fn validate(&self) -> Result<(), EstimatorError> {
        let bad = |key, message: &str| Err(EstimatorError::Config { key, message: message.to_string() });
        if !(self.fov_deg > 0.0 && self.fov_deg < 170.0) {
            return bad("fov_deg", "must be in (0, 170) degrees");
        }
        if !(0.0..=1.0).contains(&self.border_margin) {
            return bad("border_margin", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return bad("min_confidence", "must be in [0, 1]");
        }
        if !(self.max_saturated_fraction > 0.0 && self.max_saturated_fraction <= 1.0) {
            return bad("max_saturated_fraction", "must be in (0, 1]");
        }
        if self.max_frame_side == 0 {
            return bad("max_frame_side", "must be positive");
        }
        if !(self.max_shift_fraction > 0.0) {
            return bad("max_shift_fraction", "must be positive");
        }
        if !(1..=2).contains(&self.lanes) {
            return bad("lanes", "must be 1 (one thread) or 2 (regressors on a helper thread too)");
        }
        Ok(())
    }
}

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

impl StageLatency {
    pub fn total_us(&self) -> u32 {
        self.preprocess_us + self.shift_us + self.sector_us + self.regress_us + self.pose_us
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
    pub latency: StageLatency,
}

impl Estimate {
    fn empty(status: Status, fault: Option<FrameFault>) -> Estimate {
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
            latency: StageLatency::default(),
        }
    }

    /// The pose fields as bits, for determinism checks (latency excluded).
    pub fn pose_bits(&self) -> [u64; 11] {
        [
            self.status as u64,
            self.confidence.to_bits() as u64,
            self.position_m[0].to_bits(),
            self.position_m[1].to_bits(),
            self.position_m[2].to_bits(),
            self.q_bc[0].to_bits(),
            self.q_bc[1].to_bits(),
            self.q_bc[2].to_bits(),
            self.q_bc[3].to_bits(),
            ((self.shift_px[0].to_bits() as u64) << 32) | self.shift_px[1].to_bits() as u64,
            self.sector as u64 | ((self.second_sector.map_or(255, |s| s) as u64) << 8),
        ]
    }
}

/// How a net of the bundle is fed and read: its input size and normalisation, and the
/// per-output scale and offset to physical units (from its manifest entry).
#[derive(Debug, Clone, Copy)]
struct Io {
    input_size: usize,
    norm: Normalisation,
    scale: [f64; 3],
    offset: [f64; 3],
}

impl Io {
    /// Physical output k of raw outputs = raw * scale + offset (NaN when missing).
    fn physical(&self, raw: &[f32], k: usize) -> f64 {
        let v = raw.get(k).copied().unwrap_or(f32::NAN) as f64;
        v * self.scale[k.min(2)] + self.offset[k.min(2)]
    }

    fn position(&self, raw: &[f32]) -> Vector3<f64> {
        Vector3::new(self.physical(raw, 0), self.physical(raw, 1), self.physical(raw, 2))
    }
}

/// A net of the bundle with its session and how to feed it.
#[derive(Debug)]
struct Slot {
    io: Io,
    session: Session,
}

impl Slot {
    fn output(&self) -> &[f32] {
        self.session.output(0)
    }

    /// Physical output k = raw * scale + offset.
    fn physical(&self, k: usize) -> f64 {
        self.io.physical(self.output(), k)
    }

    /// Runs on a source image, preparing the input in the session's own buffer.
    fn feed(&mut self, src: &[u8], s: usize, stats: &Stats) -> Result<(), NnError> {
        let (n, norm) = (self.io.input_size, self.io.norm);
        preprocess::net_input(src, s, n, norm, stats, self.session.input_mut(0)?);
        self.session.run()
    }

    /// Runs on the centred image, whose input for this size and normalisation the
    /// cache computes once per frame for every net that shares it.
    fn feed_centred(&mut self, centred: &[u8], s: usize, stats: &Stats, cache: &mut InputCache) -> Result<(), NnError> {
        self.run_on(cache.get(centred, s, self.io.input_size, self.io.norm, stats))
    }

    /// Runs on a prepared input (input_size^2 values); a wrong length is an error, not a
    /// panic.
    fn run_on(&mut self, x: &[f32]) -> Result<(), NnError> {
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

/// Why a frame's nets gave no answer: either way the frame gets an inference fault
/// (start-up has already checked every file, so there is nothing more to name).
#[derive(Debug)]
enum RunError {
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
struct SlotSpec {
    io: Io,
    net: Net,
}

impl SlotSpec {
    fn of(slot: &Slot) -> SlotSpec {
        SlotSpec { io: slot.io, net: slot.session.net().clone() }
    }

    fn build(self) -> Result<Slot, NnError> {
        Ok(Slot { io: self.io, session: Session::new(self.net)? })
    }
}

/// The centred image's net input, kept for the nets of a frame that share its input size
/// and normalisation (sector, position, roll: the box filter and scaling run once).
#[derive(Debug)]
struct InputCache {
    key: Option<(usize, Normalisation)>,
    /// Capacity source_size^2, made at start-up: no allocation per frame.
    data: Vec<f32>,
}

impl InputCache {
    fn get(&mut self, centred: &[u8], s: usize, n: usize, norm: Normalisation, stats: &Stats) -> &[f32] {
        if self.key != Some((n, norm)) {
            self.data.resize(n * n, 0.0);
            preprocess::net_input(centred, s, n, norm, stats, &mut self.data);
            self.key = Some((n, norm));
        }
        &self.data
    }
}

/// The time-distributed classifier: per-frame CNN, GRU step, and a window of features.
#[derive(Debug)]
struct Sequence {
    cnn: Slot,
    gru: Session,
    frames: usize,
    features: usize,
    /// GRU state width (<= 256, checked at start-up).
    hidden: usize,
    window: heapless::Deque<[f32; 256], MAX_WINDOW>,
}

/// Which regressors run where, beside the position nets on the caller's thread.
#[derive(Debug)]
enum Work {
    /// Every net on the caller's thread: the roll nets, or none when the roll is the prior.
    Here(Option<Vec<Slot>>),
    /// The roll nets on the lane.
    RollLane(Lane),
    /// No roll nets (the roll is the prior); a border frame's second position net on the
    /// lane (its own sessions of the position nets).
    PositionLane(Lane),
}

/// The estimator. Built once; `estimate` per frame.
#[derive(Debug)]
pub struct Estimator {
    cfg: EstimatorConfig,
    camera: Camera,
    source_size: usize,
    shift: Slot,
    sector: Option<Slot>,
    sequence: Option<Sequence>,
    position: Vec<Slot>,
    work: Work,
    /// The frame as the 8-bit source image (source_size^2).
    src: Vec<u8>,
    /// Float scratch for frames whose side is not a multiple of the source size.
    scratch: Vec<f32>,
    /// The de-shifted (and, north-up, de-rotated) source image.
    centred: Vec<u8>,
    /// The sector and regressor nets expect north-up frames (a roll prior per frame).
    north_up: bool,
    centred_input: InputCache,
    probs: [f32; SECTOR_COUNT],
}

fn softmax_into(logits: &[f32], out: &mut [f32; SECTOR_COUNT]) {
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

/// A blend shorter than this fraction of the weighted mean range of its two answers
/// (answers more than ~90 deg apart at equal weights, cos 45 deg) is not taken.
const BLEND_MIN_RANGE_RATIO: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// One sector's regressor answer: (position in B, roll deg), its sector, its probability.
type SectorAnswer = ((Vector3<f64>, f64), usize, f32);

/// The pose from the top-1 sector's answer and, on a border frame, the runner-up's:
/// (position, roll deg, confidence, blended). A position must lie in the extended sector
/// of the net that produced it; two consistent answers blend with probability weights
/// (roll as a circular mean) when the blend itself lies in either extended sector and
/// is not pulled into the body (docs/estimator.md "Border frames").
fn compose(top: SectorAnswer, second: Option<SectorAnswer>) -> (Vector3<f64>, f64, f32, bool) {
    // Sector k's extended bounds alone (not every sector's, as extended_sector_mask would).
    let inside = |c: &(Vector3<f64>, f64), k: usize| match (LatLon::of(&c.0), SectorId::new(k as u32)) {
        (Ok(ll), Ok(s)) => s.extended_bounds().contains(ll),
        _ => false,
    };
    let (ca, a, pa) = top;
    let Some((cb, b, pb)) = second else {
        return (ca.0, ca.1, if inside(&ca, a) { pa } else { pa * 0.5 }, false);
    };
    match (inside(&ca, a), inside(&cb, b)) {
        (true, true) => {
            let (wa, wb) = (pa as f64 / (pa + pb) as f64, pb as f64 / (pa + pb) as f64);
            let (ra, rb) = (ca.1.to_radians(), cb.1.to_radians());
            let roll = (wa * ra.sin() + wb * rb.sin()).atan2(wa * ra.cos() + wb * rb.cos()).to_degrees();
            let blend = (ca.0 * wa + cb.0 * wb, roll);
            // Two far-apart sectors (the classifier torn between two sides of the body)
            // average to a point that neither sector admits, or (near-antipodal answers)
            // to one deep inside the body: the top-1 alone is then the better answer.
            let shrink = blend.0.norm() / (wa * ca.0.norm() + wb * cb.0.norm());
            let ok = (inside(&blend, a) || inside(&blend, b)) && shrink >= BLEND_MIN_RANGE_RATIO;
            if ok { (blend.0, blend.1, pa + pb, true) } else { (ca.0, ca.1, pa, false) }
        }
        (true, false) => (ca.0, ca.1, pa, false),
        (false, true) => (cb.0, cb.1, pb, false),
        (false, false) => (ca.0, ca.1, pa * 0.5, false),
    }
}

fn top2(p: &[f32; SECTOR_COUNT]) -> (usize, usize) {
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

fn micros(t: Instant) -> u32 {
    t.elapsed().as_micros().min(u32::MAX as u128) as u32
}

impl Estimator {
    /// Loads and checks the bundle in `dir` and builds every net.
    pub fn load(dir: &std::path::Path, cfg: &EstimatorConfig) -> Result<Estimator, EstimatorError> {
        let bundle = Bundle::load(dir)?;
        Estimator::new(&bundle, cfg)
    }

    /// Builds every net of a checked bundle.
    pub fn new(bundle: &Bundle, cfg: &EstimatorConfig) -> Result<Estimator, EstimatorError> {
        cfg.validate()?;
        let source_size = bundle.nets.first().map_or(0, |n| n.source_size as usize);
        for n in &bundle.nets {
            if n.source_size as usize != source_size {
                return Err(Estimator::net_err(bundle, n, format!("source_size {} differs from the bundle's {}", n.source_size, source_size)));
            }
        }
        let camera = Camera::new(cfg.fov_deg, source_size as u32, source_size as u32)
            .map_err(|e| EstimatorError::Config { key: "fov_deg", message: e.to_string() })?;
        let slot = |n: &NetEntry, outputs: usize| Estimator::slot(bundle, n, cfg.precision, outputs);
        let need = |role: Role, sector: Option<u32>| {
            bundle.net(role, sector).ok_or(BundleError::Incomplete { path: bundle.dir.join("manifest.toml"), message: format!("no {role:?} net") })
        };
        let shift = slot(need(Role::Shift, None)?, 2)?;
        let sector = match bundle.net(Role::Sector, None) {
            Some(n) => Some(slot(n, SECTOR_COUNT)?),
            None => None,
        };
        let sequence = match (bundle.net(Role::SectorTdCnn, None), bundle.net(Role::SectorTdGru, None)) {
            (Some(c), Some(g)) => Some(Estimator::sequence(bundle, c, g, cfg.precision)?),
            _ => None,
        };
        match cfg.classifier {
            Classifier::Single if sector.is_none() => return Err(EstimatorError::NoClassifier("single-frame (sector)")),
            Classifier::Sequence if sequence.is_none() => return Err(EstimatorError::NoClassifier("sequence (sector_td_cnn + sector_td_gru)")),
            _ => {}
        }
        let north_up = bundle.north_up();
        let roll_from_prior = match (cfg.roll_source, north_up) {
            (RollSource::Auto, n) => n,
            (RollSource::Nets, _) => false,
            (RollSource::Prior, true) => true,
            (RollSource::Prior, false) => {
                return Err(EstimatorError::Config {
                    key: "roll_source",
                    message: "\"prior\" needs a north-up bundle; this one's nets take free-roll frames, so its roll nets give the roll: set \"auto\" or \"nets\"".into(),
                });
            }
        };
        let mut position = Vec::with_capacity(SECTOR_COUNT);
        let mut roll = Vec::with_capacity(SECTOR_COUNT);
        for s in 0..SECTOR_COUNT as u32 {
            position.push(slot(need(Role::Position, Some(s))?, 3)?);
            // Bundle::load has checked that every sector has its roll net; build it only
            // when it runs.
            if !roll_from_prior {
                roll.push(slot(need(Role::Roll, Some(s))?, 2)?);
            }
        }
        let lane = |nets: &[Slot]| {
            Lane::spawn(nets.iter().map(SlotSpec::of).collect(), source_size)
                .map_err(|e| EstimatorError::Config { key: "lanes", message: format!("cannot start the lane thread: {e}; set lanes = 1") })
        };
        let work = match (cfg.lanes, roll_from_prior) {
            (1, true) => Work::Here(None),
            (1, false) => Work::Here(Some(roll)),
            (_, true) => Work::PositionLane(lane(&position)?),
            (_, false) => Work::RollLane(lane(&roll)?),
        };
        Ok(Estimator {
            cfg: cfg.clone(),
            camera,
            source_size,
            shift,
            sector,
            sequence,
            position,
            work,
            src: vec![0; source_size * source_size],
            scratch: vec![0.0; source_size * source_size],
            centred: vec![0; source_size * source_size],
            north_up,
            centred_input: InputCache { key: None, data: Vec::with_capacity(source_size * source_size) },
            probs: [0.0; SECTOR_COUNT],
        })
    }

    fn net_err(bundle: &Bundle, n: &NetEntry, message: String) -> EstimatorError {
        EstimatorError::Net { file: bundle.dir.join(&n.file), name: n.name.clone(), message }
    }

    fn file(bundle: &Bundle, n: &NetEntry, precision: Precision) -> Result<PathBuf, EstimatorError> {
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

    fn slot(bundle: &Bundle, n: &NetEntry, precision: Precision, outputs: usize) -> Result<Slot, EstimatorError> {
        let s = n.input_size as usize;
        let net = Net::load(&Estimator::file(bundle, n, precision)?, &[vec![1, 1, s, s]])?;
        let session = Session::new(net)?;
        let got = session.output(0).len();
        if outputs > 0 && got != outputs {
            return Err(Estimator::net_err(bundle, n, format!("{:?} net gives {got} outputs, the estimator needs {outputs}", n.role)));
        }
        let three = |v: &[f64], d: f64| [v.first().copied().unwrap_or(d), v.get(1).copied().unwrap_or(d), v.get(2).copied().unwrap_or(d)];
        Ok(Slot {
            io: Io { input_size: s, norm: n.normalisation, scale: three(&n.output_scale, 1.0), offset: three(&n.output_offset, 0.0) },
            session,
        })
    }

    fn sequence(bundle: &Bundle, c: &NetEntry, g: &NetEntry, precision: Precision) -> Result<Sequence, EstimatorError> {
        let cnn = Estimator::slot(bundle, c, precision, 0)?;
        let features = cnn.output().len();
        let gfile = Estimator::file(bundle, g, precision)?;
        let declared = crate::nn::declared_input_shapes(&gfile)?;
        let hidden = declared.get(1).and_then(|s| s.last().copied()).unwrap_or(0);
        if features == 0 || features > 256 || hidden == 0 || hidden > 256 || declared.first().and_then(|s| s.last().copied()) != Some(features) {
            return Err(Estimator::net_err(
                bundle,
                g,
                format!("GRU step inputs {declared:?} do not fit the CNN's {features} features (1..=256 supported)"),
            ));
        }
        let gru = Session::new(Net::load(&gfile, &[vec![1, features], vec![1, hidden]])?)?;
        if gru.output(0).len() != SECTOR_COUNT || gru.output(1).len() != hidden {
            return Err(Estimator::net_err(bundle, g, format!("GRU step outputs must be {SECTOR_COUNT} logits and a {hidden}-state")));
        }
        let frames = (c.frames.max(g.frames) as usize).clamp(1, MAX_WINDOW);
        Ok(Sequence { cnn, gru, frames, features, hidden, window: heapless::Deque::new() })
    }

    /// The bundle's source size (frames are resampled to it).
    pub fn source_size(&self) -> usize {
        self.source_size
    }

    /// The camera model at the source size.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Forgets the sequence window (a new, unrelated frame sequence starts).
    pub fn reset(&mut self) {
        if let Some(q) = self.sequence.as_mut() {
            q.window.clear();
        }
    }

    /// Whether frames need the attitude system's roll (`Frame::roll_prior_deg`): the
    /// bundle's nets were trained on north-up frames.
    pub fn needs_roll_prior(&self) -> bool {
        self.north_up
    }

    /// The de-shifted (north-up: and de-rotated) 8-bit source image of the last frame
    /// (for inspection).
    pub fn centred_image(&self) -> &[u8] {
        &self.centred
    }

    /// Class probabilities of the last frame.
    pub fn probabilities(&self) -> &[f32; SECTOR_COUNT] {
        &self.probs
    }

    /// Runs every per-frame path once on a synthetic frame (a lit disc), whatever the
    /// nets make of it: the shift limit is not applied and two sectors' regressors run, so
    /// both threads' nets and the pose composition run; then forgets it (`reset`). The
    /// first real frame then finds its code and memory touched: under emulation each code
    /// path is translated on its first run, on hardware it page-faults in, and either made
    /// navd's first frame tens of milliseconds late. Estimates afterwards are the same bits
    /// as without it. Start-up only (it allocates the frame). Returns its stage times.
    pub fn warm_up(&mut self) -> StageLatency {
        let s = self.source_size;
        let c = s as f32 / 2.0;
        let disc: Vec<u8> = (0..s * s)
            .map(|i| {
                let (x, y) = ((i % s) as f32 - c, (i / s) as f32 - c);
                if x * x + y * y < (0.3 * s as f32).powi(2) { (140.0 + 0.3 * x) as u8 } else { 0 }
            })
            .collect();
        let frame = Frame::u8(s as u32, s as u32, &disc).with_roll_prior(Some(0.0));
        // A sequence classifier runs its GRU once its window is full.
        let runs = self.sequence.as_ref().map_or(1, |q| q.frames.max(1));
        let mut lat = StageLatency::default();
        for _ in 0..runs {
            lat = match self.try_estimate_as(&frame, true) {
                Ok(e) => e.latency,
                Err(_) => StageLatency::default(),
            };
        }
        self.reset();
        lat
    }

    /// One frame. Never panics on bad input: a frame that cannot be used gets a status.
    pub fn estimate(&mut self, frame: &Frame) -> Estimate {
        match self.try_estimate_as(frame, false) {
            Ok(e) => e,
            // A run error after start-up (which tract does not produce for fixed
            // shapes) is answered like a bad frame.
            Err(_) => Estimate::empty(Status::InvalidFrame, Some(FrameFault::Inference)),
        }
    }

    /// `warm_up`: the shift limit is not applied and two sectors' regressors run, so that
    /// every stage runs whatever the nets make of the frame.
    fn try_estimate_as(&mut self, frame: &Frame, warm_up: bool) -> Result<Estimate, RunError> {
        let t0 = Instant::now();
        let mut lat = StageLatency::default();
        if let Err(f) = frame.check(self.cfg.max_frame_side) {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(f)));
        }
        let s = self.source_size;
        preprocess::source_into(frame, s, &mut self.scratch, &mut self.src);
        let st = preprocess::stats(&self.src);
        lat.preprocess_us = micros(t0);
        if st.saturated_fraction > self.cfg.max_saturated_fraction {
            let mut e = Estimate::empty(Status::InvalidFrame, Some(FrameFault::Saturated));
            e.peak_level = st.peak_level;
            return Ok(e);
        }
        if st.peak_level < self.cfg.min_peak_level {
            let mut e = Estimate::empty(Status::TargetNotFound, None);
            e.peak_level = st.peak_level;
            e.latency = lat;
            return Ok(e);
        }

        // A frame with a target that a north-up bundle cannot use without the roll.
        let prior = match (self.north_up, frame.roll_prior_deg) {
            (false, _) => None,
            (true, Some(r)) if r.is_finite() => Some(r),
            (true, _) => {
                let mut e = Estimate::empty(Status::InvalidFrame, Some(FrameFault::NoRollPrior));
                e.peak_level = st.peak_level;
                return Ok(e);
            }
        };

        // (1) shift
        let t = Instant::now();
        self.shift.feed(&self.src, s, &st)?;
        let shift = [self.shift.physical(0), self.shift.physical(1)];
        lat.shift_us = micros(t);
        if !(shift[0].is_finite() && shift[1].is_finite()) {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite)));
        }
        let limit = self.cfg.max_shift_fraction as f64 * s as f64;
        if shift[0].hypot(shift[1]) > limit && !warm_up {
            let mut e = Estimate::empty(Status::TargetNotFound, None);
            e.shift_px = [shift[0] as f32, shift[1] as f32];
            e.peak_level = st.peak_level;
            e.latency = lat;
            return Ok(e);
        }

        // (2) de-shift, (3) classify
        let t = Instant::now();
        let shift_f = [shift[0] as f32, shift[1] as f32];
        match prior {
            None => preprocess::deshift_into(&self.src, s, shift_f, &mut self.centred),
            Some(r) => preprocess::derotate_into(&self.src, s, shift_f, r, &mut self.centred),
        }
        self.centred_input.key = None;
        let cst = preprocess::stats(&self.centred);
        self.classify(&cst)?;
        lat.sector_us = micros(t);
        if self.probs.iter().any(|p| !p.is_finite()) {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite)));
        }
        let (a, b) = top2(&self.probs);
        let (pa, pb) = (self.probs[a], self.probs[b]);
        let border = pa - pb < self.cfg.border_margin || warm_up;

        // (4) regressors of the chosen sector(s)
        let t = Instant::now();
        let [mut ca, mut cb] = self.regress([a, b], if border { 2 } else { 1 }, &cst)?;
        if let Some(r) = prior {
            // North-up nets answer the roll left after the de-rotation.
            ca.1 += r as f64;
            cb.1 += r as f64;
        }
        lat.regress_us = micros(t);

        // (5) compose
        let t = Instant::now();
        let (pos, roll, conf, blended) = compose((ca, a, pa), border.then_some((cb, b, pb)));
        let roll = crate::geometry::wrap_lon(roll);
        let pointing = Pointing { roll_deg: roll, shift_px: shift };
        let q = match attitude(&pos, &pointing, &self.camera) {
            Ok(r) => quaternion(&r),
            Err(_) => return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite))),
        };
        let (pitch, yaw) = pitch_yaw_deg(&self.camera, shift);
        let conf = conf.clamp(0.0, 1.0);
        let finite = pos.iter().all(|v| v.is_finite()) && roll.is_finite() && q.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Ok(Estimate::empty(Status::InvalidFrame, Some(FrameFault::NonFinite)));
        }
        lat.pose_us = micros(t);
        Ok(Estimate {
            status: if conf >= self.cfg.min_confidence { Status::Ok } else { Status::LowConfidence },
            fault: None,
            confidence: conf,
            position_m: [pos.x, pos.y, pos.z],
            q_bc: [q.w, q.i, q.j, q.k],
            shift_px: shift_f,
            roll_deg: roll,
            pitch_deg: pitch,
            yaw_deg: yaw,
            sector: a as u8,
            sector_probability: pa,
            second_sector: if border { Some(b as u8) } else { None },
            blended,
            peak_level: st.peak_level,
            latency: lat,
        })
    }

    /// Sector probabilities of the centred frame into `probs`.
    fn classify(&mut self, st: &Stats) -> Result<(), NnError> {
        let s = self.source_size;
        let use_seq = self.cfg.classifier == Classifier::Sequence;
        if use_seq && let Some(q) = self.sequence.as_mut() {
            q.cnn.feed_centred(&self.centred, s, st, &mut self.centred_input)?;
            let mut f = [0f32; 256];
            let n = q.features;
            f[..n].copy_from_slice(&q.cnn.output()[..n]);
            if q.window.len() == q.frames {
                q.window.pop_front();
            }
            // Cannot fail: the window was just made room in.
            let _ = q.window.push_back(f);
            if q.window.len() == q.frames || self.sector.is_none() {
                // The GRU runs over the window from a zero state, as in training.
                q.gru.input_mut(1)?.fill(0.0);
                for feats in q.window.iter() {
                    q.gru.input_mut(0)?.copy_from_slice(&feats[..n]);
                    q.gru.run()?;
                    // next_state -> state, through a stack copy (both live in the session).
                    let h = q.hidden.min(256);
                    let mut next = [0f32; 256];
                    next[..h].copy_from_slice(&q.gru.output(1)[..h]);
                    q.gru.input_mut(1)?[..h].copy_from_slice(&next[..h]);
                }
                softmax_into(q.gru.output(0), &mut self.probs);
                return Ok(());
            }
        }
        match self.sector.as_mut() {
            Some(net) => {
                net.feed_centred(&self.centred, s, st, &mut self.centred_input)?;
                softmax_into(net.output(), &mut self.probs);
            }
            // Sequence-only bundle before its window fills: no preference yet.
            None => self.probs = [1.0 / SECTOR_COUNT as f32; SECTOR_COUNT],
        }
        Ok(())
    }

    /// Position (m, B) and roll (deg; 0 when the roll is the prior alone) of the
    /// regressors of `sectors[..count]` on the centred frame. A lane runs its nets on the
    /// inputs the cache has made for this thread's nets, while these run: the roll nets
    /// beside the position nets, or a border frame's second position net beside the first.
    fn regress(&mut self, sectors: [usize; 2], count: usize, st: &Stats) -> Result<[(Vector3<f64>, f64); 2], RunError> {
        let s = self.source_size;
        let count = count.min(2);
        let (centred, cache) = (&self.centred, &mut self.centred_input);
        // Which of `sectors[..count]` run here (the position nets) and on the lane.
        let (here, lane_job) = match &self.work {
            Work::Here(_) => (count, None),
            Work::RollLane(_) => (count, Some((sectors, count))),
            Work::PositionLane(_) if count == 2 => (1, Some(([sectors[1], 0], 1))),
            Work::PositionLane(_) => (count, None),
        };
        if let (Some((job_sectors, job_count)), Work::RollLane(lane) | Work::PositionLane(lane)) = (lane_job, &mut self.work) {
            lane.start(job_sectors, job_count, |io, buf| {
                buf.clear();
                buf.extend_from_slice(cache.get(centred, s, io.input_size, io.norm, st));
            })?;
        }
        let mut out = [(Vector3::zeros(), 0.0); 2];
        let mut ran = Ok(());
        for i in 0..here {
            let p = &mut self.position[sectors[i]];
            if let Err(e) = p.feed_centred(centred, s, st, cache) {
                ran = Err(e);
                break;
            }
            out[i].0 = p.io.position(p.output());
        }
        match &mut self.work {
            Work::RollLane(lane) => {
                // The job comes back before any error returns: its buffers are the lane's.
                let raw = lane.collect()?;
                ran?;
                for i in 0..count {
                    out[i].1 = lane::roll_deg(&raw[i]);
                }
            }
            Work::PositionLane(lane) => {
                let raw = if here < count { Some(lane.collect()?) } else { None };
                ran?;
                if let Some(raw) = raw {
                    out[1].0 = self.position[sectors[1]].io.position(&raw[0]);
                }
            }
            Work::Here(Some(roll)) => {
                ran?;
                for i in 0..count {
                    let r = &mut roll[sectors[i]];
                    r.feed_centred(centred, s, st, cache)?;
                    out[i].1 = lane::roll_deg(r.output());
                }
            }
            Work::Here(None) => ran?,
        }
        Ok(out)
    }

    /// How many nets run in flight (for logs; the lane's copies of the position nets
    /// not counted twice).
    pub fn net_count(&self) -> usize {
        let roll = match &self.work {
            Work::Here(Some(r)) => r.len(),
            Work::RollLane(lane) => lane.nets(),
            Work::Here(None) | Work::PositionLane(_) => 0,
        };
        1 + self.sector.iter().count() + 2 * self.sequence.iter().count() + self.position.len() + roll
    }

    /// Whether the reported roll is the frame's prior alone (the roll nets do not run).
    pub fn roll_from_prior(&self) -> bool {
        matches!(self.work, Work::Here(None) | Work::PositionLane(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A position at the centre of `sector` (10 km from the body origin), pushed `dlon`
    /// degrees east.
    fn at(sector: u32, dlon: f64) -> Vector3<f64> {
        let c = SectorId::new(sector).unwrap().centre();
        LatLon { lat_deg: c.lat_deg, lon_deg: c.lon_deg + dlon }.at_range(10_000.0)
    }

    #[test]
    fn neighbours_on_their_border_blend_with_probability_weights() {
        // Sectors 12 and 13 share the longitude 225 deg border (centres 202.5, 247.5).
        let (pa, pb) = (0.5f32, 0.25f32);
        let (a, b) = (at(12, 20.0), at(13, -20.0));
        let (pos, roll, conf, blended) = compose(((a, 350.0), 12, pa), Some(((b, 20.0), 13, pb)));
        assert!(blended);
        let want = (a * 2.0 + b) / 3.0;
        assert!((pos - want).norm() < 1e-6, "{pos} vs {want}");
        assert_eq!(conf, 0.75);
        // The circular mean of 350 and 20 weighted 2:1 lies between them, across 0.
        let r = crate::geometry::wrap_lon(roll);
        assert!(!(20.0..=350.0).contains(&r), "roll {r}");
    }

    #[test]
    fn far_apart_sectors_do_not_blend() {
        // Sector 25 (67.5 N, 67.5 E) and sector 1 (67.5 S, 67.5 E): each answer lies in its
        // own sector, their mean on the equator in neither.
        let (a, b) = (at(25, 0.0), at(1, 0.0));
        let (pos, roll, conf, blended) = compose(((a, 10.0), 25, 0.3), Some(((b, 200.0), 1, 0.3)));
        assert!(!blended);
        assert_eq!((pos, roll, conf), (a, 10.0, 0.3));
        // Sector 5 (67.5 S, 247.5 E) is sector 25's antipode: the mean keeps sector 25's
        // direction but lies deep inside the body (a tenth of the range).
        let b = at(5, 0.0);
        let (pos, _, conf, blended) = compose(((a, 10.0), 25, 0.3), Some(((b, 200.0), 5, 0.25)));
        assert!(!blended);
        assert_eq!((pos, conf), (a, 0.3));
    }

    #[test]
    fn an_answer_outside_its_own_sector_yields_to_the_other_or_halves_the_confidence() {
        let (a_out, b_in) = (at(20, 0.0), at(13, 0.0)); // sector 12's net answering sector 20
        let (pos, _, conf, blended) = compose(((a_out, 0.0), 12, 0.4), Some(((b_in, 0.0), 13, 0.35)));
        assert_eq!((pos, conf, blended), (b_in, 0.35, false));
        let (pos, _, conf, _) = compose(((a_out, 0.0), 12, 0.4), None);
        assert_eq!((pos, conf), (a_out, 0.2));
        let (pos, _, conf, _) = compose(((a_out, 0.0), 12, 0.4), Some(((at(0, 0.0), 0.0), 13, 0.35)));
        assert_eq!((pos, conf), (a_out, 0.2));
    }
}
