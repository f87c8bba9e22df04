//! The decomposition of a volume into bricks, one per rank, and their visibility order.
//!
//! A k-d split, as VTK's extent translator makes one: the box's longest axis is cut in two, the
//! ranks divided between the halves in proportion (`n / 2` below, the rest above), and each half
//! split again, so any rank count works, not only powers of two. Cuts fall on multiples of
//! `align` voxels where the box allows it (the mip levels a brick reads are then the whole
//! volume's levels, cut at the same places).
//!
//! A brick owns the samples whose position lies in its half-open box of voxel indices; the
//! bricks partition the volume, so every sample has one owner. For a view, the tree gives the
//! order in which the bricks' partial images composite front to back: at each cut, the side
//! holding the eye (perspective) or the side the rays leave first (parallel) comes first. That
//! order is the order of the samples along every ray, since a ray crosses a cut once.

use glam::DVec3;
use sampar_core::geometry::camera::{Camera, Projection};

/// A half-open box of voxel indices `[lo, hi)` along x, y and z.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Brick {
    pub lo: [usize; 3],
    pub hi: [usize; 3],
}

impl Brick {
    /// Voxels in the box.
    pub fn voxels(&self) -> u64 {
        (0..3).map(|a| (self.hi[a] - self.lo[a]) as u64).product()
    }
}

/// The k-d tree of a decomposition.
#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    /// The brick of one rank.
    Leaf(usize),
    /// A cut at voxel index `at` along `axis`: `lower` holds indices below `at`.
    Cut {
        axis: usize,
        at: usize,
        lower: Box<Node>,
        upper: Box<Node>,
    },
}

/// A volume cut into bricks: `bricks[rank]`, and the tree that orders them.
#[derive(Clone, Debug, PartialEq)]
pub struct Decomposition {
    pub bricks: Vec<Brick>,
    pub tree: Node,
}

impl Decomposition {
    /// `dims` cut into `ranks` bricks, cuts on multiples of `align` voxels where the boxes are
    /// long enough (`align` a power of two, at least 1). Refused when some box has no axis of
    /// two voxels or more to cut: more ranks than the volume can be cut into.
    pub fn new(dims: [usize; 3], ranks: usize, align: usize) -> Result<Decomposition, String> {
        let whole = Brick {
            lo: [0; 3],
            hi: dims,
        };
        let mut bricks = vec![whole; ranks];
        let tree = split(whole, 0, ranks, align.max(1), &mut bricks)?;
        Ok(Decomposition { bricks, tree })
    }

    /// The ranks in the order their partial images composite front to back for `camera`
    /// (in the volume's index x `spacing` frame, as the engines take it).
    pub fn front_to_back(&self, camera: &Camera, spacing: [f64; 3]) -> Vec<usize> {
        let mut order = Vec::with_capacity(self.bricks.len());
        let view = match camera.projection() {
            Projection::Perspective { .. } => View::Eye(camera.eye()),
            Projection::Parallel { .. } => View::Direction(camera.forward()),
        };
        visit(&self.tree, view, spacing, &mut order);
        order
    }
}

#[derive(Clone, Copy)]
enum View {
    Eye(DVec3),
    Direction(DVec3),
}

fn visit(node: &Node, view: View, spacing: [f64; 3], order: &mut Vec<usize>) {
    match node {
        Node::Leaf(rank) => order.push(*rank),
        Node::Cut {
            axis,
            at,
            lower,
            upper,
        } => {
            // The cut's plane in the frame of the camera: voxel centres at index x spacing.
            let plane = *at as f64 * spacing[*axis];
            let lower_first = match view {
                View::Eye(eye) => eye[*axis] < plane,
                View::Direction(d) => d[*axis] > 0.0,
            };
            let (first, second) = if lower_first {
                (lower, upper)
            } else {
                (upper, lower)
            };
            visit(first, view, spacing, order);
            visit(second, view, spacing, order);
        }
    }
}

/// Splits `b` among ranks `first .. first + n`, writing their bricks.
fn split(
    b: Brick,
    first: usize,
    n: usize,
    align: usize,
    bricks: &mut [Brick],
) -> Result<Node, String> {
    if n == 1 {
        bricks[first] = b;
        return Ok(Node::Leaf(first));
    }
    let below = n / 2;
    // The longest axis first; an axis too short for an aligned cut gives way to the next.
    let mut axes = [0, 1, 2];
    axes.sort_by_key(|&a| std::cmp::Reverse(b.hi[a] - b.lo[a]));
    let cut = axes
        .iter()
        .find_map(|&axis| cut_at(b.lo[axis], b.hi[axis], below, n, align).map(|at| (axis, at)))
        .or_else(|| {
            axes.iter()
                .find_map(|&axis| cut_at(b.lo[axis], b.hi[axis], below, n, 1).map(|at| (axis, at)))
        });
    let Some((axis, at)) = cut else {
        return Err(format!(
            "the volume cannot be cut into {n} more bricks here (a brick of {:?} voxels)",
            [0, 1, 2].map(|a| b.hi[a] - b.lo[a])
        ));
    };
    let (mut lo_box, mut hi_box) = (b, b);
    lo_box.hi[axis] = at;
    hi_box.lo[axis] = at;
    Ok(Node::Cut {
        axis,
        at,
        lower: Box::new(split(lo_box, first, below, align, bricks)?),
        upper: Box::new(split(hi_box, first + below, n - below, align, bricks)?),
    })
}

/// Where to cut `[lo, hi)` so that `below` of `n` ranks take the lower part: in proportion,
/// rounded to the nearest multiple of `align`, strictly inside. `None` when no such place.
fn cut_at(lo: usize, hi: usize, below: usize, n: usize, align: usize) -> Option<usize> {
    let ideal = lo as f64 + (hi - lo) as f64 * below as f64 / n as f64;
    let nearest = ((ideal / align as f64).round() as usize) * align;
    let first = lo.div_ceil(align) * align;
    let first = if first == lo { lo + align } else { first };
    let last = (hi - 1) / align * align;
    if first > last || first >= hi || last <= lo {
        return None;
    }
    Some(nearest.clamp(first, last))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn covers_once(d: &Decomposition, dims: [usize; 3]) {
        let mut count = vec![0u8; dims.iter().product()];
        for b in &d.bricks {
            for z in b.lo[2]..b.hi[2] {
                for y in b.lo[1]..b.hi[1] {
                    for x in b.lo[0]..b.hi[0] {
                        count[x + dims[0] * (y + dims[1] * z)] += 1;
                    }
                }
            }
        }
        assert!(count.iter().all(|&c| c == 1), "every voxel in one brick");
    }

    #[test]
    fn bricks_partition_the_volume_for_any_rank_count() {
        for dims in [[16, 12, 9], [64, 64, 64], [5, 40, 3]] {
            for n in 1..=9 {
                let d = Decomposition::new(dims, n, 1).unwrap();
                assert_eq!(d.bricks.len(), n);
                covers_once(&d, dims);
            }
        }
    }

    #[test]
    fn the_longest_axis_is_cut_first_and_in_proportion() {
        let d = Decomposition::new([30, 100, 20], 3, 1).unwrap();
        let Node::Cut { axis, at, .. } = d.tree else {
            panic!("a cut")
        };
        assert_eq!((axis, at), (1, 33));
    }

    #[test]
    fn cuts_fall_on_multiples_of_the_alignment_where_they_can() {
        let d = Decomposition::new([64, 64, 64], 8, 8).unwrap();
        for b in &d.bricks {
            for a in 0..3 {
                assert_eq!(b.lo[a] % 8, 0);
                assert!(b.hi[a] % 8 == 0 || b.hi[a] == 64);
            }
        }
        // Too short for an aligned cut: cut anyway.
        let d = Decomposition::new([6, 6, 6], 2, 8).unwrap();
        covers_once(&d, [6, 6, 6]);
    }

    #[test]
    fn more_ranks_than_voxels_are_refused() {
        assert!(Decomposition::new([2, 1, 1], 3, 1).is_err());
    }

    #[test]
    fn the_brick_holding_the_eye_comes_first() {
        let d = Decomposition::new([64, 32, 32], 2, 1).unwrap();
        let cam = |eye: [f64; 3]| {
            Camera::new(
                DVec3::from(eye),
                DVec3::new(32.0, 16.0, 16.0),
                DVec3::Z,
                Projection::Perspective { fov_deg: 30.0 },
                8,
                8,
            )
            .unwrap()
        };
        assert_eq!(
            d.front_to_back(&cam([-100.0, 16.0, 16.0]), [1.0; 3]),
            [0, 1]
        );
        assert_eq!(d.front_to_back(&cam([200.0, 16.0, 16.0]), [1.0; 3]), [1, 0]);
        // The plane in world units: index x spacing.
        assert_eq!(d.front_to_back(&cam([40.0, 16.0, 200.0]), [2.0; 3]), [0, 1]);
    }
}
