//! One entry point for every engine: settings, thread pool, timing and counters.

use std::time::Instant;

use serde::Serialize;

use crate::camera::{Camera, Projection};
use crate::output::Image;
use crate::raycast::{self, RaycastSettings};
use crate::transfer::TransferFunction;
use crate::volume::Volume;
use crate::{Error, Result};

/// Which renderer computes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Engine {
    /// The sample-order ray caster (the reference).
    Raycast,
}

impl Engine {
    /// The engine's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Engine::Raycast => "raycast",
        }
    }
}

impl std::str::FromStr for Engine {
    type Err = Error;
    fn from_str(s: &str) -> Result<Engine> {
        match s {
            "raycast" => Ok(Engine::Raycast),
            _ => Err(Error::InvalidSetting(format!(
                "unknown engine '{s}'; engines: raycast"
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
    /// Worker threads; `None` uses rayon's default (one per core).
    pub threads: Option<usize>,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            engine: Engine::Raycast,
            raycast: RaycastSettings::default(),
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
/// `progress` is called with the number of image rows finished since the last call.
pub fn render(
    volume: &Volume,
    camera: &Camera,
    tf: &TransferFunction,
    settings: &RenderSettings,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<(Image, RenderStats)> {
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
    let (image, rays, samples) = pool.install(|| match settings.engine {
        Engine::Raycast => raycast::render(volume, camera, tf, &settings.raycast, progress)
            .map(|(image, c)| (image, c.rays, c.samples)),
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
    };
    Ok((image, stats))
}
