//! The camera and the rays of its pixels (`docs/conventions.md`, "Camera and image").
//!
//! `f = normalize(target - eye)`, `r = normalize(f x up)`, `u = r x f`. Pixel `(px, py)` with
//! `py = 0` the top row has screen coordinates `sx = 2(px + 0.5)/W - 1`, `sy = 1 - 2(py + 0.5)/H`.
//! Perspective rays start at the eye with direction `f + sx tan(fov/2) aspect r + sy tan(fov/2) u`;
//! parallel rays are whole lines through `eye + sx scale aspect r + sy scale u` along `f`.

use glam::DVec3;

use crate::data::volume::Volume;
use crate::{Error, Result};

/// The largest image side the renderer accepts.
pub const MAX_IMAGE_SIDE: usize = 1 << 16;
/// The largest image the renderer accepts, in pixels.
pub const MAX_IMAGE_PIXELS: usize = 1 << 28;

/// How the camera projects.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Projection {
    /// Perspective with a vertical field of view in degrees, in `(0, 180)`.
    Perspective {
        /// The vertical field of view, in degrees.
        fov_deg: f64,
    },
    /// Parallel with `scale` = half the view height in world units (VTK's parallel scale).
    Parallel {
        /// Half the view height, in world units.
        scale: f64,
    },
}

/// A ray: `origin + t * dir` with `dir` of unit length, seen for `t` in `[t_min, +inf)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Where the ray starts (the eye, or a point on the image plane for parallel).
    pub origin: DVec3,
    /// Its direction, of unit length.
    pub dir: DVec3,
    /// 0 for perspective (only what lies in front of the eye), `-inf` for parallel (whole line).
    pub t_min: f64,
}

/// A validated camera: eye, target, up, projection and image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    eye: DVec3,
    target: DVec3,
    up: DVec3,
    projection: Projection,
    width: usize,
    height: usize,
    // The orthonormal basis, derived once.
    f: DVec3,
    r: DVec3,
    u: DVec3,
}

impl Camera {
    /// Makes a camera, refusing one that defines no view: non-finite numbers, eye equal to
    /// target, up parallel to the view direction, fov outside `(0, 180)`, scale not `> 0`, or a
    /// zero or oversized image.
    pub fn new(
        eye: DVec3,
        target: DVec3,
        up: DVec3,
        projection: Projection,
        width: usize,
        height: usize,
    ) -> Result<Camera> {
        if !(eye.is_finite() && target.is_finite() && up.is_finite()) {
            return Err(Error::Camera(
                "eye, target and up must be finite numbers".into(),
            ));
        }
        check_magnitude(&[eye, target, up])?;
        let view = target - eye;
        // Relative to the positions, so that a scene of any scale (spacings down to 1e-30)
        // can be looked at.
        if view.length() <= 1e-12 * eye.length().max(target.length()) {
            return Err(Error::Camera(format!(
                "eye {eye} equals target {target}; move the eye away from the target"
            )));
        }
        let f = view.normalize();
        if up.length() == 0.0 {
            return Err(Error::Camera(
                "up is the zero vector; give a direction such as 0,1,0".into(),
            ));
        }
        let side = f.cross(up.normalize());
        if side.length() < 1e-9 {
            return Err(Error::Camera(format!(
                "up {up} is parallel to the view direction {f}; choose another --up"
            )));
        }
        check_projection(projection)?;
        if width == 0 || height == 0 {
            return Err(Error::Camera(format!(
                "image size {width}x{height} has a zero side; pass --size W,H with both > 0"
            )));
        }
        if width > MAX_IMAGE_SIDE
            || height > MAX_IMAGE_SIDE
            || width.saturating_mul(height) > MAX_IMAGE_PIXELS
        {
            return Err(Error::Camera(format!(
                "image size {width}x{height} is larger than the limit ({MAX_IMAGE_SIDE} per side, {MAX_IMAGE_PIXELS} pixels)"
            )));
        }
        let r = side.normalize();
        let u = r.cross(f);
        Ok(Camera {
            eye,
            target,
            up,
            projection,
            width,
            height,
            f,
            r,
            u,
        })
    }

    /// A camera that frames the whole volume: looking at its centre from `direction` (the
    /// eye's offset from the target; `None` for the default oblique view), far enough that the
    /// bounding sphere of the box of voxel centres fits the image with a 5% margin.
    pub fn framing(
        volume: &Volume,
        direction: Option<DVec3>,
        parallel: bool,
        fov_deg: f64,
        width: usize,
        height: usize,
    ) -> Result<Camera> {
        let (centre, radius) = bounding_sphere(volume);
        Camera::framing_sphere(centre, radius, direction, parallel, fov_deg, width, height)
    }

    /// [`Camera::framing`] of the sphere at `centre` of `radius` (a volume placed in a world
    /// by its orientation keeps its radius and moves its centre).
    pub fn framing_sphere(
        centre: DVec3,
        radius: f64,
        direction: Option<DVec3>,
        parallel: bool,
        fov_deg: f64,
        width: usize,
        height: usize,
    ) -> Result<Camera> {
        if !parallel {
            check_projection(Projection::Perspective { fov_deg })?;
        }
        if let Some(d) = direction {
            check_magnitude(&[d])?;
        }
        let target = centre;
        // The default view sits clearly inside the +z principal region (away from the 45 degree
        // boundaries where shear-warp changes axis), a little above and to the right.
        let dir = direction
            .unwrap_or(DVec3::new(0.45, 0.35, 1.0))
            .normalize_or_zero();
        if dir == DVec3::ZERO {
            return Err(Error::Camera(
                "the view direction is the zero vector".into(),
            ));
        }
        let aspect = width.max(1) as f64 / height.max(1) as f64;
        let fit = aspect.min(1.0);
        let up = if dir.cross(DVec3::Y).length() < 1e-6 {
            DVec3::Z
        } else {
            DVec3::Y
        };
        if parallel {
            let scale = radius * 1.05 / fit;
            Camera::new(
                target + dir * radius * 3.0,
                target,
                up,
                Projection::Parallel { scale },
                width,
                height,
            )
        } else {
            let half = (fov_deg.to_radians() * 0.5).tan() * fit;
            let distance = radius * 1.05 * (1.0 + half * half).sqrt() / half;
            Camera::new(
                target + dir * distance,
                target,
                up,
                Projection::Perspective { fov_deg },
                width,
                height,
            )
        }
    }

    /// This camera in another frame, moved by the rigid motion whose point and vector maps
    /// are `point` and `vector` (the projection and image size unchanged): e.g. a camera given
    /// in a patient's world into the volume's native frame.
    pub fn moved(
        &self,
        point: impl Fn(DVec3) -> DVec3,
        vector: impl Fn(DVec3) -> DVec3,
    ) -> Result<Camera> {
        Camera::new(
            point(self.eye),
            point(self.target),
            vector(self.up),
            self.projection,
            self.width,
            self.height,
        )
    }

    /// The eye (world).
    pub fn eye(&self) -> DVec3 {
        self.eye
    }
    /// The point looked at (world).
    pub fn target(&self) -> DVec3 {
        self.target
    }
    /// The up vector as given (world).
    pub fn up(&self) -> DVec3 {
        self.up
    }
    /// Perspective or parallel, with its parameter.
    pub fn projection(&self) -> Projection {
        self.projection
    }
    /// Image width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Image height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// `W / H`.
    pub fn aspect(&self) -> f64 {
        self.width as f64 / self.height as f64
    }
    /// The unit view direction `f`.
    pub fn forward(&self) -> DVec3 {
        self.f
    }
    /// The unit right vector `r`.
    pub fn right(&self) -> DVec3 {
        self.r
    }
    /// The unit true up vector `u`.
    pub fn true_up(&self) -> DVec3 {
        self.u
    }

    /// The ray through continuous image position `(x, y)`: `x` in `[0, W]` from the left, `y`
    /// in `[0, H]` from the top; pixel `(px, py)` has its centre at `(px + 0.5, py + 0.5)`.
    pub fn ray_at(&self, x: f64, y: f64) -> Ray {
        let sx = 2.0 * x / self.width as f64 - 1.0;
        let sy = 1.0 - 2.0 * y / self.height as f64;
        match self.projection {
            Projection::Perspective { fov_deg } => {
                let t = (fov_deg.to_radians() * 0.5).tan();
                let dir = self.f + sx * t * self.aspect() * self.r + sy * t * self.u;
                Ray {
                    origin: self.eye,
                    dir: dir.normalize(),
                    t_min: 0.0,
                }
            }
            Projection::Parallel { scale } => Ray {
                origin: self.eye + sx * scale * self.aspect() * self.r + sy * scale * self.u,
                dir: self.f,
                t_min: f64::NEG_INFINITY,
            },
        }
    }

    /// The ray through the centre of pixel `(px, py)`.
    pub fn pixel_ray(&self, px: usize, py: usize) -> Ray {
        self.ray_at(px as f64 + 0.5, py as f64 + 0.5)
    }
}

/// Refuses coordinates so large that lengths and cross products overflow `f64` (every later
/// message would then be misleading).
fn check_magnitude(vectors: &[DVec3]) -> Result<()> {
    const LIMIT: f64 = 1e100;
    if vectors.iter().any(|v| v.abs().max_element() > LIMIT) {
        return Err(Error::Camera(format!(
            "eye, target and up must lie within +-{LIMIT:e}; scale the scene down"
        )));
    }
    Ok(())
}

/// Refuses a field of view outside `(0, 180)` degrees or a parallel scale that is not `> 0`.
fn check_projection(projection: Projection) -> Result<()> {
    match projection {
        Projection::Perspective { fov_deg } => {
            if !(fov_deg > 0.0 && fov_deg < 180.0) {
                return Err(Error::Camera(format!(
                    "fov {fov_deg} is outside (0, 180) degrees; pass --fov between them"
                )));
            }
        }
        Projection::Parallel { scale } => {
            if !(scale > 0.0 && scale.is_finite()) {
                return Err(Error::Camera(format!(
                    "parallel scale {scale} must be a finite length > 0"
                )));
            }
        }
    }
    Ok(())
}

impl Ray {
    /// The parameter interval in which the ray lies inside the axis-aligned box `[lo, hi]`
    /// (and at or after `t_min`), or `None` when it misses. A ray parallel to a face that lies
    /// in that face's slab is inside for all `t` along that axis.
    pub fn clip_to_box(&self, lo: DVec3, hi: DVec3) -> Option<(f64, f64)> {
        let mut t0 = self.t_min;
        let mut t1 = f64::INFINITY;
        for a in 0..3 {
            let (o, d) = (self.origin[a], self.dir[a]);
            if d == 0.0 {
                if o < lo[a] || o > hi[a] {
                    return None;
                }
                continue;
            }
            let (mut ta, mut tb) = ((lo[a] - o) / d, (hi[a] - o) / d);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
        (t0 <= t1 && t1.is_finite() && t0.is_finite()).then_some((t0, t1))
    }
}

/// The centre of a volume's box of voxel centres in its native frame, and the radius of the
/// sphere about it that holds the box (at least half a unit, for a single voxel).
pub fn bounding_sphere(volume: &Volume) -> (DVec3, f64) {
    bounding_sphere_of(volume.dims(), volume.spacing())
}

/// [`bounding_sphere`] of a volume of `dims` and `spacing` (as [`Volume::extent`] and
/// [`Volume::centre`] place it).
pub fn bounding_sphere_of(dims: [usize; 3], spacing: [f64; 3]) -> (DVec3, f64) {
    let extent = DVec3::from_array([0, 1, 2].map(|a| (dims[a].max(1) - 1) as f64 * spacing[a]));
    (extent * 0.5, (0.5 * extent.length()).max(0.5))
}
