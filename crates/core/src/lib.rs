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
//! use sampar_core::geometry::camera::Camera;
//! use sampar_core::data::procedural::Scene;
//! use sampar_core::settings::{Engine, RenderSettings};
//! use sampar_core::datapath::transfer::TransferFunction;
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
//! The crate is layered, lowest first (`docs/architecture.md`): [`data`] (the volume, its
//! orientation, the built-in scenes, the mip pyramid), [`io`] (raw, NRRD, NIfTI, DICOM),
//! [`geometry`] (camera, shear-warp factorization, warp), [`datapath`] (kernels, arithmetic,
//! transfer functions, classification, shading: the numbers of one sample) and [`engine`] (the
//! shear-warp engine, the ray caster, the emulator of the hardware). A lower layer never uses a
//! higher one; a test checks it.
//!
//! The modules of the public API: [`data::volume`], [`io`] and [`data::procedural`] (volumes),
//! [`geometry::camera`], [`datapath::transfer`], [`settings`] (every knob of every engine,
//! typed once, and which engine takes which; the engines' settings types are public from
//! here), [`source`] and [`framing`] (the volume, transfer-function and camera options),
//! [`info`], [`render`] ([`Renderer`], and the [`render::Prepared`] data renderers share),
//! [`counters`], [`output`] (images and atomic writes), [`metrics`], [`estimate`] and
//! [`memory`] (what a render will take, and the memory limit), [`data::orientation`],
//! [`data::pyramid`], [`datapath::kernel`] and [`engine::emulator`] (the hardware's counters,
//! its register trace, its skewed memory and its frame time, Eq. 10-12). The other blocks of
//! the paper (`prepare`, `shear`, `warp`, `delay`) and the engines' inner loops are private to
//! the crate.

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
//!   the camera moved there rigidly ([`data::orientation`]).
//! - Shading (`shade`) is Phong with a headlight on the gradient of the data, lighting the
//!   classified colour before compositing.
//!
//! The full statement is `docs/conventions.md`.

#![deny(missing_docs)]

// ---------------------------------------------------------------------------------------------
// The layers, lowest first (`docs/architecture.md`; `tests/layers.rs` checks that no module uses
// a layer above its own), kept in that order here. The base: errors, text, images and atomic writes, the memory limit,
// the CPU's features.
// ---------------------------------------------------------------------------------------------

pub(crate) mod cpu;
pub mod error;
pub mod memory;
pub mod output;
pub mod text;

pub mod data;

pub mod io;

pub mod geometry;

pub mod datapath;

pub mod engine;

// ---------------------------------------------------------------------------------------------
// The facade on top: one renderer for every engine, its settings and options, what it counted,
// and what is reported about a volume or a frame.
// ---------------------------------------------------------------------------------------------

pub mod counters;
pub mod estimate;
pub mod framing;
pub mod info;
pub mod metrics;
pub mod render;
pub mod settings;
pub mod source;

pub use data::pyramid::Pyramid;
pub use data::volume::{Volume, VoxelData, VoxelType};
pub use datapath::kernel::{Kernel, Weights, MAX_TAPS};
pub use error::{Error, Result};
pub use render::{Engine, RenderSettings, RenderStats, Renderer};
