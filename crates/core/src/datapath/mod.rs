//! The datapath layer: the numbers of one sample, shared by every engine.
//!
//! [`kernel`] (the separable convolution kernels), [`arith`] (float and fixed-point
//! arithmetic), [`transfer`] and [`classify`] (raw value to opacity and colour), [`shade`]
//! (Phong on the gradient) and [`sample`] (weight table, level geometry, partial sums: the
//! datapath of one shear-warp sample).

#[doc(hidden)]
pub mod arith;
#[doc(hidden)]
pub mod classify;
pub mod kernel;
#[doc(hidden)]
pub mod sample;
#[doc(hidden)]
pub mod shade;
pub mod transfer;
