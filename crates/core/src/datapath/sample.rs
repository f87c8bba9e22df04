//! The datapath of one shear-warp sample (§4.1-4.5, `docs/datapath.md`): weight table, level
//! geometry (scale-up), footprints, the in-slice partial sum and the k pass, and the
//! classification table. Every engine computes exactly these numbers: the object-order engine
//! (`shearwarp`) for whole rows at a time, the emulator (`emulator`) cycle by cycle, and the
//! ray-order oracle (`oracle`) one sample at a time.

#[cfg(test)]
use crate::data::pyramid::LevelField;
use crate::datapath::arith::{Arithmetic, WeightRow};
use crate::datapath::classify::{Classifier, SubSteps};
use crate::datapath::kernel::Kernel;
#[cfg(test)]
use crate::datapath::kernel::MAX_TAPS;
use crate::geometry::shear::{Factorization, POS_FRAC_BITS, POS_ONE};

/// Bits of the kernel phase that index the weight table: phases are rounded to the nearest
/// `1 / 2^PHASE_BITS` of a voxel.
pub const PHASE_BITS: u32 = 10;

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

    /// The rows of the table, for engines that precompute per-column weights.
    pub fn rows(&self) -> &[WeightRow<W>] {
        &self.rows
    }

    /// The row index (phase step) and first tap of level position `x`: [`WeightTable::footprint`]
    /// as an index.
    #[inline]
    pub fn footprint_index(&self, x: i64) -> (i64, usize) {
        let t = x - ((self.taps as i64) << (POS_FRAC_BITS - 1));
        let first = (t >> POS_FRAC_BITS) + 1;
        let frac = t & (POS_ONE - 1);
        let shift = POS_FRAC_BITS - PHASE_BITS;
        ((first), ((frac + (1 << (shift - 1))) >> shift) as usize)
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
#[cfg(test)]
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
#[cfg(test)]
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

/// The opacity exponents `(full, half)` of the ray through `(u, v)` of `f`: its world step
/// length per slice over the unit length, and half of it for the first and last slices. The
/// emulator and the oracle take them from here, so that their opacities agree bit for bit.
pub fn step_exponents(
    f: &Factorization,
    classifier: &Classifier,
    steps: &SubSteps,
    u: i64,
    v: i64,
) -> (f32, f32) {
    steps.exponents(classifier, f.step_length(u as f64, v as f64))
}
