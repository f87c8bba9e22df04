//! The `sampar-cli` front end: argument parsing, progress, and the calls into `sampar-core`.
//!
//! [`run`] does the work and returns a typed error; [`main_with_args`] prints that error and
//! turns it into the exit status (2 for every failure), which is all `main` does.

use std::ffi::OsString;
use std::path::PathBuf;

pub mod bindings;
mod bits;
pub mod distributed;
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

use sampar_core::data::procedural::Scene;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::framing::CameraOptions;
use sampar_core::geometry::camera::Camera;
use sampar_core::render::RenderSettings;
use sampar_core::settings::{parse_vec3, RenderOptions};
use sampar_core::source::TransferOptions;
use sampar_core::Volume;

/// What can end a run early.
#[derive(Debug)]
pub enum CliError {
    /// Bad arguments (or `--help`/`--version`, which are not failures).
    Usage(clap::Error),
    /// A library error: bad input, bad settings, a failed write.
    Core(sampar_core::Error),
    /// Ranks of a distributed render that failed, each named with its message (rank 0 says
    /// this).
    Ranks(String),
    /// Another rank failed, and rank 0 says so: nothing more to print here.
    Reported,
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
            CliError::Ranks(text) => f.write_str(text),
            CliError::Reported => Ok(()),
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

/// How to get the volume: `render`'s reader flags, typed in the core.
pub(crate) use sampar_core::source::VolumeOptions as VolumeArgs;

/// The flags of `render`: the volume, the camera, the transfer function and the render options
/// are the core's types (`sampar_core::{source, framing, settings}`), shared with the viewer
/// and the Python binding; the outputs are the command line's own.
#[derive(Args, Debug)]
pub(crate) struct RenderArgs {
    #[command(flatten)]
    pub(crate) input: VolumeArgs,
    /// Output OpenEXR file (RGBA f32, premultiplied, ZIP).
    #[arg(short, long, default_value = "out.exr")]
    pub(crate) output: PathBuf,
    #[command(flatten)]
    pub(crate) camera: CameraOptions,
    #[command(flatten)]
    pub(crate) look: TransferOptions,
    #[command(flatten)]
    pub(crate) options: RenderOptions,
    /// Renamed to --pyramid (kept to say so: users of VTK, ParaView or 3D Slicer read --mip
    /// as maximum intensity projection, which is --mode mip).
    #[arg(long, hide = true, num_args = 0..=1, default_missing_value = "")]
    mip: Option<String>,
    /// Render N frames of a turntable about the target, around the up vector, 360/N degrees
    /// apart (frame 0 is the given camera); files are numbered: out.exr gives out_000.exr, ...
    #[arg(long, conflicts_with = "repeat")]
    pub(crate) orbit: Option<usize>,
    /// Render the same frame N times (for measuring) and write it once.
    #[arg(long)]
    pub(crate) repeat: Option<usize>,
    /// Also write a PNG preview over the background.
    #[arg(long)]
    pub(crate) png: Option<PathBuf>,
    /// Background of the PNG preview, linear R,G,B.
    #[arg(long, value_parser = parse_vec3, default_value = "0.1,0.1,0.12")]
    pub(crate) background: DVec3,
    /// Write timings and counters as JSON.
    #[arg(long)]
    pub(crate) stats: Option<PathBuf>,
    /// No progress bar and no summary line.
    #[arg(short, long)]
    pub(crate) quiet: bool,
}

#[derive(Args, Debug)]
struct InfoArgs {
    #[command(flatten)]
    input: VolumeArgs,
}

/// Runs `sampar-cli` with `args` (the first is the program name), printing to stdout.
pub fn run<I, T>(args: I) -> Result<(), CliError>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    run_to(args, &mut std::io::stdout().lock())
}

/// [`run`] with the reports of `info`, `timing` and `bits` written to `out` (the tests read
/// them there).
pub fn run_to<I, T>(args: I, out: &mut dyn std::io::Write) -> Result<(), CliError>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = Cli::try_parse_from(args).map_err(CliError::Usage)?;
    match cli.command {
        Command::Render(a) => render_cmd::render_command(&a),
        Command::Info(a) => info_command(&a, out),
        Command::Paper(a) => paper::paper_command(&a),
        Command::Timing(a) => timing::timing_command(&a, out),
        Command::Bits(a) => bits::bits_command(&a, out),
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
        Err(CliError::Reported) => 2,
        Err(CliError::Ranks(text)) => {
            // A line per failing rank, each escaped.
            for line in text.lines() {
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
    let first = if let Some(line) = invalid_value_line(e) {
        line
    } else if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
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

/// A bad value as the core says it (`--mode "maximum": say composite, mip, minip or average`,
/// `--arith fixed:x: 'x' is not a whole number; ...`), so that the command line and the
/// bindings word it alike; `None` for other errors.
fn invalid_value_line(e: &clap::Error) -> Option<String> {
    use clap::error::{ContextKind, ContextValue, ErrorKind};
    let text = |kind| match e.get(kind) {
        Some(ContextValue::String(s)) => Some(s.clone()),
        _ => None,
    };
    let flag = text(ContextKind::InvalidArg)?;
    let flag = flag.split_whitespace().next()?.to_string();
    let value = text(ContextKind::InvalidValue)?;
    match e.kind() {
        ErrorKind::InvalidValue => {
            let Some(ContextValue::Strings(valid)) = e.get(ContextKind::ValidValue) else {
                return None;
            };
            let names = match valid.split_last() {
                Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
                _ => valid.join(""),
            };
            Some(format!("error: {flag} {value:?}: say {names}"))
        }
        ErrorKind::ValueValidation => {
            let reason = std::error::Error::source(e)?.to_string();
            Some(format!("error: {flag} {value}: {reason}"))
        }
        _ => None,
    }
}

/// The error of a report that could not be written to its output.
pub(crate) fn stdout_error(e: std::io::Error) -> CliError {
    CliError::Core(sampar_core::Error::Io {
        path: "standard output".into(),
        source: e,
    })
}

/// The loaded volume and where it came from.
pub(crate) use sampar_core::source::Loaded as Input;

pub(crate) fn load_input(a: &VolumeArgs) -> Result<Input, CliError> {
    Ok(a.load()?)
}

/// [`load_input`] that runs `plan` (what the whole command needs, [`sampar_core::io::plan::PlanCheck`])
/// once the volume's size is known and before its voxels are read or made.
pub(crate) fn load_input_planned(
    a: &VolumeArgs,
    plan: Option<sampar_core::io::plan::PlanCheck>,
) -> Result<Input, CliError> {
    Ok(a.load_planned(plan)?)
}

pub use render_cmd::numbered;

/// The camera the flags ask for ([`CameraOptions::camera`]), in the volume's native frame.
pub(crate) fn camera_for(a: &RenderArgs, volume: &Volume) -> Result<Camera, CliError> {
    Ok(a.camera.camera(volume)?)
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
    Ok(a.look.transfer_function(volume, scene)?)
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

/// The engine settings the flags select, checked against the engine they are for
/// ([`RenderOptions::settings`]: an option of another engine is refused, not ignored).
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
    Ok(a.options.settings(volume.orientation(), tf.shade())?)
}

/// The shading the flags and the transfer function ask for ([`RenderOptions::shading`]).
pub(crate) fn shading_for(
    a: &RenderArgs,
    tf: &TransferFunction,
) -> Result<Option<sampar_core::settings::Shading>, CliError> {
    Ok(a.options.shading(tf.shade())?)
}

fn info_command(a: &InfoArgs, out: &mut dyn std::io::Write) -> Result<(), CliError> {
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
        let series = sampar_core::io::dicom::describe_series(path)?;
        writeln!(out, "series   {series}").map_err(stdout_error)?;
    }
    let input = load_input(&input_args)?;
    write!(out, "{}", describe(&input.volume)).map_err(stdout_error)?;
    let (t, count) = input.volume.time_point();
    if count > 1 {
        writeln!(
            out,
            "volumes   {count} along the fourth axis; shown: --timepoint {t} (render needs \
             --timepoint N, 0 to {})",
            count - 1
        )
        .map_err(stdout_error)?;
    }
    let mapped = input.volume.non_finite_mapped();
    if mapped > 0 {
        writeln!(
            out,
            "non-finite {mapped} voxels (NaN or infinite), shown as --nan {}; render needs --nan",
            input_args.nan.as_deref().unwrap_or("min")
        )
        .map_err(stdout_error)?;
    }
    Ok(())
}

pub use sampar_core::info::describe;
