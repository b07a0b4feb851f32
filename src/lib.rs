//! bennunet: onboard CNN optical navigation around the asteroid Bennu.
//!
//! Layers, from data to flight:
//! - [`geometry`], [`camera`], [`attitude`]: the conventions (docs/conventions.md);
//! - [`shape`], [`albedo`], [`photometry`], [`render`]: the synthetic image renderer;
//! - [`imaging`]: images, PNG input/output and similarity metrics;
//! - [`refine`]: render-and-compare pose refinement (the ground reference, and the
//!   onboard lane beside navd's loop);
//! - [`sumfile`]: SPC SUMFILE geometry of real frames;
//! - [`config`]: configuration files and the data directory.
//!
//! The flight build (`--no-default-features`: navd) compiles only what flies: the
//! conventions, shape and SUMFILE readers, images without PNG I/O, the bundle, tract nets,
//! the estimator, the flight services, and the renderer, albedo map and refinement for
//! the onboard refinement lane. Data sets, evaluation, replay, the refine tool and PNG
//! I/O of frames are the `ground` feature's.

pub mod albedo;
pub mod attitude;
#[cfg(feature = "ground")]
pub mod augment;
pub mod bundle;
pub mod camera;
#[cfg(feature = "ground")]
pub mod config;
#[cfg(feature = "ground")]
pub mod dataset;
pub mod estimator;
#[cfg(feature = "ground")]
pub mod eval;
pub mod filter;
pub mod flight;
pub mod geometry;
pub mod imaging;
pub mod nn;
pub mod orbit;
pub mod overrides;
pub mod photometry;
pub mod refine;
pub mod render;
#[cfg(feature = "ground")]
pub mod replay;
pub mod rng;
#[cfg(feature = "ground")]
pub mod scene;
pub mod shape;
pub mod sumfile;
#[cfg(feature = "ground")]
pub mod throughput;
#[cfg(feature = "ground")]
pub mod validate;
