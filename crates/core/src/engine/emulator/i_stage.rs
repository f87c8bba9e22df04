//! Step 3: the i-stage with sideways passing, folding and left-folding delays and selectors
//! (§4.4, §5.1, Fig. 5 (d), Fig. 7, Table 1).
//!
//! Each lane has, per **delay path**, a chain of `M` ring registers `X_0 .. X_{M-1}`:
//! `X_0` takes the lane's voxel after the path's delay, and `X_l` takes the right-hand
//! neighbour's `X_{l-1}` of the cycle before (sideways passing, one lane per cycle, round the
//! ring of `N_p` lanes). So `X_l` of lane `p` holds what entered lane `p + l`'s path `l` cycles
//! ago. The paths are the lane's voxel direct, after `1 ..= folding` cycles of **folding delay**
//! (a chain of unit FIFOs), after the **left-folding delay** (a FIFO of one row of cycles,
//! `px / N_p`), and after the left-folding delay and `1 ..= folding` more unit FIFOs.
//!
//! A window started at cycle `t0` adds tap `l` at cycle `t0 + l` from its lane's `X_l` of the
//! path the shear block chose: every tap of a window enters the ring at `t0`, the folding delays
//! line up the taps of a window's first fold with those of its last (Fig. 7 b), and the
//! left-folding delay brings the row's first folds to a window that wraps round the row's end.
//! The partial sums `W_l-c` of the `M` windows in flight are the lane's pipeline registers
//! (`W0-c` holds tap 0, `W_{M-1}-c` the whole i-pass result, Table 1).
//!
//! **Selectors** (clamp to edge): a tap beyond the row's first or last voxel takes the row's edge
//! voxel instead, from the **edge registers**: the lane that reads a row's first or last voxel
//! writes it there as it reads it, and the selectors of every lane read it. The paper draws no
//! edge handling (Table 1 shows the raw ring wrapping round); the edge registers are this
//! emulator's addition, `2 E` words for the `E` rows whose windows can be in flight at once.
//!
//! **Several rays per window.** A lane's window serves every base-plane column whose first tap
//! falls on its slot, up to [`super::MAX_WINDOW_COLUMNS`] multiply-add chains that share the
//! taps (perspective views and coarse levels put several rays on one voxel; the paper draws one).

use super::memory_read::{lane_position_rotated, Read};
use super::shear_block::{Ring, SliceBlock, TapSource};
use super::{Datapath, Faults, Schedule, MAX_WINDOW_COLUMNS};
use crate::engine::emulator::delay::LaneDelays;

/// The i-stage result a lane hands to its j-stage: which window completed. Its sums, one per
/// column, are in the lane's `W_{M-1}-c` register ([`IStage::result`]), which the j-stage reads
/// in the next cycle before the i-stage moves the next window into it.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct IOut {
    pub valid: bool,
    /// The stream's slice block, row and slot of the window.
    pub block: u32,
    pub row: u32,
    pub slot: u32,
    pub n: u8,
    /// The register holding the sums.
    reg: u32,
}

/// The selectors' edge registers: the first and last voxel of the last `E` rows (`E` a power
/// of two, addressed by the row's low bits).
struct EdgeRegisters<V> {
    /// `(row tag, first voxel, last voxel)` by `row mod E`.
    rows: Vec<(u64, V, V)>,
}

impl<V: Copy + Default> EdgeRegisters<V> {
    fn new(rows: usize) -> Self {
        EdgeRegisters {
            rows: vec![(0, V::default(), V::default()); rows.next_power_of_two()],
        }
    }
    #[inline]
    fn entry(&mut self, tag: u64) -> &mut (u64, V, V) {
        let mask = self.rows.len() as u64 - 1;
        let e = &mut self.rows[(tag & mask) as usize];
        if e.0 != tag {
            *e = (tag, V::default(), V::default());
        }
        e
    }
    #[inline]
    fn get(&self, tag: u64) -> (V, V) {
        let e = self.rows[(tag & (self.rows.len() as u64 - 1)) as usize];
        (e.1, e.2)
    }
}

/// Every lane's i-stage: ring registers, delays, edge registers and window registers.
pub(crate) struct IStage<V> {
    ring: Ring,
    paths: usize,
    /// The paths some window of the slab takes taps from (the others' ring registers carry
    /// values nobody reads, so they are not shifted).
    used_paths: Vec<usize>,
    /// `X_l` of lane `p`, path `q`: `regs[(q * M + l) * N_p + p]` (a row of the ring per path
    /// and register, so that a cycle's sideways pass moves rows).
    regs: Vec<V>,
    /// The folding delay's unit FIFOs in series (every lane's), on the direct path and after
    /// the left-folding delay.
    folding: Vec<LaneDelays<V>>,
    left_folding: LaneDelays<V>,
    left_then_folding: Vec<LaneDelays<V>>,
    /// Scratch: the words moving down the direct and the left-folding paths this cycle.
    along: Vec<(V, bool)>,
    after_left: Vec<(V, bool)>,
    edges: EdgeRegisters<V>,
    /// `W_l-c`: the window of read cycle `tau` lives in `acc[p * M + tau mod M]`.
    acc: Vec<[V; MAX_WINDOW_COLUMNS]>,
    live: Vec<bool>,
    /// This cycle's i-stage results, one per lane (read by the j-stage next cycle).
    pub out: Vec<IOut>,
    faults: Faults,
    /// Each lane's right-hand neighbour (two to the right under the fault).
    right_of: Vec<usize>,
    /// The most valid words one lane's folding delay (its chain of unit FIFOs) held at once.
    max_folding_held: usize,
}

/// The most valid words each kind of the i-stage's delays held at once.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct IOccupancy {
    pub folding: usize,
    pub left_folding: usize,
}

impl<V: Copy + Default> IStage<V> {
    /// An i-stage with no lanes yet: [`IStage::configure`] sizes it for a level.
    pub fn new() -> Self {
        IStage {
            ring: Ring::default(),
            paths: 0,
            used_paths: Vec::new(),
            regs: Vec::new(),
            folding: Vec::new(),
            left_folding: LaneDelays::default(),
            left_then_folding: Vec::new(),
            along: Vec::new(),
            after_left: Vec::new(),
            edges: EdgeRegisters::new(1),
            acc: Vec::new(),
            live: Vec::new(),
            out: Vec::new(),
            faults: Faults::default(),
            right_of: Vec::new(),
            max_folding_held: 0,
        }
    }

    /// Sizes every lane for a level (or another slab): the delays are re-sized with
    /// `set_depth`, which clears them, and the registers are cleared.
    /// `folding` and `left_folding` are the lengths from [`crate::engine::emulator::delay::delay_lengths`] (with a
    /// fault's error, if any): the folding delay is `folding` unit FIFOs in series.
    pub fn configure(
        &mut self,
        ring: Ring,
        (folding_unit, left): (usize, usize),
        used_paths: Vec<usize>,
        faults: Faults,
    ) {
        let (n_p, m, folding) = (ring.n_p, ring.taps, ring.folding);
        let paths = ring.paths();
        let unit = folding_unit;
        let resize = |v: &mut Vec<LaneDelays<V>>, n: usize, depth: usize| {
            v.resize_with(n, LaneDelays::default);
            for d in v.iter_mut() {
                d.set_depth(n_p, depth);
            }
        };
        resize(&mut self.folding, folding, unit);
        self.left_folding.set_depth(n_p, left);
        resize(&mut self.left_then_folding, folding, unit);
        let clear = |v: &mut Vec<V>, n: usize| {
            v.clear();
            v.resize(n, V::default());
        };
        clear(&mut self.regs, n_p * paths * m);
        self.acc.clear();
        self.acc.resize(n_p * m, [V::default(); MAX_WINDOW_COLUMNS]);
        self.live.clear();
        self.live.resize(n_p * m, false);
        self.out.clear();
        self.out.resize(n_p, IOut::default());
        // Enough rows of edge registers for every window in flight (module docs).
        self.edges = EdgeRegisters::new(1 + (folding + m - 1).div_ceil(ring.fold));
        self.ring = ring;
        self.paths = paths;
        self.used_paths = used_paths;
        self.faults = faults;
        let hop = if faults.skip_neighbour { 2 } else { 1 };
        self.right_of = (0..n_p).map(|p| (p + hop) % n_p).collect();
        self.max_folding_held = 0;
    }

    /// The sums of lane `p`'s completed window `out`: its `W_{M-1}-c` register.
    #[inline]
    pub fn result(&self, out: &IOut) -> &[V] {
        &self.acc[out.reg as usize][..out.n as usize]
    }

    /// The edge registers' size in words.
    pub fn edge_words(&self) -> usize {
        2 * self.edges.rows.len()
    }

    pub fn occupancy(&self) -> IOccupancy {
        IOccupancy {
            folding: self.max_folding_held,
            left_folding: self.left_folding.max_held(),
        }
    }

    /// The delays as built: the folding delay's length (its unit FIFOs' depths in series) and
    /// the left-folding delay's.
    pub fn depths(&self) -> (usize, usize) {
        let folding = self.folding.iter().map(|d| d.depth()).sum();
        (folding, self.left_folding.depth())
    }

    /// `W_l-c` of lane `p` at the start of cycle `u`: the window read at `u - 1 - folding - l`
    /// and its first column's partial sum, if a window is there (for the trace).
    pub fn register(&self, p: usize, l: usize, u: usize) -> Option<V> {
        let tau = u.checked_sub(1 + self.ring.folding + l)?;
        let reg = p * self.ring.taps + tau % self.ring.taps;
        self.live[reg].then_some(self.acc[reg][0])
    }

    /// One cycle of the i-stage: the delays and the ring take this cycle's reads, then every
    /// lane's `M` windows in flight each add one tap. `direct(p, tau)` is the voxel lane `p`
    /// read at cycle `tau`, used only by the bypass fault. Returns the i-stage results of own
    /// (not warm-up) slices.
    #[allow(clippy::too_many_arguments)]
    pub fn step<D: Datapath<V = V>>(
        &mut self,
        d: &D,
        u: usize,
        reads: &[Read<V>],
        sched: &Schedule,
        blocks: &[SliceBlock<'_, D::W>],
        direct: &dyn Fn(usize, usize) -> V,
    ) -> u64 {
        let Ring {
            n_p,
            ni,
            fold,
            taps: m,
            folding,
            ..
        } = self.ring;
        // The selectors' edge registers take the row's first and last voxels as they are read.
        if u < sched.reads_end {
            let tag = sched.row_tag(u);
            for read in reads.iter().filter(|r| r.valid) {
                if read.position == 0 {
                    self.edges.entry(tag).1 = read.value;
                }
                if read.position == ni - 1 {
                    self.edges.entry(tag).2 = read.value;
                }
            }
        }
        // Sideways passing: X_l takes the right-hand neighbour's X_{l-1} of the last cycle
        // (highest l first, so every read sees last cycle's value).
        for &path in &self.used_paths {
            let chain = &mut self.regs[path * m * n_p..(path + 1) * m * n_p];
            for l in (1..m).rev() {
                let (before, after) = chain.split_at_mut(l * n_p);
                let from = &before[(l - 1) * n_p..];
                for (x, &q) in after[..n_p].iter_mut().zip(&self.right_of) {
                    *x = from[q];
                }
            }
        }
        // The delay paths into X_0: direct, folding delays, left-folding delay and folding
        // delays, every lane's FIFO of a kind stepped together. (The bypass fault replaces a
        // FIFO by a read of the memory it would have delayed.)
        let bypass = self.faults.bypass;
        let stride = m * n_p; // from one path's X_0 row to the next's
        let (along, after_left) = (&mut self.along, &mut self.after_left);
        along.clear();
        along.extend(reads.iter().take(n_p).map(|r| (r.value, r.valid)));
        after_left.clear();
        after_left.extend_from_slice(along);
        let regs = &mut self.regs;
        let mut latch = |path: usize, words: &[(V, bool)]| {
            for (x, w) in regs[path * stride..path * stride + n_p]
                .iter_mut()
                .zip(words)
            {
                *x = w.0;
            }
        };
        latch(0, along);
        for (j, unit) in self.folding.iter_mut().enumerate() {
            if bypass == Some(DelayKind::Folding) {
                for (p, w) in along.iter_mut().enumerate() {
                    *w = (direct_or_default(direct, p, u, j + 1), true);
                }
            } else {
                unit.step(along);
            }
            latch(1 + j, along);
        }
        for p in 0..n_p {
            let held = self.folding.iter().map(|d| d.held(p)).sum::<usize>();
            self.max_folding_held = self.max_folding_held.max(held);
        }
        let left_bypassed = bypass == Some(DelayKind::LeftFolding);
        if left_bypassed {
            for (p, w) in after_left.iter_mut().enumerate() {
                *w = (direct_or_default(direct, p, u, fold), true);
            }
        } else {
            self.left_folding.step(after_left);
        }
        latch(folding + 1, after_left);
        for (j, unit) in self.left_then_folding.iter_mut().enumerate() {
            if left_bypassed {
                for (p, w) in after_left.iter_mut().enumerate() {
                    *w = (direct_or_default(direct, p, u, fold + j + 1), true);
                }
            } else {
                unit.step(after_left);
            }
            latch(folding + 2 + j, after_left);
        }
        // The windows: stage l of lane p adds tap l to the window read at u - folding - l.
        let mut outputs = 0;
        for out in self.out.iter_mut() {
            out.valid = false;
        }
        // (u - folding) mod M, counted down with l: the window registers' slot.
        let tau0_m = u.saturating_sub(folding) % m;
        for l in 0..m {
            let Some(tau) = u.checked_sub(folding + l) else {
                continue;
            };
            let live = tau < sched.reads_end;
            // The schedule of read cycle tau is the same for every lane but the slot.
            let (bi, r, c) = if live { sched.at(tau) } else { (0, 0, 0) };
            let (left, right) = self.edges.get(sched.row_tag(tau));
            let rotation = sched.rotation(tau);
            let tau_m = if tau0_m >= l {
                tau0_m - l
            } else {
                tau0_m + m - l
            };
            debug_assert_eq!(tau_m, tau % m);
            let block = &blocks[bi];
            for p in 0..n_p {
                let reg = p * m + tau_m;
                if !live {
                    self.live[reg] = false;
                    continue;
                }
                let slot = lane_position_rotated(p, c, rotation, n_p);
                let cols = block.slot(slot);
                if cols.is_empty() {
                    self.live[reg] = false;
                    continue;
                }
                self.live[reg] = true;
                let acc = &mut self.acc[reg];
                let regs = &self.regs;
                let tap = |src: TapSource| match src {
                    TapSource::Ring(path) => regs[(path as usize * m + l) * n_p + p],
                    TapSource::LeftEdge => left,
                    TapSource::RightEdge => right,
                };
                // (At most MAX_WINDOW_COLUMNS columns: the shear block refuses more.)
                if l == 0 {
                    for (a, col) in acc.iter_mut().zip(cols) {
                        *a = d.mac(V::default(), col.weights.w[0], tap(col.src[0]));
                    }
                } else {
                    for (a, col) in acc.iter_mut().zip(cols) {
                        *a = d.mac(*a, col.weights.w[l], tap(col.src[l]));
                    }
                }
                if l == m - 1 {
                    let n = cols.len().min(MAX_WINDOW_COLUMNS);
                    self.out[p] = IOut {
                        valid: true,
                        block: bi as u32,
                        row: r as u32,
                        slot: slot as u32,
                        n: n as u8,
                        reg: reg as u32,
                    };
                    if bi >= sched.own_from {
                        outputs += n as u64;
                    }
                }
            }
        }
        outputs
    }
}

/// The bypass fault: the voxel lane `p` read `delay` cycles before cycle `u`, straight from
/// memory.
fn direct_or_default<V: Default>(
    direct: &dyn Fn(usize, usize) -> V,
    p: usize,
    u: usize,
    delay: usize,
) -> V {
    u.checked_sub(delay)
        .map_or(V::default(), |tau| direct(p, tau))
}

/// The i-stage's delays a fault can bypass (replace by a read of the memory they delay).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DelayKind {
    Folding,
    LeftFolding,
}
