//! pih: a pure-Rust stack for robotic peg-in-hole insertion with a wrist RGB-D camera.
//!
//! This umbrella crate re-exports the workspace's crates so a robot program can depend on one
//! crate; its `tests/` folder holds the end-to-end tests of the whole pipeline.

pub use camera;
pub use cell;
pub use control;
pub use data;
pub use frames;
pub use infer;
pub use model;
pub use rundir;
pub use sim;
pub use train;
pub use ur;
