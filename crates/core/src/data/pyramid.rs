//! The 3D mip pyramid of §4.5: the multi-resolution datasets that keep the convolution at `M` taps
//! per axis at every depth (level selection, Eq. 6).
//!
//! Level 0 is the volume itself. Level `L + 1` halves each axis of level `L`: an axis of `n` voxels
//! becomes `ceil(n / 2)` (an axis of 1 stays 1), and each voxel is the mean of its 2x2x2 block of
//! parents. Level-`L` voxel `i'` therefore stands for the level-0 voxels `D i' .. D i' + D - 1`,
//! `D = 2^L`, and its centre sits at level-0 position `D i' + (D - 1)/2` ([`level_position`]).
//!
//! # The averaging rule
//!
//! The parents of voxel `(i', j', k')` are `(2i' + a, 2j' + b, 2k' + c)`, `a, b, c` in `{0, 1}`.
//! On an odd axis the last voxel has one parent only; the missing one is the edge voxel repeated
//! (the index is clamped to `n - 1`), so the edge voxel counts twice and the mean never reaches
//! outside the volume. On an axis of 1 both parents are that voxel.
//!
//! The arithmetic is the paper's "seven additions and a shift", in one fixed order:
//!
//! ```text
//! sum = ((v000 + v100) + (v010 + v110)) + ((v001 + v101) + (v011 + v111))     (v_abc)
//! ```
//!
//! * integer types (`u8`, `u16`, `i16`) add in `i32` (no overflow: `8 * 65535` fits) and take
//!   `(sum + 4) >> 3`, an arithmetic shift: the mean rounded half up, for negative `i16` too. The
//!   result lies between the smallest and largest parent, so it fits the type;
//! * `f32` adds in `f32` in the same order, then multiplies by `0.125`. Only when that overflows
//!   (parents near `f32::MAX`) are the parents scaled by `0.125` first, which is exact there.
//!
//! Every level keeps the voxel type of the base, and the spacing of level `L` is the base spacing
//! times `2^L`. The memory of levels `1 ..= top` for a `V^3` cube is `(V^3 - 1)/7` voxels for `V` a
//! power of two: below the paper's `V^3 / 7`.

use crate::{Volume, VoxelData};
use std::sync::{Arc, OnceLock};

/// One level's voxels in an engine's normalized axes, as its datapath values:
/// `values[i + n_i (j + n_j k)]`. The datapath reads a level through it, whoever filled it.
pub struct LevelField<V> {
    /// `(n_i, n_j, n_k)` in the normalized axes.
    pub dims: [usize; 3],
    /// The voxels, `i` fastest.
    pub values: Vec<V>,
}

/// The level-`level` position of level-0 position `x0`: `(x0 - (D - 1)/2) / D`, `D = 2^level`
/// (the scale-up coordinates of §4.2; `docs/datapath.md`, the level positions). It maps the centre of a
/// level-`L` voxel, `D i' + (D - 1)/2`, to `i'`.
pub fn level_position(x0: f64, level: u32) -> f64 {
    let d = (level as f64).exp2();
    (x0 - (d - 1.0) * 0.5) / d
}

/// The resolution level of Eq. 6, `L = floor(log2 M)`, for a convolution area `M` (Eq. 2); `M`
/// below 1 (or NaN) selects level 0.
pub fn level_for_area(m: f64) -> u32 {
    if m >= 1.0 {
        m.log2().floor() as u32
    } else {
        0
    }
}

/// A volume and its mip levels, each built on first use from the level below.
///
/// `Pyramid` is `Sync`: rendering threads may call [`Pyramid::level`] concurrently; a level is
/// built once, by the first thread to ask, while the others wait for it.
#[derive(Debug)]
pub struct Pyramid {
    base: Arc<Volume>,
    /// `levels[L - 1]` holds level `L`, for `L` in `1 ..= top_level`.
    levels: Vec<OnceLock<Volume>>,
}

/// The dimensions of level `level` of a volume of `dims` voxels, `ceil(n / 2^level)` per axis.
pub fn level_dims_of(dims: [usize; 3], level: u32) -> [usize; 3] {
    dims_at(dims, level)
}

/// The top level of a pyramid over a volume of `dims` voxels ([`Pyramid::top_level`]).
pub fn top_level_for(dims: [usize; 3]) -> u32 {
    top_level_of(dims)
}

/// `ceil(n / 2^level)` per axis.
fn dims_at(dims: [usize; 3], level: u32) -> [usize; 3] {
    dims.map(|n| {
        if level >= usize::BITS {
            1
        } else {
            n.div_ceil(1usize << level)
        }
    })
}

impl Pyramid {
    /// A pyramid over `base`; builds nothing.
    pub fn new(base: Arc<Volume>) -> Pyramid {
        let top = top_level_of(base.dims());
        Pyramid {
            base,
            levels: (0..top).map(|_| OnceLock::new()).collect(),
        }
    }

    /// The volume, level 0.
    pub fn base(&self) -> &Arc<Volume> {
        &self.base
    }

    /// The coarsest level, where every axis is 1 voxel (0 for a 1x1x1 volume).
    pub fn top_level(&self) -> u32 {
        self.levels.len() as u32
    }

    /// Level `l`, building it (and any level below it not yet built) on first use. Level 0 is the
    /// base.
    ///
    /// Panics when `l > top_level()`: asking for a level that does not exist is a programming
    /// error (clamp with [`Pyramid::top_level`]).
    pub fn level(&self, l: u32) -> &Volume {
        assert!(
            l <= self.top_level(),
            "mip level {l} asked of a pyramid whose top level is {}",
            self.top_level()
        );
        if l == 0 {
            return &self.base;
        }
        self.levels[l as usize - 1].get_or_init(|| downsample(self.level(l - 1)))
    }

    /// The levels `>= 1` built so far, ascending (level 0, the base, is not listed).
    pub fn levels_built(&self) -> Vec<u32> {
        (1..=self.top_level())
            .filter(|&l| self.levels[l as usize - 1].get().is_some())
            .collect()
    }

    /// The dimensions of level `l`, `ceil(n / 2^l)` per axis, without building it.
    pub fn level_dims(&self, l: u32) -> [usize; 3] {
        dims_at(self.base.dims(), l)
    }

    /// The spacing of level `l`, the base's doubled `l` times (as each level's downsampling
    /// doubles it), without building it.
    pub fn level_spacing(&self, l: u32) -> [f64; 3] {
        let mut s = self.base.spacing();
        for _ in 0..l {
            s = s.map(|x| x * 2.0);
        }
        s
    }

    /// Bytes of voxel data in the levels `>= 1` built so far.
    pub fn overhead_bytes(&self) -> u64 {
        self.levels
            .iter()
            .filter_map(|c| c.get())
            .map(|v| (v.len() * v.voxel_type().size()) as u64)
            .sum()
    }

    /// Bytes of voxel data levels `1 ..= top_level()` take when all are built (nothing is built).
    pub fn full_overhead_bytes(&self) -> u64 {
        let size = self.base.voxel_type().size() as u64;
        (1..=self.top_level())
            .map(|l| {
                self.level_dims(l)
                    .iter()
                    .map(|&n| n as u64)
                    .product::<u64>()
                    * size
            })
            .sum()
    }
}

/// The number of halvings until every axis is 1: the smallest `L` with `2^L >= max(n)`.
fn top_level_of(dims: [usize; 3]) -> u32 {
    let n = dims.into_iter().max().unwrap_or(1).max(1);
    n.next_power_of_two().trailing_zeros()
}

/// Below this many output voxels a level is built on the calling thread alone.
const PARALLEL_MIN_VOXELS: usize = 1 << 15;

/// The next level of `v`: the averaging rule of the module documentation.
fn downsample(v: &Volume) -> Volume {
    let src = v.dims();
    let dst = dims_at(src, 1);
    let spacing = v.spacing().map(|s| s * 2.0);
    let data = match v.data() {
        VoxelData::U8(p) => {
            VoxelData::U8(build(p, src, dst, |s| mean8_int(s.map(i32::from)) as u8))
        }
        VoxelData::U16(p) => {
            VoxelData::U16(build(p, src, dst, |s| mean8_int(s.map(i32::from)) as u16))
        }
        VoxelData::I16(p) => {
            VoxelData::I16(build(p, src, dst, |s| mean8_int(s.map(i32::from)) as i16))
        }
        VoxelData::F32(p) => VoxelData::F32(build(p, src, dst, mean8_f32)),
    };
    Volume::new(dst, spacing, data).expect("a mip level of a valid volume is a valid volume")
}

/// The eight parents in the order `v000, v100, v010, v110, v001, v101, v011, v111` (`v_abc`,
/// `a` the i offset).
type Block<T> = [T; 8];

/// The seven additions of the rule in their fixed order.
macro_rules! sum8 {
    ($s:expr) => {{
        let s = $s;
        ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]))
    }};
}

/// Integer mean: seven additions in `i32` and a rounding shift (half up, arithmetic for negatives).
#[inline]
fn mean8_int(s: Block<i32>) -> i32 {
    (sum8!(s) + 4) >> 3
}

/// `f32` mean: the same seven additions in `f32`, then `* 0.125`.
#[inline]
fn mean8_f32(s: Block<f32>) -> f32 {
    let m = sum8!(s) * 0.125;
    if m.is_finite() {
        m
    } else {
        // Finite parents whose sum overflows: scale first (exact, as these are far from the
        // subnormals) so the level stays finite.
        sum8!(s.map(|x| x * 0.125))
    }
}

/// Builds a level of dims `dst` from `p` (dims `src`), `mean` combining each 2x2x2 block.
///
/// Slabs of output slices are built on scoped threads. Not rayon: rendering threads (often rayon
/// workers) call [`Pyramid::level`] while a level is being built inside a `OnceLock`, and a rayon
/// worker waiting on its own jobs may steal one of those calls and re-enter the lock. Each output
/// voxel depends on its parents only, so the result does not depend on the split.
fn build<T, F>(p: &[T], src: [usize; 3], dst: [usize; 3], mean: F) -> Vec<T>
where
    T: Copy + Default + Send + Sync,
    F: Fn(Block<T>) -> T + Sync,
{
    let slice = dst[0] * dst[1];
    let mut out = vec![T::default(); slice * dst[2]];
    // Output slice k' from its two parent slices.
    let fill = |kk: usize, row: &mut [T]| {
        // Parent indices with the clamp rule: the missing child of an odd axis is the edge voxel.
        let par = |c: usize, n: usize| [2 * c, (2 * c + 1).min(n - 1)];
        let [k0, k1] = par(kk, src[2]);
        for jj in 0..dst[1] {
            let [j0, j1] = par(jj, src[1]);
            let rows = [
                (j0 + src[1] * k0) * src[0],
                (j1 + src[1] * k0) * src[0],
                (j0 + src[1] * k1) * src[0],
                (j1 + src[1] * k1) * src[0],
            ];
            for ii in 0..dst[0] {
                let [i0, i1] = par(ii, src[0]);
                let block = [
                    p[rows[0] + i0],
                    p[rows[0] + i1],
                    p[rows[1] + i0],
                    p[rows[1] + i1],
                    p[rows[2] + i0],
                    p[rows[2] + i1],
                    p[rows[3] + i0],
                    p[rows[3] + i1],
                ];
                row[ii + dst[0] * jj] = mean(block);
            }
        }
    };
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(dst[2]);
    if threads <= 1 || out.len() < PARALLEL_MIN_VOXELS {
        for (kk, s) in out.chunks_mut(slice).enumerate() {
            fill(kk, s);
        }
    } else {
        let per = dst[2].div_ceil(threads);
        std::thread::scope(|scope| {
            for (c, slab) in out.chunks_mut(slice * per).enumerate() {
                let fill = &fill;
                scope.spawn(move || {
                    for (dk, s) in slab.chunks_mut(slice).enumerate() {
                        fill(c * per + dk, s);
                    }
                });
            }
        });
    }
    out
}
