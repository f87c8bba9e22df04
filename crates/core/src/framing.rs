//! The camera a user asks for: `render`'s camera flags typed once (with the `clap` feature,
//! the flags themselves), and the framing that turns them into a [`Camera`]: a named side
//! (`--view +x`, `anterior`), the default oblique view, or an explicit eye, in the volume's
//! world. The command line, the viewer and the Python binding all frame through here.

use glam::DVec3;

use crate::data::orientation::Orientation;
use crate::data::volume::Volume;
use crate::estimate::Shape;
use crate::geometry::camera::{Camera, Projection};
#[cfg(feature = "clap")]
use crate::settings::{parse_size, parse_vec3};
use crate::{Error, Result};

/// The camera flags of `render` (each `None` when not given, the framing's default).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct CameraOptions {
    /// Eye position X,Y,Z in world units: the patient's RAS+ mm for oriented data, else index x
    /// spacing (default: framing the whole volume).
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_vec3, allow_hyphen_values = true))]
    pub eye: Option<DVec3>,
    /// Point looked at (default: the centre of the volume).
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_vec3, allow_hyphen_values = true))]
    pub target: Option<DVec3>,
    /// Up vector (default 0,1,0; 0,0,1 for --view +y or -y and for oriented data).
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_vec3, allow_hyphen_values = true))]
    pub up: Option<DVec3>,
    /// Look at the volume from one side, framing it: +x, -x, +y, -y, +z or -z puts the eye on
    /// that side of the volume's centre in the world (up +y, or +z for the y sides); for
    /// oriented data also anterior, posterior, left, right (superior up), superior, inferior
    /// (anterior up); oriented data are seen from the front by default. --eye, --target and
    /// --up, when given, win.
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub view: Option<String>,
    /// Vertical field of view in degrees (perspective; default 30).
    #[cfg_attr(feature = "clap", arg(long, allow_hyphen_values = true))]
    pub fov: Option<f64>,
    /// Parallel projection with this half view height in world units.
    #[cfg_attr(
        feature = "clap",
        arg(long, allow_hyphen_values = true, conflicts_with = "fov")
    )]
    pub parallel_scale: Option<f64>,
    /// Parallel projection with the scale that frames the volume.
    #[cfg_attr(feature = "clap", arg(long, conflicts_with = "fov"))]
    pub parallel: bool,
    /// Image size W,H in pixels.
    #[cfg_attr(feature = "clap", arg(long, value_parser = parse_size, default_value = "512,512"))]
    pub size: [usize; 2],
}

impl Default for CameraOptions {
    fn default() -> Self {
        CameraOptions {
            eye: None,
            target: None,
            up: None,
            view: None,
            fov: None,
            parallel_scale: None,
            parallel: false,
            size: [512, 512],
        }
    }
}

impl CameraOptions {
    /// An explicit camera (eye, target, up; perspective with `fov` or parallel with
    /// `parallel_scale`) at `size`.
    pub fn explicit(world: &WorldCamera, size: [usize; 2]) -> CameraOptions {
        CameraOptions {
            eye: Some(DVec3::from_array(world.eye)),
            target: Some(DVec3::from_array(world.target)),
            up: Some(DVec3::from_array(world.up)),
            fov: if world.parallel_scale.is_some() {
                None
            } else {
                world.fov
            },
            parallel_scale: world.parallel_scale,
            size,
            ..Default::default()
        }
    }

    /// These options as `render` flags (`--eye X,Y,Z ... --size W,H`).
    pub fn flags(&self) -> Vec<String> {
        let v = |p: DVec3| format!("{},{},{}", p.x, p.y, p.z);
        let mut f = Vec::new();
        for (flag, value) in [
            ("--eye", self.eye.map(v)),
            ("--target", self.target.map(v)),
            ("--up", self.up.map(v)),
            ("--view", self.view.clone()),
            ("--fov", self.fov.map(|x| x.to_string())),
            (
                "--parallel-scale",
                self.parallel_scale.map(|x| x.to_string()),
            ),
        ] {
            if let Some(value) = value {
                f.extend([flag.to_string(), value]);
            }
        }
        if self.parallel {
            f.push("--parallel".into());
        }
        f.extend([
            "--size".to_string(),
            format!("{},{}", self.size[0], self.size[1]),
        ]);
        f
    }
}

impl CameraOptions {
    /// The camera these options ask for. Its numbers (`--eye`, `--target`, `--up`, `--view`)
    /// are in the volume's world: the patient's RAS+ millimetres for an oriented volume,
    /// index × spacing otherwise (`docs/conventions.md`, "Orientation"); the camera returned
    /// is in the native frame the engines render in, moved there by the orientation's rigid
    /// motion.
    pub fn camera(&self, volume: &Volume) -> Result<Camera> {
        self.camera_for_shape(&Shape::of(volume), volume.orientation())
    }

    /// [`CameraOptions::camera`] of a volume known by its shape and orientation alone (a
    /// scene not yet made).
    pub fn camera_for_shape(
        &self,
        shape: &Shape,
        orientation: Option<&Orientation>,
    ) -> Result<Camera> {
        let a = self;
        let [w, h] = a.size;
        let fov = a.fov.unwrap_or(30.0);
        let parallel = a.parallel || a.parallel_scale.is_some();
        let anatomical = orientation.is_some_and(|o| o.is_anatomical());
        // The volume in its world: the box's centre moves with the orientation, its radius stays.
        let (native_centre, radius) =
            crate::geometry::camera::bounding_sphere_of(shape.dims, shape.spacing);
        let centre =
            orientation.map_or(native_centre, |o| o.world_from_native_point(native_centre));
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
            (None, Some(Projection::Parallel { scale })) if parallel => {
                Projection::Parallel { scale }
            }
            _ => Projection::Perspective { fov_deg: fov },
        };
        // Up: given, else the view's, else superior for patient data (anterior when looking along
        // the body's axis), else +y.
        let along_z =
            direction.is_some_and(|d| d.normalize_or_zero().cross(DVec3::Z).length() < 1e-6);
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
}

/// `--view`: the direction from the target to the eye, and the up vector, in the world.
/// `+x|-x|+y|-y|+z|-z` for any volume; the anatomical names for oriented (RAS+) data, as
/// `docs/conventions.md` states them (side views superior up, the axial ones anterior up).
fn named_view(name: &str, anatomical: bool) -> Result<(DVec3, DVec3)> {
    let v = match name.to_ascii_lowercase().as_str() {
        "+x" | "x" => (DVec3::X, DVec3::Y),
        "-x" => (-DVec3::X, DVec3::Y),
        "+y" | "y" => (DVec3::Y, DVec3::Z),
        "-y" => (-DVec3::Y, DVec3::Z),
        "+z" | "z" => (DVec3::Z, DVec3::Y),
        "-z" => (-DVec3::Z, DVec3::Y),
        view @ ("anterior" | "posterior" | "left" | "right" | "superior" | "inferior") => {
            if !anatomical {
                return Err(Error::InvalidSetting(format!(
                    "--view {name}: the anatomical views need a patient orientation, and this \
                     volume has none (a raw file, a NRRD without `space`, a NIfTI without \
                     sform or qform, a non-anatomical NRRD space, or --orientation ignore); \
                     use --view +x, -x, +y, -y, +z or -z"
                )));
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
            return Err(Error::InvalidSetting(format!(
                "--view {name:?}: say +x, -x, +y, -y, +z or -z, or for oriented data \
                 anterior, posterior, left, right, superior or inferior"
            )))
        }
    };
    Ok(v)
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

/// The world camera of a camera in `volume`'s native frame (what [`CameraOptions::camera`] returns), moved
/// back by the volume's orientation: what `--eye`, `--target` and `--up` would say.
pub fn world_camera(volume: &Volume, native: &Camera) -> WorldCamera {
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
