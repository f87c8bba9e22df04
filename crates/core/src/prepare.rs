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
//! **Labels** (empty-space skipping, `docs/datapath.md` §6). For stored slice `kk`, start row
//! `j` and block `I` of [`LABEL_BLOCK`] start columns, the label is the index of a transparent
//! core of the transfer function that holds every voxel a footprint starting there can read
//! (columns `16 I ..= 16 I + 15 + M - 1`, rows `j ..= j + M - 1`, clamped to the level), or
//! [`MIXED`]. A *core* is a value interval such that any sample whose taps all lie in it reads a
//! zero-opacity table entry, the kernel's overshoot and the arithmetic's rounding included.
//! Cores are intervals, so taps from several blocks that share a label share the core: a sample
//! whose footprints, in every level slice it reads, have one label is transparent.

use std::sync::{Arc, Mutex, OnceLock};

use crate::pyramid::Pyramid;
use crate::volume::VoxelData;

/// Start columns per label block.
pub const LABEL_BLOCK: usize = 16;

/// The label of a block whose footprints may be visible.
pub const MIXED: u8 = 255;

/// The volume, its levels and what the engine derives from them, kept across frames.
pub struct Prepared<'a> {
    pyramid: &'a Pyramid,
    value_range: (f64, f64),
    /// `slices[c][l]`: level `l` in slice order for principal axis `c`.
    slices: [Vec<OnceLock<SliceLevel<'a>>>; 3],
    labels: Mutex<Vec<Arc<Labels>>>,
}

/// One mip level in slice order for one principal axis.
pub struct SliceLevel<'a> {
    /// `(n_i, n_j, n_k)`.
    pub dims: [usize; 3],
    data: SliceData<'a>,
}

enum SliceData<'a> {
    Borrowed(&'a VoxelData),
    Owned(VoxelData),
}

impl<'a> Prepared<'a> {
    /// Prepares nothing yet but the value range (one pass over the volume).
    pub fn new(pyramid: &'a Pyramid) -> Prepared<'a> {
        let top = pyramid.top_level() as usize;
        Prepared {
            pyramid,
            value_range: pyramid.base().value_range(),
            slices: std::array::from_fn(|_| (0..=top).map(|_| OnceLock::new()).collect()),
            labels: Mutex::new(Vec::new()),
        }
    }

    /// The pyramid (object order).
    pub fn pyramid(&self) -> &'a Pyramid {
        self.pyramid
    }

    /// Smallest and largest voxel value.
    pub fn value_range(&self) -> (f64, f64) {
        self.value_range
    }

    /// Level `level` in slice order for principal axis `axis`, made on first use.
    pub fn slice_level(&self, axis: usize, level: u32) -> &SliceLevel<'a> {
        self.slices[axis][level as usize].get_or_init(|| {
            let volume: &'a crate::Volume = self.pyramid.level(level);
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
            SliceLevel { dims: ndims, data }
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

    /// The labels of level `level` for axis `axis`, footprints of `taps` taps and the
    /// transparent `cores` (ascending, disjoint), made on first use and kept.
    pub fn labels(
        &self,
        axis: usize,
        level: u32,
        taps: usize,
        cores: &[(f64, f64)],
    ) -> Arc<Labels> {
        let key = LabelKey {
            axis,
            level,
            taps,
            cores: cores.to_vec(),
        };
        let mut cache = self.labels.lock().expect("label cache");
        if let Some(l) = cache.iter().find(|l| l.key == key) {
            return l.clone();
        }
        let labels = Arc::new(Labels::build(self.slice_level(axis, level), key));
        cache.push(labels.clone());
        labels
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

    /// Row `j` of stored slice `kk` in its stored type, from its first voxel to the end of the
    /// level's data (so vector loads past the row's end stay in the data).
    pub fn raw_row(&self, kk: usize, j: usize) -> crate::lanes::RawRow<'_> {
        let start = self.dims[0] * (j + self.dims[1] * kk);
        match self.data() {
            VoxelData::U8(v) => crate::lanes::RawRow::U8(&v[start..]),
            VoxelData::U16(v) => crate::lanes::RawRow::U16(&v[start..]),
            VoxelData::I16(v) => crate::lanes::RawRow::I16(&v[start..]),
            VoxelData::F32(v) => crate::lanes::RawRow::F32(&v[start..]),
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
            VoxelData::U8(v) => {
                for (o, &x) in body.iter_mut().zip(&v[start..start + ni]) {
                    *o = conv(x as f32);
                }
            }
            VoxelData::U16(v) => {
                for (o, &x) in body.iter_mut().zip(&v[start..start + ni]) {
                    *o = conv(x as f32);
                }
            }
            VoxelData::I16(v) => {
                for (o, &x) in body.iter_mut().zip(&v[start..start + ni]) {
                    *o = conv(x as f32);
                }
            }
            VoxelData::F32(v) => {
                for (o, &x) in body.iter_mut().zip(&v[start..start + ni]) {
                    *o = conv(x);
                }
            }
        }
        let (first, last) = (out[pad], out[pad + ni - 1]);
        out[..pad].fill(first);
        out[pad + ni..ni + 2 * pad].fill(last);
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
struct LabelKey {
    axis: usize,
    level: u32,
    taps: usize,
    cores: Vec<(f64, f64)>,
}

/// The empty-space labels of one slice-ordered level (the module documentation).
pub struct Labels {
    key: LabelKey,
    /// `(n_i, n_j, n_k)` of the level.
    pub dims: [usize; 3],
    /// Blocks per row: `ceil(n_i / LABEL_BLOCK)`.
    pub blocks: usize,
    /// `labels[(kk n_j + j) blocks + I]`.
    labels: Vec<u8>,
    /// `ends[...]`: the last block of the run of equal labels that block `I` lies in, so a
    /// range of blocks `f ..= l` shares one label exactly when `ends[f] >= l`.
    ends: Vec<u16>,
}

impl Labels {
    fn build(level: &SliceLevel<'_>, key: LabelKey) -> Labels {
        let [ni, nj, nk] = level.dims;
        let blocks = ni.div_ceil(LABEL_BLOCK);
        let m = key.taps.max(1);
        let mut labels = vec![MIXED; nk * nj * blocks];
        let cores = &key.cores;
        let label_of = |lo: f32, hi: f32| -> u8 {
            let (lo, hi) = (lo as f64, hi as f64);
            cores
                .iter()
                .take(MIXED as usize)
                .position(|&(a, b)| a <= lo && hi <= b)
                .map_or(MIXED, |c| c as u8)
        };
        let fill = |k0: usize, slab: &mut [u8]| {
            let mut row = vec![0f32; ni];
            let mut lo = vec![0f32; ni];
            let mut hi = vec![0f32; ni];
            for (n, out) in slab.chunks_mut(nj * blocks).enumerate() {
                let kk = k0 + n;
                for j in 0..nj {
                    // Step 1: per column, the range over the footprint's M rows.
                    for mm in 0..m {
                        let jj = (j + mm).min(nj - 1);
                        let start = ni * (jj + nj * kk);
                        for_each_value(level.data(), start, ni, &mut row);
                        if mm == 0 {
                            lo.copy_from_slice(&row);
                            hi.copy_from_slice(&row);
                        } else {
                            for i in 0..ni {
                                lo[i] = lo[i].min(row[i]);
                                hi[i] = hi[i].max(row[i]);
                            }
                        }
                    }
                    // Step 2: per block, over its start columns and the footprint's reach.
                    for b in 0..blocks {
                        let c0 = b * LABEL_BLOCK;
                        let c1 = (c0 + LABEL_BLOCK + m - 1).min(ni);
                        let (mut l, mut h) = (f32::INFINITY, f32::NEG_INFINITY);
                        for i in c0..c1 {
                            l = l.min(lo[i]);
                            h = h.max(hi[i]);
                        }
                        out[j * blocks + b] = label_of(l, h);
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
            fill(0, &mut labels);
        } else {
            let per = nk.div_ceil(threads);
            std::thread::scope(|scope| {
                for (c, slab) in labels.chunks_mut(nj * blocks * per).enumerate() {
                    let fill = &fill;
                    scope.spawn(move || fill(c * per, slab));
                }
            });
        }
        let mut ends = vec![0u16; labels.len()];
        for (row, end) in labels.chunks(blocks).zip(ends.chunks_mut(blocks)) {
            let mut last = blocks - 1;
            for b in (0..blocks).rev() {
                if b + 1 < blocks && row[b] != row[b + 1] {
                    last = b;
                }
                end[b] = last as u16;
            }
        }
        Labels {
            key,
            dims: level.dims,
            blocks,
            labels,
            ends,
        }
    }

    /// True when labels can be made for a level `n_i` voxels wide (run ends fit 16 bits).
    pub fn fits(ni: usize) -> bool {
        ni.div_ceil(LABEL_BLOCK) <= 1 << 16
    }

    /// The labels of start row `j` of stored slice `kk`, one per block, and their run ends.
    #[inline]
    pub fn row(&self, kk: usize, j: usize) -> (&[u8], &[u16]) {
        let start = (kk * self.dims[1] + j) * self.blocks;
        (
            &self.labels[start..start + self.blocks],
            &self.ends[start..start + self.blocks],
        )
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.labels.len() * 3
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
