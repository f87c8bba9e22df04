//! Step 1 of the cycle: the skewed multi-resolution memory (§4.6, Eq. 7-9; `docs/skew.md`).
//!
//! `N_p` modules, one voxel per module per cycle. Level slice `s`, row `r` and fold `c` take one
//! cycle, in which lane `p` reads position `i = c N_p + ((p - r) mod N_p)`: the skew rotates one
//! lane per row, as in Table 1. Because the module is `(x + y + z) mod N_p`, the lanes of one
//! cycle address distinct modules; the read checks that every cycle and counts any conflict.

use rayon::prelude::*;

use crate::data::prepare::Prepared;
use crate::data::volume::VoxelData;
use crate::datapath::arith::Arithmetic;
use crate::datapath::sample::LevelGeometry;
use crate::engine::emulator::skew::SkewedMemory;
use crate::geometry::shear::Factorization;

/// Lane `p`'s position in the row at fold `c` of row `r`: the skewed read schedule.
#[inline]
pub fn lane_position(p: usize, r: usize, c: usize, n_p: usize) -> usize {
    lane_position_rotated(p, c, row_rotation(r, n_p), n_p)
}

/// The rotation of row `r`'s lanes, `(N_p - r mod N_p) mod N_p`: lane `p` reads position
/// `c N_p + (p + rotation) mod N_p` at fold `c`. The schedule counts it with the row, so the
/// lanes need no division.
#[inline]
pub fn row_rotation(r: usize, n_p: usize) -> usize {
    (n_p - r % n_p) % n_p
}

/// [`lane_position`] from the row's [`row_rotation`]: one compare, no division.
#[inline]
pub fn lane_position_rotated(p: usize, c: usize, rotation: usize, n_p: usize) -> usize {
    let offset = p + rotation;
    c * n_p + if offset >= n_p { offset - n_p } else { offset }
}

/// The lane that holds position `i` of row `r`: the inverse of [`lane_position`].
#[allow(dead_code)] // no caller in the crate or its tests
#[inline]
pub fn lane_of(i: usize, r: usize, n_p: usize) -> usize {
    (i + r) % n_p
}

/// One level laid out in the skewed modules, and its geometry in normalized order.
pub(crate) struct LevelMemory<V> {
    pub geometry: LevelGeometry,
    /// Object-order level dims.
    pub object_dims: [usize; 3],
    /// Normalized axes of the object axes, and whether `k` runs against the object's axis.
    pub axes: [usize; 3],
    pub flip: bool,
    pub modules: std::sync::Arc<Vec<Vec<V>>>,
    pub level: u32,
}

impl<V: Copy + Default + Send + Sync> LevelMemory<V> {
    /// Stores `values` (object order, one per voxel of level `level`) in the skewed modules.
    pub fn new(
        skew: &SkewedMemory,
        geometry: LevelGeometry,
        object_dims: [usize; 3],
        axes: [usize; 3],
        flip: bool,
        level: u32,
        values: &[V],
    ) -> Self {
        LevelMemory {
            geometry,
            object_dims,
            axes,
            flip,
            modules: std::sync::Arc::new(skew.store(level, values)),
            level,
        }
    }
}

/// Level `level` of the pyramid laid out in the skewed modules of `skew`, in the datapath's
/// arithmetic `arith` (named `kind`): loaded once into `prepared` and kept for every later
/// frame, as the hardware's memory holds the volume (the layout depends on no camera).
pub(crate) fn skewed_modules<A: Arithmetic>(
    arith: &A,
    kind: crate::datapath::arith::Arith,
    prepared: &Prepared<'_>,
    skew: &SkewedMemory,
    level: u32,
) -> std::sync::Arc<Vec<Vec<A::V>>> {
    prepared.skewed_modules((skew.n_p(), level, kind), || {
        let vol = prepared.pyramid().level(level);
        // The datapath's values, converted by type once (exactly as `VoxelData::get_f32`).
        fn convert<T: Copy + Sync, V: Send>(data: &[T], f: impl Fn(T) -> V + Sync) -> Vec<V> {
            data.par_iter().map(|&x| f(x)).collect()
        }
        let values: Vec<A::V> = match vol.data() {
            VoxelData::U8(v) => convert(v, |x| arith.voxel(x as f32)),
            VoxelData::U16(v) => convert(v, |x| arith.voxel(x as f32)),
            VoxelData::I16(v) => convert(v, |x| arith.voxel(x as f32)),
            VoxelData::F32(v) => convert(v, |x| arith.voxel(x)),
        };
        skew.store(level, &values)
    })
}

/// Level `level` in the skewed memory ([`skewed_modules`]) with the view's geometry.
pub(crate) fn level_memory<A: Arithmetic>(
    arith: &A,
    kind: crate::datapath::arith::Arith,
    f: &Factorization,
    prepared: &Prepared<'_>,
    skew: &SkewedMemory,
    level: u32,
) -> LevelMemory<A::V> {
    let vol = prepared.pyramid().level(level);
    LevelMemory {
        geometry: LevelGeometry::new(f, level, f.permutation.permute(vol.dims())),
        object_dims: vol.dims(),
        axes: f.permutation.axes,
        flip: f.permutation.flip,
        modules: skewed_modules(arith, kind, prepared, skew, level),
        level,
    }
}

/// What one lane read in one cycle: the position in the row and the voxel, or a bubble.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Read<V> {
    pub position: usize,
    pub value: V,
    pub valid: bool,
}

/// Each lane's address generator: the module, index and skew sum `m = (x + y + z) mod px` of
/// the voxel it reads. A row starts from the skew rule (Eq. 7-9); each fold after it adds `N_p`
/// to the lane's position, which adds `N_p` to `m` (mod `px`): the module stays, the index
/// moves one word on (or wraps round the row) plus `N_p` rows of the axis the row runs along.
#[derive(Clone, Debug, Default)]
pub(crate) struct AddressCounters {
    lanes: Vec<(usize, usize, usize)>,
}

/// The reads of one cycle: every lane reads its position of row `r`, fold `c` of level slice
/// `s`; a position in the row's padding is a bubble. Returns the module conflicts (0 unless the
/// skew is broken).
pub(crate) fn read_cycle<V: Copy + Default>(
    memory: &LevelMemory<V>,
    skew: &SkewedMemory,
    n_p: usize,
    (s, r, c): (usize, usize, usize),
    rotation: usize,
    counters: &mut AddressCounters,
    out: &mut [Read<V>],
) -> u64 {
    let ni = memory.geometry.dims[0];
    let px = skew.padded_row(memory.level);
    let row_words = px / n_p;
    // The index step of one position along the row's object axis, in words.
    let along = match memory.axes[0] {
        0 => 0,
        1 => row_words,
        _ => row_words * memory.object_dims[1],
    };
    let nk_obj = memory.object_dims[memory.axes[2]];
    counters.lanes.resize(n_p, (0, 0, 0));
    let mut used = 0u64;
    let mut conflicts = 0;
    for (p, read) in out.iter_mut().enumerate().take(n_p) {
        let i = lane_position_rotated(p, c, rotation, n_p);
        if i >= ni {
            *read = Read {
                position: i,
                ..Default::default()
            };
            continue;
        }
        let (module, index) = if c == 0 {
            let mut o = [0usize; 3];
            o[memory.axes[0]] = i;
            o[memory.axes[1]] = r;
            o[memory.axes[2]] = if memory.flip { nk_obj - 1 - s } else { s };
            let addr = skew.address(memory.level, o[0], o[1], o[2]);
            counters.lanes[p] = (addr.module, addr.index, (o[0] + o[1] + o[2]) % px);
            (addr.module, addr.index)
        } else {
            let (module, mut index, mut m) = counters.lanes[p];
            m += n_p;
            index += 1 + n_p * along;
            if m >= px {
                m -= px;
                index -= row_words;
            }
            counters.lanes[p] = (module, index, m);
            (module, index)
        };
        let bit = 1u64 << module;
        if used & bit != 0 {
            conflicts += 1;
        }
        used |= bit;
        *read = Read {
            position: i,
            value: memory.modules[module][index],
            valid: true,
        };
    }
    conflicts
}

/// The voxel at position `i` of row `r` of level slice `s`, read straight from the modules (the
/// fault of a bypassed delay; the lanes never do this).
pub(crate) fn read_direct<V: Copy + Default>(
    memory: &LevelMemory<V>,
    skew: &SkewedMemory,
    (s, r, i): (usize, usize, usize),
) -> V {
    if i >= memory.geometry.dims[0] {
        return V::default();
    }
    let nk_obj = memory.object_dims[memory.axes[2]];
    let mut o = [0usize; 3];
    o[memory.axes[0]] = i;
    o[memory.axes[1]] = r;
    o[memory.axes[2]] = if memory.flip { nk_obj - 1 - s } else { s };
    let addr = skew.address(memory.level, o[0], o[1], o[2]);
    memory.modules[addr.module][addr.index]
}
