//! What each engine counted in a frame, typed from the engine to the `--stats` file.
//!
//! [`EngineCounters`] has one variant per engine. It serialises without a tag, as the object
//! `engine_counters` of `--stats` (`docs/stats.md` lists every field; [`STATS_SCHEMA`] is the
//! version of that layout).
//!
//! ```
//! use std::sync::Arc;
//! use sampar_core::{geometry::camera::Camera, data::procedural::Scene, render, datapath::transfer::TransferFunction};
//! use sampar_core::Pyramid;
//!
//! let volume = Scene::Blobs.generate([24, 24, 24])?;
//! let camera = Camera::framing(&volume, None, false, 30.0, 32, 32)?;
//! let tf = TransferFunction::preset("blobs")?;
//! let pyramid = Pyramid::new(Arc::new(volume));
//! let (_, stats) = render::render(&pyramid, &camera, &tf, &Default::default(), &|_, _| {})?;
//! let counters = stats.engine_counters.shear_warp().expect("the default engine");
//! assert!(counters.samples_computed <= stats.samples + counters.skipped_opaque);
//! # Ok::<(), sampar_core::Error>(())
//! ```

use serde::Serialize;

use crate::datapath::classify::{ProjectionMode, SubSteps};
use crate::engine::emulator::EmulatorCounts;
use crate::engine::raycast::RaycastSettings;
use crate::engine::shearwarp::{ShearWarpCounts, ShearWarpSettings};

/// The version of the `--stats` JSON layout described in `docs/stats.md`: raised when a field
/// is renamed, removed or changes meaning (adding a field keeps it).
pub const STATS_SCHEMA: u32 = 1;

/// The counters of one frame, by engine.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum EngineCounters {
    /// The ray caster's.
    Raycast(RaycastCounters),
    /// The shear-warp engine's.
    ShearWarp(ShearWarpCounters),
    /// The emulator's.
    Emulator(EmulatorCounters),
}

impl EngineCounters {
    /// The ray caster's counters, if it rendered the frame.
    pub fn raycast(&self) -> Option<&RaycastCounters> {
        match self {
            EngineCounters::Raycast(c) => Some(c),
            _ => None,
        }
    }

    /// The shear-warp engine's counters, if it rendered the frame.
    pub fn shear_warp(&self) -> Option<&ShearWarpCounters> {
        match self {
            EngineCounters::ShearWarp(c) => Some(c),
            _ => None,
        }
    }

    /// The emulator's counters, if it rendered the frame.
    pub fn emulator(&self) -> Option<&EmulatorCounters> {
        match self {
            EngineCounters::Emulator(c) => Some(c),
            _ => None,
        }
    }

    /// Base-plane rays per voxel the shear-warp engine or the emulator used (`None` for the
    /// ray caster).
    pub fn base_scale(&self) -> Option<u32> {
        match self {
            EngineCounters::Raycast(_) => None,
            EngineCounters::ShearWarp(c) => Some(c.base_scale),
            EngineCounters::Emulator(c) => Some(c.counts.base_scale),
        }
    }
}

/// What the ray caster did, with the settings that shaped it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RaycastCounters {
    /// The step along each ray, in voxels.
    pub step: f64,
    /// Rays per pixel along each image axis.
    pub spp: usize,
    /// Whether samples were taken from mip levels by their footprint.
    pub pyramid: bool,
    /// `composite`, `mip`, `minip` or `average`.
    pub mode: &'static str,
    /// The mip levels built when the frame finished.
    pub levels_built: Vec<u32>,
}

impl RaycastCounters {
    pub(crate) fn new(s: &RaycastSettings, levels_built: Vec<u32>) -> Self {
        RaycastCounters {
            step: s.step,
            spp: s.spp,
            pyramid: s.mip,
            mode: s.mode.name(),
            levels_built,
        }
    }
}

/// What the shear-warp engine did, with the settings that shaped it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShearWarpCounters {
    /// The kernel (`lagrange2`, ...).
    pub kernel: String,
    /// Whether slices were resampled from mip levels (Eq. 2/6).
    pub pyramid: bool,
    /// `composite`, `mip`, `minip` or `average`.
    pub mode: &'static str,
    /// The datapath's arithmetic (`f32`, or the fixed-point widths).
    pub arith: String,
    /// The object axis the slices are cut across: `x`, `y` or `z`.
    pub principal_axis: &'static str,
    /// Base-plane width and height, in rays.
    pub base_plane: [usize; 2],
    /// Base-plane rays per voxel along each in-slice axis (`--base-scale`, resolved).
    pub base_scale: u32,
    /// Sub-steps per slice step (`--preintegrate`; 1 in a projection mode, whose maximum,
    /// minimum or mean the values between slices do not change).
    pub preintegrate: u32,
    /// Base-plane rows that received at least one sample.
    pub base_rows_composited: u64,
    /// Whether empty and opaque space was skipped (`--skip`; never in a projection mode,
    /// which takes every sample).
    pub skip: bool,
    /// The inner loops that ran: `avx512`, `avx2` or `scalar`.
    pub lanes: &'static str,
    /// Samples whose k pass ran.
    pub samples_computed: u64,
    /// Samples proven transparent by the occupancy, not computed.
    pub skipped_empty: u64,
    /// Samples behind pixels already opaque, not computed.
    pub skipped_opaque: u64,
    /// In-slice partial sums (i and j passes) computed.
    pub slice_partials: u64,
    /// Voxels read by the i passes.
    pub voxel_reads: u64,
    /// The mip levels the view sampled.
    pub levels_used: Vec<u32>,
    /// The mip levels built when the frame finished.
    pub levels_built: Vec<u32>,
    /// Bytes of the mip levels above level 0.
    pub pyramid_overhead_bytes: u64,
}

/// The sub-steps per slice step that a render with `s` took: `--preintegrate` (clamped as
/// [`SubSteps`] clamps it) when compositing, 1 in a projection mode.
fn sub_steps_done(s: &ShearWarpSettings) -> u32 {
    if s.mode == ProjectionMode::Composite {
        SubSteps::new(s.preintegrate).n()
    } else {
        1
    }
}

impl ShearWarpCounters {
    pub(crate) fn new(s: &ShearWarpSettings, c: ShearWarpCounts) -> Self {
        ShearWarpCounters {
            kernel: s.kernel.name(),
            pyramid: s.mip,
            mode: s.mode.name(),
            arith: s.arith.name(),
            principal_axis: ["x", "y", "z"][c.principal_axis],
            base_plane: c.base_size,
            base_scale: c.base_scale,
            preintegrate: sub_steps_done(s),
            base_rows_composited: c.base_rows_composited,
            skip: s.skips(),
            lanes: c.lanes,
            samples_computed: c.samples_computed,
            skipped_empty: c.skipped_empty,
            skipped_opaque: c.skipped_opaque,
            slice_partials: c.slice_partials,
            voxel_reads: c.voxel_reads,
            levels_used: c.levels_used,
            levels_built: c.levels_built,
            pyramid_overhead_bytes: c.pyramid_overhead_bytes,
        }
    }
}

/// What the emulated hardware did ([`EmulatorCounts`], measured cycle by cycle), with the
/// settings that shaped it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EmulatorCounters {
    /// The kernel (`lagrange2`, ...).
    pub kernel: String,
    /// Whether slices were resampled from mip levels.
    pub pyramid: bool,
    /// `composite`, `mip`, `minip` or `average`.
    pub mode: &'static str,
    /// The datapath's arithmetic.
    pub arith: String,
    /// Sub-steps per slice step: the compositing block's chain of units (1 in a projection
    /// mode, whose block is one unit).
    pub preintegrate: u32,
    /// The hardware cycle `T_m` the frame time is given at, in seconds.
    pub hardware_cycle_seconds: f64,
    /// The hardware's counters.
    #[serde(flatten)]
    pub counts: EmulatorCounts,
}

impl EmulatorCounters {
    pub(crate) fn new(s: &ShearWarpSettings, counts: EmulatorCounts) -> Self {
        EmulatorCounters {
            kernel: s.kernel.name(),
            pyramid: s.mip,
            mode: s.mode.name(),
            arith: s.arith.name(),
            preintegrate: sub_steps_done(s),
            hardware_cycle_seconds: crate::engine::emulator::timing::T_M_SECONDS,
            counts,
        }
    }
}
