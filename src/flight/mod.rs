//! The flight loop around the estimator: zero-copy messages and iceoryx2 services,
//! the navd daemon, and its postcard telemetry.

pub mod messages;
pub mod navd;
pub mod services;
pub mod telemetry;
