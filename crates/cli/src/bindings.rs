//! What a language binding (`crates/python`) shares with the command line: `render`'s flags,
//! parsed and checked by the same code, so that a keyword of the binding and a flag of
//! `sampar-cli render` mean one thing, with the same defaults and the same refusals.
//!
//! Each function takes the flags as `render` takes them (`["--kernel", "lagrange3", ...]`).

use std::path::Path;

use clap::{CommandFactory, Parser};

use sampar_core::camera::Camera;
use sampar_core::procedural::Scene;
use sampar_core::render::RenderSettings;
use sampar_core::transfer::TransferFunction;
use sampar_core::Volume;

use crate::{
    camera_for, check_engine_options, load_input, settings_for, transfer_for_volume, CliError,
    RenderArgs,
};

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
    let a = parse(flags)?;
    let settings = settings_for(&a, volume, tf)?;
    check_engine_options(&a, settings.engine)?;
    Ok(settings)
}

/// The first line of `e`'s message, without the `error: ` prefix: what a binding or a page
/// shows.
pub fn one_line(e: &CliError) -> String {
    let text = e.to_string();
    let line = text.lines().next().unwrap_or_default();
    line.strip_prefix("error: ").unwrap_or(line).to_string()
}

/// A camera as its flags give it: in the volume's world, perspective (`fov`) or parallel
/// (`parallel_scale`). Also the viewer's camera message (`view::protocol`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldCamera {
    /// The eye.
    pub eye: [f64; 3],
    /// The point looked at.
    pub target: [f64; 3],
    /// The up vector.
    pub up: [f64; 3],
    /// The vertical field of view in degrees, for a perspective camera.
    pub fov: Option<f64>,
    /// Half the view height, for a parallel camera.
    pub parallel_scale: Option<f64>,
}

/// The world camera of a camera in `volume`'s native frame (what [`camera`] returns), moved
/// back by the volume's orientation: what `--eye`, `--target` and `--up` would say.
pub fn world_camera(volume: &Volume, native: &Camera) -> WorldCamera {
    use sampar_core::camera::Projection;
    let (eye, target, up) = match volume.orientation() {
        Some(o) => (
            o.world_from_native_point(native.eye()),
            o.world_from_native_point(native.target()),
            o.rotation() * native.up(),
        ),
        None => (native.eye(), native.target(), native.up()),
    };
    let (fov, parallel_scale) = match native.projection() {
        Projection::Perspective { fov_deg } => (Some(fov_deg), None),
        Projection::Parallel { scale } => (None, Some(scale)),
    };
    WorldCamera {
        eye: eye.to_array(),
        target: target.to_array(),
        up: up.to_array(),
        fov,
        parallel_scale,
    }
}
