//! The white-box tests of the renderer and its engines: those that need the crate's internals
//! (the ray-order oracle, the emulator's faults and delays, the factorization and the warp, the
//! datapath's arithmetic and classification, the ray caster's own entry). Each file is named
//! after the integration test (`tests/*.rs`) whose public-API tests it complements.

mod arith;
mod base_scale;
mod bricks;
mod classify;
mod common;
mod delay;
mod emulator_controls;
mod engine;
mod modes;
mod preintegrate;
mod raycast;
mod shading;
mod shearwarp;
mod views;
