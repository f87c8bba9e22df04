//! The shear-warp renderer as a direct computation (§3, §4.1-4.5): what the pipelines compute,
//! written plainly. The emulator (`pipeline`) must reproduce its base-plane image bit for bit.
//!
//! For every base-plane pixel `(u, v)` and every slice `k` front to back:
//!
//! 1. the sample position in slice `k`, `i = u + k (delta u + g_i)` (inverse shear-shrink,
//!    Eq. 2), in fixed point ([`Factorization::sample_position`]);
//! 2. the mip level `L = floor(log2 M_k)` (Eq. 6) and the scale-up position
//!    `(x - (D - 1)/2) / D` on all three axes;
//! 3. the taps and phases of the kernel on each axis, the weights from the phase table;
//! 4. the separable convolution (Eq. 4): at each level slice the i and j passes at the ray's
//!    own position in that slice ([`slice_partial`]), then the k pass over those slices;
//! 5. classification and compositing with the step length of the pixel's ray.
//!
//! `docs/datapath.md` fixes every number of this: position bits, rounding, order of sums,
//! edge rule.

use std::sync::OnceLock;

use rayon::prelude::*;

use crate::arith::{Arith, Arithmetic, FixedArith, FloatArith, WeightRow};
use crate::camera::Camera;
use crate::classify::{slice_exponent, Classifier};
use crate::kernel::{Kernel, MAX_TAPS};
use crate::output::Image;
use crate::pyramid::Pyramid;
use crate::shear::{Factorization, POS_FRAC_BITS, POS_ONE};
use crate::transfer::TransferFunction;
use crate::warp::{BaseImage, Warp};
use crate::Result;

/// Bits of the kernel phase that index the weight table: phases are rounded to the nearest
/// `1 / 2^PHASE_BITS` of a voxel.
pub const PHASE_BITS: u32 = 10;

/// Settings of the shear-warp engine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShearWarpSettings {
    pub kernel: Kernel,
    /// Sample deep slices from coarser mip levels (Eq. 2, 6).
    pub mip: bool,
    /// The datapath's arithmetic (`f32` or fixed point).
    pub arith: Arith,
    /// Classify by the transfer function itself (`f64`, `powf`) instead of the table: the
    /// reference that measures the table's error, on the scalar path only.
    pub exact_classification: bool,
}

impl Default for ShearWarpSettings {
    fn default() -> Self {
        ShearWarpSettings {
            kernel: Kernel::Lagrange2,
            mip: true,
            arith: Arith::F32,
            exact_classification: false,
        }
    }
}

/// What a shear-warp render counted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShearWarpCounts {
    pub samples: u64,
    /// In-slice partial sums (i and j passes) computed: each reused by the k passes of the
    /// sample slices that share it.
    pub slice_partials: u64,
    pub voxel_reads: u64,
    pub base_size: [usize; 2],
    pub base_rows_composited: u64,
    pub principal_axis: usize,
    pub levels_used: Vec<u32>,
    pub levels_built: Vec<u32>,
    pub pyramid_overhead_bytes: u64,
}

/// The kernel's weights at every phase step `0, 1/2^P, ..., 1` (the last entry serves phases
/// that round up to a whole voxel), in the datapath's arithmetic.
#[derive(Clone, Debug)]
pub struct WeightTable<W> {
    taps: usize,
    rows: Vec<WeightRow<W>>,
}

impl<W: Copy> WeightTable<W> {
    pub fn new<A: Arithmetic<W = W>>(kernel: Kernel, arith: &A) -> WeightTable<W> {
        let steps = 1usize << PHASE_BITS;
        WeightTable {
            taps: kernel.taps(),
            rows: (0..=steps)
                .map(|n| arith.weight_row(&kernel.weights(n as f64 / steps as f64)))
                .collect(),
        }
    }

    /// The taps per axis, `M`.
    pub fn taps(&self) -> usize {
        self.taps
    }

    /// The first tap and the weights for a level position `x` (position units): with
    /// `t = x - M/2`, the first tap is `floor(t) + 1` and the phase `t - floor(t)`, rounded
    /// to the table's step.
    #[inline]
    pub fn footprint(&self, x: i64) -> (i64, &WeightRow<W>) {
        let t = x - ((self.taps as i64) << (POS_FRAC_BITS - 1));
        let first = (t >> POS_FRAC_BITS) + 1;
        let frac = t & (POS_ONE - 1);
        let shift = POS_FRAC_BITS - PHASE_BITS;
        let index = (frac + (1 << (shift - 1))) >> shift;
        (first, &self.rows[index as usize])
    }
}

/// A mip level's voxels as datapath values, made on first use in a render.
pub struct LevelFields<'a, A: Arithmetic> {
    pyramid: &'a Pyramid,
    arith: &'a A,
    fields: Vec<OnceLock<LevelField<A::V>>>,
}

/// One level's voxels in normalized order: `values[i + n_i (j + n_j k)]`.
pub struct LevelField<V> {
    pub dims: [usize; 3],
    pub values: Vec<V>,
}

impl<'a, A: Arithmetic> LevelFields<'a, A> {
    pub fn new(pyramid: &'a Pyramid, arith: &'a A) -> LevelFields<'a, A> {
        LevelFields {
            pyramid,
            arith,
            fields: (0..=pyramid.top_level()).map(|_| OnceLock::new()).collect(),
        }
    }

    /// Level `l` permuted into the normalized axes of `f`.
    pub fn get(&self, l: u32, f: &Factorization) -> &LevelField<A::V> {
        self.fields[l as usize].get_or_init(|| {
            let vol = self.pyramid.level(l);
            let odims = vol.dims();
            let ndims = f.permutation.permute(odims);
            let data = vol.data();
            let mut values = Vec::with_capacity(vol.len());
            let axes = f.permutation.axes;
            let mut p = [0usize; 3];
            for k in 0..ndims[2] {
                let kk = if f.permutation.flip {
                    ndims[2] - 1 - k
                } else {
                    k
                };
                for j in 0..ndims[1] {
                    for i in 0..ndims[0] {
                        p[axes[0]] = i;
                        p[axes[1]] = j;
                        p[axes[2]] = kk;
                        values.push(
                            self.arith
                                .voxel(data.get_f32(p[0] + odims[0] * (p[1] + odims[1] * p[2]))),
                        );
                    }
                }
            }
            LevelField {
                dims: ndims,
                values,
            }
        })
    }
}

/// The geometry of mip level `L` in normalized axes: `D = 2^L`, its dims, and the scale-up
/// map from level-0 positions.
#[derive(Clone, Copy, Debug)]
pub struct LevelGeometry {
    pub level: u32,
    pub dims: [usize; 3],
    /// `(D - 1)/2` in position units: the level-0 position of level voxel 0's centre.
    half: i64,
    /// Where level slice 0 sits along `k`, in level-0 voxels: 0, or `n_k - D n'_k` when `k`
    /// is flipped (the level's blocks are aligned to the object's far side then, and an axis
    /// that `D` does not divide leaves the flipped level that much off).
    k_offset: i64,
}

impl LevelGeometry {
    /// Level `level` of `f`'s view, with normalized level dims `dims`.
    pub fn new(f: &Factorization, level: u32, dims: [usize; 3]) -> LevelGeometry {
        let d = 1i64 << level;
        let k_offset = if f.permutation.flip {
            f.dims[2] as i64 - d * dims[2] as i64
        } else {
            0
        };
        LevelGeometry {
            level,
            dims,
            half: (d - 1) << (POS_FRAC_BITS - 1),
            k_offset,
        }
    }

    /// Scale-up (§4.2): the level position of level-0 position `p` on `axis`,
    /// `(p - (D - 1)/2) / D` floored to a position unit, clamped to the level's box of voxel
    /// centres (the edge rule: `docs/datapath.md`).
    #[inline]
    pub fn scale_up(&self, p: i64, axis: usize) -> i64 {
        let offset = if axis == 2 {
            self.k_offset << POS_FRAC_BITS
        } else {
            0
        };
        ((p - self.half - offset) >> self.level)
            .clamp(0, (self.dims[axis] as i64 - 1) << POS_FRAC_BITS)
    }

    /// `2 x` the level-0 depth of the centre of level slice `s`: `2 (D s + (D - 1)/2 + offset)`.
    #[inline]
    pub fn slice_depth2(&self, s: i64) -> i64 {
        let d = 1i64 << self.level;
        2 * d * s + d - 1 + 2 * self.k_offset
    }
}

/// The in-slice part of the convolution (Eq. 4, the i and j passes) for the ray through
/// base-plane position `(u, v)` in level slice `s`: `b = sum_m w_m sum_l w_l v(fi+l, fj+m, s)`
/// with the weights of the ray's own position in that slice.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn slice_partial<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    table: &WeightTable<A::W>,
    field: &LevelField<A::V>,
    geometry: &LevelGeometry,
    u: i64,
    v: i64,
    s: usize,
) -> A::V {
    // Step 1: the ray's position at the depth of the slice's centre, then scale-up.
    let [x, y] = f.ray_position(u, v, geometry.slice_depth2(s as i64));
    let (fi, wi) = table.footprint(geometry.scale_up(x, 0));
    let (fj, wj) = table.footprint(geometry.scale_up(y, 1));
    // Step 2: the i pass for every tap row, then the j pass, clamping taps to the edge.
    let [ni, nj, _] = field.dims.map(|n| n as i64);
    let base = field.dims[0] * field.dims[1] * s;
    let m = table.taps();
    let mut a = [A::V::default(); MAX_TAPS];
    for (mm, am) in a[..m].iter_mut().enumerate() {
        let j = (fj + mm as i64).clamp(0, nj - 1) as usize;
        let row = base + field.dims[0] * j;
        let mut taps = [A::V::default(); MAX_TAPS];
        for (l, t) in taps[..m].iter_mut().enumerate() {
            *t = field.values[row + (fi + l as i64).clamp(0, ni - 1) as usize];
        }
        *am = arith.dot(wi.as_slice(), &taps[..m]);
    }
    arith.dot(wj.as_slice(), &a[..m])
}

/// The first level slice and the weights of the k pass for sample slice `k` at `geometry`'s
/// level.
#[inline]
pub fn slice_footprint<'t, W: Copy>(
    table: &'t WeightTable<W>,
    geometry: &LevelGeometry,
    k: i64,
) -> (i64, &'t WeightRow<W>) {
    table.footprint(geometry.scale_up(k << POS_FRAC_BITS, 2))
}

/// The sample of the ray through base-plane position `(u, v)` at sample slice `k`, or `None`
/// when the ray lies outside the box of voxel centres there: Steps 1-4 of the module's
/// algorithm. `partial(s)` supplies [`slice_partial`] for level slice `s` (so callers can
/// reuse it across sample slices: it is a pure function of `(u, v, level, s)`).
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn sample_at<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    table: &WeightTable<A::W>,
    geometry: &LevelGeometry,
    u: i64,
    v: i64,
    k: i64,
    mut partial: impl FnMut(usize) -> A::V,
) -> Option<A::V> {
    // Step 1: the edge rule on the level-0 sample position.
    if !f.sample_inside(u, v, k) {
        return None;
    }
    // Step 2: the k pass over the level slices, each from its in-slice partial sum.
    let (fk, wk) = slice_footprint(table, geometry, k);
    let nk = geometry.dims[2] as i64;
    let mut b = [A::V::default(); MAX_TAPS];
    for (n, bn) in b[..wk.len].iter_mut().enumerate() {
        *bn = partial((fk + n as i64).clamp(0, nk - 1) as usize);
    }
    Some(arith.dot(wk.as_slice(), &b[..wk.len]))
}

/// The classification table of a render of `pyramid` with `kernel`: the transfer function
/// tabulated over the data's value range widened by the kernel's overshoot. Both engines take
/// their table from here.
pub fn classifier_for(
    tf: &TransferFunction,
    pyramid: &Pyramid,
    settings: &ShearWarpSettings,
) -> Classifier {
    let c = Classifier::new(
        tf,
        pyramid.base().value_range(),
        settings.kernel.overshoot(),
    );
    if settings.exact_classification {
        c.into_exact()
    } else {
        c
    }
}

/// A few recent in-slice partial sums of one ray, keyed by (level, slice).
struct PartialCache<V> {
    entries: [(u32, usize, V); 2 * MAX_TAPS],
    next: usize,
}

impl<V: Copy + Default> PartialCache<V> {
    fn new() -> PartialCache<V> {
        PartialCache {
            entries: [(u32::MAX, 0, V::default()); 2 * MAX_TAPS],
            next: 0,
        }
    }

    #[inline]
    fn get(&mut self, level: u32, s: usize, compute: impl FnOnce() -> V) -> V {
        if let Some(e) = self.entries.iter().find(|e| e.0 == level && e.1 == s) {
            return e.2;
        }
        let b = compute();
        self.entries[self.next] = (level, s, b);
        self.next = (self.next + 1) % self.entries.len();
        b
    }
}

/// The base-plane image of a view: every needed pixel composited over every slice, front to
/// back. `needed[b]` gives the columns of base row `b` that the warp reads.
pub fn composite_base_plane<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    pyramid: &Pyramid,
    tf: &TransferFunction,
    settings: &ShearWarpSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> (BaseImage, ShearWarpCounts) {
    let [bw, bh] = f.base_size;
    let table = WeightTable::new(settings.kernel, arith);
    let classifier = classifier_for(tf, pyramid, settings);
    let fields = LevelFields::new(pyramid, arith);
    let top = if settings.mip { pyramid.top_level() } else { 0 };
    let nk = f.dims[2] as i64;
    let levels: Vec<u32> = (0..nk).map(|k| f.level_of_slice(k, top)).collect();
    let mut levels_used = levels.clone();
    levels_used.dedup();
    // Build the levels the view needs up front, so that rendering threads only read them.
    let geometries: Vec<LevelGeometry> = (0..=top)
        .map(|l| LevelGeometry::new(f, l, f.permutation.permute(pyramid.level_dims(l))))
        .collect();
    for &l in &levels_used {
        fields.get(l, f);
    }
    let mut base = BaseImage::new(bw, bh);
    let taps2 = (table.taps() as u64).pow(2);
    let rows: Vec<(u64, u64)> = base
        .pixels
        .par_chunks_mut(bw)
        .enumerate()
        .map(|(b, row)| {
            let Some((lo, hi)) = needed[b] else {
                progress(1, bh as u64);
                return (0, 0);
            };
            let (mut samples, mut partials) = (0u64, 0u64);
            for (a, out) in row.iter_mut().enumerate().take(hi + 1).skip(lo) {
                let (u, v) = f.base_position(a, b);
                let (r_full, r_half) = f.step_exponents(&classifier, u, v);
                let mut pixel = arith.new_pixel();
                let mut cache = PartialCache::new();
                for k in 0..nk {
                    let level = levels[k as usize];
                    let field = fields.get(level, f);
                    let geometry = &geometries[level as usize];
                    let partial = |s: usize| {
                        cache.get(level, s, || {
                            partials += 1;
                            slice_partial(arith, f, &table, field, geometry, u, v, s)
                        })
                    };
                    let Some(s) = sample_at(arith, f, &table, geometry, u, v, k, partial) else {
                        continue;
                    };
                    samples += 1;
                    let r = slice_exponent(k, nk, r_full, r_half);
                    arith.composite(&mut pixel, &classifier, s, r);
                    if arith.is_opaque(&pixel) {
                        break;
                    }
                }
                *out = arith.rgba(&pixel);
            }
            progress(1, bh as u64);
            (samples, partials)
        })
        .collect();
    let samples: u64 = rows.iter().map(|r| r.0).sum();
    let partials: u64 = rows.iter().map(|r| r.1).sum();
    let counts = ShearWarpCounts {
        samples,
        slice_partials: partials,
        voxel_reads: partials * taps2,
        base_size: f.base_size,
        base_rows_composited: needed.iter().filter(|r| r.is_some()).count() as u64,
        principal_axis: f.permutation.axes[2],
        levels_used,
        levels_built: pyramid.levels_built(),
        pyramid_overhead_bytes: pyramid.overhead_bytes(),
    };
    (base, counts)
}

/// Renders with the shear-warp engine: factor, composite the base plane, warp.
pub fn render(
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    settings: &ShearWarpSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, ShearWarpCounts)> {
    let volume = pyramid.base();
    let f = Factorization::new(volume.dims(), volume.spacing(), camera)?;
    let warp = Warp::new(&f, camera);
    let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
    let (base, counts) = match settings.arith {
        Arith::F32 => {
            composite_base_plane(&FloatArith, &f, pyramid, tf, settings, &needed, progress)
        }
        Arith::Fixed(format) => {
            let arith = FixedArith::new(format);
            composite_base_plane(&arith, &f, pyramid, tf, settings, &needed, progress)
        }
    };
    Ok((warp.warp(&base), counts))
}
