//! The shear-warp factorization (§3, Fig. 1, Fig. 4): principal axis, permutation, shear (and
//! for perspective, per-slice scale), and the four coordinate systems of §4.2.
//!
//! The coordinate systems, as this module names them:
//!
//! - **object**: voxel-index space of the volume, `p = world / spacing` per axis.
//! - **normalized** (§4.2): object axes permuted cyclically so that the principal viewing axis
//!   becomes `k`, and `k` flipped when the eye is on the far side, so that slice `k = 0` is the
//!   one nearest the eye (the base plane) and rays cross slices `k = 0, 1, ...` front to back.
//! - **shear-shrink** (§4.2, the matrix `H`): slice `k` sheared, and for perspective scaled by
//!   `1 / M_k` with `M_k = 1 + k / k0` (Eq. 2) about the eye's foot point, onto the base plane.
//!   Its inverse gives the sample position in slice `k` of a base-plane pixel `(u, v)`:
//!   `i = u + k (delta u + g_i)`, `j = v + k (delta v + g_j)`, with `delta = 1/k0`,
//!   `g = -e / k0` for perspective and `delta = 0`, `g = d_ij / d_k` for parallel
//!   ([`Factorization::sample_position`]).
//! - **scale-up** (§4.2, §4.5): the grid of mip level `L = floor(log2 M_k)` (Eq. 6),
//!   `D = 2^L`; a normalized position `x` is level position `(x - (D - 1)/2) / D`.
//! - **compositing** (§4.2): the floor of the scale-up position: the grid of taps, and for
//!   `k = 0` the base-plane pixel grid (one pixel per voxel of slice 0 in the paper; `S` per
//!   voxel and axis with `--base-scale S`, base positions then counting `1/S` voxels).
//!
//! Positions are computed in fixed point with [`POS_FRAC_BITS`] fraction bits (`docs/datapath.md`):
//! the shear parameters are rounded once, here, and every sample position is then an exact
//! integer expression, so the hardware's incremental walk (DDA) and this closed form give the
//! same bits. The base-plane extent and the step lengths use the rounded parameters; the warp
//! intersects the camera's exact rays with the base plane, which differs from the rounded
//! geometry only behind slice 0, by at most `2^-25` voxels of slope per slice.

use glam::DVec3;

use crate::data::brick::VoxelBox;
use crate::geometry::camera::{Camera, Projection};
use crate::{Error, Result};

/// Fraction bits of a sample position (a voxel is `1 << POS_FRAC_BITS` position units).
pub const POS_FRAC_BITS: u32 = 24;
/// One voxel in position units.
pub const POS_ONE: i64 = 1 << POS_FRAC_BITS;
/// The largest position magnitude the factorization allows, so that no sum overflows `i64`.
const POS_LIMIT: f64 = (1u64 << 61) as f64;
/// The largest base plane the factorization will allocate, in pixels.
pub const MAX_BASE_PIXELS: usize = 1 << 28;
/// The most base-plane rays per voxel along an axis (`--base-scale`).
pub const MAX_BASE_SCALE: u32 = 8;

/// Parallel or perspective, as the factorization sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProjectionKind {
    Parallel,
    Perspective,
}

/// The permutation (and flip) taking object axes to normalized axes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Permutation {
    /// Normalized axis `a` is object axis `axes[a]`; `axes[2]` is the principal axis.
    pub axes: [usize; 3],
    /// Whether `k` runs against the object axis.
    pub flip: bool,
    /// Voxels along the principal axis (for the flip).
    n_k: usize,
}

impl Permutation {
    /// The cyclic permutation that makes object axis `principal` the `k` axis.
    pub fn new(principal: usize, flip: bool, dims: [usize; 3]) -> Permutation {
        Permutation {
            axes: [(principal + 1) % 3, (principal + 2) % 3, principal],
            flip,
            n_k: dims[principal],
        }
    }

    /// A point: normalized from object.
    pub fn normalized_from_object(&self, p: DVec3) -> DVec3 {
        let k = p[self.axes[2]];
        DVec3::new(
            p[self.axes[0]],
            p[self.axes[1]],
            if self.flip {
                (self.n_k - 1) as f64 - k
            } else {
                k
            },
        )
    }

    /// A direction: normalized from object.
    pub fn normalized_from_object_dir(&self, d: DVec3) -> DVec3 {
        let k = d[self.axes[2]];
        DVec3::new(
            d[self.axes[0]],
            d[self.axes[1]],
            if self.flip { -k } else { k },
        )
    }

    /// A point: object from normalized.
    #[allow(dead_code)] // no caller in the crate or its tests
    pub fn object_from_normalized(&self, q: DVec3) -> DVec3 {
        let mut p = DVec3::ZERO;
        p[self.axes[0]] = q.x;
        p[self.axes[1]] = q.y;
        p[self.axes[2]] = if self.flip {
            (self.n_k - 1) as f64 - q.z
        } else {
            q.z
        };
        p
    }

    /// Any per-axis triple (dims, spacing), permuted to normalized order.
    pub fn permute<T: Copy>(&self, v: [T; 3]) -> [T; 3] {
        [v[self.axes[0]], v[self.axes[1]], v[self.axes[2]]]
    }
}

/// A view factored into shear (and scale) plus warp: everything the base-plane compositing
/// and the warp need, with the shear parameters rounded to fixed point.
#[derive(Clone, Debug, PartialEq)]
pub struct Factorization {
    pub kind: ProjectionKind,
    pub permutation: Permutation,
    /// Volume dims in normalized order `(n_i, n_j, n_k)`.
    pub dims: [usize; 3],
    /// Spacing in normalized order.
    pub spacing: [f64; 3],
    /// `delta = 1/k0` in position units (0 for parallel): the growth of `M_k` per slice.
    pub delta_q: i64,
    /// `g_i, g_j` in position units: the per-slice shear of the ray through `u = v = 0`.
    pub g_q: [i64; 2],
    /// The base plane's pixel `(0, 0)` is at base-plane position `(origin[0], origin[1])`.
    pub base_origin: [i64; 2],
    /// Base-plane image size in pixels.
    pub base_size: [usize; 2],
    /// `S`, base-plane rays per voxel along each in-slice axis at slice 0 (`--base-scale`):
    /// base position `U` is `u = U / S` voxels, so base positions stay integers.
    pub base_scale: i64,
    /// Where samples exist (the edge rule, `docs/datapath.md` §5): positions `[lo, hi]` in
    /// position units along `i` and `j`, and sample slices `[lo, hi]` along `k`. The box of
    /// voxel centres, or its part inside a crop box ([`Factorization::cropped`]).
    pub inside: [[i64; 2]; 3],
    /// Where samples that start a segment to a sample `inside` exist: `inside`, but for an
    /// owned brick ([`Factorization::owned`]), whose faces cut no segment, the box or crop
    /// around it.
    pub segments: [[i64; 2]; 3],
}

/// A crop box in world units (`--crop`, VTK's cropping region): only what lies inside it is
/// rendered, in every engine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crop {
    /// The box's lowest corner.
    pub lo: [f64; 3],
    /// The box's highest corner.
    pub hi: [f64; 3],
}

impl Crop {
    /// `X0,X1,Y0,Y1,Z0,Z1`, each pair ordered, all finite.
    pub fn new(v: [f64; 6]) -> Result<Crop> {
        let crop = Crop {
            lo: [v[0], v[2], v[4]],
            hi: [v[1], v[3], v[5]],
        };
        if v.iter().any(|x| !x.is_finite()) || (0..3).any(|a| crop.lo[a] > crop.hi[a]) {
            return Err(Error::InvalidSetting(format!(
                "--crop {v:?}: give six finite numbers X0,X1,Y0,Y1,Z0,Z1 with X0 <= X1, Y0 <= Y1 \
                 and Z0 <= Z1 (world units)"
            )));
        }
        Ok(crop)
    }
}

impl Factorization {
    /// Factors the view of a volume of `dims` voxels with `spacing` seen by `camera`.
    /// Refuses an eye inside the volume's box (or in the plane of a face it would need), which
    /// no single shear can render: the ray caster can.
    pub fn new(dims: [usize; 3], spacing: [f64; 3], camera: &Camera) -> Result<Factorization> {
        Factorization::with_base_scale(dims, spacing, camera, 1)
    }

    /// The factorization of a render with base scale `scale` (resolving `auto` for the view).
    pub fn for_view(
        dims: [usize; 3],
        spacing: [f64; 3],
        camera: &Camera,
        scale: BaseScale,
    ) -> Result<Factorization> {
        let s = scale.resolve(dims, spacing, camera)?;
        Factorization::with_base_scale(dims, spacing, camera, s)
    }

    /// [`Factorization::new`] with `scale` base-plane rays per voxel along each in-slice axis
    /// at slice 0 (1 to [`MAX_BASE_SCALE`]).
    pub fn with_base_scale(
        dims: [usize; 3],
        spacing: [f64; 3],
        camera: &Camera,
        base_scale: u32,
    ) -> Result<Factorization> {
        if !(1..=MAX_BASE_SCALE).contains(&base_scale) {
            return Err(Error::InvalidSetting(format!(
                "--base-scale {base_scale} must be between 1 and {MAX_BASE_SCALE} (or auto)"
            )));
        }
        let sp = DVec3::from_array(spacing);
        let (kind, principal, flip, eye_obj, dir_obj) = match camera.projection() {
            Projection::Parallel { .. } => {
                // Step 1 (parallel): the axis of the largest index-space view component.
                let d = camera.forward() / sp;
                let c = largest_axis(d, [true; 3]);
                (ProjectionKind::Parallel, c, d[c] < 0.0, None, d)
            }
            Projection::Perspective { .. } => {
                // Step 1 (perspective): among the axes whose slab the eye lies outside of,
                // the one of the largest component of the direction from eye to the centre.
                let e = camera.eye() / sp;
                let outside = [0, 1, 2].map(|a| e[a] < 0.0 || e[a] > (dims[a] - 1) as f64);
                if !outside.contains(&true) {
                    return Err(Error::InvalidSetting(format!(
                        "the eye {} lies inside the volume's box (or on its surface), which the \
                         shear-warp factorization cannot render; move the eye outside or use \
                         --engine raycast",
                        camera.eye()
                    )));
                }
                let centre = DVec3::new(
                    (dims[0] - 1) as f64 * 0.5,
                    (dims[1] - 1) as f64 * 0.5,
                    (dims[2] - 1) as f64 * 0.5,
                );
                let d = centre - e;
                let c = largest_axis(d, outside);
                (
                    ProjectionKind::Perspective,
                    c,
                    e[c] > (dims[c] - 1) as f64,
                    Some(e),
                    d,
                )
            }
        };
        let permutation = Permutation::new(principal, flip, dims);
        let ndims = permutation.permute(dims);
        let nspacing = permutation.permute(spacing);
        let scale = POS_ONE as f64;
        // Step 2: the shear (and scale) parameters, rounded once to fixed point.
        let (delta_q, g_q) = match eye_obj {
            None => {
                let d = permutation.normalized_from_object_dir(dir_obj);
                let g = [d.x / d.z, d.y / d.z];
                (0, g.map(|x| round_position(x * scale)))
            }
            Some(e_obj) => {
                let e = permutation.normalized_from_object(e_obj);
                let k0 = -e.z;
                debug_assert!(k0 > 0.0);
                let delta = 1.0 / k0;
                (
                    round_position(delta * scale),
                    [
                        round_position(-e.x * delta * scale),
                        round_position(-e.y * delta * scale),
                    ],
                )
            }
        };
        let mut f = Factorization {
            kind,
            permutation,
            dims: ndims,
            spacing: nspacing,
            delta_q,
            g_q,
            base_origin: [0, 0],
            base_size: [0, 0],
            base_scale: base_scale as i64,
            inside: [
                [0, (ndims[0] as i64 - 1) << POS_FRAC_BITS],
                [0, (ndims[1] as i64 - 1) << POS_FRAC_BITS],
                [0, ndims[2] as i64 - 1],
            ],
            segments: [[0; 2]; 3],
        };
        f.segments = f.inside;
        // Step 3: the base plane: the union of the projected first and last slices, rounded
        // out to whole pixels with one pixel of margin.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for k in [0, ndims[2] - 1] {
            for (i, j) in [
                (0, 0),
                (ndims[0] - 1, 0),
                (0, ndims[1] - 1),
                (ndims[0] - 1, ndims[1] - 1),
            ] {
                let uv = f.base_from_normalized(DVec3::new(i as f64, j as f64, k as f64));
                for a in 0..2 {
                    lo[a] = lo[a].min(uv[a]);
                    hi[a] = hi[a].max(uv[a]);
                }
            }
        }
        let origin = lo.map(|x| x.floor() as i64 - 1);
        let size = [0, 1].map(|a| (hi[a].ceil() as i64 + 1 - origin[a] + 1) as usize);
        if size[0].saturating_mul(size[1]) > MAX_BASE_PIXELS {
            return Err(Error::InvalidSetting(format!(
                "the base plane would be {}x{} pixels, more than the limit of {MAX_BASE_PIXELS}",
                size[0], size[1]
            )));
        }
        f.base_origin = origin;
        f.base_size = size;
        // Step 4: check that no position can overflow the fixed-point arithmetic.
        let umax = origin
            .iter()
            .zip(size)
            .map(|(&o, s)| (o.abs() + s as i64) as f64)
            .fold(0.0, f64::max);
        let kmax = ndims[2] as f64;
        let bound = umax * scale
            + kmax
                * (umax * delta_q.abs() as f64
                    + f.base_scale as f64 * g_q[0].abs().max(g_q[1].abs()) as f64);
        if bound.is_nan() || bound >= POS_LIMIT {
            return Err(Error::InvalidSetting(
                "the eye is too close to the volume's face for the fixed-point shear (k0 below \
                 about 1e-5 slices); move it back a little or use --engine raycast"
                    .into(),
            ));
        }
        Ok(f)
    }

    /// `k0`, the eye's distance from the base plane in slices (as rounded): infinite for parallel.
    pub fn k0(&self) -> f64 {
        if self.delta_q == 0 {
            f64::INFINITY
        } else {
            POS_ONE as f64 / self.delta_q as f64
        }
    }

    /// `M_k = 1 + k / k0` (Eq. 2) in position units: how many slice-`k` voxels one base-plane
    /// pixel spans per axis at base scale 1 (`M_k / S` at scale `S`).
    #[inline]
    pub fn magnification_q(&self, k: i64) -> i64 {
        POS_ONE + k * self.delta_q
    }

    /// The mip level of slice `k` (Eq. 6): `L = floor(log2 M_k)`, capped at `top`. Exact on
    /// the fixed-point `M_k`.
    #[inline]
    pub fn level_of_slice(&self, k: i64, top: u32) -> u32 {
        // A base pixel spans M_k / S voxels of slice k: floor(log2(floor(M_k / S))) is the
        // same integer, as the powers of two it is compared with are whole position units.
        let m = self.magnification_q(k) as u64 / self.base_scale as u64;
        let log2 = 63 - m.leading_zeros() as i64 - POS_FRAC_BITS as i64;
        (log2.max(0) as u32).min(top)
    }

    /// The normalized (level-0) position, in position units, of the sample that base-plane
    /// position `(u, v)` (integers) takes in slice `k`: the inverse of the shear-shrink `H`.
    /// `i = u + k (delta u + g_i)`: exact integer arithmetic (`docs/datapath.md`).
    #[inline]
    pub fn sample_position(&self, u: i64, v: i64, k: i64) -> [i64; 2] {
        [self.axis_position(u, 0, k), self.axis_position(v, 1, k)]
    }

    /// One coordinate of [`Factorization::sample_position`]: base position `p` on `axis`
    /// (0 for `u`, 1 for `v`) at slice `k`.
    /// With `S` rays per voxel, `p` is in `1/S` voxels: `floor((p (2^24 + k delta) + k S g) / S)`
    /// (the same integer as above for `S = 1`).
    #[inline]
    pub fn axis_position(&self, p: i64, axis: usize, k: i64) -> i64 {
        let s = self.base_scale;
        if s == 1 {
            (p << POS_FRAC_BITS) + k * (self.delta_q * p + self.g_q[axis])
        } else {
            (p * (POS_ONE + k * self.delta_q) + k * s * self.g_q[axis]).div_euclid(s)
        }
    }

    /// The edge rule on one coordinate: `x` lies on the box of voxel centres (or in the crop
    /// box) along `axis`.
    #[inline]
    pub fn position_inside(&self, axis: usize, x: i64) -> bool {
        (self.inside[axis][0]..=self.inside[axis][1]).contains(&x)
    }

    /// True when sample slice `k` lies in the crop box (every slice without one).
    #[inline]
    pub fn slice_inside(&self, k: i64) -> bool {
        (self.inside[2][0]..=self.inside[2][1]).contains(&k)
    }

    /// The same view with samples only inside `crop` (world units; world = index x spacing):
    /// along `i` and `j` the positions `[ceil(x0 / s 2^24), floor(x1 / s 2^24)]`, along `k`
    /// the slices whose voxel centres lie in `[z0, z1]`, each within the box of voxel centres.
    /// Refused when nothing of the volume is left.
    pub fn cropped(mut self, crop: Option<Crop>) -> Result<Factorization> {
        let Some(crop) = crop else {
            return Ok(self);
        };
        let (lo, hi) = (
            self.permutation.permute(crop.lo),
            self.permutation.permute(crop.hi),
        );
        for a in 0..2 {
            let top = (self.dims[a] as i64 - 1) << POS_FRAC_BITS;
            let unit = POS_ONE as f64 / self.spacing[a];
            // Clamped one past each end, so that a box beyond the volume stays empty.
            let l = (lo[a] * unit).ceil().clamp(0.0, top as f64 + 1.0) as i64;
            let h = (hi[a] * unit).floor().clamp(-1.0, top as f64) as i64;
            self.inside[a] = [l.max(self.inside[a][0]), h.min(self.inside[a][1])];
        }
        // Along k: the stored slices in [z0, z1], then in sample order.
        let n = self.dims[2] as i64;
        let s = self.spacing[2];
        let a = ((lo[2] / s).ceil().max(0.0).min(n as f64)) as i64;
        let b = ((hi[2] / s).floor().max(-1.0).min((n - 1) as f64)) as i64;
        self.inside[2] = if self.permutation.flip {
            [n - 1 - b, n - 1 - a]
        } else {
            [a, b]
        };
        self.segments = self.inside;
        if self.inside.iter().any(|r| r[0] > r[1]) {
            return Err(Error::InvalidSetting(format!(
                "the crop box {:?} .. {:?} leaves nothing of the volume, whose voxel centres \
                 span {:?}; give a box that overlaps it",
                crop.lo,
                crop.hi,
                self.permutation.inverse_permute(
                    [0, 1, 2].map(|x| (self.dims[x] as f64 - 1.0) * self.spacing[x])
                )
            )));
        }
        Ok(self)
    }

    /// The same view with samples only where `owned` says (a brick of the volume, in voxel
    /// indices of the object axes, `docs/bricks.md`): along `i` and `j` the positions
    /// `[lo 2^24, hi 2^24 - 1]`, along `k` the stored slices `lo ..= hi - 1` in sample order,
    /// each intersected with what is inside already (the box of voxel centres, or a crop).
    /// Bricks that tile the volume so partition its samples: every position lies in exactly
    /// one brick's half-open box. A brick may own nothing of a cropped view: its base plane is
    /// then empty. Refused when the box is empty or reaches beyond the volume.
    pub fn owned(mut self, owned: Option<VoxelBox>) -> Result<Factorization> {
        let Some(owned) = owned else {
            return Ok(self);
        };
        owned.check(
            self.permutation.inverse_permute(self.dims),
            "owned box (ShearWarpSettings::owned)",
        )?;
        let (lo, hi) = (
            self.permutation.permute(owned.lo).map(|x| x as i64),
            self.permutation.permute(owned.hi).map(|x| x as i64),
        );
        for a in 0..2 {
            let [l, h] = self.inside[a];
            self.inside[a] = [
                l.max(lo[a] << POS_FRAC_BITS),
                h.min((hi[a] << POS_FRAC_BITS) - 1),
            ];
        }
        let n = self.dims[2] as i64;
        let (a, b) = (lo[2], hi[2] - 1);
        let [l, h] = self.inside[2];
        let (a, b) = if self.permutation.flip {
            (n - 1 - b, n - 1 - a)
        } else {
            (a, b)
        };
        self.inside[2] = [l.max(a), h.min(b)];
        Ok(self)
    }

    /// True when samples outside `inside` start segments to samples in it: an owned brick.
    pub fn segments_reach_out(&self) -> bool {
        self.segments != self.inside
    }

    /// This factorization with `inside` widened to [`Factorization::segments`]: where the
    /// samples that start segments exist.
    pub fn segments_factorization(&self) -> Factorization {
        Factorization {
            inside: self.segments,
            ..self.clone()
        }
    }

    /// The edge rule (`docs/datapath.md` §5): the sample of `(u, v)` at slice `k` exists only on
    /// the box of voxel centres, where the field does.
    #[inline]
    pub fn sample_inside(&self, u: i64, v: i64, k: i64) -> bool {
        let s = self.base_scale;
        if !self.slice_inside(k) {
            return false;
        }
        if s == 1 {
            let [x, y] = self.sample_position(u, v, k);
            return self.position_inside(0, x) && self.position_inside(1, y);
        }
        // floor(n / S) on [lo, hi] exactly when n is on [S lo, S (hi + 1) - 1]: no division.
        let inside = |p: i64, axis: usize| {
            let n = p * (POS_ONE + k * self.delta_q) + k * s * self.g_q[axis];
            let [lo, hi] = self.inside[axis];
            (lo * s..=(hi + 1) * s - 1).contains(&n)
        };
        inside(u, 0) && inside(v, 1)
    }

    /// The normalized (level-0) position, in position units, of the ray through base-plane
    /// position `(u, v)` at depth `depth2 / 2` slices: `i = u + (depth2 / 2) (delta u + g_i)`,
    /// floored to a position unit. Depths are given doubled so that the centre of a level-`L`
    /// slice `s`, at level-0 depth `D s + (D - 1)/2`, is an integer `depth2 = 2 D s + D - 1`.
    /// For whole depths it equals [`Factorization::sample_position`] exactly.
    #[cfg(test)]
    #[inline]
    pub fn ray_position(&self, u: i64, v: i64, depth2: i64) -> [i64; 2] {
        [
            self.ray_axis_position(u, 0, depth2),
            self.ray_axis_position(v, 1, depth2),
        ]
    }

    /// One coordinate of [`Factorization::ray_position`]: base position `p` on `axis` (0 for
    /// `u`, 1 for `v`) at depth `depth2 / 2`.
    /// With `S` rays per voxel, `floor((p (2^25 + depth2 delta) + depth2 S g) / 2S)`: see
    /// [`Factorization::ray_numerator`].
    #[cfg(test)]
    #[inline]
    pub fn ray_axis_position(&self, p: i64, axis: usize, depth2: i64) -> i64 {
        self.ray_from_numerator(self.ray_numerator(p, axis, depth2))
    }

    /// The position of ray numerator `n` ([`Factorization::ray_numerator`]): `floor(n / 2S)`.
    #[inline]
    pub fn ray_from_numerator(&self, n: i64) -> i64 {
        if self.base_scale == 1 {
            n >> 1
        } else {
            n.div_euclid(2 * self.base_scale)
        }
    }

    /// `2 S` times the position of [`Factorization::ray_axis_position`] before it is floored:
    /// `p (2^25 + depth2 delta) + depth2 S g`, affine in `p` with slope
    /// [`Factorization::ray_numerator_step`], so a walk along a row adds a constant (the DDA).
    #[inline]
    pub fn ray_numerator(&self, p: i64, axis: usize, depth2: i64) -> i64 {
        p * self.ray_numerator_step(depth2) + depth2 * self.base_scale * self.g_q[axis]
    }

    /// [`Factorization::ray_axis_position`] of base positions `p0, p0 + 1, ...` on `axis` at
    /// depth `depth2 / 2`, by a DDA on the numerator: the quotient and remainder of
    /// `floor(n / 2S)` advance by those of the constant step, the same integers as one
    /// division each.
    pub fn ray_axis_positions(
        &self,
        p0: i64,
        axis: usize,
        depth2: i64,
    ) -> impl Iterator<Item = i64> + use<> {
        let d = 2 * self.base_scale;
        let n0 = self.ray_numerator(p0, axis, depth2);
        let step = self.ray_numerator_step(depth2);
        let (mut q, mut r) = (n0.div_euclid(d), n0.rem_euclid(d));
        let (dq, dr) = (step.div_euclid(d), step.rem_euclid(d));
        std::iter::from_fn(move || {
            let x = q;
            (q, r) = (q + dq, r + dr);
            if r >= d {
                (q, r) = (q + 1, r - d);
            }
            Some(x)
        })
    }

    /// The step of [`Factorization::ray_numerator`] from one base position to the next.
    #[inline]
    pub fn ray_numerator_step(&self, depth2: i64) -> i64 {
        (2 << POS_FRAC_BITS) + depth2 * self.delta_q
    }

    /// A base-plane position (in `1/S` voxels) in voxels of slice 0.
    #[inline]
    pub fn base_voxels(&self, p: f64) -> f64 {
        p / self.base_scale as f64
    }

    /// Base-plane pixel `(a, b)` as base-plane position `(u, v)`.
    #[inline]
    pub fn base_position(&self, a: usize, b: usize) -> (i64, i64) {
        (
            a as i64 + self.base_origin[0],
            b as i64 + self.base_origin[1],
        )
    }

    /// The shear-shrink `H`: the base-plane position `(u, v)`, in `1/S` voxels, onto which the
    /// normalized point `q` projects (with the rounded parameters).
    pub fn base_from_normalized(&self, q: DVec3) -> [f64; 2] {
        let s = POS_ONE as f64;
        let (delta, g) = (self.delta_q as f64 / s, self.g_q.map(|x| x as f64 / s));
        let m = 1.0 + q.z * delta;
        let scale = self.base_scale as f64;
        [
            (q.x - q.z * g[0]) / m * scale,
            (q.y - q.z * g[1]) / m * scale,
        ]
    }

    /// The normalized direction, per slice, of the ray through base-plane position `(u, v)`
    /// (in `1/S` voxels).
    pub fn ray_step(&self, u: f64, v: f64) -> DVec3 {
        let s = POS_ONE as f64;
        let delta = self.delta_q as f64 / s;
        let (u, v) = (self.base_voxels(u), self.base_voxels(v));
        DVec3::new(
            delta * u + self.g_q[0] as f64 / s,
            delta * v + self.g_q[1] as f64 / s,
            1.0,
        )
    }

    /// World length of one slice step of the ray through `(u, v)`; opacity is corrected by it:
    /// `sqrt((x^2 + y^2) + z^2)` with `x` and `y` from [`Factorization::step_square`] and `z`
    /// the slice spacing, in that order.
    pub fn step_length(&self, u: f64, v: f64) -> f64 {
        self.step_length_from(self.step_square(0, u), self.step_square(1, v))
    }

    /// The square of the world length along in-slice axis `axis` (0 for `u`, 1 for `v`) of one
    /// slice step of the ray through base position `p`: it depends on that coordinate alone,
    /// so engines may tabulate it per column and per row.
    #[inline]
    pub fn step_square(&self, axis: usize, p: f64) -> f64 {
        let s = POS_ONE as f64;
        let p = self.base_voxels(p);
        let d = self.delta_q as f64 / s * p + self.g_q[axis] as f64 / s;
        let x = d * self.spacing[axis];
        x * x
    }

    /// [`Factorization::step_length`] from its two squares.
    #[inline]
    pub fn step_length_from(&self, x2: f64, y2: f64) -> f64 {
        let z = self.spacing[2];
        ((x2 + y2) + z * z).sqrt()
    }

    /// The world-space point of normalized point `q`.
    #[allow(dead_code)] // no caller in the crate or its tests
    pub fn world_from_normalized(&self, q: DVec3) -> DVec3 {
        self.permutation.object_from_normalized(q)
            * DVec3::from_array(self.permutation.inverse_permute(self.spacing))
    }
}

impl Permutation {
    /// The inverse of [`Permutation::permute`]: normalized order back to object order.
    pub fn inverse_permute<T: Copy + Default>(&self, v: [T; 3]) -> [T; 3] {
        let mut out = [T::default(); 3];
        for a in 0..3 {
            out[self.axes[a]] = v[a];
        }
        out
    }
}

fn largest_axis(d: DVec3, allowed: [bool; 3]) -> usize {
    // Ties go to the lower axis, the same on every machine.
    let mut best = usize::MAX;
    for a in 0..3 {
        if allowed[a] && (best == usize::MAX || d[a].abs() > d[best].abs()) {
            best = a;
        }
    }
    best
}

fn round_position(x: f64) -> i64 {
    // Saturate: an out-of-range parameter is caught by the overflow check.
    x.round().clamp(-POS_LIMIT, POS_LIMIT) as i64
}

/// How many base-plane rays per voxel a render casts (`--base-scale S|auto`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaseScale {
    /// `auto_base_scale`: the base plane matched to the image.
    Auto,
    /// `S` rays per voxel along each in-slice axis at slice 0 (1 is the paper's base plane).
    Fixed(u32),
}

impl BaseScale {
    /// Parses `auto` or an integer `1 ..= MAX_BASE_SCALE`.
    pub fn parse(s: &str) -> Result<BaseScale> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(BaseScale::Auto);
        }
        match s.parse::<u32>() {
            Ok(n) if (1..=MAX_BASE_SCALE).contains(&n) => Ok(BaseScale::Fixed(n)),
            _ => Err(Error::InvalidSetting(format!(
                "--base-scale {s:?}: say auto or a whole number of rays per voxel from 1 to \
                 {MAX_BASE_SCALE}"
            ))),
        }
    }

    /// The scale for `camera`'s view of a volume of `dims` and `spacing`.
    pub fn resolve(self, dims: [usize; 3], spacing: [f64; 3], camera: &Camera) -> Result<u32> {
        match self {
            BaseScale::Fixed(s) => Ok(s),
            BaseScale::Auto => auto_base_scale(dims, spacing, camera),
        }
    }

    /// `auto` or the number, as `--base-scale` takes it.
    pub fn name(self) -> String {
        match self {
            BaseScale::Auto => "auto".into(),
            BaseScale::Fixed(s) => s.to_string(),
        }
    }
}

/// The largest scale `auto` picks.
pub const AUTO_BASE_SCALE_CAP: u32 = 4;
/// The most base-plane pixels `auto` lets a raised scale make (4096²).
pub const AUTO_BASE_PIXELS: usize = 1 << 24;

/// The smallest scale `S` for which a base-plane pixel, at the depth of the volume's centre,
/// is no larger than an image pixel there: `S = ceil(M_c h / p)` with `M_c = 1 + k_c / k0` the
/// magnification at the centre slice `k_c`, `h` the larger in-slice voxel spacing and `p` the
/// image pixel's size at the centre (world units), capped at [`AUTO_BASE_SCALE_CAP`] and
/// lowered while the base plane would exceed [`AUTO_BASE_PIXELS`]. A view that magnifies
/// the volume less than one image pixel per voxel keeps 1.
pub fn auto_base_scale(dims: [usize; 3], spacing: [f64; 3], camera: &Camera) -> Result<u32> {
    let f = Factorization::new(dims, spacing, camera)?;
    let kc = (f.dims[2] as f64 - 1.0) * 0.5;
    let magnification = 1.0 + kc / f.k0();
    let voxel = f.spacing[0].max(f.spacing[1]);
    let centre =
        DVec3::from_array(dims.map(|n| (n as f64 - 1.0) * 0.5)) * DVec3::from_array(spacing);
    let pixel = match camera.projection() {
        Projection::Perspective { fov_deg } => {
            let distance = (centre - camera.eye()).dot(camera.forward());
            2.0 * distance * (fov_deg.to_radians() * 0.5).tan() / camera.height() as f64
        }
        Projection::Parallel { scale } => 2.0 * scale / camera.height() as f64,
    };
    let wanted = magnification * voxel / pixel;
    if !wanted.is_finite() || wanted <= 1.0 {
        return Ok(1);
    }
    // (1e-9: a ratio of exactly 2 that rounding made 2.0000000001 stays 2.)
    let mut s = ((wanted - 1e-9).ceil() as u32).clamp(1, AUTO_BASE_SCALE_CAP);
    let [bw, bh] = f.base_size;
    while s > 1 && bw * bh * (s * s) as usize > AUTO_BASE_PIXELS {
        s -= 1;
    }
    Ok(s)
}
