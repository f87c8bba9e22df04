//! The datapath layer: the numbers of one sample, shared by every engine.
//!
//! [`kernel`] (the separable convolution kernels), `arith` (float and fixed-point
//! arithmetic), [`transfer`] and `classify` (raw value to opacity and colour), `shade`
//! (Phong on the gradient) and `sample` (weight table, level geometry, partial sums: the
//! datapath of one shear-warp sample). The kernels and transfer functions are public; the
//! settings of the others (`Arith`, `FixedFormat`, `ProjectionMode`, `Shading`) are in
//! [`crate::settings`].

pub(crate) mod arith;
pub(crate) mod classify;
pub mod kernel;
pub(crate) mod sample;
pub(crate) mod shade;
pub mod transfer;
