//! Orientation: where a volume's voxels sit in the patient's world (`docs/conventions.md`,
//! "Orientation").
//!
//! The engines render in the volume's *native* frame, index × spacing: voxel `(i, j, k)` at
//! `(i sx, j sy, k sz)`. A file with an orientation (a NIfTI sform or qform, a NRRD `space`)
//! puts voxel `(i, j, k)` at world `A [i, j, k, 1]`, RAS+ millimetres. The reader factors the
//! affine as
//!
//! ```text
//! A = [ R S | o ],   S = diag(|a_0|, |a_1|, |a_2|)   (the spacing: A's column lengths)
//! ```
//!
//! with `R` orthonormal and `det R = +1`: a reflection (`det < 0`, as in most radiological
//! storage orders) is removed by reversing the voxels along x, which moves no value off the
//! grid. Then `world_from_native` is the rigid motion `p -> R p + o`, and a camera given in the
//! world is moved into the native frame by its inverse (`native_from_world`). No voxel is ever
//! resampled, and an oblique orientation reaches the shear-warp factorization as an oblique
//! camera.
//!
//! ```
//! use glam::DVec3;
//! use sampar_core::data::orientation::Orientation;
//! use sampar_core::Volume;
//!
//! // Storage left-to-right (x pointing to the patient's left): a reflection, so the voxels are
//! // reversed along x and the rotation left is the identity.
//! let volume = Volume::from_fn_f32([3, 1, 1], [1.0; 3], |i, _, _| i as f32)?;
//! let columns = [DVec3::new(-2.0, 0.0, 0.0), DVec3::Y, DVec3::Z];
//! let volume = volume.oriented(columns, DVec3::ZERO, true, "sform").unwrap();
//! let o: &Orientation = volume.orientation().unwrap();
//! assert_eq!(volume.spacing(), [2.0, 1.0, 1.0]);
//! assert_eq!(volume.value(0, 0, 0), 2.0); // the voxel furthest to the patient's left
//! assert_eq!(o.world_from_native_point(DVec3::ZERO), DVec3::new(-4.0, 0.0, 0.0));
//! # Ok::<(), sampar_core::Error>(())
//! ```

use glam::{DMat3, DVec3};

/// How far from perpendicular (the cosine of the angle) two voxel axes of a file may be and
/// still be taken as perpendicular: single-precision storage of an oblique affine leaves about
/// `1e-7`; a sheared (gantry-tilted) affine, which would need resampling, is refused.
pub const PERPENDICULAR_TOLERANCE: f64 = 1e-4;

/// Entries of the rotation this close to 0 or ±1 are snapped to them when every entry is, so
/// that an axis-aligned file (stored as `f32`) gets an exact signed permutation.
const SNAP: f64 = 1e-6;

/// The rigid placement of a volume's native frame in the world: `world = rotation · native +
/// origin`, `rotation` orthonormal with determinant +1.
#[derive(Clone, Debug, PartialEq)]
pub struct Orientation {
    rotation: DMat3,
    origin: DVec3,
    anatomical: bool,
    source: String,
}

impl Orientation {
    /// The identity placement of an anatomical (RAS+) volume, as the built-in head is made.
    pub fn identity_ras(source: &str) -> Orientation {
        Orientation {
            rotation: DMat3::IDENTITY,
            origin: DVec3::ZERO,
            anatomical: true,
            source: source.to_string(),
        }
    }

    /// The rotation, world from native (orthonormal, determinant +1).
    pub fn rotation(&self) -> DMat3 {
        self.rotation
    }

    /// The world position of voxel `(0, 0, 0)` (after the reversal that removed a reflection).
    pub fn origin(&self) -> DVec3 {
        self.origin
    }

    /// True when the world is the patient's RAS+ frame, so that anatomical views mean something
    /// (every NIfTI; a NRRD whose `space` names anatomical directions).
    pub fn is_anatomical(&self) -> bool {
        self.anatomical
    }

    /// Where the orientation came from (`sform`, `qform`, `NRRD space right-anterior-superior`,
    /// ...), for `info` and `--stats`.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// A point of the native frame (index × spacing) in the world.
    pub fn world_from_native_point(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.origin
    }

    /// A world point in the native frame.
    pub fn native_from_world_point(&self, p: DVec3) -> DVec3 {
        self.rotation.transpose() * (p - self.origin)
    }

    /// A world direction in the native frame.
    pub fn native_from_world_vector(&self, v: DVec3) -> DVec3 {
        self.rotation.transpose() * v
    }

    /// For each native axis, the world axis it runs along and its sign, when the rotation is a
    /// signed permutation (every axis-aligned orientation); `None` for an oblique one.
    pub fn signed_permutation(&self) -> Option<[(usize, f64); 3]> {
        let mut out = [(0, 1.0); 3];
        for (a, o) in out.iter_mut().enumerate() {
            let c = self.rotation.col(a).to_array();
            let w = (0..3).find(|&w| c[w] != 0.0)?;
            if c[w].abs() != 1.0 {
                return None;
            }
            *o = (w, c[w]);
        }
        Some(out)
    }

    /// A world box `X0,X1,Y0,Y1,Z0,Z1` (`--crop`) as the native box it is, when the rotation is
    /// a signed permutation (the world box is then a native box); `None` for an oblique one,
    /// whose world box is not a box of the native frame.
    pub fn native_box(&self, world: [f64; 6]) -> Option<[f64; 6]> {
        let lo = self.native_from_world_point(DVec3::new(world[0], world[2], world[4]));
        let hi = self.native_from_world_point(DVec3::new(world[1], world[3], world[5]));
        self.signed_permutation()?;
        let (lo, hi) = (lo.min(hi), lo.max(hi));
        Some([lo.x, hi.x, lo.y, hi.y, lo.z, hi.z])
    }

    /// The direction each native axis points to, as a patient-direction letter of its largest
    /// world component (`R`/`L`, `A`/`P`, `S`/`I`; `x`/`y`/`z` with a sign for non-anatomical
    /// worlds): e.g. `RAS`, or `LPI`.
    pub fn axis_codes(&self) -> String {
        (0..3)
            .map(|a| {
                let c = self.rotation.col(a).to_array();
                let w = (0..3)
                    .max_by(|&p, &q| c[p].abs().total_cmp(&c[q].abs()))
                    .unwrap_or(0);
                let positive = c[w] >= 0.0;
                if self.anatomical {
                    let letters = [('R', 'L'), ('A', 'P'), ('S', 'I')][w];
                    (if positive { letters.0 } else { letters.1 }).to_string()
                } else {
                    format!("{}{}", if positive { '+' } else { '-' }, ['x', 'y', 'z'][w])
                }
            })
            .collect::<Vec<_>>()
            .join("")
    }
}

/// The placement of a file's voxel-to-world affine: `columns[a]` is the world step of one voxel
/// along index axis `a`, of length `spacing[a]` (checked by the caller), `origin` the world
/// position of voxel `(0, 0, 0)` and `nx` the voxels along x. Returns the orientation and
/// whether the voxels must be reversed along x to remove a reflection (module docs); the error
/// says what is wrong with the affine.
pub fn from_affine(
    columns: [DVec3; 3],
    spacing: [f64; 3],
    origin: DVec3,
    nx: usize,
    anatomical: bool,
    source: &str,
) -> std::result::Result<(Orientation, bool), String> {
    let mut axes = [0, 1, 2].map(|a| columns[a] / spacing[a]);

    // Step 2: the axes must be perpendicular (a rigid placement); tidy the f32 storage noise.
    for (p, q) in [(0, 1), (0, 2), (1, 2)] {
        let cos = axes[p].dot(axes[q]);
        if cos.abs() > PERPENDICULAR_TOLERANCE {
            return Err(format!(
                "its voxel axes {p} and {q} meet at {:.3} degrees, not 90 (a sheared grid, e.g. \
                 a tilted CT gantry); sampar places volumes rigidly and does not resample them",
                cos.clamp(-1.0, 1.0).acos().to_degrees()
            ));
        }
    }
    // Gram-Schmidt, which moves an axis by at most the tolerance above.
    axes[1] = (axes[1] - axes[0] * axes[0].dot(axes[1])).normalize();
    axes[2] =
        (axes[2] - axes[0] * axes[0].dot(axes[2]) - axes[1] * axes[1].dot(axes[2])).normalize();
    let near = |x: f64| [-1.0, 0.0, 1.0].into_iter().find(|t| (x - t).abs() <= SNAP);
    if axes
        .iter()
        .all(|c| c.to_array().iter().all(|&x| near(x).is_some()))
    {
        for c in &mut axes {
            *c = DVec3::from_array(c.to_array().map(|x| near(x).unwrap_or(x)));
        }
    }
    let mut rotation = DMat3::from_cols(axes[0], axes[1], axes[2]);
    let mut origin = origin;

    // Step 3: a reflection becomes a reversal of x: voxel i' = nx - 1 - i.
    let reflected = rotation.determinant() < 0.0;
    if reflected {
        origin += columns[0] * (nx - 1) as f64;
        rotation = DMat3::from_cols(-axes[0], axes[1], axes[2]);
    }
    let orientation = Orientation {
        rotation,
        origin,
        anatomical,
        source: source.to_string(),
    };
    Ok((orientation, reflected))
}

/// The rotation of a NIfTI qform: its quaternion `(b, c, d)` (with `a = sqrt(1 - b² - c² - d²)`;
/// a longer `(b, c, d)` scaled to unit length with `a = 0`),
/// as the NIfTI-1 standard writes it (`nifti1.h`, "METHOD 2").
pub fn quaternion_rotation(b: f64, c: f64, d: f64) -> DMat3 {
    // As nifti1_io: (b, c, d) longer than 1 is scaled to unit length, with a = 0.
    let norm2 = b * b + c * c + d * d;
    let (b, c, d, a) = if norm2 > 1.0 {
        let n = norm2.sqrt();
        (b / n, c / n, d / n, 0.0)
    } else {
        (b, c, d, (1.0 - norm2).sqrt())
    };
    DMat3::from_cols(
        DVec3::new(
            a * a + b * b - c * c - d * d,
            2.0 * (b * c + a * d),
            2.0 * (b * d - a * c),
        ),
        DVec3::new(
            2.0 * (b * c - a * d),
            a * a + c * c - b * b - d * d,
            2.0 * (c * d + a * b),
        ),
        DVec3::new(
            2.0 * (b * d + a * c),
            2.0 * (c * d - a * b),
            a * a + d * d - c * c - b * b,
        ),
    )
}
