//! `render`'s flags as text (`["--kernel", "lagrange3", ...]`), parsed by `render`'s own
//! parser: what the viewer keeps of a command line and shows as one. The options themselves
//! are the core's types (`sampar_core::{settings, source, framing}`), which the Python binding
//! fills directly.

use std::path::Path;

use clap::{CommandFactory, Parser};

use sampar_core::data::procedural::Scene;
use sampar_core::datapath::transfer::TransferFunction;
use sampar_core::geometry::camera::Camera;
use sampar_core::render::RenderSettings;
use sampar_core::Volume;

use crate::{camera_for, load_input, settings_for, transfer_for_volume, CliError, RenderArgs};

/// `render`'s flags alone.
#[derive(Parser, Debug)]
#[command(name = "sampar", no_binary_name = true)]
struct RenderFlags {
    #[command(flatten)]
    render: RenderArgs,
}

fn parse(flags: &[String]) -> Result<RenderArgs, CliError> {
    RenderFlags::try_parse_from(flags)
        .map(|f| f.render)
        .map_err(CliError::Usage)
}

/// One flag of `render`: its long name (`base-scale`) and whether it takes a value (`false`
/// for a switch such as `--parallel`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Flag {
    /// The long name, without the dashes.
    pub long: String,
    /// It takes a value.
    pub takes_value: bool,
}

/// Every flag of `render`, as clap defines them.
pub fn render_flags() -> Vec<Flag> {
    RenderFlags::command()
        .get_arguments()
        .filter(|a| !a.is_hide_set())
        .filter_map(|a| {
            Some(Flag {
                long: a.get_long()?.to_string(),
                takes_value: a.get_action().takes_values(),
            })
        })
        .collect()
}

/// A volume as `render FLAGS` loads it: the file `path` with the reader flags (`--dims`,
/// `--nan`, ...), or without a path the built-in scene of `--scene` and `--scene-size`. Also
/// returns the scene, whose preset is then the default transfer function.
pub fn load(path: Option<&Path>, flags: &[String]) -> Result<(Volume, Option<Scene>), CliError> {
    let mut all: Vec<String> = path
        .map(|p| p.to_string_lossy().into_owned())
        .into_iter()
        .collect();
    all.extend_from_slice(flags);
    let a = parse(&all)?;
    let input = load_input(&a.input)?;
    Ok((input.volume, input.scene))
}

/// The camera `render FLAGS` frames `volume` with (`--eye`, `--target`, `--up`, `--view`,
/// `--fov`, `--parallel`, `--parallel-scale`, `--size`), in the volume's native frame.
pub fn camera(volume: &Volume, flags: &[String]) -> Result<Camera, CliError> {
    camera_for(&parse(flags)?, volume)
}

/// The transfer function `render FLAGS` uses (`--tf`, `--window`, else the scene's preset,
/// else one made from the volume's histogram).
pub fn transfer_function(
    volume: &Volume,
    scene: Option<Scene>,
    flags: &[String],
) -> Result<TransferFunction, CliError> {
    transfer_for_volume(&parse(flags)?, volume, scene)
}

/// The settings `render FLAGS` renders `volume` with `tf` in, checked as `render` checks them
/// (an option of another engine is refused).
pub fn settings(
    volume: &Volume,
    tf: &TransferFunction,
    flags: &[String],
) -> Result<RenderSettings, CliError> {
    settings_for(&parse(flags)?, volume, tf)
}

/// The first line of `e`'s message, without the `error: ` prefix: what a binding or a page
/// shows.
pub fn one_line(e: &CliError) -> String {
    let text = e.to_string();
    let line = text.lines().next().unwrap_or_default();
    line.strip_prefix("error: ").unwrap_or(line).to_string()
}

pub use sampar_core::framing::{world_camera, WorldCamera};
