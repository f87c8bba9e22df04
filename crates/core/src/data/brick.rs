//! Bricks of a volume for sort-last rendering: boxes of voxel indices, their k-d split, their
//! front-to-back order, and the windows cut from a volume (`docs/bricks.md`).
//!
//! A brick is a half-open box `[lo, hi)` of base voxel indices per object axis (x, y, z of the
//! volume, before any engine's axis permutation). The shear-warp engine renders the samples a
//! brick *owns* (`ShearWarpSettings::owned`): those whose level-0 position lies in the box, so
//! that bricks that tile the volume partition its samples. A *window* is the part of the
//! volume a rank holds to render its brick: the brick grown by the ghost voxels its samples
//! read, aligned for the mip levels (`shearwarp::window_for`), cut out of the volume with
//! [`cut`] or read from a file by the caller.

use crate::data::volume::{Volume, VoxelData};
use crate::{Error, Result};

/// A half-open box of voxel indices `[lo, hi)` per object axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct VoxelBox {
    /// The first voxel index per axis.
    pub lo: [usize; 3],
    /// One past the last voxel index per axis.
    pub hi: [usize; 3],
}

impl VoxelBox {
    /// The box `[lo, hi)`.
    pub fn new(lo: [usize; 3], hi: [usize; 3]) -> VoxelBox {
        VoxelBox { lo, hi }
    }

    /// The whole of a volume of `dims` voxels.
    pub fn whole(dims: [usize; 3]) -> VoxelBox {
        VoxelBox {
            lo: [0; 3],
            hi: dims,
        }
    }

    /// Voxels per axis (0 on an axis where `hi <= lo`).
    pub fn dims(&self) -> [usize; 3] {
        [0, 1, 2].map(|a| self.hi[a].saturating_sub(self.lo[a]))
    }

    /// Voxels in the box.
    pub fn len(&self) -> usize {
        self.dims().iter().product()
    }

    /// True when the box holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// True when every voxel of `other` lies in this box (an empty `other` lies in any box).
    pub fn contains(&self, other: &VoxelBox) -> bool {
        other.is_empty() || (0..3).all(|a| self.lo[a] <= other.lo[a] && other.hi[a] <= self.hi[a])
    }

    /// Refuses a box that is empty or reaches beyond a volume of `dims` voxels; `what` names
    /// the box in the message.
    pub fn check(&self, dims: [usize; 3], what: &str) -> Result<()> {
        if self.is_empty() || (0..3).any(|a| self.hi[a] > dims[a]) {
            return Err(Error::InvalidSetting(format!(
                "the {what} {:?} .. {:?} must hold at least one voxel and lie within the \
                 volume's {dims:?} voxels (a half-open box of voxel indices)",
                self.lo, self.hi
            )));
        }
        Ok(())
    }

    /// The k-d split of the box into `n` bricks: the largest axis (the lowest of equals) is cut
    /// so that the low side gets `n / 2` bricks' share of its voxels, rounded down, and each
    /// side is split again, low side first. Refused when a side would hold no voxel.
    pub fn kd_split(self, n: usize) -> Result<Vec<VoxelBox>> {
        let mut out = Vec::with_capacity(n);
        self.kd_walk(n, &mut |_, _| true, &mut |b| out.push(b))?;
        Ok(out)
    }

    /// The indices into [`VoxelBox::kd_split`]`(n)` of its bricks front to back: at each cut
    /// (object axis, first index of the high side), `low_first(axis, plane)` says whether the
    /// low side is nearer the eye (every ray crosses a plane at most once, so the order of a
    /// k-d tree is a visibility order for every ray of a view).
    pub fn kd_front_to_back(
        self,
        n: usize,
        low_first: &mut dyn FnMut(usize, usize) -> bool,
    ) -> Result<Vec<usize>> {
        let bricks = self.kd_split(n)?;
        let mut order = Vec::with_capacity(n);
        self.kd_walk(n, low_first, &mut |b| {
            order.push(
                bricks
                    .iter()
                    .position(|&x| x == b)
                    .expect("a brick of the split"),
            );
        })?;
        Ok(order)
    }

    fn kd_walk(
        self,
        n: usize,
        low_first: &mut dyn FnMut(usize, usize) -> bool,
        visit: &mut dyn FnMut(VoxelBox),
    ) -> Result<()> {
        if n <= 1 {
            if n == 1 {
                visit(self);
            }
            return Ok(());
        }
        let d = self.dims();
        let axis = (0..3).fold(0, |best, a| if d[a] > d[best] { a } else { best });
        let low = n / 2;
        let cut = d[axis] * low / n;
        if cut == 0 || cut == d[axis] {
            return Err(Error::InvalidSetting(format!(
                "cannot split the box {:?} .. {:?} into {n} bricks: its largest axis has {} \
                 voxels",
                self.lo, self.hi, d[axis]
            )));
        }
        let plane = self.lo[axis] + cut;
        let (mut a, mut b) = (self, self);
        a.hi[axis] = plane;
        b.lo[axis] = plane;
        // The split itself is made in a fixed order; only the visit order follows the eye.
        let sides = [(a, low), (b, n - low)];
        let order = if low_first(axis, plane) {
            [0, 1]
        } else {
            [1, 0]
        };
        for s in order {
            sides[s].0.kd_walk(sides[s].1, low_first, visit)?;
        }
        Ok(())
    }

    /// The box grown by `below` voxels under `lo` and `above` voxels over `hi` per axis,
    /// aligned outwards to multiples of `2^level` (an end at the volume's end stays there),
    /// within a volume of `dims` voxels: a window whose own mip levels `0 ..= level` are the
    /// volume's levels restricted to it ([`aligned_levels`]).
    pub fn grown_aligned(
        &self,
        below: [usize; 3],
        above: [usize; 3],
        level: u32,
        dims: [usize; 3],
    ) -> VoxelBox {
        let d = 1usize << level.min(usize::BITS - 1);
        let mut out = *self;
        for a in 0..3 {
            let lo = self.lo[a].saturating_sub(below[a]);
            let hi = self.hi[a].saturating_add(above[a]).min(dims[a]);
            out.lo[a] = lo / d * d;
            out.hi[a] = hi.div_ceil(d).saturating_mul(d).min(dims[a]);
        }
        out
    }
}

/// The highest mip level `L` (at most `top`) for which a window `[offset, offset + window)` of
/// a volume of `dims` voxels is aligned: on every axis the offset is a multiple of `2^L` and
/// the end is a multiple of `2^L` or the volume's end. Then the window's own levels `0 ..= L`
/// are exactly the volume's levels restricted to it, level `L` at offset `offset / 2^L`: a
/// level-`L` voxel is the mean of the level-`L-1` voxels `2 i', 2 i' + 1` per axis (the edge
/// voxel repeated on an odd axis, `pyramid.rs`), and an aligned window holds both parents of
/// each of its voxels, or ends where the volume does and repeats the same edge voxel.
pub fn aligned_levels(offset: [usize; 3], window: [usize; 3], dims: [usize; 3], top: u32) -> u32 {
    let mut level = 0;
    while level < top {
        let d = 1usize << (level + 1);
        let ok = (0..3).all(|a| {
            let end = offset[a] + window[a];
            offset[a].is_multiple_of(d) && (end == dims[a] || end.is_multiple_of(d))
        });
        if !ok {
            break;
        }
        level += 1;
    }
    level
}

/// The voxels of `volume` in `window` (object axes), with its spacing: what a rank holding
/// that window keeps.
pub fn cut(volume: &Volume, window: VoxelBox) -> Result<Volume> {
    window.check(volume.dims(), "window")?;
    let [nx, ny, _] = volume.dims();
    let [wx, wy, wz] = window.dims();
    fn take<T: Copy>(v: &[T], window: VoxelBox, nx: usize, ny: usize) -> Vec<T> {
        let [wx, wy, wz] = window.dims();
        let mut out = Vec::with_capacity(wx * wy * wz);
        for k in window.lo[2]..window.hi[2] {
            for j in window.lo[1]..window.hi[1] {
                let start = window.lo[0] + nx * (j + ny * k);
                out.extend_from_slice(&v[start..start + wx]);
            }
        }
        out
    }
    let data = match volume.data() {
        VoxelData::U8(v) => VoxelData::U8(take(v, window, nx, ny)),
        VoxelData::U16(v) => VoxelData::U16(take(v, window, nx, ny)),
        VoxelData::I16(v) => VoxelData::I16(take(v, window, nx, ny)),
        VoxelData::F32(v) => VoxelData::F32(take(v, window, nx, ny)),
    };
    Volume::new([wx, wy, wz], volume.spacing(), data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three bricks of a 96-voxel axis: a third, then two thirds cut along the next largest
    /// axis; their order follows the eye.
    #[test]
    fn a_kd_split_tiles_the_box_and_orders_its_bricks_by_the_eye() {
        let whole = VoxelBox::whole([96, 80, 30]);
        let bricks = whole.kd_split(3).unwrap();
        assert_eq!(
            bricks,
            vec![
                VoxelBox::new([0, 0, 0], [32, 80, 30]),
                VoxelBox::new([32, 0, 0], [96, 40, 30]),
                VoxelBox::new([32, 40, 0], [96, 80, 30]),
            ]
        );
        assert_eq!(bricks.iter().map(VoxelBox::len).sum::<usize>(), whole.len());
        // An eye at x = 50, y = 30: beyond the cut at x = 32, below the one at y = 40.
        let order = whole
            .kd_front_to_back(3, &mut |axis, plane| [50, 30, 0][axis] < plane)
            .unwrap();
        assert_eq!(order, vec![1, 2, 0]);
        assert!(VoxelBox::whole([1, 1, 1]).kd_split(2).is_err());
    }

    #[test]
    fn aligned_windows_keep_their_levels() {
        let dims = [100, 64, 64];
        assert_eq!(aligned_levels([0; 3], dims, dims, 7), 7);
        assert_eq!(aligned_levels([32, 0, 0], [68, 64, 64], dims, 7), 5);
        assert_eq!(aligned_levels([36, 0, 0], [64, 64, 64], dims, 7), 2);
        assert_eq!(aligned_levels([36, 0, 0], [30, 64, 64], dims, 7), 1);
        let b = VoxelBox::new([33, 0, 10], [50, 64, 20]);
        assert_eq!(
            b.grown_aligned([1; 3], [2; 3], 3, dims),
            VoxelBox::new([32, 0, 8], [56, 64, 24])
        );
    }

    #[test]
    fn a_cut_holds_the_window_of_the_volume() {
        let v = Volume::from_fn_f32([5, 4, 3], [1.0, 2.0, 3.0], |i, j, k| {
            (i + 10 * j + 100 * k) as f32
        })
        .unwrap();
        let w = cut(&v, VoxelBox::new([1, 2, 1], [4, 4, 3])).unwrap();
        assert_eq!(w.dims(), [3, 2, 2]);
        assert_eq!(w.spacing(), [1.0, 2.0, 3.0]);
        assert_eq!(w.value(0, 0, 0), 121.0);
        assert_eq!(w.value(2, 1, 1), 233.0);
        assert!(cut(&v, VoxelBox::new([0, 0, 0], [6, 1, 1])).is_err());
    }
}
