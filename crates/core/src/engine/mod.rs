//! The engines: each renders a frame from the layers below (data, geometry, datapath).
//!
//! `shearwarp` (the object-order engine with its SIMD lanes and its ray-order test oracle),
//! `raycast` (the sample-order ray caster, the project's ground truth) and [`emulator`] (the
//! cycle-level emulator of the hardware). One engine does not use another, but the emulator
//! takes the shear-warp settings: it is the hardware of that datapath.
//!
//! A frame is rendered through [`crate::Renderer`], whichever the engine; the engines' settings
//! are in [`crate::settings`]. Of the engines themselves only [`emulator`] is public, for what
//! it models of the hardware: its counters, the register trace ([`emulator::trace`]), the frame
//! time ([`emulator::timing`]) and the skewed memory ([`emulator::skew`]).

pub mod emulator;
pub(crate) mod raycast;
pub(crate) mod shearwarp;
