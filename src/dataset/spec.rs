//! Data-set specifications (`config/datasets/*.toml`), validated before any image is
//! rendered.

use crate::camera::{Camera, CameraPreset};
use crate::geometry::{SECTOR_COUNT, SectorId};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use super::DatasetError;

/// Which family of set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SetKind {
    /// Camera positions over the whole sphere.
    Global,
    /// Camera positions inside one extended sector (+20 %); one set per sector.
    Regional,
    /// Sequences of frames: the first as in a global set, the next ones perturbed.
    Sequence,
    /// One arc of the spacecraft's motion about the rotating body per split, frames at a
    /// fixed cadence with a timestamp (the navigation filter's test data).
    Trajectory,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub preset: CameraPreset,
    /// Image size (square), e.g. 224 or 480.
    pub size: u32,
    /// Field of view override (deg); default the preset's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f64>,
    /// Altitude band (m above the body's mean radius, `body_radius_m`); default the
    /// preset's (the paper's bands at Bennu).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub altitude_m: Option<[f64; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneSpec {
    /// Shape model: `procedural`, an alias of config/bennunet.toml or a path.
    pub shape: String,
    pub albedo: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SunSpec {
    /// Sun directions are uniform on the sphere, rejected above this phase angle at the
    /// body origin (180 keeps every direction; the default 140 drops nearly black frames).
    pub max_phase_deg: f64,
}

impl Default for SunSpec {
    fn default() -> Self {
        SunSpec { max_phase_deg: 140.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EraserSpec {
    /// Fraction of images that get an eraser.
    pub probability: f64,
    /// Largest cut per side, as a fraction of the image size (the paper: 0.5).
    pub max_fraction: f64,
}

/// Per-image random effects. A missing key means the effect is off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentSpec {
    /// Boresight rotation range (deg), at most one turn: [0, 360] (free roll), or a
    /// window about north-up such as [-5, 5] (the roll error of the attitude system).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub roll_deg: Option<[f64; 2]>,
    /// Brightness offset b range; the factor is 1 + b (the paper: [-0.98, 2.60]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub brightness: Option<[f64; 2]>,
    /// Largest target shift per axis at 224 px (scaled with the image size); 0 = centred.
    pub max_shift_px_at_224: f64,
    /// Gaussian noise sigma range (fraction of full scale).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_sigma: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eraser: Option<EraserSpec>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegionalSpec {
    /// Sectors to build (one set each); default all 32.
    pub sectors: Vec<u32>,
}

impl Default for RegionalSpec {
    fn default() -> Self {
        RegionalSpec { sectors: (0..SECTOR_COUNT as u32).collect() }
    }
}

/// Frame-to-frame perturbations of a sequence (standard deviations of Gaussian steps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SequenceSpec {
    pub frames: u32,
    pub dlat_deg: f64,
    pub dlon_deg: f64,
    /// Relative altitude step.
    pub dalt_fraction: f64,
    pub droll_deg: f64,
    /// Target-shift step (px at 224, scaled with size).
    pub dshift_px_at_224: f64,
}

impl Default for SequenceSpec {
    fn default() -> Self {
        SequenceSpec { frames: 4, dlat_deg: 1.0, dlon_deg: 1.0, dalt_fraction: 0.02, droll_deg: 2.0, dshift_px_at_224: 3.0 }
    }
}

/// The motion of a trajectory set (`kind = "trajectory"`): two-body motion about the
/// body's GM in the inertial frame (`orbit`), the body rotating with its period, the Sun
/// fixed inertially; the camera nadir-pointing with jitter and occasional slews.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectorySpec {
    /// Seconds between frames.
    pub cadence_s: f64,
    /// GM (m^3/s^2) and rotation period (h); absent: the project's `[body]`
    /// (config/bennunet.toml), written into the manifest's spec either way.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gm_m3_s2: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rotation_period_h: Option<f64>,
    /// Initial speed across the line of sight, as multiples of the circular speed.
    pub tangential_speed_factor: [f64; 2],
    /// Initial speed along the radius (m/s; positive outward): a slow flyby.
    pub radial_speed_mps: [f64; 2],
    /// Pointing jitter about each camera axis, 1 sigma per frame (deg).
    pub attitude_noise_deg: f64,
    /// The arc is cut into windows of this length; each holds one slew with
    /// `slew_probability`: an off-nadir excursion to a random shift and back.
    pub slew_interval_s: f64,
    pub slew_probability: f64,
    pub slew_duration_s: f64,
    /// Largest slew shift per axis at 224 px.
    pub slew_max_shift_px_at_224: f64,
}

impl Default for TrajectorySpec {
    fn default() -> Self {
        TrajectorySpec {
            cadence_s: 60.0,
            gm_m3_s2: None,
            rotation_period_h: None,
            tangential_speed_factor: [0.5, 1.5],
            radial_speed_mps: [0.0, 0.0],
            attitude_noise_deg: 0.02,
            slew_interval_s: 3600.0,
            slew_probability: 0.0,
            slew_duration_s: 600.0,
            slew_max_shift_px_at_224: 0.0,
        }
    }
}

impl TrajectorySpec {
    /// The body's motion (after [`TrajectorySpec::with_body`] both values are set).
    pub fn dynamics(&self) -> crate::orbit::Dynamics {
        crate::orbit::Dynamics::new(self.gm_m3_s2.unwrap_or(f64::NAN), self.rotation_period_h.unwrap_or(f64::NAN))
    }

    /// Fills GM and the rotation period that the spec leaves to the project's body.
    pub fn with_body(mut self, gm_m3_s2: f64, rotation_period_h: f64) -> TrajectorySpec {
        self.gm_m3_s2.get_or_insert(gm_m3_s2);
        self.rotation_period_h.get_or_insert(rotation_period_h);
        self
    }
}

fn default_body_radius() -> f64 {
    crate::geometry::BENNU_MEAN_RADIUS_M
}
fn default_count() -> usize {
    40_000
}
fn default_val() -> f64 {
    0.2
}
fn default_test() -> usize {
    2_000
}

/// One data-set specification.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetSpec {
    pub name: String,
    pub kind: SetKind,
    pub seed: u64,
    /// Images (global, regional) or sequences (sequence) in train + validation.
    #[serde(default = "default_count")]
    pub count: usize,
    #[serde(default = "default_val")]
    pub val_fraction: f64,
    /// Held-out test images (or sequences), drawn from `test_seed`; training never reads them.
    #[serde(default = "default_test")]
    pub test_count: usize,
    /// Seed of the test split; default `seed + 1_000_003`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub test_seed: Option<u64>,
    pub camera: CameraSpec,
    pub scene: SceneSpec,
    #[serde(default)]
    pub sun: SunSpec,
    #[serde(default)]
    pub augment: AugmentSpec,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regional: Option<RegionalSpec>,
    /// The one sector of an expanded regional set (set by [`DatasetSpec::expand`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sector: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<SequenceSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<TrajectorySpec>,
    /// The body's mean radius (m) that altitudes are above: `bennunet dataset` writes the
    /// project's `[body] mean_radius_m` here (spec files leave it out). Manifests written
    /// before the key existed read Bennu's 245 m, the radius their altitudes were above.
    #[serde(default = "default_body_radius")]
    pub body_radius_m: f64,
}

impl DatasetSpec {
    pub fn load(path: &Path) -> Result<DatasetSpec, DatasetError> {
        DatasetSpec::load_with(path, &[])
    }

    /// Loads `path` with `key=value` overrides applied to its TOML first (`--set` of
    /// `bennunet dataset`): dotted keys reach into tables (`augment.roll_deg=[-50, 50]`,
    /// `name="effects_rr"`); a value that is not TOML is taken as a string.
    pub fn load_with(path: &Path, sets: &[String]) -> Result<DatasetSpec, DatasetError> {
        let bad = |message: String| DatasetError::Spec { path: path.to_path_buf(), message };
        let text = std::fs::read_to_string(path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
        let mut table: toml::Table = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if table.contains_key("body_radius_m") || sets.iter().any(|k| k.trim_start().starts_with("body_radius_m")) {
            return Err(bad(
                "body_radius_m is the project config's [body] mean_radius_m (bennunet dataset writes it): set it there, not in a spec".into()
            ));
        }
        crate::overrides::apply(&mut table, sets).map_err(bad)?;
        let spec: DatasetSpec = toml::Value::Table(table).try_into().map_err(|e: toml::de::Error| bad(e.to_string()))?;
        spec.validate(path)?;
        Ok(spec)
    }

    /// Every spec file of a directory (sorted), or the one file, each with the `--set`
    /// overrides of [`DatasetSpec::load_with`].
    pub fn load_all(path: &Path, sets: &[String]) -> Result<Vec<(PathBuf, DatasetSpec)>, DatasetError> {
        if path.is_dir() {
            let rd = std::fs::read_dir(path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })?;
            let mut files: Vec<PathBuf> =
                rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|e| e == "toml")).collect();
            files.sort();
            if files.is_empty() {
                return Err(DatasetError::Spec {
                    path: path.to_path_buf(),
                    message: "no data-set specs (*.toml) in this directory; name a spec file or a directory of them (e.g. config/datasets)".into(),
                });
            }
            files.into_iter().map(|f| DatasetSpec::load_with(&f, sets).map(|s| (f, s))).collect()
        } else {
            Ok(vec![(path.to_path_buf(), DatasetSpec::load_with(path, sets)?)])
        }
    }

    pub fn test_seed(&self) -> u64 {
        self.test_seed.unwrap_or(self.seed.wrapping_add(1_000_003))
    }

    pub fn camera(&self) -> Result<Camera, crate::camera::CameraError> {
        match self.camera.fov_deg {
            Some(f) => Camera::new(f, self.camera.size, self.camera.size),
            None => Camera::from_preset(self.camera.preset, self.camera.size),
        }
    }

    pub fn altitude_band(&self) -> [f64; 2] {
        self.camera.altitude_m.unwrap_or(self.camera.preset.altitude_band_m())
    }

    pub fn frames(&self) -> u32 {
        match self.kind {
            SetKind::Sequence => self.sequence.clone().unwrap_or_default().frames,
            _ => 1,
        }
    }

    /// Regional specs become one spec per sector (name suffix `_sNN`); others are kept.
    pub fn expand(&self) -> Vec<DatasetSpec> {
        if self.kind != SetKind::Regional || self.sector.is_some() {
            return vec![self.clone()];
        }
        let r = self.regional.clone().unwrap_or_default();
        r.sectors
            .iter()
            .map(|&s| DatasetSpec {
                name: format!("{}_s{:02}", self.name, s),
                seed: self.seed.wrapping_add(7919 * s as u64),
                test_seed: Some(self.test_seed().wrapping_add(7919 * s as u64)),
                sector: Some(s),
                regional: None,
                ..self.clone()
            })
            .collect()
    }

    pub fn sector_id(&self) -> Option<SectorId> {
        self.sector.and_then(|s| SectorId::new(s).ok())
    }

    /// Checks every value; the error names the key.
    pub fn validate(&self, path: &Path) -> Result<(), DatasetError> {
        let key = |key: &str, message: String| Err(DatasetError::Key { path: path.to_path_buf(), key: key.to_string(), message });
        if self.name.is_empty() || !self.name.chars().all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c)) {
            return key("name", format!("'{}' must be non-empty letters, digits, '_', '-' or '.'", self.name));
        }
        if self.count == 0 {
            return key("count", "must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return key("val_fraction", format!("{} is not in [0, 1)", self.val_fraction));
        }
        if self.camera.altitude_m.is_none() && self.body_radius_m != crate::geometry::BENNU_MEAN_RADIUS_M {
            return key(
                "camera.altitude_m",
                format!(
                    "the camera presets' bands are the paper's at Bennu (245 m): give this body's band (m above its {} m radius) in the spec",
                    self.body_radius_m
                ),
            );
        }
        if let Err(e) = self.camera() {
            return key("camera", e.to_string());
        }
        let band = self.altitude_band();
        if !(band[0].is_finite() && band[1].is_finite() && band[0] > 0.0 && band[0] <= band[1]) {
            return key("camera.altitude_m", format!("{band:?} must be [min, max] with 0 < min <= max"));
        }
        if !(0.0..=180.0).contains(&self.sun.max_phase_deg) || self.sun.max_phase_deg < 10.0 {
            return key("sun.max_phase_deg", format!("{} is not in [10, 180]", self.sun.max_phase_deg));
        }
        let a = &self.augment;
        let range = |k: &str, r: Option<[f64; 2]>, lo: f64, hi: f64| -> Result<(), DatasetError> {
            if let Some([a, b]) = r
                && !(a.is_finite() && b.is_finite() && lo <= a && a <= b && b <= hi)
            {
                return Err(DatasetError::Key {
                    path: path.to_path_buf(),
                    key: k.to_string(),
                    message: format!("[{a}, {b}] must be an ordered range inside [{lo}, {hi}]"),
                });
            }
            Ok(())
        };
        // Any window of at most one turn: [0, 360] for free roll, [-5, 5] for frames
        // de-rotated to north-up by the attitude system's roll (docs/estimator.md).
        range("augment.roll_deg", a.roll_deg, -360.0, 360.0)?;
        if let Some([lo, hi]) = a.roll_deg
            && hi - lo > 360.0
        {
            return key("augment.roll_deg", format!("[{lo}, {hi}] spans more than one turn (360 deg)"));
        }
        range("augment.brightness", a.brightness, -0.999, 100.0)?;
        range("augment.noise_sigma", a.noise_sigma, 0.0, 0.5)?;
        if !(a.max_shift_px_at_224.is_finite() && (0.0..=224.0).contains(&a.max_shift_px_at_224)) {
            return key("augment.max_shift_px_at_224", format!("{} is not in [0, 224]", a.max_shift_px_at_224));
        }
        if let Some(e) = &a.eraser {
            if !(0.0..=1.0).contains(&e.probability) {
                return key("augment.eraser.probability", format!("{} is not in [0, 1]", e.probability));
            }
            if !(e.max_fraction > 0.0 && e.max_fraction <= 0.5) {
                return key("augment.eraser.max_fraction", format!("{} is not in (0, 0.5]", e.max_fraction));
            }
        }
        match self.kind {
            SetKind::Regional => {
                let sectors = self.sector.map(|s| vec![s]).unwrap_or_else(|| self.regional.clone().unwrap_or_default().sectors);
                if sectors.is_empty() {
                    return key("regional.sectors", "is empty".into());
                }
                if let Some(s) = sectors.iter().find(|&&s| s as usize >= SECTOR_COUNT) {
                    return key("regional.sectors", format!("sector {s} is not in 0..=31"));
                }
            }
            SetKind::Sequence => {
                let q = self.sequence.clone().unwrap_or_default();
                if !(2..=64).contains(&q.frames) {
                    return key("sequence.frames", format!("{} is not in 2..=64", q.frames));
                }
                for (k, v) in [
                    ("sequence.dlat_deg", q.dlat_deg),
                    ("sequence.dlon_deg", q.dlon_deg),
                    ("sequence.dalt_fraction", q.dalt_fraction),
                    ("sequence.droll_deg", q.droll_deg),
                    ("sequence.dshift_px_at_224", q.dshift_px_at_224),
                ] {
                    if !(v.is_finite() && v >= 0.0) {
                        return key(k, format!("{v} must be a non-negative step size"));
                    }
                }
            }
            SetKind::Trajectory => {
                if self.val_fraction != 0.0 {
                    return key(
                        "val_fraction",
                        "a trajectory set has no validation split: set val_fraction = 0 (the train and test splits are two arcs of their own seeds)"
                            .into(),
                    );
                }
                let t = self.trajectory.clone().unwrap_or_default();
                for (k, v, lo, hi) in [
                    ("trajectory.cadence_s", t.cadence_s, 1e-3, 86_400.0),
                    ("trajectory.attitude_noise_deg", t.attitude_noise_deg, 0.0, 5.0),
                    ("trajectory.slew_interval_s", t.slew_interval_s, 1e-3, 1e7),
                    ("trajectory.slew_probability", t.slew_probability, 0.0, 1.0),
                    ("trajectory.slew_duration_s", t.slew_duration_s, 1e-3, 1e7),
                    ("trajectory.slew_max_shift_px_at_224", t.slew_max_shift_px_at_224, 0.0, 224.0),
                    ("trajectory.gm_m3_s2", t.gm_m3_s2.unwrap_or(1.0), 1e-12, 1e21),
                    ("trajectory.rotation_period_h", t.rotation_period_h.unwrap_or(1.0), 1e-3, 1e5),
                ] {
                    if !(v.is_finite() && lo <= v && v <= hi) {
                        return key(k, format!("{v} is not in [{lo}, {hi}]"));
                    }
                }
                if t.slew_duration_s > t.slew_interval_s {
                    return key("trajectory.slew_duration_s", format!("{} is longer than slew_interval_s {}", t.slew_duration_s, t.slew_interval_s));
                }
                range("trajectory.tangential_speed_factor", Some(t.tangential_speed_factor), 0.0, 10.0)?;
                range("trajectory.radial_speed_mps", Some(t.radial_speed_mps), -1e4, 1e4)?;
            }
            SetKind::Global => {}
        }
        if self.kind != SetKind::Trajectory && self.trajectory.is_some() {
            return key("trajectory", "only a trajectory set takes [trajectory]".into());
        }
        if self.kind != SetKind::Regional && (self.regional.is_some() || self.sector.is_some()) {
            return key("regional", "only a regional set takes [regional] or sector".into());
        }
        if self.kind != SetKind::Sequence && self.sequence.is_some() {
            return key("sequence", "only a sequence set takes [sequence]".into());
        }
        Ok(())
    }
}
