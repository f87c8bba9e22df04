//! One entry point for every engine: settings, thread pool, timing and counters.

use std::time::Instant;

use serde::Serialize;

use crate::camera::{Camera, Projection};
use crate::output::Image;
use crate::pipeline::{self, EmulatorSettings};
use crate::pyramid::Pyramid;
use crate::raycast::{self, RaycastSettings};
use crate::shearwarp::{self, ShearWarpCounts, ShearWarpSettings};
use crate::transfer::TransferFunction;
use crate::volume::Volume;
use crate::{Error, Result};

/// Which renderer computes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Engine {
    /// The sample-order ray caster (the reference).
    Raycast,
    /// The shear-warp renderer as a direct computation (the default).
    ShearWarp,
    /// The cycle-level emulator of the pipeline hardware (same bits as `ShearWarp`).
    Emulator,
}

impl Engine {
    /// The engine's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Engine::Raycast => "raycast",
            Engine::ShearWarp => "shearwarp",
            Engine::Emulator => "emulator",
        }
    }
}

impl std::str::FromStr for Engine {
    type Err = Error;
    fn from_str(s: &str) -> Result<Engine> {
        match s {
            "raycast" => Ok(Engine::Raycast),
            "shearwarp" | "shear-warp" => Ok(Engine::ShearWarp),
            "emulator" => Ok(Engine::Emulator),
            _ => Err(Error::InvalidSetting(format!(
                "unknown engine '{s}'; engines: shearwarp, emulator, raycast"
            ))),
        }
    }
}

/// Everything that selects how an image is computed (not what is seen: that is the camera and
/// the transfer function).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    pub engine: Engine,
    pub raycast: RaycastSettings,
    /// Kernel and mip of the shear-warp engine and the emulator.
    pub shearwarp: ShearWarpSettings,
    /// `N_p`, the emulator's hardware pipelines.
    pub pipelines: usize,
    /// Worker threads; `None` uses rayon's default (one per core).
    pub threads: Option<usize>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            engine: Engine::ShearWarp,
            raycast: RaycastSettings::default(),
            shearwarp: ShearWarpSettings::default(),
            pipelines: 4,
            threads: None,
        }
    }
}

/// What a render did, for `--stats`.
#[derive(Clone, Debug, Serialize)]
pub struct RenderStats {
    pub engine: &'static str,
    pub threads: usize,
    pub render_seconds: f64,
    pub rays: u64,
    pub samples: u64,
    pub samples_per_second: f64,
    pub dims: [usize; 3],
    pub spacing: [f64; 3],
    pub voxel_type: &'static str,
    pub camera: CameraStats,
    /// Engine-specific counters (kernel, levels, base plane, ...).
    pub engine_counters: serde_json::Value,
}

/// The camera as the stats file records it.
#[derive(Clone, Debug, Serialize)]
pub struct CameraStats {
    pub eye: [f64; 3],
    pub target: [f64; 3],
    pub up: [f64; 3],
    pub projection: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parallel_scale: Option<f64>,
    pub size: [usize; 2],
}

impl CameraStats {
    fn of(camera: &Camera) -> CameraStats {
        let (projection, fov_deg, parallel_scale) = match camera.projection() {
            Projection::Perspective { fov_deg } => ("perspective", Some(fov_deg), None),
            Projection::Parallel { scale } => ("parallel", None, Some(scale)),
        };
        CameraStats {
            eye: camera.eye().to_array(),
            target: camera.target().to_array(),
            up: camera.up().to_array(),
            projection,
            fov_deg,
            parallel_scale,
            size: [camera.width(), camera.height()],
        }
    }
}

/// Renders with the chosen engine on a pool of `settings.threads` threads.
/// `progress(done, total)` is called as work units (rows) finish.
pub fn render(
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    settings: &RenderSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, RenderStats)> {
    let volume: &Volume = pyramid.base();
    if settings.threads == Some(0) {
        return Err(Error::InvalidSetting(
            "--threads 0: give at least one thread".into(),
        ));
    }
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = settings.threads {
        builder = builder.num_threads(n);
    }
    let pool = builder
        .build()
        .map_err(|e| Error::InvalidSetting(format!("cannot start worker threads: {e}")))?;
    let start = Instant::now();
    let (image, rays, samples, counters) = pool.install(|| match settings.engine {
        Engine::Raycast => {
            raycast::render(pyramid, camera, tf, &settings.raycast, progress).map(|(image, c)| {
                let counters = serde_json::json!({
                    "step": settings.raycast.step, "spp": settings.raycast.spp,
                    "mip": settings.raycast.mip, "levels_built": pyramid.levels_built(),
                });
                (image, c.rays, c.samples, counters)
            })
        }
        Engine::Emulator => {
            let emulator = EmulatorSettings {
                kernel: settings.shearwarp.kernel,
                mip: settings.shearwarp.mip,
                arith: settings.shearwarp.arith,
                pipelines: settings.pipelines,
            };
            pipeline::render(pyramid, camera, tf, &emulator, progress).map(|(image, c)| {
                let rays = c.base_size[0] as u64 * c.base_size[1] as u64;
                let mut counters = serde_json::to_value(&c).expect("counters serialise");
                counters["kernel"] = settings.shearwarp.kernel.name().into();
                counters["mip"] = settings.shearwarp.mip.into();
                counters["arith"] = settings.shearwarp.arith.name().into();
                counters["hardware_cycle_seconds"] = crate::timing::T_M_SECONDS.into();
                (image, rays, c.samples_composited, counters)
            })
        }
        Engine::ShearWarp => shearwarp::render(pyramid, camera, tf, &settings.shearwarp, progress)
            .map(|(image, c)| {
                let rays = c.base_size[0] as u64 * c.base_size[1] as u64;
                let counters = shearwarp_counters(&settings.shearwarp, &c);
                (image, rays, c.samples, counters)
            }),
    })?;
    let seconds = start.elapsed().as_secs_f64();
    let stats = RenderStats {
        engine: settings.engine.name(),
        threads: pool.current_num_threads(),
        render_seconds: seconds,
        rays,
        samples,
        samples_per_second: samples as f64 / seconds.max(1e-9),
        dims: volume.dims(),
        spacing: volume.spacing(),
        voxel_type: volume.voxel_type().name(),
        camera: CameraStats::of(camera),
        engine_counters: counters,
    };
    Ok((image, stats))
}

fn shearwarp_counters(s: &ShearWarpSettings, c: &ShearWarpCounts) -> serde_json::Value {
    let axis = ["x", "y", "z"][c.principal_axis];
    serde_json::json!({
        "kernel": s.kernel.name(),
        "mip": s.mip,
        "arith": s.arith.name(),
        "principal_axis": axis,
        "base_plane": c.base_size,
        "base_rows_composited": c.base_rows_composited,
        "slice_partials": c.slice_partials,
        "voxel_reads": c.voxel_reads,
        "levels_used": c.levels_used,
        "levels_built": c.levels_built,
        "pyramid_overhead_bytes": c.pyramid_overhead_bytes,
    })
}
