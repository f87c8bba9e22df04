//! Procedural test volumes with closed-form values, generated in code (no download).
//!
//! Each scene is a function of the voxel index, so tests know the answer for every voxel and
//! every voxel type. [`Scene::Blobs`] is the built-in default scene of `sampar-cli render`.

use rayon::prelude::*;

use crate::data::volume::{Volume, VoxelData, VoxelType};
use crate::{Error, Result};

/// A built-in scene.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scene {
    /// Off-centre Gaussian blobs and a tilted ring (asymmetric on purpose: sign errors in a
    /// shear, a flipped axis or a transposed permutation show), u8. The default scene.
    Blobs,
    /// Every voxel `value`: the closed-form transmittance scene.
    Constant {
        /// The value of every voxel.
        value: f32,
    },
    /// `value = i + 2 j + 3 k`, linear, so trilinear interpolation reproduces it exactly.
    Ramp,
    /// An opaque checkerboard of cubic cells `cell` voxels wide: 200 and 100 alternating, u8.
    Checker {
        /// Voxels per cell edge.
        cell: usize,
    },
    /// A CT-like engine-block phantom in Hounsfield units, i16: metal block (1500 HU) with
    /// bores and a cavity of air (-1000 HU) in water (0 HU), off-centre.
    Phantom,
    /// The benchmark scene, u8: a thin spherical shell (up to 90), three blobs (up to 190)
    /// and a small cube (255) inside a transparent exterior (0). Most of its volume is empty, as in
    /// most CT and MRI, so it measures what empty-space skipping buys.
    Shell,
    /// The 3D Shepp-Logan head phantom (the modified ellipsoids of Toft's table, rotations
    /// about the superior axis only) in Hounsfield units, i16: air -1000 outside, skull
    /// 1000, brain 40, ventricles 10, denser spots 60-70. World axes as a patient in RAS+:
    /// +x the patient's right, +y anterior, +z superior (`--view +y` is the anterior view).
    Head,
}

impl Scene {
    /// Names accepted by [`Scene::parse`].
    pub const NAMES: &'static [&'static str] = &[
        "blobs", "constant", "ramp", "checker", "phantom", "shell", "head",
    ];

    /// Parses `blobs`, `constant[:VALUE]`, `ramp`, `checker[:CELL]`, `phantom`.
    pub fn parse(text: &str) -> Result<Scene> {
        let (name, arg) = match text.split_once(':') {
            Some((n, a)) => (n, Some(a)),
            None => (text, None),
        };
        let bad = |what: &str| {
            Error::InvalidSetting(format!(
                "scene '{text}': {what}; scenes are {}",
                Scene::NAMES.join(", ")
            ))
        };
        let scene = match name {
            "blobs" => Scene::Blobs,
            "ramp" => Scene::Ramp,
            "phantom" => Scene::Phantom,
            "shell" => Scene::Shell,
            "head" => Scene::Head,
            "constant" => Scene::Constant {
                value: match arg {
                    Some(a) => a
                        .parse::<f32>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| bad("the value is not a finite number"))?,
                    None => 100.0,
                },
            },
            "checker" => Scene::Checker {
                cell: match arg {
                    Some(a) => a
                        .parse::<usize>()
                        .ok()
                        .filter(|&c| c > 0)
                        .ok_or_else(|| bad("the cell size must be a whole number > 0"))?,
                    None => 2,
                },
            },
            _ => return Err(bad("unknown scene")),
        };
        if arg.is_some()
            && matches!(
                scene,
                Scene::Blobs | Scene::Ramp | Scene::Phantom | Scene::Shell | Scene::Head
            )
        {
            return Err(bad("this scene takes no argument"));
        }
        Ok(scene)
    }

    /// Where the scene lies in its world. The head is made in the patient's axes (x right, y
    /// anterior, z superior): an oriented volume whose world is its native frame, so that
    /// anatomical views apply; the others have none.
    pub fn orientation(self) -> Option<crate::data::orientation::Orientation> {
        (self == Scene::Head)
            .then(|| crate::data::orientation::Orientation::identity_ras("built-in head (RAS+)"))
    }

    /// The scene's natural voxel type.
    pub fn voxel_type(self) -> VoxelType {
        match self {
            Scene::Blobs | Scene::Checker { .. } | Scene::Shell => VoxelType::U8,
            Scene::Phantom | Scene::Head => VoxelType::I16,
            Scene::Constant { .. } | Scene::Ramp => VoxelType::F32,
        }
    }

    /// The transfer-function preset that suits the scene.
    pub fn preset(self) -> &'static str {
        match self {
            Scene::Blobs => "blobs",
            Scene::Phantom => "ct-bone",
            Scene::Head => "ct-bone-shaded",
            Scene::Shell => "shell",
            _ => "grey-ramp",
        }
    }

    /// The closed-form value of voxel `(i, j, k)` of an `n`-voxel-per-axis scene.
    pub fn value(self, dims: [usize; 3], i: usize, j: usize, k: usize) -> f32 {
        let unit = |x: usize, n: usize| {
            if n > 1 {
                x as f64 / (n - 1) as f64
            } else {
                0.5
            }
        };
        let p = [unit(i, dims[0]), unit(j, dims[1]), unit(k, dims[2])];
        match self {
            Scene::Blobs => blobs_value(p),
            Scene::Constant { value } => value,
            Scene::Ramp => (i + 2 * j + 3 * k) as f32,
            Scene::Checker { cell } => {
                if (i / cell + j / cell + k / cell).is_multiple_of(2) {
                    200.0
                } else {
                    100.0
                }
            }
            Scene::Phantom => phantom_value(p),
            Scene::Shell => shell_value(p),
            Scene::Head => {
                // Partial volume, as a scanner records it: each voxel one voxel wide.
                let voxel = (0..3)
                    .map(|a| 2.0 / (dims[a].max(2) - 1) as f64)
                    .fold(0.0, f64::max);
                head_value_partial(p, voxel)
            }
        }
    }

    /// Generates the scene at `dims` with unit spacing, in its natural voxel type.
    pub fn generate(self, dims: [usize; 3]) -> Result<Volume> {
        self.generate_as(dims, [1.0; 3], self.voxel_type())
    }

    /// Generates the scene at `dims` and `spacing` as voxels of type `ty` (values rounded and
    /// saturated into the type's range).
    pub fn generate_as(self, dims: [usize; 3], spacing: [f64; 3], ty: VoxelType) -> Result<Volume> {
        let count = crate::data::volume::checked_voxel_count(dims.map(|d| d as u64), ty)?;
        // Generated in its own type, slice by slice: nothing but the volume is allocated (an
        // `f32` field beside a `u8` volume would be four times its size).
        let data = match ty {
            VoxelType::U8 => VoxelData::U8(self.fill(dims, count, |v| v.round() as u8)),
            VoxelType::U16 => VoxelData::U16(self.fill(dims, count, |v| v.round() as u16)),
            VoxelType::I16 => VoxelData::I16(self.fill(dims, count, |v| v.round() as i16)),
            VoxelType::F32 => VoxelData::F32(self.fill(dims, count, |v| v)),
        };
        Ok(Volume::new(dims, spacing, data)?.with_orientation(self.orientation()))
    }
}

impl Scene {
    /// The `count` voxels of the scene at `dims`, each [`Scene::value`] converted by `conv`;
    /// slices in parallel (every voxel is a function of its index alone).
    fn fill<T: Copy + Default + Send>(
        self,
        dims: [usize; 3],
        count: usize,
        conv: impl Fn(f32) -> T + Sync,
    ) -> Vec<T> {
        let slice = dims[0] * dims[1];
        let mut values = vec![T::default(); count];
        values
            .par_chunks_mut(slice.max(1))
            .enumerate()
            .for_each(|(k, out)| {
                for j in 0..dims[1] {
                    for i in 0..dims[0] {
                        out[i + dims[0] * j] = conv(self.value(dims, i, j, k));
                    }
                }
            });
        values
    }
}

/// The blobs field at unit-cube position `p`, in `[0, 255]`.
fn blobs_value(p: [f64; 3]) -> f32 {
    let gauss = |c: [f64; 3], r: f64, amp: f64| {
        let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
        amp * (-d2 / (2.0 * r * r)).exp()
    };
    let blobs = [
        gauss([0.34, 0.40, 0.60], 0.17, 1.0),
        gauss([0.74, 0.68, 0.34], 0.13, 0.92),
        gauss([0.68, 0.20, 0.26], 0.09, 0.85),
        gauss([0.20, 0.80, 0.28], 0.08, 0.8),
    ];
    // A ring of radius 0.4 about (0.5, 0.5, 0.5), tilted about the x axis by ~30 degrees.
    let (q0, q1, q2) = (p[0] - 0.5, p[1] - 0.5, p[2] - 0.5);
    let (c, s) = (0.866_f64, 0.5_f64);
    let (y, z) = (c * q1 - s * q2, s * q1 + c * q2);
    let ring_d = (((q0 * q0 + z * z).sqrt() - 0.40).powi(2) + y * y).sqrt();
    let ring = 0.6 * (-(ring_d * ring_d) / (2.0 * 0.04 * 0.04)).exp();
    let v = blobs.iter().cloned().fold(ring, f64::max);
    (255.0 * v).clamp(0.0, 255.0) as f32
}

/// The engine-block phantom at unit-cube position `p`, in HU.
fn phantom_value(p: [f64; 3]) -> f32 {
    let inside_box = |lo: [f64; 3], hi: [f64; 3]| (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]);
    let bore = |cx: f64, cy: f64, r: f64| (p[0] - cx).powi(2) + (p[1] - cy).powi(2) <= r * r;
    if !inside_box([0.12, 0.18, 0.1], [0.86, 0.78, 0.9]) {
        return -1000.0;
    }
    // Three cylinder bores along z, one cavity, one dense insert.
    if bore(0.3, 0.45, 0.09) || bore(0.52, 0.45, 0.09) || bore(0.74, 0.45, 0.07) {
        return -1000.0;
    }
    if inside_box([0.2, 0.62, 0.2], [0.7, 0.72, 0.55]) {
        return 40.0;
    }
    if (p[0] - 0.7).powi(2) + (p[1] - 0.28).powi(2) + (p[2] - 0.7).powi(2) <= 0.06 * 0.06 {
        return 3000.0;
    }
    1500.0
}

/// The shell scene at unit-cube position `p`, in `[0, 255]`.
fn shell_value(p: [f64; 3]) -> f32 {
    let gauss = |c: [f64; 3], r: f64, amp: f64| {
        let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
        amp * (-d2 / (2.0 * r * r)).exp()
    };
    let radius = ((p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.5).powi(2)).sqrt();
    let shell = 90.0 * (-((radius - 0.42) / 0.012).powi(2) * 0.5).exp();
    let blobs = [
        gauss([0.38, 0.42, 0.55], 0.07, 190.0),
        gauss([0.62, 0.58, 0.42], 0.05, 175.0),
        gauss([0.45, 0.66, 0.62], 0.04, 160.0),
    ];
    let cube = (0..3)
        .map(|a| (p[a] - [0.6, 0.36, 0.6][a]).abs())
        .fold(0.0, f64::max)
        <= 0.06;
    let v = blobs.iter().cloned().fold(shell, f64::max);
    if cube {
        255.0
    } else {
        v.clamp(0.0, 255.0) as f32
    }
}

/// The ellipsoids of the head phantom: centre, semi-axes (in `[-1, 1]^3`, x right, y
/// anterior, z superior), rotation about z in degrees, and the HU each adds.
const HEAD_ELLIPSOIDS: [([f64; 3], [f64; 3], f64, f64); 10] = [
    ([0.0, 0.0, 0.0], [0.69, 0.92, 0.81], 0.0, 2000.0),
    ([0.0, -0.0184, 0.0], [0.6624, 0.874, 0.78], 0.0, -960.0),
    ([0.22, 0.0, 0.0], [0.11, 0.31, 0.22], -18.0, -30.0),
    ([-0.22, 0.0, 0.0], [0.16, 0.41, 0.28], 18.0, -30.0),
    ([0.0, 0.35, -0.15], [0.21, 0.25, 0.41], 0.0, 30.0),
    ([0.0, 0.1, 0.25], [0.046, 0.046, 0.05], 0.0, 20.0),
    ([0.0, -0.1, 0.25], [0.046, 0.046, 0.05], 0.0, 20.0),
    ([-0.08, -0.605, 0.0], [0.046, 0.023, 0.05], 0.0, 20.0),
    ([0.0, -0.606, 0.0], [0.023, 0.023, 0.02], 0.0, 20.0),
    ([0.06, -0.605, 0.0], [0.023, 0.046, 0.02], 0.0, 20.0),
];

/// The head phantom at unit-cube position `p`, in HU: -1000 plus what every ellipsoid that
/// holds the point adds.
pub fn head_value(p: [f64; 3]) -> f32 {
    let q = p.map(|x| 2.0 * x - 1.0);
    let mut hu = -1000.0;
    for (c, a, deg, add) in HEAD_ELLIPSOIDS {
        let (s, co) = deg.to_radians().sin_cos();
        let (dx, dy, dz) = (q[0] - c[0], q[1] - c[1], q[2] - c[2]);
        // Into the ellipsoid's own axes: a rotation by -deg about z.
        let (x, y) = (co * dx + s * dy, -s * dx + co * dy);
        if (x / a[0]).powi(2) + (y / a[1]).powi(2) + (dz / a[2]).powi(2) <= 1.0 {
            hu += add;
        }
    }
    hu as f32
}

/// The head phantom as a voxel `voxel` wide (in the `[-1, 1]` units of the ellipsoids)
/// records it: each ellipsoid adds its HU times the fraction of the voxel it covers, taken
/// from the (first-order) signed distance to its surface, `(r - 1) / |grad r|`, and ramping
/// over one voxel. Far from every surface it is [`head_value`]; its edges are not staircases,
/// so that gradient shading shows the surfaces rather than the voxel grid.
pub fn head_value_partial(p: [f64; 3], voxel: f64) -> f32 {
    // The rotations' sines and cosines, once.
    static TRIG: std::sync::OnceLock<[(f64, f64); 10]> = std::sync::OnceLock::new();
    let trig =
        TRIG.get_or_init(|| HEAD_ELLIPSOIDS.map(|(_, _, deg, _)| deg.to_radians().sin_cos()));
    let q = p.map(|x| 2.0 * x - 1.0);
    let mut hu = -1000.0;
    for ((c, a, _, add), &(s, co)) in HEAD_ELLIPSOIDS.iter().zip(trig) {
        let (dx, dy, dz) = (q[0] - c[0], q[1] - c[1], q[2] - c[2]);
        // Beyond the ellipsoid's bounding sphere and a voxel: it covers nothing here.
        let reach = a[0].max(a[1]).max(a[2]) + voxel;
        if dx * dx + dy * dy + dz * dz > reach * reach {
            continue;
        }
        let (x, y) = (co * dx + s * dy, -s * dx + co * dy);
        let e = [x, y, dz];
        let r = (0..3).map(|i| (e[i] / a[i]).powi(2)).sum::<f64>().sqrt();
        let grad = (0..3)
            .map(|i| (e[i] / (a[i] * a[i])).powi(2))
            .sum::<f64>()
            .sqrt();
        let distance = if grad > 0.0 {
            (r - 1.0) * r / grad
        } else {
            -a.iter().cloned().fold(f64::INFINITY, f64::min)
        };
        let covered = (0.5 - distance / voxel).clamp(0.0, 1.0);
        hu += *add * covered;
    }
    hu as f32
}
