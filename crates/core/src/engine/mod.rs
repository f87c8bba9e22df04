//! The engines: each renders a frame from the layers below (data, geometry, datapath).
//!
//! [`shearwarp`] (the object-order engine with its SIMD lanes), [`raycast`] (the sample-order
//! ray caster, the project's ground truth), [`emulator`] (the cycle-level emulator of the
//! hardware) and [`oracle`] (the ray-order oracle of the shear-warp datapath, for the tests).

#[doc(hidden)]
pub mod emulator;
#[doc(hidden)]
pub mod oracle;
#[doc(hidden)]
pub mod raycast;
#[doc(hidden)]
pub mod shearwarp;
