//! Scene assets: a shape model, its albedo and photometry, loaded once from the config
//! and shared by every image a tool renders.

use crate::albedo::{Albedo, AlbedoError, AlbedoMap};
use crate::config::{ConfigError, ProjectConfig};
use crate::photometry::{PhaseTable, Photometry};
use crate::render::{RenderModel, Scene};
use crate::shape::{self, LengthUnit, Mesh, ShapeError};
use std::path::Path;
use thiserror::Error;

/// Errors while assembling a scene.
#[derive(Debug, Error)]
pub enum SceneError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Shape(#[from] ShapeError),
    #[error(transparent)]
    Albedo(#[from] AlbedoError),
    #[error(
        "shape '{shape}': an albedo map was asked for, but the project config's [albedo] map is empty (this body has none): render with uniform albedo (a data-set spec's scene.albedo = false, `render --no-albedo`) or name a map"
    )]
    NoAlbedoMap { shape: String },
}

/// Everything a render needs besides the view.
#[derive(Debug, Clone)]
pub struct SceneAssets {
    pub mesh: Mesh,
    pub model: RenderModel,
    pub albedo: Albedo,
    pub photometry: Photometry,
    pub phase_table: PhaseTable,
}

impl SceneAssets {
    /// Loads the named shape (`procedural`, an alias or a path) with the albedo map of
    /// the config when `albedo` is true. The procedural asteroid gets its procedural map;
    /// real shapes need the data directory.
    pub fn load(
        config: &ProjectConfig,
        data_dir: Option<&Path>,
        shape_name: &str,
        unit: LengthUnit,
        albedo: bool,
    ) -> Result<SceneAssets, SceneError> {
        let path = config.resolve_shape(shape_name, data_dir)?;
        let (mesh, albedo) = match path {
            None => {
                let mesh = shape::procedural::generate(&config.procedural)?;
                let a = if albedo {
                    Albedo::Map(AlbedoMap::procedural(config.procedural.seed, config.albedo.procedural_width, config.body.mean_radius_m))
                } else {
                    Albedo::Uniform
                };
                (mesh, a)
            }
            Some(p) => {
                let mesh = shape::load(&p, unit)?;
                if albedo && !config.albedo.has_map() {
                    return Err(SceneError::NoAlbedoMap { shape: shape_name.to_string() });
                }
                let a = match (albedo, data_dir) {
                    (true, Some(d)) => Albedo::Map(AlbedoMap::load(&config.albedo_path(d), config.albedo.lon_offset_deg, config.body.mean_radius_m)?),
                    (true, None) => {
                        Albedo::Map(AlbedoMap::load(Path::new(&config.albedo.map), config.albedo.lon_offset_deg, config.body.mean_radius_m)?)
                    }
                    (false, _) => Albedo::Uniform,
                };
                (mesh, a)
            }
        };
        Ok(SceneAssets::from_mesh(mesh, albedo, config.photometry.clone()))
    }

    pub fn from_mesh(mesh: Mesh, albedo: Albedo, photometry: Photometry) -> SceneAssets {
        let model = RenderModel::new(&mesh);
        let phase_table = photometry.table();
        SceneAssets { mesh, model, albedo, photometry, phase_table }
    }

    pub fn scene(&self) -> Scene<'_> {
        Scene { model: &self.model, albedo: &self.albedo, photometry: &self.photometry, phase_table: &self.phase_table }
    }
}
