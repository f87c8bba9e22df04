//! `sampar-cli render`: the outputs checked, the memory estimated and checked, the frames
//! rendered, and every output put in place together (`docs/reliability.md`).

use std::cell::Cell;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::Arc;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use sampar_core::estimate::{self, Shape, IMAGE_BYTES_PER_PIXEL};
use sampar_core::geometry::camera::Camera;
use sampar_core::memory::{Estimate, RUNTIME_BYTES};
use sampar_core::render::{self, Engine, RenderStats};
use sampar_core::Pyramid;

use crate::outputs::{Inputs, OutputNames, Transaction};
use crate::{
    camera_for, load_input_planned, progress_bar, settings_for, stats_file, transfer_for, CliError,
    RenderArgs,
};

/// The format of an image output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ImageFormat {
    Exr,
    Png,
}

/// The format `path` asks for: a character device takes OpenEXR; a file name its extension
/// (`.exr`, or `.png` for a PNG-only render); anything else is refused.
fn output_format(path: &Path, flag: &str) -> Result<ImageFormat, CliError> {
    if let sampar_core::output::OutputTarget::Device(_) = sampar_core::output::resolve_output(path)?
    {
        return Ok(ImageFormat::Exr);
    }
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "exr" => Ok(ImageFormat::Exr),
        "png" => Ok(ImageFormat::Png),
        _ => Err(CliError::Core(sampar_core::Error::Output {
            path: path.to_path_buf(),
            reason: format!(
                "{flag} {}: the extension decides the format, and '{}' is not one; use .exr \
                 (OpenEXR, RGBA 32-bit float) or .png (an 8-bit PNG only)",
                sampar_core::text::shown(path),
                if ext.is_empty() {
                    "none".into()
                } else {
                    format!(".{ext}")
                }
            ),
        })),
    }
}

/// `out.exr` as frame `n` of an orbit: `out_000.exr`.
pub fn numbered(path: &Path, n: usize) -> PathBuf {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(ext) => format!("{stem}_{n:03}.{}", ext.to_string_lossy()),
        None => format!("{stem}_{n:03}"),
    };
    path.with_file_name(name)
}

/// The frames the flags ask for: one, `--repeat N` or `--orbit N`.
pub(crate) fn frame_count(a: &RenderArgs) -> Result<usize, CliError> {
    for (flag, n) in [("--repeat", a.repeat), ("--orbit", a.orbit)] {
        if n == Some(0) {
            return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "{flag} 0: give at least one frame"
            ))));
        }
    }
    Ok(a.repeat.or(a.orbit).unwrap_or(1))
}

/// The camera of frame `n` of `count`: the given one, or for `--orbit` the turntable about the
/// target around the up vector, `360 n / count` degrees on. Made one at a time: an orbit of a
/// million frames keeps no million cameras.
pub(crate) fn frame_camera(
    a: &RenderArgs,
    camera: &Camera,
    n: usize,
    count: usize,
) -> Result<Camera, CliError> {
    if a.orbit.is_none() || n == 0 {
        return Ok(*camera);
    }
    let axis = camera.up().normalize();
    let angle = std::f64::consts::TAU * n as f64 / count as f64;
    let rotation = glam::DQuat::from_axis_angle(axis, angle);
    let eye = camera.target() + rotation * (camera.eye() - camera.target());
    Ok(Camera::new(
        eye,
        camera.target(),
        camera.up(),
        camera.projection(),
        camera.width(),
        camera.height(),
    )?)
}

/// Bytes kept for each frame: its time, with `--stats` its record and its part of the JSON
/// text, and for an orbit its staged outputs and their checked names.
fn per_frame_bytes(a: &RenderArgs) -> u64 {
    let mut bytes = 8;
    if a.stats.is_some() {
        bytes += std::mem::size_of::<RenderStats>() as u64 + (8 << 10);
    }
    if a.orbit.is_some() {
        let name = |p: &Path| p.as_os_str().len() as u64 + 16;
        let outputs = name(&a.output) + a.png.as_deref().map_or(0, name);
        // The name checked and kept, the temporary file's and the target's paths.
        bytes += 4 * (outputs + 64);
    }
    bytes
}

/// What the command can change when its estimate is refused.
pub(crate) const HINT: &str =
    "render a smaller --size or fewer --orbit or --repeat frames, use a smaller \
                    volume (--scene-size, or crop and downsample the data), or give the process \
                    more memory";

/// Checks every output name of the command before any work: formats, places, no two alike,
/// none an input. Returns the main image's format.
pub(crate) fn check_outputs(a: &RenderArgs, count: usize) -> Result<ImageFormat, CliError> {
    let orbit = a.orbit.is_some();
    if orbit {
        for p in std::iter::once(&a.output).chain(&a.png) {
            if p.exists() && !p.is_file() {
                return Err(CliError::Core(sampar_core::Error::Output {
                    path: p.clone(),
                    reason: "--orbit numbers its frames from the output name (out.exr gives \
                             out_000.exr, ...), so it needs a file name, not a device"
                        .into(),
                }));
            }
        }
    }
    let image_format = output_format(&a.output, "-o")?;
    if let Some(png) = &a.png {
        if output_format(png, "--png")? != ImageFormat::Png {
            return Err(CliError::Core(sampar_core::Error::Output {
                path: png.clone(),
                reason: "--png writes a PNG: give it a name ending in .png".into(),
            }));
        }
    }
    let inputs = Inputs::of(&a.input, a.look.tf.as_deref());
    let mut names = OutputNames::new(&inputs);
    let frames = if orbit { count } else { 1 };
    let name = |p: &Path, n: usize| {
        if orbit {
            numbered(p, n)
        } else {
            p.to_path_buf()
        }
    };
    for n in 0..frames {
        names.add("-o", &name(&a.output, n))?;
    }
    if let Some(png) = &a.png {
        for n in 0..frames {
            names.add("--png", &name(png, n))?;
        }
    }
    if let Some(stats) = &a.stats {
        names.add("--stats", stats)?;
    }
    Ok(image_format)
}

/// Stages the outputs of one frame (`n` of an orbit, or the one image) into `outputs`.
pub(crate) fn stage_frame(
    a: &RenderArgs,
    image: &sampar_core::output::Image,
    n: Option<usize>,
    format: ImageFormat,
    outputs: &mut Transaction,
) -> Result<(), CliError> {
    let name = |p: &Path| n.map_or_else(|| p.to_path_buf(), |n| numbered(p, n));
    let background = a.background.as_vec3().to_array();
    let out = name(&a.output);
    outputs.add(match format {
        ImageFormat::Exr => image.stage_exr(&out)?,
        ImageFormat::Png => image.stage_png(&out, background)?,
    });
    if let Some(png) = &a.png {
        outputs.add(image.stage_png(&name(png), background)?);
    }
    Ok(())
}

/// `sampar-cli render`: in one process ([`render_local`]), or, started by an MPI launcher with
/// several ranks, over them (`distributed`).
pub(crate) fn render_command(a: &RenderArgs) -> Result<(), CliError> {
    match crate::distributed::launched() {
        #[cfg(feature = "mpi")]
        Some(_) => crate::distributed::render_command(a),
        #[cfg(not(feature = "mpi"))]
        Some(size) if size > 1 => Err(crate::distributed::without_mpi(size).into()),
        _ => render_local(a),
    }
}

/// `sampar-cli render` in one process: check every output and the memory the flags, then the
/// volume, then the whole render need, before the work; render the frames; put every output in
/// place together.
pub(crate) fn render_local(a: &RenderArgs) -> Result<(), CliError> {
    // Step 1: what the flags alone ask for, then every output name, before any work.
    let count = frame_count(a)?;
    let flags_only = flags_estimate(a, count)?;
    let image_format = check_outputs(a, count)?;
    // Step 2: the volume, checked once its size is known and before its voxels are read.
    let (input, loading) = load_checked(a, &flags_only)?;
    let camera = camera_for(a, &input.volume)?;
    let tf = transfer_for(a, &input)?;
    let (scene, load_seconds) = (input.scene, input.load_seconds);
    let settings = settings_for(a, &input.volume, &tf)?;
    // Step 3: the render's whole estimate, before anything is allocated for it.
    let estimate = render_estimate(a, &input.volume, &settings, &camera, count, loading)?;
    let estimate = Estimate {
        frames_bytes: flags_only.frames_bytes,
        ..estimate
    };
    estimate.check(HINT)?;
    // Step 4: render, then the outputs.
    let progress = Progress::new(a, count, camera.height() as u64);
    let pyramid = Pyramid::new(Arc::new(input.volume));
    let renderer = render::Renderer::new(&pyramid, &tf, &settings)?;
    let mut outputs = Transaction::default();
    let frames = render_frames(
        a,
        &renderer,
        &camera,
        count,
        image_format,
        &progress,
        &mut outputs,
    )?;
    progress.finish();
    let prepare_seconds = renderer.prepare_seconds();
    if let Some(path) = &a.stats {
        let context = StatsContext {
            a,
            pyramid: &pyramid,
            camera: &camera,
            settings: &settings,
            tf: &tf,
            scene: scene.is_some(),
            estimate: &estimate,
        };
        let timings = stats_file::Timings {
            load_seconds,
            prepare_seconds,
            render_seconds: frames.seconds_sum,
            write_seconds: frames.write_seconds,
        };
        let text = stats_text(
            &context,
            &frames.first,
            frames.frame_seconds,
            timings,
            (count > 1).then_some(&frames.all),
            None,
        );
        outputs.add(sampar_core::output::stage_bytes(path, text.as_bytes())?);
    }
    outputs.commit()?;
    if !a.quiet {
        summary(
            a,
            &camera,
            &frames.first,
            count,
            frames.seconds_sum,
            prepare_seconds,
        );
    }
    Ok(())
}

/// What the flags alone ask for: the runtime, the frames' records and names, the image.
pub(crate) fn flags_estimate(a: &RenderArgs, count: usize) -> Result<Estimate, CliError> {
    let [w, h] = a.camera.size;
    let flags_only = Estimate {
        runtime_bytes: RUNTIME_BYTES,
        frames_bytes: per_frame_bytes(a).saturating_mul(count as u64),
        image_bytes: (w as u64)
            .saturating_mul(h as u64)
            .saturating_mul(IMAGE_BYTES_PER_PIXEL),
        ..Default::default()
    };
    flags_only.check(HINT)?;
    Ok(flags_only)
}

/// The volume, with the estimate checked once its header is read (or its scene's size known)
/// and before its voxels are read or made; also the bytes that reading it takes.
pub(crate) fn load_checked(
    a: &RenderArgs,
    flags_only: &Estimate,
) -> Result<(crate::Input, u64), CliError> {
    let loading = Rc::new(Cell::new(0u64));
    let plan = volume_plan(flags_only, loading.clone());
    let input = load_input_planned(&a.input, Some(plan))?;
    Ok((input, loading.get()))
}

/// The check a reader runs once the size of what it reads is known and before it reads the
/// voxels: those voxels and the reader's own bytes beside what the flags ask for; it keeps the
/// reader's bytes in `loading`.
pub(crate) fn volume_plan(
    flags_only: &Estimate,
    loading: Rc<Cell<u64>>,
) -> sampar_core::io::plan::PlanCheck {
    let flags_only = flags_only.clone();
    Rc::new(
        move |dims: [usize; 3], ty: sampar_core::VoxelType, reading: u64| {
            loading.set(reading);
            let voxels = dims.iter().map(|&n| n as u64).fold(1, u64::saturating_mul);
            Estimate {
                volume_bytes: voxels.saturating_mul(ty.size() as u64),
                loading_bytes: reading,
                ..flags_only.clone()
            }
            .check(HINT)
        },
    )
}

/// The render's estimate, every view of an orbit included: its views change smoothly with the
/// angle, so at most 3600 of them (every 0.1 degree) tell the axes and the largest base plane.
pub(crate) fn render_estimate(
    a: &RenderArgs,
    volume: &sampar_core::Volume,
    settings: &render::RenderSettings,
    camera: &Camera,
    count: usize,
    loading: u64,
) -> Result<Estimate, CliError> {
    let shape = Shape::of(volume);
    let distinct = if a.orbit.is_some() { count } else { 1 };
    let step = distinct.div_ceil(3600);
    let mut cameras = (0..distinct)
        .step_by(step)
        .filter_map(|n| frame_camera(a, camera, n, count).ok());
    Ok(Estimate {
        loading_bytes: loading,
        ..estimate::render_estimate(&shape, settings, &mut cameras)
    })
}

/// The progress bar of a render that lasts over a second: over the rows of one frame, or over
/// the frames; shown only on a terminal and without `--quiet`.
struct Progress {
    bar: ProgressBar,
    many: bool,
    show: bool,
    started: Instant,
    shown: std::sync::atomic::AtomicBool,
}

impl Progress {
    fn new(a: &RenderArgs, count: usize, rows: u64) -> Progress {
        let many = count > 1;
        let bar = if many {
            let bar =
                ProgressBar::with_draw_target(Some(count as u64), ProgressDrawTarget::hidden());
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} rendering [{bar:40}] {pos}/{len} frames, {eta} left",
                )
                .expect("valid template")
                .progress_chars("=> "),
            );
            bar
        } else {
            progress_bar(rows)
        };
        Progress {
            bar,
            many,
            show: !a.quiet && std::io::stderr().is_terminal(),
            started: Instant::now(),
            shown: std::sync::atomic::AtomicBool::new(false),
        }
    }

    fn reveal(&self) {
        if self.show
            && self.started.elapsed().as_secs_f64() > 1.0
            && !self.shown.swap(true, std::sync::atomic::Ordering::Relaxed)
        {
            self.bar.set_draw_target(ProgressDrawTarget::stderr());
        }
    }

    /// `rows` more rows of `total` done in the frame (counted for a single frame only).
    fn rows(&self, rows: u64, total: u64) {
        if self.many {
            return;
        }
        if self.bar.length() != Some(total) {
            self.bar.set_length(total);
        }
        self.bar.inc(rows);
        self.reveal();
    }

    /// One more frame done (counted for several frames only).
    fn frame(&self) {
        if self.many {
            self.bar.inc(1);
            self.reveal();
        }
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// What the frames of a render measured.
struct Frames {
    first: RenderStats,
    /// Every frame's stats, kept for `--stats`.
    all: Vec<RenderStats>,
    frame_seconds: Vec<f64>,
    seconds_sum: f64,
    write_seconds: f64,
}

/// Renders the `count` frames and stages their outputs, each written whole to a temporary file
/// (an orbit's every frame; the last image of a repeat), to be put in place together.
fn render_frames(
    a: &RenderArgs,
    renderer: &render::Renderer<'_>,
    camera: &Camera,
    count: usize,
    image_format: ImageFormat,
    progress: &Progress,
    outputs: &mut Transaction,
) -> Result<Frames, CliError> {
    let orbit = a.orbit.is_some();
    let keep = a.stats.is_some();
    let (mut frame_seconds, mut all) = (Vec::new(), Vec::new());
    let (mut seconds_sum, mut write_seconds) = (0.0, 0.0);
    let mut first: Option<RenderStats> = None;
    let mut last = None;
    for n in 0..count {
        let cam = frame_camera(a, camera, n, count)?;
        renderer.prepare(&cam)?;
        let (image, stats) = renderer.render(&cam, &|rows, total| progress.rows(rows, total))?;
        seconds_sum += stats.render_seconds;
        if orbit {
            let write_start = Instant::now();
            stage_frame(a, &image, Some(n), image_format, outputs)?;
            write_seconds += write_start.elapsed().as_secs_f64();
        } else {
            last = Some(image);
        }
        progress.frame();
        if keep {
            frame_seconds.push(stats.render_seconds);
            all.push(stats.clone());
        }
        first.get_or_insert(stats);
    }
    if let Some(image) = &last {
        let write_start = Instant::now();
        stage_frame(a, image, None, image_format, outputs)?;
        write_seconds += write_start.elapsed().as_secs_f64();
    }
    Ok(Frames {
        first: first.expect("at least one frame"),
        all,
        frame_seconds,
        seconds_sum,
        write_seconds,
    })
}

/// What the stats file says of the run beside its frames.
pub(crate) struct StatsContext<'a> {
    pub(crate) a: &'a RenderArgs,
    pub(crate) pyramid: &'a Pyramid,
    pub(crate) camera: &'a Camera,
    pub(crate) settings: &'a render::RenderSettings,
    pub(crate) tf: &'a sampar_core::datapath::transfer::TransferFunction,
    pub(crate) scene: bool,
    pub(crate) estimate: &'a Estimate,
}

/// The `--stats` JSON (`docs/stats.md`).
pub(crate) fn stats_text(
    c: &StatsContext,
    first: &RenderStats,
    frame_seconds: Vec<f64>,
    timings: stats_file::Timings,
    frames: Option<&Vec<RenderStats>>,
    distributed: Option<&crate::distributed::RunStats>,
) -> String {
    let (settings, camera) = (c.settings, c.camera);
    let mut frame = first.clone();
    frame.prepare_seconds = timings.prepare_seconds;
    // The camera in the frame is in the volume's native frame; an oriented volume's world too.
    let orientation = c.pyramid.level(0).orientation().map(|o| {
        let world = |p: glam::DVec3| o.world_from_native_point(p).to_array();
        stats_file::OrientationStats {
            source: o.source().to_string(),
            axes: o.axis_codes(),
            anatomical: o.is_anatomical(),
            world_eye: world(camera.eye()),
            world_target: world(camera.target()),
            world_up: (o.rotation() * camera.up()).to_array(),
        }
    });
    let (limit_bytes, limit_source) = sampar_core::memory::limit();
    let file = stats_file::StatsFile {
        frame,
        frame_render_seconds: frame_seconds,
        timings,
        orientation,
        settings: stats_file::SettingsStats {
            step: settings.raycast.step,
            spp: settings.raycast.spp,
            kernel: settings.shearwarp.kernel.to_string(),
            pyramid: if settings.engine == Engine::Raycast {
                settings.raycast.mip
            } else {
                settings.shearwarp.mip
            },
            mode: settings.shearwarp.mode.name(),
            skip: settings.shearwarp.skip,
            simd: settings.shearwarp.lanes.name(),
            base_scale: settings.shearwarp.base_scale.name(),
            preintegrate: settings.shearwarp.preintegrate,
            shade: settings.shearwarp.shading.map(|s| stats_file::ShadeStats {
                ambient: s.ambient,
                diffuse: s.diffuse,
                specular: s.specular,
                specular_power: s.power,
            }),
            transfer_function_unit: c.tf.unit(),
            scene: c
                .scene
                .then(|| c.a.input.scene.clone().unwrap_or_else(|| "blobs".into())),
        },
        memory: stats_file::MemoryStats {
            estimate_bytes: c.estimate.total(),
            estimate: c.estimate.clone(),
            limit_bytes,
            limit_source,
            peak_resident_bytes: sampar_core::memory::peak_resident_bytes(),
        },
        frames: frames.map(|f| f.iter().map(stats_file::FrameStats::of).collect()),
        distributed,
    };
    serde_json::to_string_pretty(&file).expect("the stats serialise")
}

/// The summary lines on stderr.
pub(crate) fn summary(
    a: &RenderArgs,
    camera: &Camera,
    stats: &RenderStats,
    count: usize,
    seconds_sum: f64,
    prepare_seconds: f64,
) {
    let shown = sampar_core::text::shown(&a.output);
    let what = if a.orbit.is_some() {
        format!("{shown}_NNN")
    } else {
        shown
    };
    eprintln!(
        "{what}: {}x{} {} {} in {:.2} s ({} samples, {:.1} M samples/s, {} threads)",
        camera.width(),
        camera.height(),
        stats.engine,
        stats.camera.projection,
        stats.render_seconds,
        stats.samples,
        stats.samples_per_second / 1e6,
        stats.threads
    );
    if let Some(p) = stats.frame_phases {
        eprintln!(
            "  the frame: {:.2} ms setup, {:.2} ms compositing, {:.2} ms warp",
            p.setup_seconds * 1e3,
            p.composite_seconds * 1e3,
            p.warp_seconds * 1e3
        );
    }
    if count > 1 {
        let mean = seconds_sum / count as f64;
        eprintln!(
            "{count} frames: {:.2} ms per frame on average ({:.1} frames/s), {:.3} s of one-time \
             preparation",
            mean * 1e3,
            1.0 / mean.max(1e-12),
            prepare_seconds
        );
    }
}
