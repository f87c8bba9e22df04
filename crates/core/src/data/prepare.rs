//! What the shear-warp engine prepares once and keeps across frames (`render --orbit`,
//! `--repeat`): the volume's value range, each mip level in slice order for each principal axis,
//! and the empty-space labels of each transfer function.
//!
//! **Slice order.** For principal axis `c` the normalized axes are `(i, j, k) = (c+1, c+2, c)`
//! (`shear.rs`); the engine walks slices `k` and reads rows along `i`. A level in slice order
//! stores voxel `(i, j, kk)` at `i + n_i (j + n_j kk)`, with `kk` the object index along `c`
//! (a flipped view walks the stored slices backwards). For `c = z` that is the object order
//! itself, so level 0 is borrowed, not copied; for `x` and `y` it is a permuted copy, made on
//! first use in the voxels' own type. Nothing is converted to `f32` here: the engine converts
//! the rows it reads, as it reads them.
//!
//! **Occupancy** (empty-space skipping, `docs/datapath.md` §6). A *core* is a value interval
//! such that any sample whose taps all lie in it reads a zero-opacity table entry, the kernel's
//! overshoot and the arithmetic's rounding included (`shearwarp::transparent_cores`). For each
//! core the engine uses (up to four, the one holding the data's minimum first), bit `i` of row
//! `j` of stored slice `kk` is clear when every voxel that an in-slice footprint starting at
//! column `i`, row `j` reads (columns `i ..= i + M - 1`, rows `j ..= j + M - 1`, clamped to the
//! level) lies in the core. The core is an interval, so a sample whose footprints, in every level slice it
//! weights, have clear bits takes all its taps from the core, and its value lies in it: it is
//! transparent. The bits are the per-voxel test "outside the core", dilated by the footprint.
//!
//! **Windows** (sort-last rendering, `docs/bricks.md`). [`Prepared::windowed`] prepares a
//! *window* of a larger volume: its pyramid holds only the voxels of the box
//! `[offset, offset + window)`, and the `Prepared` answers for the whole volume (its dims, its
//! top level, its level dims, the value range the caller gives) while everything it stores (the
//! levels, the slice-ordered copies, the occupancy) covers the window alone. A [`SliceLevel`]
//! then says where its voxels lie in the whole level ([`SliceLevel::offset`]); the engine
//! offsets its per-frame tables by it, so that a sample reads the same voxels at the same
//! whole-volume indices as it would from the whole volume, as long as they lie in the window.

use std::sync::{Arc, Mutex, OnceLock};

use crate::data::brick::{aligned_levels, VoxelBox};
use crate::data::pyramid::{level_dims_of, top_level_for, Pyramid};
use crate::data::volume::VoxelData;
use crate::{Error, Result};

/// Where a windowed [`Prepared`]'s volume lies in the whole volume.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// The window's first voxel in the whole volume, per object axis.
    pub offset: [usize; 3],
    /// The whole volume's voxels per object axis.
    pub dims: [usize; 3],
    /// The highest mip level whose voxels in the window the window's own pyramid holds
    /// exactly ([`aligned_levels`]); a view that reads a higher one is refused.
    pub levels: u32,
}

/// The volume, its levels and what the engine derives from them, kept across frames.
pub struct Prepared<'a> {
    pyramid: &'a Pyramid,
    /// `None` for a whole volume; for a window, where it lies ([`Prepared::windowed`]).
    window: Option<Window>,
    value_range: (f64, f64),
    /// `slices[c][l]`: level `l` in slice order for principal axis `c`.
    slices: [Vec<OnceLock<SliceLevel<'a>>>; 3],
    /// Least recently used first.
    occupancy: Mutex<Vec<Arc<Occupancy>>>,
    /// The bytes of occupancy kept ([`Prepared::occupancy`]).
    occupancy_budget: u64,
    /// The emulator's skewed memories (`emulator::memory_read`), by pipeline count, level and
    /// arithmetic, loaded on first use and kept: the hardware's memory holds the volume across
    /// frames (the modules depend on no camera).
    skewed: Mutex<Vec<SkewedModules>>,
}

/// One skewed memory of [`Prepared::skewed_modules`]: its key and its modules (`Vec<Vec<V>>`
/// for the arithmetic's value type `V`). The key is the emulator's own (pipelines, level,
/// arithmetic), held as `Any` so that the data layer need not know the datapath's types.
struct SkewedModules {
    key: Arc<dyn std::any::Any + Send + Sync>,
    modules: Arc<dyn std::any::Any + Send + Sync>,
    bytes: u64,
}

/// One mip level in slice order for one principal axis.
pub struct SliceLevel<'a> {
    /// `(n_i, n_j, n_k)` of the voxels held (a window's, for a windowed [`Prepared`]).
    pub dims: [usize; 3],
    /// Where voxel `(0, 0, 0)` of these lies in the whole level, in slice order and level
    /// voxels (stored slices along `k`): zero unless the `Prepared` is a window's.
    pub offset: [usize; 3],
    data: SliceData<'a>,
}

/// Bytes of every occupancy one transfer function can use: each level, axis and core (at
/// most [`MAX_CORES`]), rows rounded up to whole words as [`Occupancy`]
/// stores them. [`Prepared::occupancy`] keeps at least this much, so that one frame's own
/// occupancies never push each other out (a thin volume's short rows round up far beyond
/// [`OCCUPANCY_BITS_PER_VOXEL`]).
fn one_function_occupancy_bytes(pyramid: &Pyramid) -> u64 {
    let per_core: u64 = (0..=pyramid.top_level())
        .flat_map(|level| {
            let d = pyramid.level_dims(level);
            (0..3).map(move |axis| {
                let [ni, nj, nk] = [d[(axis + 1) % 3], d[(axis + 2) % 3], d[axis]];
                // The rows' words and their summary word.
                ((ni.div_ceil(64) as u64 + 1) * 8)
                    .saturating_mul(nj as u64)
                    .saturating_mul(nk as u64)
            })
        })
        .fold(0, u64::saturating_add);
    per_core.saturating_mul(MAX_CORES as u64)
}

enum SliceData<'a> {
    Borrowed(&'a VoxelData),
    Owned(VoxelData),
}

/// The most transparent cores that empty-space skipping tests (each costs an occupancy per
/// level and a test per worked row). The occupancies are kept here, so the bound is too.
pub const MAX_CORES: usize = 4;

/// What [`Prepared::occupancy`] keeps, in bits per voxel of the volume: one bit per voxel is
/// one core's occupancy of level 0 for one axis, so 16 hold every level (about 1.15 times
/// level 0), axis and core of one transfer function (4 cores x 3 axes x 1.15 = 13.8).
pub const OCCUPANCY_BITS_PER_VOXEL: u64 = 16;

/// The least [`Prepared::occupancy`] keeps: small volumes' rows round up to whole words.
pub const OCCUPANCY_MIN_BYTES: u64 = 16 << 20;

impl<'a> Prepared<'a> {
    /// Prepares nothing yet but the value range (one pass over the volume).
    pub fn new(pyramid: &'a Pyramid) -> Prepared<'a> {
        let range = pyramid.base().value_range();
        Self::with_window(pyramid, None, range)
    }

    /// Prepares a window of a larger volume (the module documentation): `pyramid` holds the
    /// voxels of the box `[offset, offset + its dims)` of a volume of `dims` voxels, and
    /// `value_range` is the whole volume's (the classification table is tabulated over it,
    /// so every window of one volume must be given the same). Levels `0 ..=`
    /// [`Prepared::levels`] are exact: the window's own, as the volume's levels restricted to
    /// it, which needs the window aligned to `2^level` (`shearwarp::window_for` aligns it).
    /// Refused when the window reaches beyond the volume or holds values outside the range.
    pub fn windowed(
        pyramid: &'a Pyramid,
        offset: [usize; 3],
        dims: [usize; 3],
        value_range: (f64, f64),
    ) -> Result<Prepared<'a>> {
        let window = pyramid.base().dims();
        let hi = [0, 1, 2].map(|a| offset[a].saturating_add(window[a]));
        VoxelBox::new(offset, hi).check(dims, "window")?;
        let (lo, top) = value_range;
        let (wlo, whi) = pyramid.base().value_range();
        if !(lo.is_finite() && top.is_finite() && lo <= wlo && whi <= top) {
            return Err(Error::InvalidSetting(format!(
                "the value range {value_range:?} given for a window must be the whole volume's:                  finite, and holding the window's own {:?}",
                (wlo, whi)
            )));
        }
        let levels = aligned_levels(offset, window, dims, top_level_for(dims));
        Ok(Self::with_window(
            pyramid,
            Some(Window {
                offset,
                dims,
                levels,
            }),
            value_range,
        ))
    }

    fn with_window(
        pyramid: &'a Pyramid,
        window: Option<Window>,
        value_range: (f64, f64),
    ) -> Prepared<'a> {
        let top = window.map_or(pyramid.top_level(), |w| w.levels) as usize;
        Prepared {
            pyramid,
            window,
            value_range,
            slices: std::array::from_fn(|_| (0..=top).map(|_| OnceLock::new()).collect()),
            occupancy: Mutex::new(Vec::new()),
            occupancy_budget: (pyramid.base().len() as u64)
                .saturating_mul(OCCUPANCY_BITS_PER_VOXEL / 8)
                .max(one_function_occupancy_bytes(pyramid))
                .max(OCCUPANCY_MIN_BYTES),
            skewed: Mutex::new(Vec::new()),
        }
    }

    /// The skewed memory of `key` (the emulator's: pipelines, level, arithmetic), laid out by
    /// `build` on first use and kept for every later frame.
    pub(crate) fn skewed_modules<K, V>(
        &self,
        key: K,
        build: impl FnOnce() -> Vec<Vec<V>>,
    ) -> Arc<Vec<Vec<V>>>
    where
        K: PartialEq + Send + Sync + 'static,
        V: Send + Sync + 'static,
    {
        let find = |cache: &[SkewedModules]| {
            cache
                .iter()
                .find(|e| e.key.downcast_ref::<K>() == Some(&key))
                .and_then(|e| e.modules.clone().downcast::<Vec<Vec<V>>>().ok())
        };
        if let Some(m) = find(&self.skewed.lock().expect("skewed memory cache")) {
            return m;
        }
        // Built outside the lock (in parallel); a second builder of the same key keeps the
        // first one's.
        let built = Arc::new(build());
        let mut cache = self.skewed.lock().expect("skewed memory cache");
        if let Some(m) = find(&cache) {
            return m;
        }
        let words: usize = built.iter().map(Vec::len).sum();
        cache.push(SkewedModules {
            key: Arc::new(key),
            modules: built.clone(),
            bytes: (words * std::mem::size_of::<V>()) as u64,
        });
        built
    }

    /// Bytes held by the emulator's skewed memories loaded so far.
    pub fn skewed_bytes(&self) -> u64 {
        let cache = self.skewed.lock().expect("skewed memory cache");
        cache.iter().map(|e| e.bytes).sum()
    }

    /// The pyramid (object order): the whole volume's, or a window's ([`Prepared::window`]).
    pub fn pyramid(&self) -> &'a Pyramid {
        self.pyramid
    }

    /// Where the pyramid's volume lies in the whole volume, for a windowed `Prepared`.
    pub fn window(&self) -> Option<&Window> {
        self.window.as_ref()
    }

    /// The whole volume's voxels per axis (the window's volume's are the pyramid's).
    pub fn dims(&self) -> [usize; 3] {
        self.window.map_or(self.pyramid.base().dims(), |w| w.dims)
    }

    /// The voxel spacing (a window's is the volume's).
    pub fn spacing(&self) -> [f64; 3] {
        self.pyramid.base().spacing()
    }

    /// The whole volume's top mip level, where every axis is 1 voxel: the cap of the level
    /// selection.
    pub fn top_level(&self) -> u32 {
        self.window
            .map_or(self.pyramid.top_level(), |w| top_level_for(w.dims))
    }

    /// The highest level this holds exactly: the top level for a whole volume, the window's
    /// aligned levels (`Window::levels`) for a window.
    pub fn levels(&self) -> u32 {
        self.window.map_or(self.pyramid.top_level(), |w| w.levels)
    }

    /// The whole volume's level `l` dims, `ceil(n / 2^l)` per axis.
    pub fn level_dims(&self, l: u32) -> [usize; 3] {
        level_dims_of(self.dims(), l)
    }

    /// The spacing of level `l`.
    pub fn level_spacing(&self, l: u32) -> [f64; 3] {
        self.pyramid.level_spacing(l)
    }

    /// Bytes held: the volume, the mip levels built, the slice-ordered copies, the occupancy
    /// and the emulator's memories. A window's scale with the window.
    pub fn bytes(&self) -> u64 {
        let base = self.pyramid.base();
        (base.len() * base.voxel_type().size()) as u64
            + self.pyramid.overhead_bytes()
            + self.copy_bytes()
            + self.occupancy_bytes()
            + self.skewed_bytes()
    }

    /// Smallest and largest voxel value.
    pub fn value_range(&self) -> (f64, f64) {
        self.value_range
    }

    /// Level `level` in slice order for principal axis `axis`, made on first use.
    ///
    /// Panics when `level` exceeds [`Prepared::levels`] (a window holds no other level).
    pub(crate) fn slice_level(&self, axis: usize, level: u32) -> &SliceLevel<'a> {
        assert!(
            level <= self.levels(),
            "mip level {level} asked of a Prepared that holds levels up to {}",
            self.levels()
        );
        self.slices[axis][level as usize].get_or_init(|| {
            // A window smaller than 2^level along every axis has a top level of one voxel,
            // which every higher level repeats exactly (the mean of eight equal voxels).
            let volume: &'a crate::Volume = self.pyramid.level(level.min(self.pyramid.top_level()));
            let offset = self.window.map_or([0; 3], |w| w.offset.map(|o| o >> level));
            let offset = [offset[(axis + 1) % 3], offset[(axis + 2) % 3], offset[axis]];
            let dims = volume.dims();
            let ndims = [dims[(axis + 1) % 3], dims[(axis + 2) % 3], dims[axis]];
            let data = if axis == 2 {
                SliceData::Borrowed(volume.data())
            } else {
                SliceData::Owned(match volume.data() {
                    VoxelData::U8(v) => VoxelData::U8(permute(v, dims, axis)),
                    VoxelData::U16(v) => VoxelData::U16(permute(v, dims, axis)),
                    VoxelData::I16(v) => VoxelData::I16(permute(v, dims, axis)),
                    VoxelData::F32(v) => VoxelData::F32(permute(v, dims, axis)),
                })
            };
            SliceLevel {
                dims: ndims,
                offset,
                data,
            }
        })
    }

    /// Bytes of the slice-ordered copies made so far (the borrowed z-axis levels not counted).
    pub fn copy_bytes(&self) -> u64 {
        self.slices
            .iter()
            .flatten()
            .filter_map(|s| s.get())
            .filter_map(|s| match &s.data {
                SliceData::Owned(d) => Some((d.len() * d.voxel_type().size()) as u64),
                SliceData::Borrowed(_) => None,
            })
            .sum()
    }

    /// The occupancy of level `level` for axis `axis`, footprints of `taps` taps and the
    /// transparent core `core`, made on first use and kept while the cache holds it.
    ///
    /// Each transfer function has its own cores, so a viewer whose user tries function after
    /// function would keep adding occupancies: the cache keeps the most recently used ones
    /// within [`OCCUPANCY_BITS_PER_VOXEL`] bits per voxel of the volume (and at least
    /// [`OCCUPANCY_MIN_BYTES`] and [`one_function_occupancy_bytes`]: every level, axis and
    /// core of one function), and drops the least recently used beyond that (a render in
    /// flight keeps its own).
    pub(crate) fn occupancy(
        &self,
        axis: usize,
        level: u32,
        taps: usize,
        core: (f64, f64),
    ) -> Arc<Occupancy> {
        let key = OccupancyKey {
            axis,
            level,
            taps,
            core,
        };
        let mut cache = self.occupancy.lock().expect("occupancy cache");
        // Most recently used last.
        if let Some(at) = cache.iter().position(|o| o.key == key) {
            let o = cache.remove(at);
            cache.push(o.clone());
            return o;
        }
        let occupancy = Arc::new(Occupancy::build(self.slice_level(axis, level), key));
        cache.push(occupancy.clone());
        let budget = self.occupancy_budget;
        let mut bytes: u64 = cache.iter().map(|o| o.bytes()).sum();
        while bytes > budget && cache.len() > 1 {
            bytes -= cache.remove(0).bytes();
        }
        occupancy
    }

    /// Bytes of the occupancy bits the cache holds.
    pub fn occupancy_bytes(&self) -> u64 {
        let cache = self.occupancy.lock().expect("occupancy cache");
        cache.iter().map(|o| o.bytes()).sum()
    }
}

impl SliceLevel<'_> {
    /// The voxels, `i` fastest, then `j`, then the stored slice.
    pub fn data(&self) -> &VoxelData {
        match &self.data {
            SliceData::Borrowed(d) => d,
            SliceData::Owned(d) => d,
        }
    }

    /// Row `j` of stored slice `kk` converted by `conv` into `out`, with `pad` copies of the
    /// edge voxel on each side: `out[t] = conv(v[clamp(t - pad, 0, n_i - 1)])` for
    /// `t < n_i + 2 pad` (the clamp-to-edge rule, applied once per row instead of per tap).
    pub fn row_into<V: Copy>(
        &self,
        kk: usize,
        j: usize,
        pad: usize,
        out: &mut [V],
        conv: impl Fn(f32) -> V,
    ) {
        let ni = self.dims[0];
        let start = ni * (j + self.dims[1] * kk);
        let body = &mut out[pad..pad + ni];
        match self.data() {
            VoxelData::U8(v) => convert_row(&v[start..start + ni], body, |x| conv(x as f32)),
            VoxelData::U16(v) => convert_row(&v[start..start + ni], body, |x| conv(x as f32)),
            VoxelData::I16(v) => convert_row(&v[start..start + ni], body, |x| conv(x as f32)),
            VoxelData::F32(v) => convert_row(&v[start..start + ni], body, conv),
        }
        let (first, last) = (out[pad], out[pad + ni - 1]);
        out[..pad].fill(first);
        out[pad + ni..ni + 2 * pad].fill(last);
    }
}

/// `out[t] = conv(src[t])`: with a clone compiled for AVX2 where the CPU has it, eight lanes
/// per instruction instead of SSE2's four (the same conversions, so the same values).
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn convert_row<S: Copy, V>(src: &[S], out: &mut [V], conv: impl Fn(S) -> V) {
    for (o, &x) in out.iter_mut().zip(src) {
        *o = conv(x);
    }
}

/// `src` (object order, `dims`) in slice order for principal axis `axis` (0 or 1).
///
/// The loops run along the source's smallest stride so that reads stay in cache: for `x`, tiles
/// of slices (the source is contiguous along `kk = x`); for `y`, rows along `j = x`. Slabs of
/// output slices are filled on scoped threads (not rayon: this runs inside a `OnceLock` that
/// rendering threads may wait on; see `pyramid.rs`).
fn permute<T: Copy + Default + Send + Sync>(src: &[T], dims: [usize; 3], axis: usize) -> Vec<T> {
    let [nx, ny, _] = dims;
    let stride = [1, nx, nx * ny];
    let (ni, nj, nk) = (dims[(axis + 1) % 3], dims[(axis + 2) % 3], dims[axis]);
    let (si, sj, sk) = (stride[(axis + 1) % 3], stride[(axis + 2) % 3], stride[axis]);
    let slice = ni * nj;
    let mut out = vec![T::default(); slice * nk];
    const TILE: usize = 32;
    let fill = |k0: usize, slab: &mut [T]| {
        let k1 = k0 + slab.len() / slice;
        if sk == 1 {
            // Tiles of slices: the source is contiguous along the slice axis.
            for t0 in (k0..k1).step_by(TILE) {
                let t1 = (t0 + TILE).min(k1);
                for j in 0..nj {
                    for i in 0..ni {
                        let s = i * si + j * sj;
                        for kk in t0..t1 {
                            slab[i + ni * (j + nj * (kk - k0))] = src[s + kk];
                        }
                    }
                }
            }
        } else {
            // The source is contiguous along j: run j innermost, one slice at a time.
            for kk in k0..k1 {
                let out_slice = &mut slab[(kk - k0) * slice..(kk - k0 + 1) * slice];
                for i in 0..ni {
                    let s = i * si + kk * sk;
                    for j in 0..nj {
                        out_slice[i + ni * j] = src[s + j * sj];
                    }
                }
            }
        }
    };
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(nk.div_ceil(TILE))
        .max(1);
    if threads == 1 || out.len() < 1 << 16 {
        fill(0, &mut out);
    } else {
        let per = nk.div_ceil(threads).div_ceil(TILE) * TILE;
        std::thread::scope(|scope| {
            for (c, slab) in out.chunks_mut(slice * per).enumerate() {
                let fill = &fill;
                scope.spawn(move || fill(c * per, slab));
            }
        });
    }
    out
}

#[derive(Clone, Debug, PartialEq)]
struct OccupancyKey {
    axis: usize,
    level: u32,
    taps: usize,
    core: (f64, f64),
}

/// The empty-space occupancy of one slice-ordered level (the module documentation).
pub struct Occupancy {
    key: OccupancyKey,
    /// `(n_i, n_j, n_k)` of the level.
    pub dims: [usize; 3],
    /// Words per row: `ceil(n_i / 64)`.
    pub words: usize,
    /// `bits[(kk n_j + j) words + w]`, bit `i % 64` of word `i / 64` for start column `i`.
    bits: Vec<u64>,
    /// Per row, `summary[kk n_j + j]`: bit `w` set when word `w` of the row has a set bit
    /// (words 63 and beyond all in bit 63), so that a whole band of rows is tested at once.
    summary: Vec<u64>,
}

impl Occupancy {
    fn build(level: &SliceLevel<'_>, key: OccupancyKey) -> Occupancy {
        let [ni, nj, nk] = level.dims;
        let words = ni.div_ceil(64);
        let m = key.taps.max(1);
        let (lo, hi) = key.core;
        let (lo_f, hi_f) = (f32_at_least(lo), f32_at_most(hi));
        let mut bits = vec![0u64; nk * nj * words];
        let fill = |k0: usize, slab: &mut [u64]| {
            let mut values = vec![0f32; ni];
            let mut outside = vec![0u64; nj * words];
            for (n, out) in slab.chunks_mut(nj * words).enumerate() {
                let kk = k0 + n;
                // Step 1: per voxel, outside the core, 64 voxels to a word. The voxels are f32
                // exactly, so comparing with the core's ends rounded inwards to f32 is exact.
                for j in 0..nj {
                    for_each_value(level.data(), ni * (j + nj * kk), ni, &mut values);
                    let row = &mut outside[j * words..(j + 1) * words];
                    for (word, chunk) in row.iter_mut().zip(values.chunks(64)) {
                        let mut bits = 0u64;
                        for (b, &v) in chunk.iter().enumerate() {
                            bits |= ((v < lo_f || v > hi_f) as u64) << b;
                        }
                        *word = bits;
                    }
                }
                // Step 2: per start row, the footprint's M rows, then its M columns.
                for j in 0..nj {
                    let row = &mut out[j * words..(j + 1) * words];
                    row.copy_from_slice(&outside[j * words..(j + 1) * words]);
                    for mm in 1..m {
                        let jj = (j + mm).min(nj - 1);
                        for (r, &o) in row.iter_mut().zip(&outside[jj * words..(jj + 1) * words]) {
                            *r |= o;
                        }
                    }
                    let base: Vec<u64> = row.to_vec();
                    for l in 1..m.min(64) {
                        for w in 0..words {
                            let next = if w + 1 < words { base[w + 1] } else { 0 };
                            row[w] |= (base[w] >> l) | (next << (64 - l));
                        }
                    }
                }
            }
        };
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .min(nk)
            .max(1);
        if threads == 1 || nk * nj * ni < 1 << 16 {
            fill(0, &mut bits);
        } else {
            let per = nk.div_ceil(threads);
            std::thread::scope(|scope| {
                for (c, slab) in bits.chunks_mut(nj * words * per).enumerate() {
                    let fill = &fill;
                    scope.spawn(move || fill(c * per, slab));
                }
            });
        }
        let summary = bits
            .chunks(words)
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|(_, &x)| x != 0)
                    .fold(0u64, |acc, (w, _)| acc | 1 << w.min(63))
            })
            .collect();
        Occupancy {
            key,
            dims: level.dims,
            words,
            bits,
            summary,
        }
    }

    /// The bits of start row `j` of stored slice `kk`.
    #[inline]
    pub fn row(&self, kk: usize, j: usize) -> &[u64] {
        let start = (kk * self.dims[1] + j) * self.words;
        &self.bits[start..start + self.words]
    }

    /// True when some start column in words `w0 ..= w1` of rows `j0 ..= j1` of stored slice
    /// `kk` has a set bit (by the rows' summaries: one word a row).
    #[inline]
    pub fn any_in(&self, kk: usize, (j0, j1): (usize, usize), (w0, w1): (usize, usize)) -> bool {
        let (w0, w1) = (w0.min(63), w1.min(63));
        let mask = (!0u64 >> (63 - w1)) & (!0u64 << w0);
        let rows = &self.summary[kk * self.dims[1] + j0..=kk * self.dims[1] + j1];
        rows.iter().any(|&s| s & mask != 0)
    }

    /// Bytes of its bits and summaries.
    pub fn bytes(&self) -> u64 {
        (self.bits.len() + self.summary.len()) as u64 * 8
    }
}

/// The least `f32` at or above `x` (`x` not NaN; infinities stay).
fn f32_at_least(x: f64) -> f32 {
    let y = x as f32;
    if (y as f64) < x {
        next_up(y)
    } else {
        y
    }
}

/// The greatest `f32` at or below `x`.
fn f32_at_most(x: f64) -> f32 {
    -f32_at_least(-x)
}

/// The next `f32` above `y` (finite `y`).
fn next_up(y: f32) -> f32 {
    if y == 0.0 {
        f32::from_bits(1)
    } else if y > 0.0 {
        f32::from_bits(y.to_bits() + 1)
    } else {
        f32::from_bits(y.to_bits() - 1)
    }
}

/// Voxels `start .. start + n` of `data` as `f32` (exact for every type) into `out`.
fn for_each_value(data: &VoxelData, start: usize, n: usize, out: &mut [f32]) {
    match data {
        VoxelData::U8(v) => out
            .iter_mut()
            .zip(&v[start..start + n])
            .for_each(|(o, &x)| *o = x as f32),
        VoxelData::U16(v) => out
            .iter_mut()
            .zip(&v[start..start + n])
            .for_each(|(o, &x)| *o = x as f32),
        VoxelData::I16(v) => out
            .iter_mut()
            .zip(&v[start..start + n])
            .for_each(|(o, &x)| *o = x as f32),
        VoxelData::F32(v) => out.copy_from_slice(&v[start..start + n]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The occupancy cache keeps what was used last within its budget: a hit returns the kept
    /// one, the least recently used goes first, and one made again has the same bits.
    #[test]
    fn the_occupancy_cache_keeps_the_most_recently_used_within_its_budget() {
        let v = crate::data::procedural::Scene::Blobs
            .generate([32; 3])
            .unwrap();
        let pyramid = Pyramid::new(Arc::new(v));
        let mut prepared = Prepared::new(&pyramid);
        let core = |n: u32| (0.0, 10.0 + n as f64);
        let one = prepared.occupancy(2, 0, 2, core(0)).bytes();
        prepared.occupancy_budget = 3 * one;
        let a = prepared.occupancy(2, 0, 2, core(0));
        let b = prepared.occupancy(2, 0, 2, core(1));
        let _c = prepared.occupancy(2, 0, 2, core(2));
        assert_eq!(prepared.occupancy_bytes(), 3 * one);
        // A hit: the same one, now the most recently used.
        assert!(Arc::ptr_eq(&a, &prepared.occupancy(2, 0, 2, core(0))));
        // A fourth: the least recently used (b) goes, the budget holds.
        let _d = prepared.occupancy(2, 0, 2, core(3));
        assert_eq!(prepared.occupancy_bytes(), 3 * one);
        assert!(Arc::ptr_eq(&a, &prepared.occupancy(2, 0, 2, core(0))));
        let b_again = prepared.occupancy(2, 0, 2, core(1));
        assert!(!Arc::ptr_eq(&b, &b_again), "b was dropped and made again");
        assert_eq!(b.bits, b_again.bits);
        // One larger than the whole budget is still made and kept alone.
        prepared.occupancy_budget = 1;
        let e = prepared.occupancy(2, 0, 2, core(4));
        assert_eq!(prepared.occupancy_bytes(), e.bytes());
    }

    /// A thin volume's rows round up to whole words, far beyond the bits per voxel the budget
    /// counts: the budget still holds every occupancy one transfer function can use (each
    /// level, axis and core), so a frame's own occupancies stay cached for the next frame.
    #[test]
    fn the_occupancy_budget_holds_one_function_of_a_thin_volume() {
        let v =
            crate::Volume::from_fn_f32([1024, 1024, 2], [1.0; 3], |i, j, _| ((i ^ j) % 7) as f32)
                .unwrap();
        let pyramid = Pyramid::new(Arc::new(v));
        let prepared = Prepared::new(&pyramid);
        let cores = MAX_CORES as u32;
        let core = |n: u32| (0.0, 1.0 + n as f64);
        let keys: Vec<(usize, u32, u32)> = (0..3)
            .flat_map(|axis| {
                (0..=pyramid.top_level()).flat_map(move |l| (0..cores).map(move |c| (axis, l, c)))
            })
            .collect();
        let first: Vec<_> = keys
            .iter()
            .map(|&(axis, l, c)| prepared.occupancy(axis, l, 2, core(c)))
            .collect();
        let used: u64 = first.iter().map(|o| o.bytes()).sum();
        assert!(
            used > (pyramid.base().len() as u64 * OCCUPANCY_BITS_PER_VOXEL / 8)
                .max(OCCUPANCY_MIN_BYTES),
            "the case this guards: {used} bytes exceed the per-voxel budget"
        );
        assert_eq!(prepared.occupancy_bytes(), used, "every one is kept");
        for (&(axis, l, c), o) in keys.iter().zip(&first) {
            let again = prepared.occupancy(axis, l, 2, core(c));
            assert!(
                Arc::ptr_eq(o, &again),
                "axis {axis}, level {l}, core {c}: made again"
            );
        }
    }

    /// The conversion (its AVX2 clone on a CPU with AVX2) gives the portable loop's values for every stored type,
    /// the extremes included, with the identity of `f32` data and a conversion that rounds.
    #[test]
    fn row_conversions_agree_with_the_portable_loop() {
        fn both<S: Copy>(src: &[S], conv: impl Fn(S) -> f32 + Copy) {
            let mut fast = vec![f32::NAN; src.len()];
            let mut portable = vec![f32::NAN; src.len()];
            convert_row(src, &mut fast, conv);
            // The same loop, compiled for the baseline target here.
            for (o, &x) in portable.iter_mut().zip(src) {
                *o = conv(x);
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&portable));
        }
        // Lengths around the vector widths, so that both the loop and its tail run.
        for n in [1, 7, 8, 15, 16, 17, 33, 255, 256, 257] {
            let u8s: Vec<u8> = (0..n).map(|i| (i * 37 % 256) as u8).collect();
            let u16s: Vec<u16> = (0..n).map(|i| (i * 40_503 % 65_536) as u16).collect();
            let i16s: Vec<i16> = (0..n)
                .map(|i| (i * 40_503 % 65_536) as u16 as i16)
                .collect();
            let f32s: Vec<f32> = (0..n).map(|i| (i as f32 - 100.0) * 1.3e-3).collect();
            both(&u8s, |x| x as f32);
            both(&u16s, |x| x as f32);
            both(&i16s, |x| x as f32);
            both(&[u16::MAX, 0, i16::MAX as u16], |x| x as f32);
            both(&[i16::MIN, i16::MAX, -1, 0], |x| x as f32);
            both(&f32s, |x| x);
            both(&f32s, |x| (x * 3.0).round() / 3.0);
        }
    }
}
