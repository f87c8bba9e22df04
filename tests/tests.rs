//! The one integration-test binary; each module covers one part of the project.

mod arith;
mod base_scale;
mod classify;
mod cli;
mod common;
mod delay;
mod emulator;
mod emulator_controls;
mod engine;
mod experiments;
mod extremes;
mod formats4d;
mod fuzz;
mod hardening;
mod io;
mod kernel;
mod modes;
mod preintegrate;
mod pyramid;
mod raycast;
mod shearwarp;
mod skew;
mod timing;
mod tradeoff;
mod transfer;
mod views;
