//! One entry point for every engine: settings, thread pool, timing and counters.

use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;

use crate::counters::{
    EmulatorCounters, EngineCounters, RaycastCounters, ShearWarpCounters, STATS_SCHEMA,
};
use crate::data::pyramid::Pyramid;
use crate::data::volume::Volume;
use crate::datapath::arith::Arith;
use crate::datapath::classify::{Classifier, ProjectionMode};
use crate::datapath::transfer::TransferFunction;
use crate::engine::emulator::{self, EmulatorSettings, Faults};
use crate::engine::raycast::{self, RaycastSettings};
use crate::engine::shearwarp::{self, ShearWarpSettings};
use crate::geometry::camera::{Camera, Projection};
use crate::geometry::warp::{BaseImage, Warp};
use crate::output::Image;
use crate::{Error, Result};

pub use crate::data::prepare::Prepared;
pub use crate::engine::shearwarp::FramePhases;
/// Sort-last rendering: the reach of a run's views and the window of voxels a brick needs.
pub use crate::engine::shearwarp::{max_level_of_views, reach_of_views, window_for, ViewReach};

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
    /// Which engine computes the image.
    pub engine: Engine,
    /// The ray caster's step, rays per pixel, mip levels, mode and shading.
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

/// What a render did: the `--stats` file's frame fields (`docs/stats.md`).
#[derive(Clone, Debug, Serialize)]
pub struct RenderStats {
    /// The layout version of these fields ([`STATS_SCHEMA`]).
    pub schema: u32,
    /// The engine's name: `shearwarp`, `emulator` or `raycast`.
    pub engine: &'static str,
    /// Worker threads of the frame.
    pub threads: usize,
    /// The frame: camera to finished image (no loading, one-time preparation or writing).
    pub render_seconds: f64,
    /// One-time work kept across frames (value range, slice-ordered levels, labels).
    pub prepare_seconds: f64,
    /// Base-plane rays (shear-warp, emulator) or rays cast (ray caster).
    pub rays: u64,
    /// Samples of the datapath.
    pub samples: u64,
    /// `samples / render_seconds`.
    pub samples_per_second: f64,
    /// The volume's voxels along x, y, z.
    pub dims: [usize; 3],
    /// Its spacing.
    pub spacing: [f64; 3],
    /// Its voxel type's name.
    pub voxel_type: &'static str,
    /// The camera of the frame.
    pub camera: CameraStats,
    /// Engine-specific counters (kernel, levels, base plane, ...), typed by engine.
    pub engine_counters: EngineCounters,
    /// Where the frame went (setup, compositing, warp): the shear-warp engine only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_phases: Option<shearwarp::FramePhases>,
}

/// The base plane of a view before its warp ([`Renderer::render_base_plane`]): premultiplied
/// RGBA, `width` pixels a row, and the warp that maps it onto the image.
pub struct BasePlane {
    /// Pixels a row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Premultiplied RGBA, row after row; transparent black where nothing was composited.
    pub pixels: Vec<[f32; 4]>,
    warp: Warp,
}

/// The camera as the stats file records it.
#[derive(Clone, Debug, Serialize)]
pub struct CameraStats {
    /// The eye, in the volume's native frame.
    pub eye: [f64; 3],
    /// The target.
    pub target: [f64; 3],
    /// The up vector.
    pub up: [f64; 3],
    /// `perspective` or `parallel`.
    pub projection: &'static str,
    /// The vertical field of view in degrees (perspective).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fov_deg: Option<f64>,
    /// Half the view height (parallel).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parallel_scale: Option<f64>,
    /// Image width and height.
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

/// The most worker threads per core `--threads` may ask for.
pub const MAX_THREADS_PER_CORE: usize = 8;

/// A renderer of one volume with one transfer function and one set of settings: it keeps the
/// thread pool, the classification table and everything prepared for earlier views
/// ([`Prepared`]), so that many frames (`render --orbit`, `--repeat`) share them.
pub struct Renderer<'a> {
    prepared: Arc<Prepared<'a>>,
    tf: TransferFunction,
    settings: RenderSettings,
    classifier: Classifier,
    pool: rayon::ThreadPool,
    /// The emulator's deliberate faults: none, but in the control tests ([`Faults`]).
    faults: Faults,
    /// Seconds of one-time work so far (as `f64` bits): the value range, and what
    /// [`Renderer::prepare`] built.
    prepare_seconds: std::sync::atomic::AtomicU64,
}

impl<'a> Renderer<'a> {
    /// Checks the settings, starts the thread pool and tabulates the transfer function.
    pub fn new(
        pyramid: &'a Pyramid,
        tf: &TransferFunction,
        settings: &RenderSettings,
    ) -> Result<Renderer<'a>> {
        let pool = Self::pool(settings)?;
        let start = Instant::now();
        let prepared = Arc::new(pool.install(|| Prepared::new(pyramid)));
        let seconds = start.elapsed().as_secs_f64();
        Ok(Self::with_pool(prepared, tf, settings, pool, seconds))
    }

    /// A renderer for another transfer function or other settings that shares what `prepared`
    /// holds (slice-ordered levels, gradients, and the occupancy of every transfer function
    /// seen, each made on first use): only what depends on the transfer function is made anew.
    pub fn with_prepared(
        prepared: Arc<Prepared<'a>>,
        tf: &TransferFunction,
        settings: &RenderSettings,
    ) -> Result<Renderer<'a>> {
        let pool = Self::pool(settings)?;
        if prepared.window().is_some() && settings.engine != Engine::ShearWarp {
            return Err(Error::InvalidSetting(format!(
                "a window of the volume (sort-last rendering) renders with the shear-warp \
                 engine only, not --engine {}",
                settings.engine.name()
            )));
        }
        Ok(Self::with_pool(prepared, tf, settings, pool, 0.0))
    }

    fn with_pool(
        prepared: Arc<Prepared<'a>>,
        tf: &TransferFunction,
        settings: &RenderSettings,
        pool: rayon::ThreadPool,
        prepare_seconds: f64,
    ) -> Renderer<'a> {
        let classifier = settings.shearwarp.classifier(tf, prepared.value_range());
        Renderer {
            prepared,
            tf: tf.clone(),
            settings: *settings,
            classifier,
            pool,
            prepare_seconds: std::sync::atomic::AtomicU64::new(prepare_seconds.to_bits()),
            faults: Faults::default(),
        }
    }

    /// This renderer with the emulator's deliberate `faults`, for the control tests that show
    /// that a mis-sized or bypassed delay is caught.
    #[cfg(test)]
    pub(crate) fn with_faults(mut self, faults: Faults) -> Self {
        self.faults = faults;
        self
    }

    /// Checks the settings and starts the thread pool.
    fn pool(settings: &RenderSettings) -> Result<rayon::ThreadPool> {
        if settings.threads == Some(0) {
            return Err(Error::InvalidSetting(
                "--threads 0: give at least one thread".into(),
            ));
        }
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if let Some(n) = settings
            .threads
            .filter(|&n| n > MAX_THREADS_PER_CORE * cores)
        {
            return Err(Error::InvalidSetting(format!(
                "--threads {n}: at most {MAX_THREADS_PER_CORE} per core, {} on this machine \
                 ({cores} cores); the image is the same on any count",
                MAX_THREADS_PER_CORE * cores
            )));
        }
        if settings.engine == Engine::ShearWarp {
            settings.shearwarp.lanes.check()?;
        } else if settings.shearwarp.owned.is_some() {
            return Err(Error::InvalidSetting(format!(
                "an owned brick (sort-last rendering) renders with --engine shearwarp only; \
                 --engine {} renders whole volumes",
                settings.engine.name()
            )));
        }
        for shading in [settings.shearwarp.shading, settings.raycast.shading]
            .into_iter()
            .flatten()
        {
            shading.check()?;
            if settings.engine == Engine::Emulator {
                return Err(Error::InvalidSetting(
                    "shading is on (--shade on, or the transfer function's \"shade\": true), but \
                     the emulator has no gradient stages yet: render shaded with --engine \
                     shearwarp (or raycast), or give --shade off"
                        .into(),
                ));
            }
            if settings.shearwarp.mode != ProjectionMode::Composite
                || settings.raycast.mode != ProjectionMode::Composite
            {
                return Err(Error::InvalidSetting(
                    "--shade on lights the composited colour; the projection modes (--mode mip, \
                     minip, average) have none to light: drop --shade or use --mode composite"
                        .into(),
                ));
            }
        }
        let mut builder = rayon::ThreadPoolBuilder::new();
        if let Some(n) = settings.threads {
            builder = builder.num_threads(n);
        }
        builder
            .build()
            .map_err(|e| Error::InvalidSetting(format!("cannot start worker threads: {e}")))
    }

    /// Builds what a view from `camera` needs that no camera changes (slice-ordered levels,
    /// mip levels, empty-space labels), so that [`Renderer::render`] times the frame alone.
    /// Returns the seconds it took (0 when everything was there).
    pub fn prepare(&self, camera: &Camera) -> Result<f64> {
        self.check_memory(camera)?;
        let start = Instant::now();
        self.pool.install(|| match self.settings.engine {
            Engine::ShearWarp => shearwarp::prepare_view(
                &self.prepared,
                &self.classifier,
                camera,
                &self.settings.shearwarp,
            ),
            Engine::Emulator => {
                let (_, levels) = shearwarp::levels_of_view(
                    self.prepared.pyramid(),
                    camera,
                    &self.settings.shearwarp,
                )?;
                // The view's levels loaded into the skewed memory, kept for every frame.
                emulator::load_memory(
                    &self.prepared,
                    &levels,
                    self.settings.pipelines,
                    self.settings.shearwarp.arith,
                )
            }
            Engine::Raycast => Ok(()),
        })?;
        let seconds = start.elapsed().as_secs_f64();
        let total = self.prepare_seconds() + seconds;
        self.prepare_seconds
            .store(total.to_bits(), std::sync::atomic::Ordering::Relaxed);
        Ok(seconds)
    }

    /// Refuses a view whose allocations (image, base plane, what preparing it would copy)
    /// would not fit beside the volume in the memory limit (`memory.rs`), with the estimate.
    pub fn check_memory(&self, camera: &Camera) -> Result<()> {
        let volume = self.prepared.pyramid().base();
        let voxel_bytes = (volume.len() * volume.voxel_type().size()) as u64;
        let image = camera.width() as u64 * camera.height() as u64 * 16;
        let (mut base, mut copy) = (0u64, 0u64);
        if self.settings.engine != Engine::Raycast {
            if let Ok(f) = crate::geometry::shear::Factorization::for_view(
                self.prepared.dims(),
                self.prepared.spacing(),
                camera,
                self.settings.shearwarp.base_scale,
            ) {
                let pixels = f.base_size[0] as u64 * f.base_size[1] as u64;
                // The base plane and its warp; the emulator also keeps per-pixel state and a
                // plane of partial sums for each slice in flight.
                base = pixels
                    * if self.settings.engine == Engine::Emulator {
                        200
                    } else {
                        16
                    };
                if self.settings.engine == Engine::ShearWarp
                    && f.permutation.axes[2] != 2
                    && self.prepared.copy_bytes() == 0
                {
                    copy = voxel_bytes + voxel_bytes / 7;
                }
                // The emulator's skewed memory: every level in the datapath's values (4 or 8
                // bytes a voxel, rows padded to N_p), loaded once.
                if self.settings.engine == Engine::Emulator && self.prepared.skewed_bytes() == 0 {
                    let word = if self.settings.shearwarp.arith == Arith::F32 {
                        4
                    } else {
                        8
                    };
                    let padded = (volume.dims()[0] + self.settings.pipelines) as u64
                        * (volume.len() / volume.dims()[0].max(1)) as u64;
                    copy = word * (padded + padded / 7);
                }
                // Shading keeps three f32 gradient components of every level it reads.
                if self.settings.engine == Engine::ShearWarp
                    && self.settings.shearwarp.shading.is_some()
                {
                    let gradients = 12 * volume.len() as u64;
                    copy += gradients + gradients / 7;
                }
            }
        }
        // Mip levels not built yet (at most a seventh of the volume in all).
        let pyramid = self.prepared.pyramid();
        let levels = pyramid
            .full_overhead_bytes()
            .saturating_sub(pyramid.overhead_bytes());
        let levels = if self.settings.shearwarp.mip {
            levels
        } else {
            0
        };
        let (limit, source) = crate::memory::limit();
        let need = image + base + copy + levels;
        if voxel_bytes + need > limit {
            let mb = |b: u64| b as f64 / (1 << 20) as f64;
            return Err(Error::InvalidSetting(format!(
                "this view needs about {:.0} MiB (image {:.0}, base plane {:.0}, slice-ordered \
                 or skewed copy {:.0}, mip levels {:.0}) beside the volume's {:.0} MiB, more than the \
                 {:.0} MiB of {source}; render a smaller --size or give the process more memory",
                mb(need),
                mb(image),
                mb(base),
                mb(copy),
                mb(levels),
                mb(voxel_bytes),
                mb(limit)
            )));
        }
        Ok(())
    }

    /// Seconds of one-time work so far.
    pub fn prepare_seconds(&self) -> f64 {
        f64::from_bits(
            self.prepare_seconds
                .load(std::sync::atomic::Ordering::Relaxed),
        )
    }

    /// The prepared data, to share with [`Renderer::with_prepared`].
    pub fn prepared(&self) -> &Arc<Prepared<'a>> {
        &self.prepared
    }

    /// The worker threads.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Renders one frame. `progress(done, total)` is called as work units (rows) finish.
    /// `render_seconds` in the stats is the frame alone: call [`Renderer::prepare`] first to
    /// keep one-time work out of it.
    pub fn render(
        &self,
        camera: &Camera,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<(Image, RenderStats)> {
        self.check_memory(camera)?;
        let settings = &self.settings;
        let pyramid = self.prepared.pyramid();
        let tf = &self.tf;
        let start = Instant::now();
        let mut phases = None;
        let (image, rays, samples, counters) = self.pool.install(|| match settings.engine {
            Engine::Raycast => raycast::render(pyramid, camera, tf, &settings.raycast, progress)
                .map(|(image, c)| {
                    let counters = RaycastCounters::new(&settings.raycast, pyramid.levels_built());
                    (image, c.rays, c.samples, EngineCounters::Raycast(counters))
                }),
            Engine::Emulator => {
                let emulator = EmulatorSettings {
                    datapath: settings.shearwarp,
                    pipelines: settings.pipelines,
                    faults: self.faults,
                };
                emulator::render(
                    &self.prepared,
                    camera,
                    &self.classifier,
                    &emulator,
                    progress,
                )
                .map(|(image, c)| {
                    let rays = c.base_size[0] as u64 * c.base_size[1] as u64;
                    let samples = c.samples_composited;
                    let counters = EmulatorCounters::new(&settings.shearwarp, c);
                    (image, rays, samples, EngineCounters::Emulator(counters))
                })
            }
            Engine::ShearWarp => shearwarp::render(
                &self.prepared,
                &self.classifier,
                camera,
                &settings.shearwarp,
                progress,
            )
            .map(|(image, c, p)| {
                phases = Some(p);
                let rays = c.base_size[0] as u64 * c.base_size[1] as u64;
                let samples = c.samples;
                let counters = ShearWarpCounters::new(&settings.shearwarp, c);
                (image, rays, samples, EngineCounters::ShearWarp(counters))
            }),
        })?;
        let seconds = start.elapsed().as_secs_f64();
        let stats = self.frame_stats(camera, seconds, (rays, samples), counters, phases);
        Ok((image, stats))
    }

    /// The base plane of a view before its warp, and the frame's stats (its `render_seconds`
    /// and phases without the warp): the shear-warp engine only. A sort-last renderer
    /// composites the base planes of the bricks of a volume, each rendered with a crop box of
    /// its own, and finishes with [`Renderer::warp`].
    pub fn render_base_plane(
        &self,
        camera: &Camera,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<(BasePlane, RenderStats)> {
        if self.settings.engine != Engine::ShearWarp {
            return Err(Error::InvalidSetting(format!(
                "--engine {}: only the shear-warp engine renders a base plane to composite \
                 with others; use --engine shearwarp",
                self.settings.engine.name()
            )));
        }
        self.check_memory(camera)?;
        let settings = &self.settings.shearwarp;
        let start = Instant::now();
        let (base, c, p, warp) = self.pool.install(|| {
            shearwarp::render_base_plane(
                &self.prepared,
                &self.classifier,
                camera,
                settings,
                progress,
            )
        })?;
        let seconds = start.elapsed().as_secs_f64();
        let (rays, samples) = (c.base_size[0] as u64 * c.base_size[1] as u64, c.samples);
        let counters = EngineCounters::ShearWarp(ShearWarpCounters::new(settings, c));
        let stats = self.frame_stats(camera, seconds, (rays, samples), counters, Some(p));
        let plane = BasePlane {
            width: base.width,
            height: base.height,
            pixels: base.pixels,
            warp,
        };
        Ok((plane, stats))
    }

    /// The image of a base plane from [`Renderer::render_base_plane`] (its pixels perhaps
    /// composited with other bricks'), on this renderer's threads and lanes.
    pub fn warp(&self, plane: BasePlane) -> Image {
        let simd =
            self.settings.shearwarp.lanes != crate::engine::shearwarp::lanes::LaneChoice::Scalar;
        let BasePlane {
            width,
            height,
            pixels,
            warp,
        } = plane;
        let base = BaseImage {
            width,
            height,
            pixels,
        };
        self.pool.install(|| warp.warp_with(&base, simd))
    }

    /// The stats of a frame that took `seconds`.
    fn frame_stats(
        &self,
        camera: &Camera,
        seconds: f64,
        (rays, samples): (u64, u64),
        engine_counters: EngineCounters,
        mut phases: Option<shearwarp::FramePhases>,
    ) -> RenderStats {
        let volume: &Volume = self.prepared.pyramid().base();
        // What the engine did not time (handing the frame to the pool and back, the
        // counters) is setup too, so that the phases add up to the frame.
        if let Some(p) = phases.as_mut() {
            let timed = p.setup_seconds + p.composite_seconds + p.warp_seconds;
            p.setup_seconds += (seconds - timed).max(0.0);
        }
        RenderStats {
            schema: STATS_SCHEMA,
            engine: self.settings.engine.name(),
            threads: self.pool.current_num_threads(),
            render_seconds: seconds,
            prepare_seconds: self.prepare_seconds(),
            rays,
            samples,
            samples_per_second: samples as f64 / seconds.max(1e-9),
            dims: self.prepared.dims(),
            spacing: volume.spacing(),
            voxel_type: volume.voxel_type().name(),
            camera: CameraStats::of(camera),
            engine_counters,
            frame_phases: phases,
        }
    }
}

/// Renders one frame with the chosen engine on a pool of `settings.threads` threads: a
/// [`Renderer`] for a single view. `render_seconds` is the frame, `prepare_seconds` the
/// one-time work before it.
pub fn render(
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    settings: &RenderSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, RenderStats)> {
    let renderer = Renderer::new(pyramid, tf, settings)?;
    renderer.prepare(camera)?;
    renderer.render(camera, progress)
}

#[cfg(test)]
mod tests;
