//! The messages between the page and `sampar-cli view`, JSON over one WebSocket.
//!
//! The page sends [`ClientMessage`]s as text. The server answers with text messages
//! ([`ServerMessage`]) and one binary message per frame: a 4-byte little-endian length `n`,
//! `n` bytes of JSON ([`FrameHeader`]), then `width x height x 4` bytes of sRGB RGBA over the
//! background. Unknown fields, wrong types, non-finite numbers and sizes out of range are
//! refused with an [`ServerMessage::Error`] to that page alone.

use serde::{Deserialize, Serialize};

/// The largest image side the page may ask for.
pub const MAX_SIDE: u32 = 4096;

/// What the page asks for.
#[derive(Debug, Deserialize, PartialEq)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
// One message at a time per page: the size of the largest variant does not matter.
#[allow(clippy::large_enum_variant)]
pub enum ClientMessage {
    /// Render this view; a newer request replaces one not yet started.
    Render {
        /// The page's number for the request, echoed in the frame.
        id: u64,
        /// The camera, in the volume's world.
        camera: CameraMessage,
        /// The full-quality image size.
        size: [u32; 2],
        /// `interactive` renders at half the size while the mouse moves.
        quality: Quality,
        /// The controls.
        settings: ViewSettings,
    },
    /// The camera of a named view (`anterior`, `+x`, ...) or of the default framing (`null`).
    View {
        /// The view's name, or `None` for the default framing.
        name: Option<String>,
        /// Parallel projection.
        parallel: bool,
        /// The image size the view frames for.
        size: [u32; 2],
    },
    /// A transfer function in the JSON of `--tf FILE`, from a file the page loaded; its
    /// settings name is the answer's `name`.
    TransferFunction {
        /// The JSON text.
        json: String,
    },
    /// Write the last full-quality frame as EXR and PNG on the server, and say where.
    Save,
}

/// The camera of a request: perspective with `fov`, or parallel with `parallel_scale`, in the
/// volume's world.
pub type CameraMessage = crate::bindings::WorldCamera;

/// Full quality, or the reduced frames rendered while the mouse moves.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Quality {
    /// The requested size.
    Full,
    /// Half the requested size along each axis.
    Interactive,
}

/// The page's controls, each a `sampar-cli render` flag.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq, Eq, Hash)]
#[serde(deny_unknown_fields)]
pub struct ViewSettings {
    /// `--engine`.
    pub engine: String,
    /// `--tf`: a preset, a transfer function the page loaded (`loaded-N`), or `auto` for the
    /// default (the scene's preset or one from the histogram).
    pub tf: String,
    /// `--shade on|off`.
    pub shade: bool,
    /// `--mode`.
    pub mode: String,
    /// `--kernel` (shear-warp and emulator).
    pub kernel: String,
    /// `--base-scale` (shear-warp and emulator).
    pub base_scale: String,
}

/// What the server says in text.
#[derive(Debug, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
#[allow(clippy::large_enum_variant)]
pub enum ServerMessage {
    /// Sent once on connecting: the initial camera and controls, and what they can be.
    Hello {
        /// The default framing camera.
        camera: CameraMessage,
        /// The initial controls (from the command line).
        settings: ViewSettings,
        /// The image size.
        size: [u32; 2],
        /// The transfer function presets.
        presets: Vec<&'static str>,
        /// The named views.
        views: Vec<&'static str>,
        /// What `sampar-cli info` says of the volume.
        volume: String,
    },
    /// The camera of a named view.
    Camera {
        /// The camera.
        camera: CameraMessage,
    },
    /// A transfer function the page loaded is ready under this `tf` name.
    TransferFunction {
        /// Its name for [`ViewSettings::tf`].
        name: String,
    },
    /// The last full-quality frame was written.
    Saved {
        /// Where to download the EXR.
        exr: String,
        /// Where to download the PNG.
        png: String,
        /// The EXR's path on the server.
        path: String,
        /// The command line that renders the same bits.
        cli: String,
    },
    /// A request was refused (the server and other pages go on).
    Error {
        /// What was wrong.
        message: String,
    },
}

/// The JSON before each frame's pixels.
#[derive(Debug, Serialize)]
pub struct FrameHeader {
    /// The request's `id`.
    pub id: u64,
    /// Pixels.
    pub width: u32,
    /// Pixels.
    pub height: u32,
    /// The request's quality.
    pub quality: Quality,
    /// The frame's render time on the server, in milliseconds (queue excluded).
    pub render_ms: f64,
    /// The engine that ran.
    pub engine: &'static str,
    /// Samples of the datapath.
    pub samples: u64,
    /// Of the shear-warp engine's samples, the fraction skipping proved empty.
    pub skipped_fraction: Option<f64>,
    /// The emulated hardware's cycles for the frame.
    pub cycles: Option<u64>,
    /// The hardware's frame rate at `T_m`.
    pub hardware_fps: Option<f64>,
    /// `sampar-cli render` flags that reproduce this frame at full quality.
    pub cli: String,
}

/// Checks what serde cannot: finite numbers, a camera that defines a view, sizes in range.
pub fn check_render(camera: &CameraMessage, size: [u32; 2]) -> Result<(), String> {
    let numbers = camera
        .eye
        .iter()
        .chain(&camera.target)
        .chain(&camera.up)
        .chain(&camera.fov)
        .chain(&camera.parallel_scale);
    if numbers.clone().any(|x| !x.is_finite()) {
        return Err("the camera holds a number that is not finite".into());
    }
    if camera.fov.is_some() == camera.parallel_scale.is_some() {
        return Err(
            "give the camera one of fov (perspective) and parallel_scale (parallel)".into(),
        );
    }
    if size.iter().any(|&s| s == 0 || s > MAX_SIDE) {
        return Err(format!(
            "size {}x{}: each side must be from 1 to {MAX_SIDE} pixels",
            size[0], size[1]
        ));
    }
    Ok(())
}
