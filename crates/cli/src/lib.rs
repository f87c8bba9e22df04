//! The `sampar-cli` front end: argument parsing, progress, and the calls into `sampar-core`.
//!
//! [`run`] does the work and returns a typed error; [`main_with_args`] prints that error and
//! turns it into the exit status (2 for every failure), which is all `main` does.

use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Instant;

pub mod bindings;
mod bits;
mod outputs;
mod paper;
mod render_cmd;
pub mod signals;
mod stats_file;
mod timing;
mod trace;
mod tradeoff;
pub mod view;

use clap::{Args, CommandFactory, Parser, Subcommand};
use glam::DVec3;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use sampar_core::arith::Arith;
use sampar_core::camera::{Camera, Projection};
use sampar_core::classify::ProjectionMode;
use sampar_core::estimate::Shape;
use sampar_core::io::{self, RawOptions};
use sampar_core::lanes::LaneChoice;
use sampar_core::procedural::Scene;
use sampar_core::raycast::RaycastSettings;
use sampar_core::render::{Engine, RenderSettings};
use sampar_core::shade::Shading;
use sampar_core::shear::{BaseScale, Crop};
use sampar_core::shearwarp::ShearWarpSettings;
use sampar_core::transfer::TransferFunction;
use sampar_core::volume::NonFinite;
use sampar_core::Kernel;
use sampar_core::{Volume, VoxelType};

/// What can end a run early.
#[derive(Debug)]
pub enum CliError {
    /// Bad arguments (or `--help`/`--version`, which are not failures).
    Usage(clap::Error),
    /// A library error: bad input, bad settings, a failed write.
    Core(sampar_core::Error),
}

impl From<sampar_core::Error> for CliError {
    fn from(e: sampar_core::Error) -> Self {
        CliError::Core(e)
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CliError::Usage(e) if e.exit_code() == 0 => write!(f, "{e}"),
            CliError::Usage(e) => f.write_str(&usage_line(e, None)),
            CliError::Core(e) => write!(f, "error: {e}"),
        }
    }
}

impl CliError {
    /// The process exit status: 0 for `--help` and `--version`, 2 for every failure.
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Usage(e) if e.exit_code() == 0 => 0,
            _ => 2,
        }
    }
}

#[derive(Parser, Debug)]
#[command(
    name = "sampar-cli",
    version,
    about = "Volume rendering by shear-warp with a parallel pipeline convolution (Ogata et al. 2000)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Render a volume file (or a built-in scene) to OpenEXR.
    Render(Box<RenderArgs>),
    /// Print a volume's dims, type, spacing, value range and histogram.
    Info(InfoArgs),
    /// Regenerate the paper's Fig. 10 experiments and their error table.
    Paper(paper::PaperArgs),
    /// Measure the fixed-point datapath's error against its bit widths.
    Bits(bits::BitsArgs),
    /// Print Table 3 (Eq. 12) and, for a scene, the emulator's counted cycles and the frame
    /// rate they imply at T_m = 8 ns.
    Timing(Box<timing::TimingArgs>),
    /// Measure the speed/accuracy trade of every knob and plot it.
    Tradeoff(Box<tradeoff::TradeoffArgs>),
    /// Print the emulator's i-stage registers cycle by cycle, as the paper's Table 1.
    Trace(trace::TraceArgs),
    /// Serve an interactive viewer to the browser: drag to turn the volume.
    View(Box<view::ViewArgs>),
}

/// How to get the volume: a file (raw, NRRD, NIfTI) or a built-in scene.
#[derive(Args, Clone, Debug)]
pub(crate) struct VolumeArgs {
    /// Volume file: .raw (with --dims/--dtype or a name like ct_256x256x128_uint8.raw),
    /// .nrrd/.nhdr, .nii/.nii.gz, or a DICOM folder or .dcm file. Without it, the built-in
    /// scene of --scene is used (rendered by `render`, described by `info`).
    volume: Option<PathBuf>,
    /// Built-in scene when no file is given: blobs (the default), constant[:V], ramp,
    /// checker[:CELL], phantom, shell, head (the Shepp-Logan head in HU, oriented RAS+).
    #[arg(long)]
    scene: Option<String>,
    /// Voxels per axis of the built-in scene.
    #[arg(long, default_value_t = 128)]
    scene_size: usize,
    /// Raw files: dimensions NX,NY,NZ.
    #[arg(long, value_parser = parse_dims)]
    dims: Option<[usize; 3]>,
    /// Raw files: voxel type u8, u16, i16 or f32.
    #[arg(long)]
    dtype: Option<String>,
    /// Voxel spacing SX,SY,SZ (overrides the file's).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    spacing: Option<DVec3>,
    /// Raw files: big-endian data.
    #[arg(long)]
    big_endian: bool,
    /// NaN and infinities in float data (how many images mark "no data"): map them to VALUE,
    /// or to the least (min) or greatest (max) finite voxel. Default: refuse the volume.
    #[arg(long, allow_hyphen_values = true)]
    nan: Option<String>,
    /// 4D NIfTI and NRRD files (fMRI, time series): the 3D volume to read, 0-based along the
    /// fourth, non-spatial axis (NIfTI's fourth dimension; NRRD's axis whose kind is not
    /// domain or space). Default: refuse a file holding more than one, saying how many.
    #[arg(long)]
    timepoint: Option<usize>,
    /// `file` (the default): place the volume in the patient's RAS+ world (mm) by the file's
    /// orientation (NIfTI sform, else qform; NRRD space, space directions and space origin).
    /// `ignore`: index x spacing is the world, the storage order (as raw files always are).
    #[arg(long, value_parser = parse_orientation)]
    orientation: Option<bool>,
    /// DICOM: of a folder holding several series, the SeriesInstanceUID of the one to read
    /// (without it such a folder is refused with the list of its series).
    #[arg(long)]
    series: Option<String>,
    /// The largest volume to load, in voxels. Default: 40 % of the memory this process may
    /// use (the least of the machine's memory, the cgroup limit and `ulimit -v`) in bytes;
    /// also `SAMPAR_MAX_VOXELS`.
    #[arg(long)]
    max_voxels: Option<u64>,
}

#[derive(Args, Debug)]
pub(crate) struct RenderArgs {
    #[command(flatten)]
    input: VolumeArgs,
    /// Output OpenEXR file (RGBA f32, premultiplied, ZIP).
    #[arg(short, long, default_value = "out.exr")]
    output: PathBuf,
    /// Eye position X,Y,Z in world units: the patient's RAS+ mm for oriented data, else index x
    /// spacing (default: framing the whole volume).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    eye: Option<DVec3>,
    /// Point looked at (default: the centre of the volume).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    target: Option<DVec3>,
    /// Up vector (default 0,1,0; 0,0,1 for --view +y or -y and for oriented data).
    #[arg(long, value_parser = parse_vec3, allow_hyphen_values = true)]
    up: Option<DVec3>,
    /// Look at the volume from one side, framing it: +x, -x, +y, -y, +z or -z puts the eye on
    /// that side of the volume's centre in the world (up +y, or +z for the y sides); for
    /// oriented data also anterior, posterior, left, right (superior up), superior, inferior
    /// (anterior up); oriented data are seen from the front by default. --eye, --target and
    /// --up, when given, win.
    #[arg(long, allow_hyphen_values = true)]
    view: Option<String>,
    /// Vertical field of view in degrees (perspective).
    #[arg(long, allow_hyphen_values = true)]
    fov: Option<f64>,
    /// Parallel projection with this half view height in world units.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "fov")]
    parallel_scale: Option<f64>,
    /// Parallel projection with the scale that frames the volume.
    #[arg(long, conflicts_with = "fov")]
    parallel: bool,
    /// Image size W,H in pixels.
    #[arg(long, value_parser = parse_size, default_value = "512,512")]
    size: [usize; 2],
    /// Transfer function: a JSON file or a preset (blobs, ct-bone, ct-bone-shaded, ct-brain,
    /// ct-skin, ct-ventricles, grey-ramp, mri, shell).
    /// Default: the scene's preset, or one derived from the data's histogram.
    #[arg(long)]
    tf: Option<String>,
    /// A radiology window W,L (width, level, in the data's units: HU for CT): a grey ramp
    /// transfer function over [L - W/2, L + W/2], black and transparent below, white and
    /// opaque above. Not with --tf.
    #[arg(long, value_parser = parse_window, allow_hyphen_values = true)]
    window: Option<(f64, f64)>,
    /// Render only what lies in the world box X0,X1,Y0,Y1,Z0,Z1 (VTK's cropping region), in
    /// every engine.
    #[arg(long, value_parser = parse_crop, allow_hyphen_values = true)]
    pub(crate) crop: Option<[f64; 6]>,
    /// Rendering engine: shearwarp (the paper's algorithm, direct computation), emulator (the
    /// cycle-level pipeline hardware: the same bits as shearwarp, or a clear refusal of a view
    /// its i-stage cannot hold) or raycast (the sample-order reference).
    #[arg(long, default_value = "shearwarp")]
    engine: String,
    /// Resampling kernel: nearest, lagrange2 (trilinear), lagrange3, box3, sinc (with
    /// --kernel-size).
    #[arg(long)]
    kernel: Option<String>,
    /// Taps per axis of the sinc kernel.
    #[arg(long)]
    kernel_size: Option<usize>,
    /// Sample from the mip-map pyramid: on or off. Shear-warp (default on) picks the level per
    /// slice (Eq. 2, 6; parallel views need none above 0); the ray caster (default off) per
    /// sample from the pixel footprint.
    #[arg(long, value_parser = parse_on_off)]
    pyramid: Option<bool>,
    /// Renamed to --pyramid (kept to say so: users of VTK, ParaView or 3D Slicer read --mip
    /// as maximum intensity projection, which is --mode mip).
    #[arg(long, hide = true, num_args = 0..=1, default_missing_value = "")]
    mip: Option<String>,
    /// What a ray makes of its samples: composite (default; emission-absorption), mip, minip
    /// or average (the maximum, minimum or mean value along the ray, coloured by the transfer
    /// function, opacity 1 where the ray meets the volume). Every engine.
    #[arg(long)]
    pub(crate) mode: Option<String>,
    /// Datapath arithmetic of shear-warp and the emulator: f32, fixed (default widths),
    /// fixed:WEIGHT,ACC (fraction bits), or fixed:weight=12,acc=12,accbits=40,voxel=8,color=12,trans=16.
    #[arg(long)]
    arith: Option<String>,
    /// Emulator: the hardware pipelines N_p (1 to 64; default 4).
    #[arg(long)]
    pipelines: Option<usize>,
    /// Shear-warp and emulator: base-plane rays per voxel along each in-slice axis, 1 to 8
    /// (1 is the paper's base plane), or auto (the default): the smallest that makes a
    /// base-plane pixel at the volume's centre no larger than an image pixel, at most 4.
    #[arg(long)]
    pub(crate) base_scale: Option<String>,
    /// Shear-warp and emulator: sub-steps per slice step, 1 to 16: the value is taken linear
    /// along each ray between its samples at consecutive slices and each segment composited in
    /// N sub-steps (no more volume reads); 1 samples the slices alone (the paper's datapath).
    #[arg(long, value_parser = parse_preintegrate)]
    pub(crate) preintegrate: Option<u32>,
    /// Gradient shading, on or off (default: the transfer function's "shade", else off):
    /// post-classification Phong with a headlight (docs/conventions.md). Shear-warp and raycast.
    #[arg(long, value_parser = parse_on_off)]
    pub(crate) shade: Option<bool>,
    /// With shading: the ambient coefficient ka (default 0.1).
    #[arg(long, allow_hyphen_values = true)]
    ambient: Option<f32>,
    /// With shading: the diffuse coefficient kd (default 0.7).
    #[arg(long, allow_hyphen_values = true)]
    diffuse: Option<f32>,
    /// With shading: the specular coefficient ks (default 0.2).
    #[arg(long, allow_hyphen_values = true)]
    specular: Option<f32>,
    /// With shading: the specular power p, a whole number 1 to 128 (default 10).
    #[arg(long)]
    specular_power: Option<u32>,
    /// Shear-warp: skip samples that cannot change a pixel (empty space, opaque pixels): on or
    /// off. The image is the same bits either way; off shows what skipping buys.
    #[arg(long, value_parser = parse_on_off)]
    skip: Option<bool>,
    /// Shear-warp: the inner loops. auto (or on, the default): the fastest vector lanes this
    /// CPU has, measured once per run; avx2 or avx512: those lanes (refused where the CPU
    /// lacks them); portable: the vector kernels on plain Rust arrays; off: the scalar loops.
    /// The image is the same bits in every case. SAMPAR_SIMD sets what auto picks
    #[arg(long, value_parser = parse_simd)]
    simd: Option<LaneChoice>,
    /// Render N frames of a turntable about the target, around the up vector, 360/N degrees
    /// apart (frame 0 is the given camera); files are numbered: out.exr gives out_000.exr, ...
    #[arg(long, conflicts_with = "repeat")]
    orbit: Option<usize>,
    /// Render the same frame N times (for measuring) and write it once.
    #[arg(long)]
    repeat: Option<usize>,
    /// Ray caster step in units of the smallest spacing (default 0.5).
    #[arg(long, allow_hyphen_values = true)]
    step: Option<f64>,
    /// Ray caster: N x N rays per pixel (default 1).
    #[arg(long)]
    spp: Option<usize>,
    /// Worker threads (default: one per core). The image is the same for any count.
    #[arg(long)]
    threads: Option<usize>,
    /// Also write a PNG preview over the background.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Background of the PNG preview, linear R,G,B.
    #[arg(long, value_parser = parse_vec3, default_value = "0.1,0.1,0.12")]
    background: DVec3,
    /// Write timings and counters as JSON.
    #[arg(long)]
    stats: Option<PathBuf>,
    /// No progress bar and no summary line.
    #[arg(short, long)]
    quiet: bool,
}

#[derive(Args, Debug)]
struct InfoArgs {
    #[command(flatten)]
    input: VolumeArgs,
}

fn parse_numbers<const N: usize>(text: &str, what: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!("expected {N} comma-separated {what}, got '{text}'"));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("'{p}' is not a finite number (in '{text}')"))?;
    }
    Ok(out)
}

fn parse_vec3(text: &str) -> Result<DVec3, String> {
    parse_numbers::<3>(text, "numbers X,Y,Z").map(DVec3::from_array)
}

fn parse_whole<const N: usize>(text: &str, what: &str) -> Result<[usize; N], String> {
    let v = parse_numbers::<N>(text, what)?;
    let mut out = [0usize; N];
    for (o, x) in out.iter_mut().zip(v) {
        if x < 0.0 || x.fract() != 0.0 || x > (1u64 << 53) as f64 {
            return Err(format!("'{text}': {what} must be whole numbers >= 0"));
        }
        *o = x as usize;
    }
    Ok(out)
}

fn parse_on_off(text: &str) -> Result<bool, String> {
    match text {
        "on" | "true" | "yes" => Ok(true),
        "off" | "false" | "no" => Ok(false),
        _ => Err(format!("'{text}': say on or off")),
    }
}

/// `--orientation file|ignore` as "use the file's".
fn parse_orientation(text: &str) -> Result<bool, String> {
    match text {
        "file" => Ok(true),
        "ignore" => Ok(false),
        _ => Err(format!(
            "'{text}': say file (place the volume by the file's orientation) or ignore (index x \
             spacing)"
        )),
    }
}

/// `--crop X0,X1,Y0,Y1,Z0,Z1`: six numbers.
fn parse_crop(text: &str) -> Result<[f64; 6], String> {
    parse_numbers::<6>(text, "numbers X0,X1,Y0,Y1,Z0,Z1")
}

/// `--window W,L`: two numbers.
fn parse_window(text: &str) -> Result<(f64, f64), String> {
    let [w, l] = parse_numbers::<2>(text, "numbers WIDTH,LEVEL")?;
    Ok((w, l))
}

/// `--preintegrate N`: 1 to `MAX_PREINTEGRATE`.
fn parse_preintegrate(text: &str) -> Result<u32, String> {
    let max = sampar_core::classify::MAX_PREINTEGRATE;
    match text.parse::<u32>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n),
        _ => Err(format!(
            "'{text}': sub-steps per slice step are a whole number from 1 (off) to {max}"
        )),
    }
}

/// `--simd auto|on|off|avx2|avx512|portable`.
fn parse_simd(text: &str) -> Result<LaneChoice, String> {
    LaneChoice::parse(text)
        .map_err(|_| format!("'{text}': say auto, off, avx2, avx512 or portable"))
}

fn parse_dims(text: &str) -> Result<[usize; 3], String> {
    parse_whole::<3>(text, "dimensions NX,NY,NZ")
}

fn parse_size(text: &str) -> Result<[usize; 2], String> {
    parse_whole::<2>(text, "sizes W,H")
}

/// Runs `sampar-cli` with `args` (the first is the program name).
pub fn run<I, T>(args: I) -> Result<(), CliError>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = Cli::try_parse_from(args).map_err(CliError::Usage)?;
    match cli.command {
        Command::Render(a) => render_cmd::render_command(&a),
        Command::Info(a) => info_command(&a),
        Command::Paper(a) => paper::paper_command(&a),
        Command::Timing(a) => timing::timing_command(&a),
        Command::Bits(a) => bits::bits_command(&a),
        Command::Tradeoff(a) => tradeoff::tradeoff_command(&a),
        Command::Trace(a) => trace::trace_command(&a),
        Command::View(a) => view::view_command(&a),
    }
}

/// Runs and reports: prints the error (if any) to stderr and returns the exit status.
pub fn main_with_args<I, T>(args: I) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    // The subcommand asked for, for the hint of a usage error.
    let command = args
        .get(1)
        .and_then(|a| a.to_str())
        .filter(|a| Cli::command().get_subcommands().any(|c| c.get_name() == *a));
    match run(args.clone()) {
        Ok(()) => 0,
        Err(CliError::Usage(e)) if e.exit_code() == 0 => {
            let _ = e.print(); // --help, --version
            0
        }
        Err(CliError::Usage(e)) => {
            // Two lines of our own making, each with what the user typed escaped.
            for line in usage_line(&e, command).lines() {
                eprintln!("{}", sampar_core::text::escape_controls(line));
            }
            2
        }
        Err(e) => {
            // One line: a newline from a file name or header is escaped with the rest.
            eprintln!("{}", sampar_core::text::escape_controls(&e.to_string()));
            e.exit_code()
        }
    }
}

/// A usage error as one line, then the `--help` hint: clap's first line (its tips and the
/// usage block left out), with the subcommand's help named.
fn usage_line(e: &clap::Error, command: Option<&str>) -> String {
    let text = e.to_string();
    let first = text
        .lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("error: bad arguments")
        .trim();
    let first = if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
        let names: Vec<String> = Cli::command()
            .get_subcommands()
            .map(|c| c.get_name().to_string())
            .collect();
        format!("error: say what to do: one of {}", names.join(", "))
    } else if first.starts_with("error:") {
        first.to_string()
    } else {
        format!("error: {first}")
    };
    if let Some(c) = command {
        return format!("{first}\nFor more information, try 'sampar-cli {c} --help'.");
    }
    if e.kind() == clap::error::ErrorKind::InvalidSubcommand
        || e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    {
        return format!("{first}\nFor more information, try 'sampar-cli --help'.");
    }
    // clap's usage line names the command the hint is for ("Usage: sampar-cli render ...").
    let command = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("Usage: "))
        .map(|u| {
            u.split_whitespace()
                .take_while(|w| !w.starts_with('[') && !w.starts_with('<') && !w.starts_with('-'))
                .collect::<Vec<_>>()
                .join(" ")
        })
        .filter(|c| !c.is_empty())
        .unwrap_or_else(|| "sampar-cli".into());
    format!("{first}\nFor more information, try '{command} --help'.")
}

/// The loaded volume and where it came from.
pub(crate) struct Input {
    volume: Volume,
    scene: Option<Scene>,
    load_seconds: f64,
}

pub(crate) fn load_input(a: &VolumeArgs) -> Result<Input, CliError> {
    load_input_planned(a, None)
}

/// [`load_input`] that runs `plan` (what the whole command needs, [`sampar_core::memory::PlanCheck`])
/// once the volume's size is known and before its voxels are read or made.
pub(crate) fn load_input_planned(
    a: &VolumeArgs,
    plan: Option<sampar_core::memory::PlanCheck>,
) -> Result<Input, CliError> {
    let start = Instant::now();
    if a.max_voxels == Some(0) {
        return Err(CliError::Core(sampar_core::Error::InvalidSetting(
            "--max-voxels 0: give a voxel count of at least 1".into(),
        )));
    }
    sampar_core::memory::set_max_voxels(a.max_voxels);
    let (volume, scene) = match &a.volume {
        Some(path) => {
            let dtype = a
                .dtype
                .as_deref()
                .map(str::parse::<VoxelType>)
                .transpose()?;
            let raw = RawOptions {
                dims: a.dims,
                dtype,
                spacing: a.spacing.map(|s| s.to_array()),
                big_endian: a.big_endian,
                non_finite: match &a.nan {
                    Some(s) => NonFinite::parse(s)?,
                    None => NonFinite::Refuse,
                },
                timepoint: a.timepoint,
                ignore_orientation: a.orientation == Some(false),
                series: a.series.clone(),
            };
            let mut volume = match plan {
                Some(plan) => sampar_core::memory::with_plan(plan, || io::load(path, &raw))?,
                None => io::load(path, &raw)?,
            };
            if let Some(s) = a.spacing {
                volume = volume.respaced(s.to_array())?;
            }
            (volume, None)
        }
        None => {
            if let Some(t) = a.timepoint.filter(|&t| t > 0) {
                return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                    "--timepoint {t} picks a volume of a 4D NIfTI or NRRD file; the built-in \
                     scenes are 3D: drop it"
                ))));
            }
            let scene = Scene::parse(a.scene.as_deref().unwrap_or("blobs"))?;
            let n = a.scene_size;
            let spacing = a.spacing.map_or([1.0; 3], |s| s.to_array());
            sampar_core::volume::checked_voxel_count([n as u64; 3], scene.voxel_type())?;
            if let Some(plan) = plan {
                plan([n; 3], scene.voxel_type(), 0)?;
            }
            let volume = scene.generate_as([n, n, n], spacing, scene.voxel_type())?;
            let volume = if a.orientation == Some(false) {
                volume.with_orientation(None)
            } else {
                volume
            };
            (volume, Some(scene))
        }
    };
    Ok(Input {
        volume,
        scene,
        load_seconds: start.elapsed().as_secs_f64(),
    })
}

pub use render_cmd::numbered;

/// The camera the flags ask for. Its numbers (`--eye`, `--target`, `--up`, `--view`) are in the
/// volume's world: the patient's RAS+ millimetres for an oriented volume, index × spacing
/// otherwise (`docs/conventions.md`, "Orientation"); the camera returned is in the native frame the
/// engines render in, moved there by the orientation's rigid motion.
pub(crate) fn camera_for(a: &RenderArgs, volume: &Volume) -> Result<Camera, CliError> {
    camera_for_shape(a, &Shape::of(volume), volume.orientation())
}

/// [`camera_for`] of a volume known by its shape and orientation alone (a scene not yet made).
pub(crate) fn camera_for_shape(
    a: &RenderArgs,
    shape: &Shape,
    orientation: Option<&sampar_core::orientation::Orientation>,
) -> Result<Camera, CliError> {
    let [w, h] = a.size;
    let fov = a.fov.unwrap_or(30.0);
    let parallel = a.parallel || a.parallel_scale.is_some();
    let anatomical = orientation.is_some_and(|o| o.is_anatomical());
    // The volume in its world: the box's centre moves with the orientation, its radius stays.
    let (native_centre, radius) =
        sampar_core::camera::bounding_sphere_of(shape.dims, shape.spacing);
    let centre = orientation.map_or(native_centre, |o| o.world_from_native_point(native_centre));
    let target = a.target.unwrap_or(centre);
    // The side of --view: the direction from the target to the eye, and its up. Oriented
    // (anatomical) data are seen from the front by default.
    let view = match a.view.as_deref() {
        Some(name) => Some(named_view(name, anatomical)?),
        None if anatomical && a.eye.is_none() => Some(named_view("anterior", true)?),
        None => None,
    };
    // Frame the volume along the requested (or default) direction, then apply the overrides.
    let direction = a.eye.map(|e| e - target).or(view.map(|v| v.0));
    let framed = match direction {
        Some(d) if d.length() == 0.0 => None,
        // Framed about the target: a view's eye lies on its side of the point looked at.
        _ => Some(Camera::framing_sphere(
            target,
            radius,
            direction,
            parallel,
            fov,
            w.max(1),
            h.max(1),
        )?),
    };
    let eye = a
        .eye
        .unwrap_or_else(|| framed.as_ref().map_or(target, |c| c.eye()));
    let projection = match (a.parallel_scale, framed.map(|c| c.projection())) {
        (Some(scale), _) => Projection::Parallel { scale },
        (None, Some(Projection::Parallel { scale })) if parallel => Projection::Parallel { scale },
        _ => Projection::Perspective { fov_deg: fov },
    };
    // Up: given, else the view's, else superior for patient data (anterior when looking along
    // the body's axis), else +y.
    let along_z = direction.is_some_and(|d| d.normalize_or_zero().cross(DVec3::Z).length() < 1e-6);
    let default_up = if anatomical && !along_z {
        DVec3::Z
    } else {
        DVec3::Y
    };
    let up = a.up.or(view.map(|v| v.1)).unwrap_or(default_up);
    let world = Camera::new(eye, target, up, projection, w, h)?;
    Ok(match orientation {
        Some(o) => world.moved(
            |p| o.native_from_world_point(p),
            |v| o.native_from_world_vector(v),
        )?,
        None => world,
    })
}

/// `--view`: the direction from the target to the eye, and the up vector, in the world.
/// `+x|-x|+y|-y|+z|-z` for any volume; the anatomical names for oriented (RAS+) data, as
/// `docs/conventions.md` states them (side views superior up, the axial ones anterior up).
fn named_view(name: &str, anatomical: bool) -> Result<(DVec3, DVec3), CliError> {
    let v = match name.to_ascii_lowercase().as_str() {
        "+x" | "x" => (DVec3::X, DVec3::Y),
        "-x" => (-DVec3::X, DVec3::Y),
        "+y" | "y" => (DVec3::Y, DVec3::Z),
        "-y" => (-DVec3::Y, DVec3::Z),
        "+z" | "z" => (DVec3::Z, DVec3::Y),
        "-z" => (-DVec3::Z, DVec3::Y),
        view @ ("anterior" | "posterior" | "left" | "right" | "superior" | "inferior") => {
            if !anatomical {
                return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                    "--view {name}: the anatomical views need a patient orientation, and this \
                     volume has none (a raw file, a NRRD without `space`, a NIfTI without \
                     sform or qform, a non-anatomical NRRD space, or --orientation ignore); \
                     use --view +x, -x, +y, -y, +z or -z"
                ))));
            }
            match view {
                "anterior" => (DVec3::Y, DVec3::Z),
                "posterior" => (-DVec3::Y, DVec3::Z),
                "right" => (DVec3::X, DVec3::Z),
                "left" => (-DVec3::X, DVec3::Z),
                "superior" => (DVec3::Z, DVec3::Y),
                _ => (-DVec3::Z, DVec3::Y),
            }
        }
        _ => {
            return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "--view {name:?}: say +x, -x, +y, -y, +z or -z, or for oriented data \
                 anterior, posterior, left, right, superior or inferior"
            ))))
        }
    };
    Ok(v)
}

pub(crate) fn transfer_for(a: &RenderArgs, input: &Input) -> Result<TransferFunction, CliError> {
    transfer_for_volume(a, &input.volume, input.scene)
}

/// [`transfer_for`] of a volume and the scene it was made from, if any.
pub(crate) fn transfer_for_volume(
    a: &RenderArgs,
    volume: &Volume,
    scene: Option<Scene>,
) -> Result<TransferFunction, CliError> {
    if let Some((w, l)) = a.window {
        if a.tf.is_some() {
            return Err(CliError::Core(sampar_core::Error::InvalidSetting(
                "--window builds the transfer function, and so does --tf: give one of them".into(),
            )));
        }
        return Ok(TransferFunction::window(w, l)?);
    }
    Ok(match (&a.tf, scene) {
        (Some(name), _) => TransferFunction::load(name)?,
        (None, Some(scene)) => TransferFunction::preset(scene.preset())?,
        (None, None) => TransferFunction::from_histogram(volume),
    })
}

/// A progress bar that starts hidden; [`render_command`] shows it once the work has lasted a
/// second, and only when stderr is a terminal and `--quiet` is off.
pub(crate) fn progress_bar(rows: u64) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(rows), ProgressDrawTarget::hidden());
    bar.set_style(
        ProgressStyle::with_template("{spinner} rendering [{bar:40}] {pos}/{len} rows, {eta} left")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar
}

/// The engine settings the flags select.
pub(crate) fn settings_for(
    a: &RenderArgs,
    volume: &Volume,
    tf: &TransferFunction,
) -> Result<RenderSettings, CliError> {
    if a.mip.is_some() {
        return Err(CliError::Core(sampar_core::Error::InvalidSetting(
            "--mip was renamed to --pyramid (the mip-map levels, on or off); for maximum \
             intensity projection use --mode mip"
                .into(),
        )));
    }
    let mode = match &a.mode {
        Some(m) => ProjectionMode::parse(m)?,
        None => ProjectionMode::Composite,
    };
    // The crop box is in the world; the engines clip in the native frame.
    let crop = match (a.crop, volume.orientation()) {
        (Some(world), Some(o)) => {
            Crop::new(world)?;
            let native = o.native_box(world).ok_or_else(|| {
                CliError::Core(sampar_core::Error::InvalidSetting(format!(
                    "--crop {world:?}: this volume lies oblique in its world ({}), so a world \
                     box is not a box of its voxels; give --orientation ignore to crop (and \
                     view) it in index x spacing",
                    o.source()
                )))
            })?;
            Some(Crop::new(native)?)
        }
        (Some(world), None) => Some(Crop::new(world)?),
        (None, _) => None,
    };
    let shading = shading_for(a, tf)?;
    Ok(RenderSettings {
        engine: a.engine.parse::<Engine>()?,
        raycast: RaycastSettings {
            step: a.step.unwrap_or(0.5),
            spp: a.spp.unwrap_or(1),
            mip: a.pyramid.unwrap_or(false),
            mode,
            crop,
            shading,
        },
        shearwarp: ShearWarpSettings {
            kernel: Kernel::parse(a.kernel.as_deref().unwrap_or("lagrange2"), a.kernel_size)?,
            mip: a.pyramid.unwrap_or(true),
            mode,
            crop,
            arith: Arith::parse(a.arith.as_deref().unwrap_or("f32"))?,
            skip: a.skip.unwrap_or(true),
            lanes: a.simd.unwrap_or_default(),
            base_scale: match &a.base_scale {
                Some(s) => BaseScale::parse(s)?,
                None => BaseScale::Auto,
            },
            preintegrate: a
                .preintegrate
                .unwrap_or(ShearWarpSettings::default().preintegrate),
            shading,
            ..Default::default()
        },
        pipelines: a.pipelines.unwrap_or(4),
        threads: a.threads,
        ..Default::default()
    })
}

/// The shading the flags and the transfer function ask for: `--shade` wins over the transfer
/// function's `"shade"`; the coefficients only with shading on.
pub(crate) fn shading_for(
    a: &RenderArgs,
    tf: &TransferFunction,
) -> Result<Option<Shading>, CliError> {
    let on = a.shade.or(tf.shade()).unwrap_or(false);
    let given = [
        ("--ambient", a.ambient.is_some()),
        ("--diffuse", a.diffuse.is_some()),
        ("--specular", a.specular.is_some()),
        ("--specular-power", a.specular_power.is_some()),
    ];
    if !on {
        if let Some((flag, _)) = given.iter().find(|g| g.1) {
            return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "{flag} sets a shading coefficient, but shading is off; give --shade on"
            ))));
        }
        return Ok(None);
    }
    let d = Shading::default();
    let shading = Shading {
        ambient: a.ambient.unwrap_or(d.ambient),
        diffuse: a.diffuse.unwrap_or(d.diffuse),
        specular: a.specular.unwrap_or(d.specular),
        power: a.specular_power.unwrap_or(d.power),
    };
    shading.check()?;
    Ok(Some(shading))
}

/// The rule for options of one engine (README, "Rendering your data"): an option that the
/// chosen engine does not use is refused, with the engines it belongs to, rather than ignored.
pub(crate) fn check_engine_options(a: &RenderArgs, engine: Engine) -> Result<(), CliError> {
    let given: [(&str, bool, &[Engine]); 10] = [
        (
            "--kernel",
            a.kernel.is_some(),
            &[Engine::ShearWarp, Engine::Emulator],
        ),
        (
            "--kernel-size",
            a.kernel_size.is_some(),
            &[Engine::ShearWarp, Engine::Emulator],
        ),
        (
            "--arith",
            a.arith.is_some(),
            &[Engine::ShearWarp, Engine::Emulator],
        ),
        ("--pipelines", a.pipelines.is_some(), &[Engine::Emulator]),
        (
            "--base-scale",
            a.base_scale.is_some(),
            &[Engine::ShearWarp, Engine::Emulator],
        ),
        (
            "--preintegrate",
            a.preintegrate.is_some(),
            &[Engine::ShearWarp, Engine::Emulator],
        ),
        ("--skip", a.skip.is_some(), &[Engine::ShearWarp]),
        ("--simd", a.simd.is_some(), &[Engine::ShearWarp]),
        ("--step", a.step.is_some(), &[Engine::Raycast]),
        ("--spp", a.spp.is_some(), &[Engine::Raycast]),
    ];
    for (flag, set, engines) in given {
        if set && !engines.contains(&engine) {
            let names: Vec<&str> = engines.iter().map(|e| e.name()).collect();
            return Err(CliError::Core(sampar_core::Error::InvalidSetting(format!(
                "{flag} applies to --engine {}, not to --engine {}; drop it or choose that engine",
                names.join(" and "),
                engine.name()
            ))));
        }
    }
    Ok(())
}

fn info_command(a: &InfoArgs) -> Result<(), CliError> {
    // A volume that marks "no data" with NaN is described (as if with --nan min) rather than
    // refused: how many such voxels there are is what info is asked.
    let mut input_args = a.input.clone();
    input_args.nan.get_or_insert_with(|| "min".into());
    // Of a 4D file the first volume, unless another is asked for; the count is printed.
    input_args.timepoint.get_or_insert(0);
    // A DICOM folder: its series first (the one read, and any others beside it).
    if let Some(path) = input_args
        .volume
        .as_ref()
        .filter(|p| p.is_dir() || sampar_core::io::dicom::is_dicom_file(p))
    {
        println!(
            "series   {}",
            sampar_core::io::dicom::describe_series(path)?
        );
    }
    let input = load_input(&input_args)?;
    print!("{}", describe(&input.volume));
    let (t, count) = input.volume.time_point();
    if count > 1 {
        println!(
            "volumes   {count} along the fourth axis; shown: --timepoint {t} (render needs \
             --timepoint N, 0 to {})",
            count - 1
        );
    }
    let mapped = input.volume.non_finite_mapped();
    if mapped > 0 {
        println!(
            "non-finite {mapped} voxels (NaN or infinite), shown as --nan {}; render needs --nan",
            input_args.nan.as_deref().unwrap_or("min")
        );
    }
    Ok(())
}

/// The text `sampar-cli info` prints.
pub fn describe(v: &Volume) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let [nx, ny, nz] = v.dims();
    let [sx, sy, sz] = v.spacing();
    let (lo, hi) = v.value_range();
    let hist = v.histogram(16);
    let _ = writeln!(s, "dims      {nx} x {ny} x {nz} ({} voxels)", v.len());
    let _ = writeln!(s, "type      {}", v.voxel_type());
    let _ = writeln!(s, "spacing   {sx} x {sy} x {sz}");
    match v.orientation() {
        Some(o) => {
            let (centre, _) = sampar_core::camera::bounding_sphere(v);
            let world = |p: glam::DVec3| {
                let p = o.world_from_native_point(p);
                format!("({:.3}, {:.3}, {:.3})", p.x, p.y, p.z)
            };
            let _ = writeln!(
                s,
                "extent    {:?} (box of voxel centres, along the voxel axes)",
                v.extent()
            );
            let _ = writeln!(
                s,
                "orientation {}: voxel axes point {}{}; voxel 0,0,0 at {}, centre at {}{}",
                o.source(),
                o.axis_codes(),
                if o.is_anatomical() { " (RAS+ mm)" } else { "" },
                world(glam::DVec3::ZERO),
                world(centre),
                if o.signed_permutation().is_some() {
                    ""
                } else {
                    ", oblique"
                }
            );
        }
        None => {
            let _ = writeln!(s, "extent    {:?} (world box of voxel centres)", v.extent());
            let _ = writeln!(s, "orientation none: world = index x spacing");
        }
    }
    let _ = writeln!(s, "range     {lo} .. {hi}");
    let full = v.histogram(256);
    let _ = writeln!(
        s,
        "quantiles 1%: {:.6}  50%: {:.6}  99%: {:.6}; Otsu threshold {:.6}",
        full.quantile(0.01),
        full.quantile(0.5),
        full.quantile(0.99),
        full.otsu_threshold()
    );
    let _ = writeln!(s, "histogram (16 bins, log scale):");
    let max = hist.counts.iter().cloned().max().unwrap_or(1).max(1) as f64;
    for (b, &c) in hist.counts.iter().enumerate() {
        let bar = if c == 0 {
            0
        } else {
            (1.0 + 39.0 * (c as f64).ln_1p() / max.ln_1p()) as usize
        };
        let _ = writeln!(
            s,
            "  {:>14.4} {:>12} {}",
            hist.bin_start(b),
            c,
            "#".repeat(bar)
        );
    }
    s
}
