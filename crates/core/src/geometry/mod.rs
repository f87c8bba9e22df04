//! The geometry layer: where rays go, independent of what they sample.
//!
//! [`camera`] (the view), `shear` (the shear-warp factorization of a camera against a volume)
//! and `warp` (the 2D warp of the base-plane image onto the screen). Only the camera is public;
//! the base-plane settings of `shear` (`BaseScale`, `Crop`) are in [`crate::settings`].

pub mod camera;
pub(crate) mod shear;
pub(crate) mod warp;
