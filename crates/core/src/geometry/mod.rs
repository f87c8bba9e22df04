//! The geometry layer: where rays go, independent of what they sample.
//!
//! [`camera`] (the view), [`shear`] (the shear-warp factorization of a camera against a volume)
//! and [`warp`] (the 2D warp of the base-plane image onto the screen).

pub mod camera;
#[doc(hidden)]
pub mod shear;
#[doc(hidden)]
pub mod warp;
