//! # sampar-core
//!
//! Volume rendering by the shear-warp method with the parallel pipeline convolution of Ogata,
//! Ohkami, Pfister, Lauer and Dohi ("A Parallel Pipeline Convolution for Perspective Projection
//! in Real-Time Volume Rendering", J. ITE 54(9), 2000), the cycle-level emulator of its
//! hardware, and the sample-order ray caster that is the project's ground truth.
//!
//! ## The API in one example
//!
//! Load a volume (here a built-in scene; [`io::load`] reads raw, NRRD, NIfTI and DICOM), build
//! a camera and a transfer function, prepare a [`Renderer`] once and render many cameras with
//! it, read the engine's counters, write the image:
//!
//! ```
//! use std::sync::Arc;
//! use sampar_core::camera::Camera;
//! use sampar_core::procedural::Scene;
//! use sampar_core::settings::{Engine, RenderSettings};
//! use sampar_core::transfer::TransferFunction;
//! use sampar_core::{Pyramid, Renderer};
//!
//! let volume = Scene::Blobs.generate([32, 32, 32])?;
//! let tf = TransferFunction::preset("blobs")?;
//! let settings = RenderSettings { engine: Engine::ShearWarp, ..Default::default() };
//! let pyramid = Pyramid::new(Arc::new(volume));
//! let renderer = Renderer::new(&pyramid, &tf, &settings)?;
//! for direction in [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 0.0, 0.0]] {
//!     let camera = Camera::framing(pyramid.base(), Some(direction.into()), false, 30.0, 64, 48)?;
//!     renderer.prepare(&camera)?; // one-time work for this view direction, kept
//!     let (image, stats) = renderer.render(&camera, &|_, _| {})?;
//!     assert_eq!((image.width(), image.height()), (64, 48));
//!     let counters = stats.engine_counters.shear_warp().expect("shear-warp rendered");
//!     assert!(counters.samples_computed <= stats.samples);
//! #   let _ = image;
//! }
//! # let dir = std::env::temp_dir().join(format!("sampar-doc-{}", std::process::id()));
//! # std::fs::create_dir_all(&dir).unwrap();
//! let camera = Camera::framing(pyramid.base(), None, false, 30.0, 64, 48)?;
//! let (image, _) = renderer.render(&camera, &|_, _| {})?;
//! image.write_exr(&dir.join("blobs.exr"))?; // whole or not at all
//! # std::fs::remove_dir_all(&dir).unwrap();
//! # Ok::<(), sampar_core::Error>(())
//! ```
//!
//! The modules of the public API: [`volume`], [`io`] and [`procedural`] (volumes), [`camera`],
//! [`transfer`], [`settings`] (every knob of every engine, typed once, and which engine takes
//! which), [`source`] and [`framing`] (the volume, transfer-function and camera options),
//! [`info`], [`render`] ([`Renderer`]),
//! [`counters`], [`output`] (images and atomic writes), [`metrics`], [`orientation`],
//! [`pyramid`], [`kernel`] and [`timing`] (the hardware's frame time, Eq. 10-12). The blocks of
//! the paper (`pyramid`, `skew`, `shear`, `warp`, `kernel`, `delay`, `emulator`) and the
//! engines' inner loops are internals: reachable, for the tests, benches and the CLI, but hidden
//! from these docs and without a stability promise.
//!
//! ## Conventions, stated once
//!
//! - A volume is `nx x ny x nz` scalars, `x` fastest; voxel `(i, j, k)` has its centre at world
//!   `(i sx, j sy, k sz)`. The field is the trilinear interpolant on the box of voxel centres
//!   and nothing outside it.
//! - Camera: `f = normalize(target - eye)`, `r = normalize(f x up)`, `u = r x f`; pixel row 0 is
//!   the top. Perspective uses a vertical fov; parallel a scale = half the view height.
//! - A transfer function maps raw values to RGBA piecewise linearly; `a` is the opacity per
//!   `unit` world length: `alpha = 1 - (1 - a)^(d / unit)` for a step of length `d`.
//! - Front-to-back emission-absorption: `C += T alpha rgb`, `T *= 1 - alpha`; images are
//!   premultiplied linear RGBA with `A = 1 - T`.
//!
//! - A file with an orientation (NIfTI sform/qform, NRRD `space`) places the volume in the
//!   patient's RAS+ world (mm); the engines render in its native frame, index × spacing, with
//!   the camera moved there rigidly ([`orientation`]).
//! - Shading (`shade`) is Phong with a headlight on the gradient of the data, lighting the
//!   classified colour before compositing.
//!
//! The full statement is `docs/conventions.md`.

#![deny(missing_docs)]

// ---------------------------------------------------------------------------------------------
// The public API: load, describe, render, measure, write.
// ---------------------------------------------------------------------------------------------

pub mod camera;
pub mod counters;
pub mod error;
pub mod estimate;
pub mod framing;
pub mod info;
pub mod io;
pub mod kernel;
pub mod metrics;
pub mod orientation;
pub mod output;
pub mod procedural;
pub mod pyramid;
pub mod render;
pub mod settings;
pub mod source;
pub mod text;
pub mod timing;
pub mod transfer;
pub mod volume;

// ---------------------------------------------------------------------------------------------
// Internals: the blocks of the paper and the engines' inner loops. They stay reachable for the
// integration tests, the benches and the CLI's `trace`, but are not API: hidden from the docs,
// with no stability promise. What a user needs from them is re-exported by `settings`.
// ---------------------------------------------------------------------------------------------

#[doc(hidden)]
pub mod arith;
#[doc(hidden)]
pub mod classify;
#[doc(hidden)]
pub mod datapath;
#[doc(hidden)]
pub mod delay;
#[doc(hidden)]
pub mod emulator;
#[doc(hidden)]
pub mod lanes;
#[doc(hidden)]
pub mod memory;
#[doc(hidden)]
pub mod prepare;
#[doc(hidden)]
pub mod ray_order;
#[doc(hidden)]
pub mod raycast;
#[doc(hidden)]
pub mod shade;
#[doc(hidden)]
pub mod shear;
#[doc(hidden)]
pub mod shearwarp;
#[doc(hidden)]
pub mod skew;
#[doc(hidden)]
pub mod warp;

pub use error::{Error, Result};
pub use kernel::{Kernel, Weights, MAX_TAPS};
pub use pyramid::Pyramid;
pub use render::{Engine, RenderSettings, RenderStats, Renderer};
pub use volume::{Volume, VoxelData, VoxelType};
