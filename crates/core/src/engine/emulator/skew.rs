//! Multi-resolution skewed memory (paper §4.6, Eq. 7-9), generalised to any level size.
//!
//! `N_p` memory modules each feed one rendering pipeline. A voxel is stored in module
//! `(i'+j'+k') mod N_p`, so the `N_p` voxels the pipelines read in one cycle, consecutive along
//! whichever axis is the beam, never share a module: no conflicts for any viewing axis, with one
//! copy of the volume per mip level.
//!
//! ## The generalisation
//!
//! The paper writes, for a cube `V^3` with `V` a multiple of `N_p` (Eq. 7-9),
//!
//! ```text
//! m   = (i'+j'+k') mod V'                               (9)
//! n_p = m mod N_p                                       (7)
//! i_p = floor(m/N_p) + j' V'/N_p + k' V'^2/N_p          (8)
//! ```
//!
//! Eq. 8 stops being an address once `V' < N_p` at coarse levels (`docs/skew.md` §1), and real
//! volumes are `nx x ny x nz`. Here every level `nx' x ny' x nz'` pads its row to
//!
//! ```text
//! px = ceil(nx'/N_p) * N_p          (a multiple of N_p, px >= N_p, px >= nx')
//! m  = (i'+j'+k') mod px
//! module = m mod N_p                (= (i'+j'+k') mod N_p, since N_p | px)
//! index  = floor(m/N_p) + (j' + ny' k') * px/N_p
//! ```
//!
//! which is Eq. 7-9 exactly when `nx' = ny' = nz' = V'` and `N_p | V'` (then `px = V'`). The
//! proofs (one-to-one, conflict-free) and the padding cost are in `docs/skew.md`.

use rayon::prelude::*;

use crate::{Error, Result};

/// The largest number of pipelines (memory modules) the skewed memory supports.
pub const MAX_PIPELINES: usize = 64;

/// Where one voxel lives: memory module `n_p`, resolution level `L`, word `i_p` within the
/// level's region of that module (the paper's physical address `(n_p, L, i_p)`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct PhysicalAddress {
    /// The memory module `n_p`.
    pub module: usize,
    /// The resolution level `L`.
    pub level: u32,
    /// The word `i_p` within the level's region of the module.
    pub index: usize,
}

/// The memory cost of one level.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct LevelFootprint {
    /// The level's voxel dimensions `nx' x ny' x nz'`.
    pub dims: [usize; 3],
    /// The padded row length `px = ceil(nx'/N_p) * N_p`.
    pub padded_row: usize,
    /// Words the level occupies in each module, `px/N_p * ny' * nz'`.
    pub words_per_module: usize,
    /// Words over all modules, `px * ny' * nz'`.
    pub total_words: usize,
    /// Words holding no voxel, `(px - nx') * ny' * nz'`.
    pub padding_words: usize,
}

impl LevelFootprint {
    /// Bytes over all modules for voxels of `voxel_bytes` bytes (padding included).
    pub fn bytes(&self, voxel_bytes: usize) -> usize {
        self.total_words * voxel_bytes
    }

    /// Bytes of padding for voxels of `voxel_bytes` bytes.
    pub fn padding_bytes(&self, voxel_bytes: usize) -> usize {
        self.padding_words * voxel_bytes
    }
}

/// The row length of a level padded to a whole number of words per module:
/// `px = ceil(nx'/N_p) * N_p`.
///
/// The padding makes `px` a multiple of `N_p` (so the module is `(i'+j'+k') mod N_p`) and at least
/// `nx'` (so `i' -> m` is one-to-one within a row), which is all Eq. 8 needs.
pub fn padded_row(nx: usize, n_p: usize) -> usize {
    nx.div_ceil(n_p) * n_p
}

/// The module of voxel `(i, j, k)` for `n_p` pipelines: `(i+j+k) mod N_p` (Eq. 7 with Eq. 9, as
/// `N_p` divides the row length).
pub fn module_of(i: usize, j: usize, k: usize, n_p: usize) -> usize {
    // Reduce each term first so the sum cannot overflow.
    (i % n_p + j % n_p + k % n_p) % n_p
}

/// One level's layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Level {
    dims: [usize; 3],
    /// `px`, the padded row.
    px: usize,
    /// `px / N_p`, words per padded row in one module.
    row_words: usize,
}

/// The multi-resolution skewed memory: `N_p` modules holding every level of a mip pyramid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SkewedMemory {
    n_p: usize,
    levels: Vec<Level>,
}

impl SkewedMemory {
    /// A skewed memory of `n_p` modules (1..=64) for levels of the given dimensions (`level_dims[L]`
    /// is `[nx', ny', nz']` of level `L`; any sizes, not only cubes or powers of two).
    ///
    /// Errors: `n_p` outside 1..=64, a level with a zero dimension, or a level whose padded size
    /// overflows `usize`.
    pub fn new(n_p: usize, level_dims: &[[usize; 3]]) -> Result<SkewedMemory> {
        if !(1..=MAX_PIPELINES).contains(&n_p) {
            return Err(Error::InvalidSetting(format!(
                "skewed memory: {n_p} pipelines requested; the number of pipelines (memory \
                 modules) must be between 1 and {MAX_PIPELINES}"
            )));
        }
        let mut levels = Vec::with_capacity(level_dims.len());
        for (l, &dims) in level_dims.iter().enumerate() {
            let invalid = |reason: String| Error::InvalidDims {
                dims: dims.iter().map(|&d| d as u64).collect(),
                reason,
            };
            if dims.contains(&0) {
                return Err(invalid(format!(
                    "skewed memory level {l} has a zero dimension"
                )));
            }
            // Padded row, then the whole padded level, must fit in usize.
            let px = dims[0]
                .checked_add(n_p - 1)
                .map(|x| x / n_p * n_p)
                .ok_or_else(|| invalid(format!("level {l}: padded row overflows")))?;
            px.checked_mul(dims[1])
                .and_then(|w| w.checked_mul(dims[2]))
                .ok_or_else(|| invalid(format!("level {l}: padded size overflows")))?;
            levels.push(Level {
                dims,
                px,
                row_words: px / n_p,
            });
        }
        Ok(SkewedMemory { n_p, levels })
    }

    /// A skewed memory for a mip pyramid over a base volume `base`, with `n_levels` levels.
    /// Level `L` has `ceil(n/2^L)` voxels per axis: the ceiling (where Eq. 9 writes
    /// `V' = floor(V/D)`, the same for the paper's powers of two) so that `floor(i/D)` of every
    /// base voxel `i < n` is a level voxel even for odd sizes.
    pub fn for_pyramid(n_p: usize, base: [usize; 3], n_levels: u32) -> Result<SkewedMemory> {
        let dims: Vec<[usize; 3]> = (0..n_levels)
            .map(|l| base.map(|n| n.div_ceil(1usize.checked_shl(l).unwrap_or(usize::MAX))))
            .collect();
        SkewedMemory::new(n_p, &dims)
    }

    /// The number of modules (pipelines) `N_p`.
    pub fn n_p(&self) -> usize {
        self.n_p
    }

    /// The number of levels.
    pub fn levels(&self) -> u32 {
        self.levels.len() as u32
    }

    /// Dimensions `[nx', ny', nz']` of a level.
    ///
    /// Panics if `level` is out of range.
    pub fn level_dims(&self, level: u32) -> [usize; 3] {
        self.level(level).dims
    }

    /// The padded row `px` of a level.
    pub fn padded_row(&self, level: u32) -> usize {
        self.level(level).px
    }

    fn level(&self, level: u32) -> &Level {
        self.levels.get(level as usize).unwrap_or_else(|| {
            panic!(
                "skewed memory: level {level} requested, but there are only {} levels",
                self.levels.len()
            )
        })
    }

    /// The physical address of level voxel `(i', j', k')` of `level` (Eq. 7-9, generalised).
    ///
    /// Panics if the level or the voxel is out of range (an addressing bug in the caller).
    pub fn address(&self, level: u32, i: usize, j: usize, k: usize) -> PhysicalAddress {
        let lv = self.level(level);
        let [nx, ny, nz] = lv.dims;
        assert!(
            i < nx && j < ny && k < nz,
            "skewed memory: voxel ({i}, {j}, {k}) outside level {level} of {nx}x{ny}x{nz}"
        );
        // Skew: rotate each row by its scanline + slice number (Eq. 9, modulo the padded row).
        // i < px, so reducing j + k first keeps the sum below 2 px.
        let m = (i + (j + k) % lv.px) % lv.px;
        // Module: the low part of m (Eq. 7); N_p | px makes it (i+j+k) mod N_p.
        let module = m % self.n_p;
        // Index: word within the row, then the row (j, k) of px/N_p words (Eq. 8).
        let index = m / self.n_p + (j + ny * k) * lv.row_words;
        PhysicalAddress {
            module,
            level,
            index,
        }
    }

    /// The physical address of original-grid voxel `(i, j, k)` at `level`: the level voxel
    /// `(floor(i/D), floor(j/D), floor(k/D))`, `D = 2^L` (first line of Eq. 9).
    pub fn address_from_base(&self, level: u32, i: usize, j: usize, k: usize) -> PhysicalAddress {
        let d = |x: usize| x.checked_shr(level).unwrap_or(0);
        self.address(level, d(i), d(j), d(k))
    }

    /// The level voxel stored at `addr`, the inverse of [`SkewedMemory::address`]; `None` for a
    /// padding word or an address outside the memory.
    pub fn logical(&self, addr: PhysicalAddress) -> Option<[usize; 3]> {
        let lv = self.levels.get(addr.level as usize)?;
        let [nx, ny, nz] = lv.dims;
        if addr.module >= self.n_p {
            return None;
        }
        // Split the index into the row (j + ny k) and the word within the row.
        let row = addr.index / lv.row_words;
        let word = addr.index % lv.row_words;
        let (j, k) = (row % ny, row / ny);
        if k >= nz {
            return None;
        }
        // Undo Eq. 7-8 (m = word N_p + module), then the skew of Eq. 9.
        let m = word * self.n_p + addr.module;
        let i = (m + lv.px - (j + k) % lv.px) % lv.px;
        (i < nx).then_some([i, j, k])
    }

    /// Words a level occupies in each module: `px/N_p * ny' * nz'` (`px/N_p` is whole).
    pub fn words_per_module(&self, level: u32) -> usize {
        let lv = self.level(level);
        lv.row_words * lv.dims[1] * lv.dims[2]
    }

    /// The memory cost of every level.
    pub fn footprint(&self) -> Vec<LevelFootprint> {
        (0..self.levels())
            .map(|l| {
                let lv = self.level(l);
                let [nx, ny, nz] = lv.dims;
                LevelFootprint {
                    dims: lv.dims,
                    padded_row: lv.px,
                    words_per_module: self.words_per_module(l),
                    total_words: lv.px * ny * nz,
                    padding_words: (lv.px - nx) * ny * nz,
                }
            })
            .collect()
    }

    /// Lays a level out into the `N_p` modules: `data` is the level, `x` fastest, and the result
    /// holds `words_per_module(level)` words per module, each voxel where
    /// [`SkewedMemory::address`] puts it and `T::default()` in the padding words.
    ///
    /// Panics if `data.len()` is not `nx' ny' nz'`.
    pub fn store<T: Copy + Default + Send + Sync>(&self, level: u32, data: &[T]) -> Vec<Vec<T>> {
        let [nx, ny, nz] = self.level_dims(level);
        assert_eq!(
            data.len(),
            nx * ny * nz,
            "skewed memory: level {level} of {nx}x{ny}x{nz} needs {} voxels, got {}",
            nx * ny * nz,
            data.len()
        );
        // One module per task: module n holds, in row (j, k), the positions i = n - j - k
        // mod N_p, N_p apart. Each step of N_p adds N_p to m = (i + j + k) mod px, so the index
        // moves one word on, or wraps round the row.
        let n_p = self.n_p;
        let lv = self.level(level);
        let (px, row_words) = (lv.px, lv.row_words);
        let mut modules = vec![vec![T::default(); self.words_per_module(level)]; n_p];
        modules.par_iter_mut().enumerate().for_each(|(n, module)| {
            for k in 0..nz {
                for j in 0..ny {
                    let row = &data[(j + ny * k) * nx..][..nx];
                    let i0 = (n + n_p - (j + k) % n_p) % n_p;
                    if i0 >= nx {
                        continue;
                    }
                    debug_assert_eq!(self.address(level, i0, j, k).module, n);
                    let base = (j + ny * k) * row_words;
                    let mut m = (i0 + (j + k) % px) % px;
                    for i in (i0..nx).step_by(n_p) {
                        module[base + m / n_p] = row[i];
                        m += n_p;
                        if m >= px {
                            m -= px;
                        }
                    }
                }
            }
        });
        modules
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_skew_rotates_one_module_per_scanline() {
        // V = N_p = 4 (Table 1): scanline j of slice 0 puts voxel i in module (i + j) mod 4.
        let mem = SkewedMemory::new(4, &[[4, 4, 4]]).unwrap();
        for j in 0..4 {
            for i in 0..4 {
                assert_eq!(mem.address(0, i, j, 0).module, (i + j) % 4);
            }
        }
    }

    #[test]
    fn rejects_bad_pipeline_counts() {
        assert!(SkewedMemory::new(0, &[[4, 4, 4]]).is_err());
        assert!(SkewedMemory::new(65, &[[4, 4, 4]]).is_err());
        assert!(SkewedMemory::new(4, &[[4, 0, 4]]).is_err());
    }
}
