//! bennunet: onboard CNN optical navigation around the asteroid Bennu.
//!
//! Layers, from data to flight:
//! - [`geometry`], [`camera`], [`attitude`]: the conventions (docs/conventions.md);
//! - [`shape`], [`albedo`], [`photometry`], [`render`]: the synthetic image renderer;
//! - [`imaging`]: images, PNG input/output and similarity metrics;
//! - [`sumfile`]: SPC SUMFILE geometry of real frames;
//! - [`config`]: configuration files and the data directory.

pub mod albedo;
pub mod attitude;
pub mod augment;
pub mod bundle;
pub mod camera;
pub mod config;
pub mod dataset;
pub mod estimator;
pub mod eval;
pub mod flight;
pub mod geometry;
pub mod imaging;
pub mod nn;
pub mod photometry;
pub mod render;
pub mod replay;
pub mod rng;
pub mod scene;
pub mod shape;
pub mod sumfile;
#[cfg(feature = "ground")]
pub mod throughput;
pub mod validate;
