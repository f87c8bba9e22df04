//! The `--stats` file of `render`, typed field by field (`docs/stats.md`).

use serde::Serialize;

use sampar_core::counters::EngineCounters;
use sampar_core::render::{CameraStats, RenderStats};

/// The whole file: the first frame's stats, then what the run as a whole did.
#[derive(Serialize)]
pub(crate) struct StatsFile<'a> {
    /// The first frame, with `prepare_seconds` covering every frame's one-time work.
    #[serde(flatten)]
    pub frame: RenderStats,
    /// Every frame's `render_seconds`, in order.
    pub frame_render_seconds: Vec<f64>,
    pub timings: Timings,
    /// The world placement of an oriented volume.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub orientation: Option<OrientationStats>,
    pub settings: SettingsStats,
    pub memory: MemoryStats,
    /// Each frame of an orbit or a repeat.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<Vec<FrameStats<'a>>>,
    /// A render over several MPI ranks: the bricks and what each rank did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub distributed: Option<&'a crate::distributed::RunStats>,
}

/// The memory estimate checked before the work, beside what the run took (`docs/stats.md`).
#[derive(Serialize)]
pub(crate) struct MemoryStats {
    /// The estimate's total: the larger of its reading and rendering peaks.
    pub estimate_bytes: u64,
    /// Its parts.
    pub estimate: sampar_core::memory::Estimate,
    /// The limit it was checked against, and where that comes from.
    pub limit_bytes: u64,
    pub limit_source: &'static str,
    /// The process's peak resident memory when the stats were made (`VmHWM`), where known.
    pub peak_resident_bytes: Option<u64>,
}

/// Where the run's wall time went.
#[derive(Serialize)]
pub(crate) struct Timings {
    pub load_seconds: f64,
    pub prepare_seconds: f64,
    pub render_seconds: f64,
    pub write_seconds: f64,
}

/// An oriented volume's placement and the camera in its world.
#[derive(Serialize)]
pub(crate) struct OrientationStats {
    pub source: String,
    pub axes: String,
    pub anatomical: bool,
    pub world_eye: [f64; 3],
    pub world_target: [f64; 3],
    pub world_up: [f64; 3],
}

/// The settings as given (engine counters report what they resolved to).
#[derive(Serialize)]
pub(crate) struct SettingsStats {
    pub step: f64,
    pub spp: usize,
    pub kernel: String,
    pub pyramid: bool,
    pub mode: &'static str,
    pub skip: bool,
    pub simd: &'static str,
    pub base_scale: String,
    pub preintegrate: u32,
    pub shade: Option<ShadeStats>,
    pub transfer_function_unit: f64,
    pub scene: Option<String>,
}

/// Shading's coefficients.
#[derive(Serialize)]
pub(crate) struct ShadeStats {
    pub ambient: f32,
    pub diffuse: f32,
    pub specular: f32,
    pub specular_power: u32,
}

/// One frame of many.
#[derive(Serialize)]
pub(crate) struct FrameStats<'a> {
    pub camera: &'a CameraStats,
    pub render_seconds: f64,
    pub samples: u64,
    pub engine_counters: &'a EngineCounters,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_phases: Option<sampar_core::render::FramePhases>,
}

impl<'a> FrameStats<'a> {
    pub fn of(s: &'a RenderStats) -> Self {
        FrameStats {
            camera: &s.camera,
            render_seconds: s.render_seconds,
            samples: s.samples,
            engine_counters: &s.engine_counters,
            frame_phases: s.frame_phases,
        }
    }
}
