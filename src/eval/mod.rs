//! Evaluation of the estimator on labelled data sets and on real frames: per-image
//! errors against the labels, summaries (median, p95), status counts and latency per
//! stage. `bennunet eval` prints the tables and writes the per-image CSV; the plots come
//! from `training/py -m bennunet_train plot-eval` on that CSV. Trajectory sets also run
//! the navigation filter ([`track`]).

pub mod track;

use crate::attitude::{AttitudeSim, RollPriorSim, pointing_of, quaternion_wxyz};
use crate::camera::Camera;
use crate::dataset::DatasetError;
use crate::dataset::labels::{self, LabelRow, Split};
use crate::estimator::frame::{Frame, FrameFault};
use crate::estimator::{Estimate, Estimator, StageLatency, Status};
use crate::filter::{FilterConfig, Navigation};
use crate::geometry::{LatLon, SectorId};
use crate::imaging;
use crate::imaging::{GrayImage, ImagingError};
use crate::validate::{RealFrame, ValidateError};
use nalgebra::{UnitQuaternion, Vector3};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the eval module.
#[derive(Debug, Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Imaging(#[from] ImagingError),
    #[error(transparent)]
    Validate(#[from] ValidateError),
    #[error("{path}: no images in split '{split}'; pick another with --split")]
    Empty { path: PathBuf, split: &'static str },
    #[error("{path}: image is {got}x{got2}, its label says {want}")]
    Size { path: PathBuf, got: u32, got2: u32, want: u32 },
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Pose { path: PathBuf, message: String },
    #[error("{path}: --inject-* and --refine need a trajectory set (labels with frame times) and the filter on ([filter] enabled, no --no-filter)")]
    Untimed { path: PathBuf },
    #[error("{path}: a refinement needs the attitude system's roll about the boresight: drop --no-roll-prior")]
    RefineNeedsRoll { path: PathBuf },
    #[error("{path}: a {got} deg field of view, the refinement's candidates {want} deg: refine one camera at a time ([estimator] fov_deg)")]
    RefineCamera { path: PathBuf, got: f64, want: f64 },
    #[error(
        "{path}: a {got} deg field of view, the estimator's camera {want} deg: leave out `bennunet eval --fov-deg` (each set then gets its own camera) or give {got}"
    )]
    Camera { path: PathBuf, got: f64, want: f64 },
}

/// The truth of one frame, in label terms.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Truth {
    pub position_m: [f64; 3],
    pub q_bc: [f64; 4],
    pub shift_px: [f64; 2],
    pub roll_deg: f64,
    pub sector: u32,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub range_m: f64,
    /// Sun-body-camera angle, where the labels give it (rendered sets; not real frames).
    pub phase_deg: Option<f64>,
}

impl Truth {
    /// Distance of a position from the true one, m, and as % of the true range.
    pub fn position_error_m(&self, position_m: [f64; 3]) -> f64 {
        (Vector3::from(position_m) - Vector3::from(self.position_m)).norm()
    }

    pub fn position_error_pct(&self, position_m: [f64; 3]) -> f64 {
        100.0 * self.position_error_m(position_m) / self.range_m.max(1.0)
    }

    /// Great-circle distance to the nearest sector border, deg.
    pub fn border_deg(&self) -> f64 {
        LatLon { lat_deg: self.lat_deg, lon_deg: self.lon_deg }.border_distance_deg()
    }

    pub fn of_label(r: &LabelRow) -> Truth {
        Truth {
            position_m: r.position_m,
            q_bc: r.q_bc,
            shift_px: r.shift_px,
            roll_deg: r.roll_deg,
            sector: r.sector,
            lat_deg: r.lat_deg,
            lon_deg: r.lon_deg,
            range_m: r.range_m,
            phase_deg: Some(r.phase_deg),
        }
    }

    /// From a camera pose: position r_B (m), R_BC as q_BC, the frame's camera; the shift
    /// is expressed at `size` px (the label convention of a data set of that size).
    pub fn of_pose(r: Vector3<f64>, q: UnitQuaternion<f64>, camera: &Camera, size: u32) -> Option<Truth> {
        let p = pointing_of(&r, &q.to_rotation_matrix(), camera).ok()??;
        let ll = LatLon::of(&r).ok()?;
        let k = size as f64 / camera.width as f64;
        Some(Truth {
            position_m: [r.x, r.y, r.z],
            q_bc: crate::attitude::wxyz(&q),
            shift_px: [p.shift_px[0] * k, p.shift_px[1] * k],
            roll_deg: p.roll_deg,
            sector: SectorId::from_lat_lon(ll).index() as u32,
            lat_deg: ll.lat_deg,
            lon_deg: ll.lon_deg,
            range_m: r.norm(),
            phase_deg: None,
        })
    }
}

/// An estimate's errors against the truth; the shift is compared at the label's pixel
/// scale. One computation for `bennunet eval` and the replay bench.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Errors {
    pub shift_px: f64,
    pub position_m: f64,
    pub position_pct: f64,
    pub roll_deg: f64,
    pub attitude_deg: f64,
    /// The top-1 sector is the true one and the estimate has a pose.
    pub sector_ok: bool,
}

impl Errors {
    pub fn of(t: &Truth, position_m: [f64; 3], q_bc: [f64; 4], roll_deg: f64, shift_label_px: [f64; 2], sector: u8, posed: bool) -> Errors {
        Errors {
            shift_px: (shift_label_px[0] - t.shift_px[0]).hypot(shift_label_px[1] - t.shift_px[1]),
            position_m: t.position_error_m(position_m),
            position_pct: t.position_error_pct(position_m),
            roll_deg: angle_diff_deg(roll_deg, t.roll_deg),
            attitude_deg: attitude_err_deg(q_bc, t.q_bc),
            sector_ok: posed && sector as u32 == t.sector,
        }
    }
}

/// One frame's errors.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub file: String,
    pub sequence_id: i64,
    pub frame_index: u32,
    pub truth: Truth,
    pub estimate: Estimate,
    /// The estimated shift at the label's pixel scale.
    pub est_shift_px: [f64; 2],
    pub err: Errors,
    pub shift_err_deg: f64,
}

/// Angle between two angles, degrees in [0, 180].
pub fn angle_diff_deg(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// Rotation angle between two attitudes q_BC (w, x, y, z), degrees.
pub fn attitude_err_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    quaternion_wxyz(a).angle_to(&quaternion_wxyz(b)).to_degrees()
}

/// Compares an estimate with the truth; `scale` converts estimator px (source size) to
/// label px, `camera` is the label camera (for px -> deg).
pub fn compare(file: &str, seq: (i64, u32), truth: Truth, e: Estimate, scale: f64, camera: &Camera) -> Row {
    let est_shift_px = [e.shift_px[0] as f64 * scale, e.shift_px[1] as f64 * scale];
    let err = Errors::of(&truth, e.position_m, e.q_bc, e.roll_deg, est_shift_px, e.sector, e.status.has_pose());
    Row {
        file: file.to_string(),
        sequence_id: seq.0,
        frame_index: seq.1,
        est_shift_px,
        shift_err_deg: camera.pixels_to_angle(err.shift_px).to_degrees(),
        err,
        truth,
        estimate: e,
    }
}

/// The navigation filter of an evaluation: it runs on sets whose labels carry time
/// (trajectory sets), with the faults injected.
#[derive(Debug, Clone, Copy)]
pub struct Tracking<'a> {
    pub cfg: &'a FilterConfig,
    pub residuals: Option<&'a [f64; crate::geometry::SECTOR_COUNT]>,
    pub faults: track::Faults,
}

/// What the simulated attitude system tells the estimator about each frame (issue
/// "Accuracy" lever 4, docs/estimator.md "Onboard assumptions"): the roll prior (the
/// label's roll plus a simulated error) and the Sun direction in the camera frame (the
/// label's); each a switch, so a bundle is scored at each assumption level.
#[derive(Debug, Clone, Copy, Default)]
pub struct Onboard {
    pub roll: Option<RollPriorSim>,
    pub sun: bool,
    /// The camera attitude: the refinements then hold the pointing to it instead of
    /// searching it (issue "Refine"), and the estimator takes what `[estimator]
    /// attitude_use` says of it (issue "Accuracy").
    pub attitude: Option<AttitudeSim>,
}

impl Onboard {
    /// The attitude system's roll for a frame of true roll `roll_deg` (`index` seeds its
    /// error), if it gives one.
    pub fn roll_prior_deg(&self, roll_deg: f64, index: u64) -> Option<f64> {
        self.roll.map(|p| p.prior_deg(roll_deg, index))
    }

    /// The frame with what the attitude system gives of a frame of true roll `roll_deg`,
    /// Sun direction `sun_cam` and attitude `q_bc`: `index` seeds the roll's and the
    /// attitude's errors.
    pub fn apply<'a>(&self, frame: Frame<'a>, roll_deg: f64, sun_cam: Vector3<f64>, q_bc: [f64; 4], index: u64) -> Frame<'a> {
        let roll = self.roll_prior_deg(roll_deg, index).map(|r| r as f32);
        let sun = self.sun.then(|| [sun_cam.x as f32, sun_cam.y as f32, sun_cam.z as f32]);
        frame.with_roll_prior(roll).with_sun(sun).with_attitude(self.attitude.map(|a| a.known_q_bc(q_bc, index)))
    }
}

/// The Sun direction in the camera frame of a label (its q_BC and Sun direction in B).
pub fn label_sun_cam(r: &LabelRow) -> Vector3<f64> {
    quaternion_wxyz(r.q_bc).inverse() * Vector3::from(r.sun_dir)
}

/// Runs the estimator over a labelled set's split (in file order; sequences in frame
/// order with the window reset at each new sequence); with `tracking`, a trajectory set
/// also runs through the filter as in navd (its prediction the classifier's prior), and
/// its rows come back too, and with `refine` the filter's state seeds render-and-compare
/// refinements of its frames (their answers measurements of the filter). `progress` is
/// called per image.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_set(
    est: &mut Estimator,
    set_dir: &Path,
    split: Split,
    limit: Option<usize>,
    onboard: Onboard,
    tracking: Option<&Tracking>,
    mut refine: Option<&mut track::InLoopRefine>,
    mut progress: impl FnMut(usize, usize),
) -> Result<(Vec<Row>, Option<Vec<track::TrackRow>>), EvalError> {
    let rows = labels::read_split(set_dir, split, limit)?;
    if rows.is_empty() {
        return Err(EvalError::Empty { path: set_dir.join("labels.csv"), split: split.as_str() });
    }
    // the frames' camera is the estimator's: a trunk bundle's range base and every
    // attitude follow from its focal length
    let fov = est.camera().fov_deg();
    if let Some(r) = rows.iter().find(|r| !crate::camera::same_fov(r.fov_deg, fov)) {
        return Err(EvalError::Camera { path: set_dir.join(&r.file), got: r.fov_deg, want: fov });
    }
    let faults = tracking.map(|t| t.faults).unwrap_or_default();
    let mut nav = match tracking.filter(|_| labels::timed(&rows)) {
        Some(t) => Some(Navigation::new(t.cfg, t.residuals).map_err(|e| EvalError::Pose { path: set_dir.to_path_buf(), message: e.to_string() })?),
        None => None,
    };
    if nav.is_none() && (faults != track::Faults::default() || refine.is_some()) {
        return Err(EvalError::Untimed { path: set_dir.to_path_buf() });
    }
    if let Some(rf) = refine.as_mut() {
        if onboard.roll.is_none() {
            return Err(EvalError::RefineNeedsRoll { path: set_dir.to_path_buf() });
        }
        if let Some(r) = rows.iter().find(|r| !crate::camera::same_fov(r.fov_deg, rf.fov_deg())) {
            return Err(EvalError::RefineCamera { path: set_dir.join(&r.file), got: r.fov_deg, want: rf.fov_deg() });
        }
        rf.reset();
    }
    let mut out = Vec::with_capacity(rows.len());
    let mut tracked = nav.as_ref().map(|_| Vec::with_capacity(rows.len()));
    let mut last_seq = i64::MIN;
    for (k, r) in rows.iter().enumerate() {
        progress(k + 1, rows.len());
        if faults.dropped_at(k) {
            continue;
        }
        let p = set_dir.join(&r.file);
        let img = imaging::load_words(&p)?;
        if img.width != r.size || img.height != r.size {
            return Err(EvalError::Size { path: p, got: img.width, got2: img.height, want: r.size });
        }
        if r.sequence_id != last_seq || r.sequence_id < 0 || faults.restart == Some(k) {
            est.reset();
            last_seq = r.sequence_id;
        }
        let t_ns = (r.time_s * 1e9).round().max(0.0) as u64;
        if let Some(n) = nav.as_mut() {
            if faults.restart == Some(k) {
                n.restart();
            }
            n.before_frame(t_ns, est);
        }
        let sun_c = label_sun_cam(r);
        let frame = onboard.apply(Frame::u16_bits(img.width, img.height, &img.pixels, img.bits), r.roll_deg, sun_c, r.q_bc, k as u64);
        let mut e = est.estimate(&frame);
        let injected = faults.wrong_at(k) && e.status.has_pose();
        if injected {
            e = track::wrong_fix(e);
        }
        let mut filtered = nav.as_mut().map(|n| n.after_frame(Some(&e)));
        let camera = Camera::new(r.fov_deg, r.size, r.size).map_err(|e| EvalError::Pose { path: p.clone(), message: e.to_string() })?;
        let scale = r.size as f64 / est.source_size() as f64;
        let row = compare(&r.file, (r.sequence_id, r.frame_index), Truth::of_label(r), e, scale, &camera);
        let mut refined = None;
        if let (Some(rf), Some(n), Some(f)) = (refine.as_mut(), nav.as_mut(), filtered.as_mut()) {
            // The refinement starts from what is known onboard, as in navd: the filter's
            // position, the shift net's centre, the attitude system's roll (the
            // estimator's prior) and the Sun; a frame without a pose is not refined.
            let known = onboard
                .roll_prior_deg(r.roll_deg, k as u64)
                .filter(|_| row.estimate.status.has_pose())
                .map(|roll_deg| crate::refine::lane::Known { time_s: r.time_s, roll_deg, shift_px: row.est_shift_px, sun_c, q_bc: frame.q_bc });
            refined = rf.step(n.filter_mut(), f, known.as_ref(), &frame);
        }
        if let (Some(f), Some(t)) = (filtered, tracked.as_mut()) {
            t.push(track::TrackRow::of(k, r, &row, &f, injected, refined, t_ns, faults.restart == Some(k)));
        }
        out.push(row);
    }
    Ok((out, tracked))
}

/// A real frame with its true geometry.
#[derive(Debug, Clone)]
pub struct RealCase {
    pub name: String,
    pub image: GrayImage,
    pub truth: Truth,
    pub camera: Camera,
    pub note: String,
    /// The Sun direction in the camera frame (the pose's).
    pub sun_cam: Vector3<f64>,
}

/// Real frames the MapCam bundle can be evaluated on, and those it cannot (with why): the
/// close-range TAGCAMS cubes are judged from their own labels' camera models and SPICE
/// ranges against the estimator's field of view `served_fov_deg` and the body's
/// `[body] mean_radius_m` ([`close_range_excuse`]).
pub fn real_cases(data_dir: &Path, served_fov_deg: f64, body_radius_m: f64) -> (Vec<RealCase>, Vec<(String, String)>) {
    let mut ok = Vec::new();
    let mut skipped = Vec::new();
    match RealFrame::load_mapcam(data_dir) {
        Ok(f) => {
            let q = UnitQuaternion::from_rotation_matrix(&f.view.attitude_bc);
            match Truth::of_pose(f.view.position_b, q, &f.view.camera, f.view.camera.width) {
                Some(t) => ok.push(RealCase {
                    name: crate::validate::MAPCAM_FRAME.to_string(),
                    image: f.frame.clone(),
                    truth: t,
                    camera: f.view.camera,
                    note: "MapCam 2019-03-14, SPC SUMFILE pose".into(),
                    sun_cam: f.view.attitude_bc.inverse() * f.view.sun_b,
                }),
                None => skipped.push((crate::validate::MAPCAM_FRAME.to_string(), "target behind the camera in its SUMFILE pose".into())),
            }
        }
        Err(e) => skipped.push(("MapCam SUMFILE frame".into(), e.to_string())),
    }
    match mapcam_20190509(data_dir) {
        Ok(c) => ok.push(c),
        Err(why) => skipped.push((format!("{MAPCAM_20190509_DIR}/{MAPCAM_20190509_CUBE}"), why)),
    }
    let isis = [
        (
            "20190425T211232S312_map_iofL2pan-crop.cub",
            "a 100 x 100 crop of the frame's corner (samples 500-599, lines 1-100): no whole target to estimate from",
        ),
        ("20190425T211232S312_map_iofL2pan.png", "a 496 x 522 RGBA screenshot of the frame (not radiometric, framing unknown)"),
    ];
    for (name, why) in isis {
        skipped.push((format!("isis3_testdata/{name}"), why.to_string()));
    }
    for name in CLOSE_RANGE_CUBES {
        let why = close_range_case(data_dir, name, served_fov_deg, body_radius_m).unwrap_or_else(|e| e);
        skipped.push((format!("isis3_testdata/{name}"), why));
    }
    (ok, skipped)
}

/// The TAGCAMS NavCam (2020-03-03, Recon C) and NFTCam (2020-10-20, TAG day) cubes.
pub const CLOSE_RANGE_CUBES: [&str; 2] = ["20200303T213031S138_ncm_L0-reduced.cub", "20201020T214241S004_nft_L0-reduced.cub"];
const ISIS_TESTDATA_DIR: &str = "bennu/real_images/isis3_testdata";

/// Why a close-range cube is not evaluated, from its label's camera model and the range of
/// its SPICE pose (`derived_pose_from_cube_spice_tables.json`); an error says what is missing.
pub fn close_range_case(data_dir: &Path, name: &str, served_fov_deg: f64, body_radius_m: f64) -> Result<String, String> {
    let dir = data_dir.join(ISIS_TESTDATA_DIR);
    let cam = imaging::isis::load_camera(&dir.join(name)).map_err(|e| e.to_string())?;
    let pose_path = dir.join("derived_pose_from_cube_spice_tables.json");
    let text = std::fs::read_to_string(&pose_path).map_err(|e| format!("{}: {e}", pose_path.display()))?;
    let j: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", pose_path.display()))?;
    let range_km = j[name]["derived_range_km"].as_f64().ok_or_else(|| format!("{}: no derived_range_km for {name}", pose_path.display()))?;
    Ok(close_range_excuse(&cam, 1000.0 * range_km, served_fov_deg, body_radius_m))
}

/// What keeps the estimator from a frame of camera `cam` at `range_m`, each reason with its
/// numbers: another field of view than the one served (and the nearest camera preset with
/// the range band it was trained for, at the body's radius), a body that overfills the
/// field (the de-scale measures centre and size on a whole silhouette), and lens
/// distortion the pinhole-trained nets never saw.
pub fn close_range_excuse(cam: &imaging::isis::CubeCamera, range_m: f64, served_fov_deg: f64, body_radius_m: f64) -> String {
    let mut why = Vec::new();
    let half = cam.fov_deg / 2.0;
    let served = crate::camera::same_fov(cam.fov_deg, served_fov_deg);
    if !served {
        let nearest = crate::camera::CameraPreset::ALL
            .into_iter()
            .min_by(|a, b| (a.fov_deg() - cam.fov_deg).abs().total_cmp(&(b.fov_deg() - cam.fov_deg).abs()));
        let near = nearest.map_or(String::new(), |p| {
            let band = p.altitude_band_m().map(|h| (h + body_radius_m) / 1000.0);
            format!(
                "; the nearest trained camera is {} ({:.2} deg), {:.2}-{:.2} km from the centre, where this frame is {:.3} km",
                p.name(),
                p.fov_deg(),
                band[0],
                band[1],
                range_m / 1000.0
            )
        });
        why.push(format!(
            "its field of view is {:.2} deg ({:.1} px focal length at {} px), the estimator's {served_fov_deg:.2} deg{near}",
            cam.fov_deg, cam.f_px, cam.samples
        ));
    }
    let body_deg = (body_radius_m / range_m).clamp(-1.0, 1.0).asin().to_degrees();
    if body_deg >= half {
        why.push(format!(
            "at {:.3} km the body's mean radius ({body_radius_m:.0} m) spans {body_deg:.1} deg from its centre, beyond the {half:.1} deg half-field: it overfills the frame and the de-scale needs a whole silhouette",
            range_m / 1000.0
        ));
    }
    if cam.radial_k[0].abs() > 0.01 {
        why.push(format!("its lens distorts radially (OpenCV k1 = {:.3}), the nets are trained on pinhole renders", cam.radial_k[0]));
    }
    if why.is_empty() {
        return format!("{}: within the estimator's camera and range (evaluate it)", cam.instrument);
    }
    format!("{} (from its label and SPICE pose): {}", cam.instrument, why.join("; "))
}

/// The whole MapCam frame of 2019-05-09 18:05:52 (SOURCES.md 3c), reduced 2x to 512 px.
pub const MAPCAM_20190509_DIR: &str = "bennu/real_images/isis3_mapcam_20190509";
pub const MAPCAM_20190509_CUBE: &str = "20190509T180552S020_DSK_reduced.cub";

/// The whole 2019-05-09 MapCam frame (5.0 km, about half the body in frame) with its SPICE
/// pose from `derived_pose.json`: the cube as stored is a mirror image (sample along
/// MapCam +Y, line along +X), so its lines are flipped and the camera axes are
/// x = +Y_mapcam, y = -X_mapcam, z = +Z_mapcam (SOURCES.md 3c); the I/F values are scaled
/// so the frame's 99.9th percentile is 0.8 of full scale.
pub fn mapcam_20190509(data_dir: &Path) -> Result<RealCase, String> {
    let dir = data_dir.join(MAPCAM_20190509_DIR);
    let cube = imaging::isis::load_cube(&dir.join(MAPCAM_20190509_CUBE)).map_err(|e| e.to_string())?;
    let pose_path = dir.join("derived_pose.json");
    let text = std::fs::read_to_string(&pose_path).map_err(|e| format!("{}: {e}", pose_path.display()))?;
    let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", pose_path.display()))?;
    let entry = &json[MAPCAM_20190509_CUBE];
    let num = |v: &serde_json::Value| v.as_f64().ok_or_else(|| format!("{}: '{MAPCAM_20190509_CUBE}': a number expected", pose_path.display()));
    let vec3 = |k: &str| -> Result<Vector3<f64>, String> { Ok(Vector3::new(num(&entry[k][0])?, num(&entry[k][1])?, num(&entry[k][2])?)) };
    let mut m = nalgebra::Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = num(&entry["R_bennufixed_to_mapcam"][i][j])?;
        }
    }
    let position_b = vec3("spacecraft_pos_bennu_fixed_km")? * 1000.0;
    let sun_b = vec3("sun_pos_bennu_fixed_km")? * 1000.0 - position_b;
    // B -> the physical view's camera axes (x right, y down, z forward)
    let p = nalgebra::Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r_cb = nalgebra::Rotation3::from_matrix(&(p * m));
    let attitude_bc = r_cb.inverse();
    let (w, h) = (cube.samples as u32, cube.lines as u32);
    // k = 14729.4 px at the full 1024 px frame, half in the 2x reduced cube
    let fov_deg = 2.0 * (w as f64 / 2.0 / (14729.4 * w as f64 / 1024.0)).atan().to_degrees();
    let camera = Camera::new(fov_deg, w, h).map_err(|e| e.to_string())?;
    let mut finite: Vec<f32> = cube.values.iter().copied().filter(|v| v.is_finite()).collect();
    finite.sort_by(f32::total_cmp);
    let p999 = finite.get(finite.len() * 999 / 1000).copied().filter(|v| *v > 0.0).ok_or("no positive pixel in the cube")?;
    let mut image = GrayImage::new(w, h);
    for line in 0..cube.lines {
        let src = &cube.values[(cube.lines - 1 - line) * cube.samples..][..cube.samples];
        for (o, v) in image.data[line * cube.samples..][..cube.samples].iter_mut().zip(src) {
            *o = if v.is_finite() { (v / p999 * 0.8).clamp(0.0, 1.0) } else { 0.0 };
        }
    }
    let q = UnitQuaternion::from_rotation_matrix(&attitude_bc);
    let truth = Truth::of_pose(position_b, q, &camera, w).ok_or("the body centre is behind the camera in its pose")?;
    Ok(RealCase {
        name: MAPCAM_20190509_CUBE.to_string(),
        image,
        truth,
        camera,
        note: "MapCam 2019-05-09, SPICE pose (derived_pose.json), whole frame reduced to 512 px, about half the body in frame".into(),
        sun_cam: r_cb * sun_b.normalize(),
    })
}

/// Runs the estimator on a real case (the frame is resampled to the bundle's source size).
pub fn evaluate_real(est: &mut Estimator, case: &RealCase, onboard: Onboard) -> Row {
    est.reset();
    let px = case.image.to_u16();
    let e = est.estimate(&onboard.apply(Frame::u16(case.image.width, case.image.height, &px), case.truth.roll_deg, case.sun_cam, case.truth.q_bc, 0));
    let scale = case.image.width as f64 / est.source_size() as f64;
    compare(&case.name, (-1, 0), case.truth.clone(), e, scale, &case.camera)
}

/// The q-quantile (nearest rank) of the finite values; NaN when there are none.
pub fn percentile(v: impl Iterator<Item = f64>, q: f64) -> f64 {
    let mut v: Vec<f64> = v.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

/// Median and 95th percentile (nearest rank) of the finite values.
pub fn median_p95(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    (percentile(v.clone(), 0.5), percentile(v, 0.95))
}

/// Summary of an evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub frames: usize,
    pub status: [(String, usize); 4],
    pub shift_mae_px: f64,
    pub shift_mae_deg: f64,
    pub sector_top1: f64,
    /// Top-1 on frames whose time-distributed window was full (frame_index >= frames-1).
    pub sector_top1_full_window: Option<f64>,
    pub position_m: (f64, f64),
    pub position_pct: (f64, f64),
    /// Frames answered `ok` (the fixes the navigation filter takes), their sector top-1
    /// and position error (median, p95, % of range).
    pub ok_frames: usize,
    pub ok_sector_top1: f64,
    pub ok_position_pct: (f64, f64),
    /// Frames per fault (`FrameFault::ALL`'s order), whatever their status: `invalid_frame`
    /// ones and the `low_confidence` ones that carry a reason (`silhouette_cut`).
    pub faults: [(String, usize); FrameFault::ALL.len()],
    pub roll_deg: (f64, f64),
    pub attitude_deg: (f64, f64),
    pub border_frames: usize,
    pub blended_frames: usize,
    pub latency_mean_us: StageLatency,
    pub latency_total_us: (f64, f64),
}

pub fn summarise(rows: &[Row], window: Option<u32>) -> Summary {
    let n = rows.len().max(1) as f64;
    let posed: Vec<&Row> = rows.iter().filter(|r| r.estimate.status.has_pose()).collect();
    let ok: Vec<&Row> = rows.iter().filter(|r| r.estimate.status == Status::Ok).collect();
    let status = Status::ALL.map(|s| (s.name().to_string(), rows.iter().filter(|r| r.estimate.status == s).count()));
    let mean = |f: &dyn Fn(&StageLatency) -> u32| (rows.iter().map(|r| f(&r.estimate.latency) as f64).sum::<f64>() / n) as u32;
    let full: Vec<&Row> = match window {
        Some(w) => rows.iter().filter(|r| r.sequence_id >= 0 && r.frame_index + 1 >= w).collect(),
        None => Vec::new(),
    };
    Summary {
        frames: rows.len(),
        status,
        shift_mae_px: rows.iter().map(|r| r.err.shift_px).sum::<f64>() / n,
        shift_mae_deg: rows.iter().map(|r| r.shift_err_deg).sum::<f64>() / n,
        sector_top1: rows.iter().filter(|r| r.err.sector_ok).count() as f64 / n,
        sector_top1_full_window: (!full.is_empty()).then(|| full.iter().filter(|r| r.err.sector_ok).count() as f64 / full.len() as f64),
        position_m: median_p95(posed.iter().map(|r| r.err.position_m)),
        position_pct: median_p95(posed.iter().map(|r| r.err.position_pct)),
        ok_frames: ok.len(),
        ok_sector_top1: ok.iter().filter(|r| r.err.sector_ok).count() as f64 / ok.len().max(1) as f64,
        ok_position_pct: median_p95(ok.iter().map(|r| r.err.position_pct)),
        faults: FrameFault::ALL.map(|f| (f.name().to_string(), rows.iter().filter(|r| r.estimate.fault == Some(f)).count())),
        roll_deg: median_p95(posed.iter().map(|r| r.err.roll_deg)),
        attitude_deg: median_p95(posed.iter().map(|r| r.err.attitude_deg)),
        border_frames: rows.iter().filter(|r| r.estimate.second_sector.is_some()).count(),
        blended_frames: rows.iter().filter(|r| r.estimate.blended).count(),
        latency_mean_us: StageLatency {
            preprocess_us: mean(&|l| l.preprocess_us),
            shift_us: mean(&|l| l.shift_us),
            sector_us: mean(&|l| l.sector_us),
            regress_us: mean(&|l| l.regress_us),
            pose_us: mean(&|l| l.pose_us),
        },
        latency_total_us: median_p95(rows.iter().map(|r| r.estimate.latency.total_us() as f64)),
    }
}

/// A text table of one column per variant (`table`, `track::table`): a label column of
/// `label` characters, then the variants right-aligned in `width`.
pub(crate) struct Columns<'a, T> {
    s: String,
    columns: &'a [(&'a str, &'a T)],
    label: usize,
    width: usize,
}

impl<'a, T> Columns<'a, T> {
    pub(crate) fn new(title: &str, columns: &'a [(&'a str, &'a T)], label: usize, width: usize) -> Self {
        let mut s = String::new();
        let _ = write!(s, "{title:<label$}");
        for (name, _) in columns {
            let _ = write!(s, "{name:>width$}");
        }
        s.push('\n');
        Columns { s, columns, label, width }
    }

    /// One line: the label, then `f` of each variant.
    pub(crate) fn line(&mut self, label: &str, f: impl Fn(&T) -> String) {
        let (lw, w) = (self.label, self.width);
        let _ = write!(self.s, "{label:<lw$}");
        for (_, c) in self.columns {
            let _ = write!(self.s, "{:>w$}", f(c));
        }
        self.s.push('\n');
    }

    pub(crate) fn finish(self) -> String {
        self.s
    }
}

/// The summary table, one column per labelled variant (e.g. int8, float).
pub fn table(columns: &[(&str, &Summary)]) -> String {
    let mut t = Columns::new("metric", columns, 34, 22);
    let mut line = |label: &str, f: &dyn Fn(&Summary) -> String| t.line(label, f);
    let pair = |p: (f64, f64), d: usize| format!("{:.d$} / {:.d$}", p.0, p.1);
    line("frames", &|c| c.frames.to_string());
    line("shift error px (mean length)", &|c| format!("{:.2}", c.shift_mae_px));
    line("shift error deg (mean)", &|c| format!("{:.4}", c.shift_mae_deg));
    line("sector top-1", &|c| format!("{:.3}", c.sector_top1));
    line("sector top-1, full window", &|c| c.sector_top1_full_window.map_or("-".into(), |v| format!("{v:.3}")));
    line("position error m (median / p95)", &|c| pair(c.position_m, 0));
    line("position error % range (med/p95)", &|c| pair(c.position_pct, 2));
    line("status ok: frames, sector top-1", &|c| format!("{}, {:.3}", c.ok_frames, c.ok_sector_top1));
    line("status ok: % range (med/p95)", &|c| pair(c.ok_position_pct, 2));
    line("roll error deg (median / p95)", &|c| pair(c.roll_deg, 1));
    line("attitude error deg (median / p95)", &|c| pair(c.attitude_deg, 3));
    line("border frames (two sectors run)", &|c| c.border_frames.to_string());
    line("  of which blended", &|c| c.blended_frames.to_string());
    for k in 0..4 {
        line(&format!("status {}", Status::ALL[k].name()), &|c| c.status[k].1.to_string());
    }
    // the faults any variant met, under the statuses they came with
    for k in 0..FrameFault::ALL.len() {
        if columns.iter().any(|(_, c)| c.faults[k].1 > 0) {
            line(&format!("  fault {}", FrameFault::ALL[k].name()), &|c| c.faults[k].1.to_string());
        }
    }
    line("latency us: preprocess", &|c| c.latency_mean_us.preprocess_us.to_string());
    line("latency us: shift net", &|c| c.latency_mean_us.shift_us.to_string());
    line("latency us: de-shift + sector", &|c| c.latency_mean_us.sector_us.to_string());
    line("latency us: regressors", &|c| c.latency_mean_us.regress_us.to_string());
    line("latency us: pose", &|c| c.latency_mean_us.pose_us.to_string());
    line("latency us: total (p50 / p95)", &|c| pair(c.latency_total_us, 0));
    t.finish()
}

/// What a breakdown bins the frames by (issue "Accuracy", lever 6: where the error lives).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    Phase,
    Range,
    Border,
}

impl Axis {
    pub const ALL: [Axis; 3] = [Axis::Phase, Axis::Range, Axis::Border];

    fn name(self) -> &'static str {
        match self {
            Axis::Phase => "phase angle deg",
            Axis::Range => "range km",
            Axis::Border => "distance to a sector border deg",
        }
    }

    fn value(self, t: &Truth) -> Option<f64> {
        match self {
            Axis::Phase => t.phase_deg,
            Axis::Range => Some(t.range_m / 1000.0),
            Axis::Border => Some(t.border_deg()),
        }
    }

    /// Bin edges: fixed for the phase and the border distance (comparable across sets
    /// and bundles); the range in quartiles of the set's own band (any camera's).
    fn edges(self, values: &[f64]) -> Vec<f64> {
        match self {
            Axis::Phase => vec![0.0, 30.0, 60.0, 90.0, 120.0, 180.0],
            Axis::Border => vec![0.0, 2.0, 5.0, 10.0, 15.0, 25.0],
            Axis::Range => {
                let q = |p: f64| percentile(values.iter().copied(), p);
                let (lo, hi) = (q(0.0), q(1.0));
                let mut e = vec![lo, q(0.25), q(0.5), q(0.75), hi + 1e-9 * hi.abs().max(1.0)];
                e.dedup_by(|a, b| *a <= *b);
                e
            }
        }
    }
}

/// One bin of a breakdown: frames whose axis value lies in [lo, hi).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bin {
    pub lo: f64,
    pub hi: f64,
    pub frames: usize,
    pub sector_top1: f64,
    /// Median and p95 of the posed frames' position error, % of range.
    pub position_pct: (f64, f64),
}

/// The frames' errors binned along `axis` (frames without a value, e.g. the phase of a
/// real frame, are left out; empty bins are kept, with NaN errors).
pub fn breakdown(rows: &[Row], axis: Axis) -> Vec<Bin> {
    let vals: Vec<(f64, &Row)> = rows.iter().filter_map(|r| axis.value(&r.truth).map(|v| (v, r))).collect();
    let edges = axis.edges(&vals.iter().map(|v| v.0).collect::<Vec<_>>());
    edges
        .windows(2)
        .map(|w| {
            let inside: Vec<&Row> = vals.iter().filter(|(v, _)| *v >= w[0] && *v < w[1]).map(|(_, r)| *r).collect();
            let n = inside.len();
            Bin {
                lo: w[0],
                hi: w[1],
                frames: n,
                sector_top1: if n == 0 { f64::NAN } else { inside.iter().filter(|r| r.err.sector_ok).count() as f64 / n as f64 },
                position_pct: median_p95(inside.iter().filter(|r| r.estimate.status.has_pose()).map(|r| r.err.position_pct)),
            }
        })
        .collect()
}

/// A variant's breakdowns (`breakdown` along each axis) as text.
pub fn breakdown_table(variant: &str, axes: &[(Axis, Vec<Bin>)]) -> String {
    let mut s = String::new();
    for (axis, bins) in axes {
        if bins.iter().all(|b| b.frames == 0) {
            continue;
        }
        let _ = writeln!(s, "{variant}: by {}", axis.name());
        let _ = writeln!(s, "{:>16}{:>8}{:>14}{:>26}", "bin", "frames", "sector top-1", "position % range med/p95");
        for b in bins {
            let (m, p) = b.position_pct;
            let _ = writeln!(s, "{:>16}{:>8}{:>14.3}{:>26}", format!("{:.1}-{:.1}", b.lo, b.hi), b.frames, b.sector_top1, format!("{m:.2} / {p:.2}"));
        }
        s.push('\n');
    }
    s
}

pub const CSV_HEADER: &str = "variant,file,sequence_id,frame_index,status,fault,confidence,true_sector,sector,second_sector,blended,lat_deg,lon_deg,range_m,\
true_x_m,true_y_m,true_z_m,x_m,y_m,z_m,position_err_m,position_err_pct,true_roll_deg,roll_deg,roll_err_deg,true_dx_px,true_dy_px,dx_px,dy_px,\
shift_err_px,shift_err_deg,attitude_err_deg,latency_us,phase_deg,border_deg";

/// Per-frame CSV lines of a variant.
pub fn csv_lines(variant: &str, rows: &[Row], out: &mut String) {
    for r in rows {
        let (t, e) = (&r.truth, &r.estimate);
        let _ = writeln!(
            out,
            "{variant},{},{},{},{},{},{:.4},{},{},{},{},{:.4},{:.4},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1},{:.3},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.2},{:.3},{:.5},{:.4},{},{},{:.3}",
            r.file,
            r.sequence_id,
            r.frame_index,
            e.status.name(),
            e.fault.map_or("", |f| f.name()),
            e.confidence,
            t.sector,
            e.sector,
            e.second_sector.map_or(-1, |s| s as i32),
            e.blended as u8,
            t.lat_deg,
            t.lon_deg,
            t.range_m,
            t.position_m[0],
            t.position_m[1],
            t.position_m[2],
            e.position_m[0],
            e.position_m[1],
            e.position_m[2],
            r.err.position_m,
            r.err.position_pct,
            t.roll_deg,
            e.roll_deg,
            r.err.roll_deg,
            t.shift_px[0],
            t.shift_px[1],
            r.est_shift_px[0],
            r.est_shift_px[1],
            r.err.shift_px,
            r.shift_err_deg,
            r.err.attitude_deg,
            e.latency.total_us(),
            t.phase_deg.map_or(String::new(), |p| format!("{p:.2}")),
            t.border_deg()
        );
    }
}

pub fn write(path: &Path, text: &str) -> Result<(), EvalError> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|source| EvalError::Write { path: path.to_path_buf(), source })?;
    }
    std::fs::write(path, text).map_err(|source| EvalError::Write { path: path.to_path_buf(), source })
}

/// The paper's Fig. 8 view of a real frame: the frame at the estimator's source size
/// with a cross at the target centre the shift net found, beside the de-shifted frame the
/// sector and regressor nets saw, with a cross at the image centre (each stretched to its
/// own brightest pixel for display).
pub fn deshift_overlay(frame: &GrayImage, est: &Estimator, shift_px: [f32; 2]) -> GrayImage {
    use crate::imaging::side_by_side;
    let s = est.source_size() as u32;
    let cross = |g: &mut GrayImage, cx: f32, cy: f32| {
        for d in -8i32..=8 {
            for (x, y) in [(cx as i32 + d, cy as i32), (cx as i32, cy as i32 + d)] {
                if x >= 0 && y >= 0 && (x as u32) < g.width && (y as u32) < g.height {
                    g.data[(y as u32 * g.width + x as u32) as usize] = if d.abs() < 2 { 0.0 } else { 1.0 };
                }
            }
        }
    };
    let mut left = frame.resize(s, s).stretched(1.0, 1.0);
    cross(&mut left, s as f32 / 2.0 + shift_px[0], s as f32 / 2.0 + shift_px[1]);
    let mut right = GrayImage::from_u8(s, s, est.centred_image()).stretched(1.0, 1.0);
    cross(&mut right, s as f32 / 2.0, s as f32 / 2.0);
    side_by_side(&[&left, &right], 8)
}

/// The header of the real-frame table `bennunet eval --real` prints.
pub fn real_table_header() -> String {
    format!(
        "{:<48}{:>8}{:>10}{:>8}{:>12}{:>10}{:>10}{:>10}{:>10}  {}",
        "frame", "variant", "status", "sector", "true sect.", "pos err m", "% range", "roll err", "shift px", "fault"
    )
}

/// One row of the real-frame table under [`real_table_header`].
pub fn real_table_row(frame: &str, variant: &str, r: &Row) -> String {
    format!(
        "{:<48}{:>8}{:>10}{:>8}{:>12}{:>10.0}{:>10.2}{:>10.1}{:>10.1}  {}",
        frame,
        variant,
        r.estimate.status.name().split('_').next().unwrap_or(""),
        r.estimate.sector,
        r.truth.sector,
        r.err.position_m,
        r.err.position_pct,
        r.err.roll_deg,
        r.err.shift_px,
        r.estimate.fault.map_or("-", |f| f.name())
    )
}

/// Fewest fixes of a sector for its residual to be recorded.
pub const RESIDUAL_MIN_FRAMES: usize = 10;

/// The per-sector residuals of fixes `(chosen sector, error / range)`: the median where a
/// sector has at least `RESIDUAL_MIN_FRAMES` of them, else 0 (not measured).
pub fn residuals(fixes: &[(u8, f64)], measured_on: String) -> crate::bundle::Residuals {
    let mut position_fraction = [0.0; crate::geometry::SECTOR_COUNT];
    let mut frames = [0u32; crate::geometry::SECTOR_COUNT];
    for (s, (pf, n)) in position_fraction.iter_mut().zip(frames.iter_mut()).enumerate() {
        let v: Vec<f64> = fixes.iter().filter(|f| f.0 as usize == s && f.1.is_finite()).map(|f| f.1).collect();
        *n = v.len() as u32;
        if v.len() >= RESIDUAL_MIN_FRAMES {
            *pf = percentile(v.into_iter(), 0.5);
        }
    }
    crate::bundle::Residuals { position_fraction, frames, measured_on }
}

/// Writes `[residuals]` into `<bundle>/manifest.toml`, replacing an earlier one (the nets'
/// entries are kept as written); the bundle must still load.
pub fn record_residuals(bundle_dir: &Path, r: &crate::bundle::Residuals) -> Result<PathBuf, EvalError> {
    let path = bundle_dir.join("manifest.toml");
    let text = std::fs::read_to_string(&path).map_err(|source| EvalError::Write { path: path.clone(), source })?;
    // Drop an earlier [residuals] table: from its header to the next header.
    let mut kept = String::with_capacity(text.len());
    let mut skipping = false;
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with('[') {
            skipping = t.starts_with("[residuals]");
        }
        if !skipping {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    let fmt = |v: &[String]| v.join(", ");
    let _ = write!(
        kept,
        "\n[residuals]\n# bennunet eval --record-residuals: per sector the estimator chose, the median error / range of its\n# status-ok int8 fixes (0: fewer than 10 frames, not measured); the navigation filter's measurement model\nmeasured_on = {:?}\nposition_fraction = [{}]\nframes = [{}]\n",
        r.measured_on,
        fmt(&r.position_fraction.iter().map(|v| format!("{v:.5}")).collect::<Vec<_>>()),
        fmt(&r.frames.iter().map(|v| v.to_string()).collect::<Vec<_>>())
    );
    write(&path, &kept)?;
    crate::bundle::Bundle::load(bundle_dir).map_err(|e| EvalError::Pose { path: path.clone(), message: e.to_string() })?;
    Ok(path)
}
