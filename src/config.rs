//! Configuration files and the data directory.
//!
//! `config/bennunet.toml` holds the defaults of every ground tool (data directory,
//! shape-model aliases, albedo map, renderer and photometry settings, procedural
//! asteroid). The data directory resolves, first match wins: command line, the
//! `BENNUNET_DATA` environment variable, the config key `data_dir`, `../shared/data`.

use crate::photometry::Photometry;
use crate::refine::RefineConfig;
use crate::render::RenderSettings;
use crate::shape::procedural::ProceduralSpec;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The environment variable that overrides the data directory.
pub const DATA_ENV: &str = "BENNUNET_DATA";
/// The data directory used when nothing else names one.
pub const DEFAULT_DATA_DIR: &str = "../shared/data";
/// The project config file read by default (when present).
pub const DEFAULT_CONFIG: &str = "config/bennunet.toml";
/// Shape name that selects the embedded procedural asteroid.
pub const PROCEDURAL: &str = "procedural";

/// Errors of the config module.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("config {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("data directory {path} does not exist (from {origin}); set {DATA_ENV}, pass --data-dir, or set data_dir in {DEFAULT_CONFIG}")]
    DataDirMissing { path: PathBuf, origin: &'static str },
    #[error("shape '{name}' is neither 'procedural', an alias in [shapes] ({known}), nor an existing file (tried {tried})")]
    UnknownShape { name: String, known: String, tried: String },
}

/// Albedo settings (config key `[albedo]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlbedoConfig {
    /// Map path, relative to the data directory (or absolute); empty: the body has no map
    /// (its renders use uniform albedo, and asking for the map is an error).
    pub map: String,
    /// Longitude added before the column lookup (0 for the Celestia map, verified).
    pub lon_offset_deg: f64,
    /// Width of the procedural map used with the procedural asteroid.
    pub procedural_width: u32,
}

impl AlbedoConfig {
    /// Whether the body has a map (an empty `map` says it has none).
    pub fn has_map(&self) -> bool {
        !self.map.is_empty()
    }
}

impl Default for AlbedoConfig {
    fn default() -> Self {
        AlbedoConfig { map: "bennu/albedo/bennu_albedo_4096x2048_celestia.jpg".into(), lon_offset_deg: 0.0, procedural_width: 1024 }
    }
}

/// The target body (`[body]`): what the ground tools know of it beyond its shape model
/// and albedo map (`[shapes]`, `[albedo]`), so another body is a config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BodyConfig {
    pub name: String,
    /// Mean radius (m): the albedo map's texel size on the surface, altitudes.
    pub mean_radius_m: f64,
    /// Gravitational parameter GM (m^3/s^2), for trajectories.
    pub gm_m3_s2: f64,
    /// Sidereal rotation period (h) about the body frame's +Z axis.
    pub rotation_period_h: f64,
}

impl Default for BodyConfig {
    fn default() -> Self {
        BodyConfig {
            name: "Bennu".into(),
            mean_radius_m: crate::geometry::BENNU_MEAN_RADIUS_M,
            gm_m3_s2: crate::geometry::BENNU_GM_M3_S2,
            rotation_period_h: crate::geometry::BENNU_ROTATION_PERIOD_H,
        }
    }
}

/// The whole project config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectConfig {
    pub data_dir: Option<String>,
    pub body: BodyConfig,
    /// Alias -> path relative to the data directory.
    pub shapes: BTreeMap<String, String>,
    pub albedo: AlbedoConfig,
    pub render: RenderSettings,
    pub photometry: Photometry,
    pub procedural: ProceduralSpec,
    /// The navd config whose `[estimator]` section the ground tools (`eval`) use, so the
    /// estimator settings have one source, the flight daemon's (relative to the working
    /// directory).
    pub navd_config: String,
    /// Render-and-compare refinement (`bennunet refine`).
    pub refine: RefineConfig,
}

impl Default for ProjectConfig {
    fn default() -> Self {
        let shapes = [
            ("radar-2k", "bennu/shape/bennu_radar_nolan2013_101955bennu.obj"),
            ("ola-v014-12k", "bennu/shape/g_12570mm_alt_obj_0000n00000_v014.obj"),
            ("spc-v020-12k", "bennu/shape/g_12580mm_spc_obj_0000n00000_v020_noComments.obj"),
            ("spo-v054-49k", "bennu/shape/bennu_spov54_49k_from_celestia.obj"),
            ("ola-218k", "bennu/shape/bennu_ola_decimated_218k_decoded.ply"),
        ]
        .into_iter()
        .map(|(a, p)| (a.to_string(), p.to_string()))
        .collect();
        ProjectConfig {
            data_dir: None,
            body: BodyConfig::default(),
            shapes,
            albedo: AlbedoConfig::default(),
            render: RenderSettings::default(),
            photometry: Photometry::default(),
            procedural: ProceduralSpec::default(),
            navd_config: "config/navd.toml".into(),
            refine: RefineConfig::default(),
        }
    }
}

impl ProjectConfig {
    /// Reads a config file; unknown keys are errors that name the key.
    pub fn load(path: &Path) -> Result<ProjectConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let c: ProjectConfig = toml::from_str(&text).map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: e.to_string() })?;
        let b = &c.body;
        let bad = |key: &str, message: &str| Err(ConfigError::Parse { path: path.to_path_buf(), message: format!("key '{key}': {message}") });
        if !(b.mean_radius_m > 0.0 && b.mean_radius_m < 1e7) {
            return bad("body.mean_radius_m", "must be in (0, 1e7) m");
        }
        if !(b.gm_m3_s2 > 0.0 && b.gm_m3_s2.is_finite()) {
            return bad("body.gm_m3_s2", "must be a positive number of m^3/s^2");
        }
        if !(b.rotation_period_h > 0.0 && b.rotation_period_h.is_finite()) {
            return bad("body.rotation_period_h", "must be a positive number of hours");
        }
        c.refine.validate().map_err(|e| ConfigError::Parse { path: path.to_path_buf(), message: format!("[refine]: {e}") })?;
        Ok(c)
    }

    /// The given file, else `config/bennunet.toml` if it exists, else built-in defaults.
    pub fn load_or_default(path: Option<&Path>) -> Result<ProjectConfig, ConfigError> {
        match path {
            Some(p) => ProjectConfig::load(p),
            None if Path::new(DEFAULT_CONFIG).exists() => ProjectConfig::load(Path::new(DEFAULT_CONFIG)),
            None => Ok(ProjectConfig::default()),
        }
    }

    /// Resolves the data directory (command line, environment, config, default).
    pub fn data_dir(&self, cli: Option<&Path>) -> Result<PathBuf, ConfigError> {
        let env = std::env::var_os(DATA_ENV).filter(|v| !v.is_empty());
        let (path, origin) = if let Some(p) = cli {
            (p.to_path_buf(), "--data-dir")
        } else if let Some(p) = env {
            (PathBuf::from(p), DATA_ENV)
        } else if let Some(p) = &self.data_dir {
            (PathBuf::from(p), "config data_dir")
        } else {
            (PathBuf::from(DEFAULT_DATA_DIR), "the default")
        };
        if path.is_dir() { Ok(path) } else { Err(ConfigError::DataDirMissing { path, origin }) }
    }

    /// Resolves a shape name: `procedural`, an alias, a path as given, or a path
    /// relative to the data directory. Returns None for the procedural asteroid.
    pub fn resolve_shape(&self, name: &str, data_dir: Option<&Path>) -> Result<Option<PathBuf>, ConfigError> {
        if name == PROCEDURAL {
            return Ok(None);
        }
        let rel = self.shapes.get(name).map(String::as_str).unwrap_or(name);
        let mut tried = Vec::new();
        let direct = PathBuf::from(rel);
        if self.shapes.get(name).is_none() {
            if direct.is_file() {
                return Ok(Some(direct));
            }
            tried.push(direct.display().to_string());
        }
        if let Some(d) = data_dir {
            let p = d.join(rel);
            if p.is_file() {
                return Ok(Some(p));
            }
            tried.push(p.display().to_string());
        }
        Err(ConfigError::UnknownShape {
            name: name.to_string(),
            known: self.shapes.keys().cloned().collect::<Vec<_>>().join(", "),
            tried: tried.join(", "),
        })
    }

    /// The albedo map path (data-directory relative unless absolute).
    pub fn albedo_path(&self, data_dir: &Path) -> PathBuf {
        let p = Path::new(&self.albedo.map);
        if p.is_absolute() { p.to_path_buf() } else { data_dir.join(p) }
    }
}
