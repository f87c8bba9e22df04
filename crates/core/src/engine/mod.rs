//! The engines: each renders a frame from the layers below (data, geometry, datapath).
//!
//! [`shearwarp`] (the object-order engine with its SIMD lanes and its ray-order test oracle),
//! [`raycast`] (the sample-order ray caster, the project's ground truth) and [`emulator`] (the
//! cycle-level emulator of the hardware). One engine does not use another, but the emulator
//! takes the shear-warp settings: it is the hardware of that datapath.

#[doc(hidden)]
pub mod emulator;
#[doc(hidden)]
pub mod raycast;
#[doc(hidden)]
pub mod shearwarp;
