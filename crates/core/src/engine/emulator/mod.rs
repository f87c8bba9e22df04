//! The cycle-level emulator of the pipeline architecture (§4.4, §4.6, §5.1, §5.2, Fig. 5-8,
//! Tables 1-3, App. A): `N_p` hardware pipelines (lanes) fed from the skewed multi-resolution
//! memory, computing the separable convolution with delay FIFOs between the stages, and
//! folding a beam of `V` voxels onto the `N_p` lanes.
//!
//! One emulated clock cycle runs every block once, in the order of the paper's figures; each
//! block is a module, so a reader of the paper finds each part of Fig. 5-8 in one place:
//!
//! 1. `memory_read`: every lane reads one voxel from its skewed module (conflicts counted).
//! 2. `shear_block`: per level slice, the DDA of the ray positions: windows, taps, weights.
//! 3. `i_stage`: the sideways ring, folding and left-folding delays, selectors, `W_l-c`.
//! 4. `j_stage`: the j-delays (one row of cycles) and the j-stage.
//! 5. `k_stage`: the k-delays (one slice of cycles), the ray join and the k-stage.
//! 6. Classification and compositing into the base-plane pixel memory (a two-stage block after
//!    the k-stage, applied in sample order; see below), then the shear-warp engine's warp.
//!
//! Every delay is a FIFO of its own (`delay`), sized from `delay_lengths` (Table 2,
//! generalised, with the erratum) and re-sized with the level. Every sum is taken in the order of
//! `docs/datapath.md` (the i-stage adds one tap per cycle, `Datapath::mac`), so the base-plane
//! image equals the shear-warp engine's bit for bit. [`trace`] records the registers for Table 1.
//!
//! **Threads.** Lanes that trade values every cycle live on one thread. A level's slices are cut
//! into slabs of `SLAB_SLICES`; a rayon task emulates one slab on its own `N_p` lanes with
//! their FIFOs, after a warm-up of the `M - 1` slices before it (so its k-delays hold what the
//! continuous stream would), and counts only its own slices' cycles. The samples of a group of
//! slabs are then composited in slab order: each pixel sees its samples in slice order, as the
//! hardware's pixel memory would. The slabs and groups are fixed sizes, so neither the image nor
//! any counter depends on the number of threads. Between groups the opacity of the pixels is
//! read back: rays opaque at the start of a group skip their j- and k-stage work there (the
//! reads and the i-stage run regardless, as in the hardware).
//!
//! **Cycles.** The clock counts every emulated cycle: a level's slices take `(px/N_p) ny'`
//! cycles each (the reads), and the last slice's results drain through the stages before the
//! FIFOs can be re-sized for the next level (counted as they run). The frame's last composite
//! comes `composite_cycles` after its last sample.

pub(crate) mod delay;
mod i_stage;
mod j_stage;
mod k_stage;
mod memory_read;
mod shear_block;
pub mod skew;
pub mod timing;
pub mod trace;

use std::sync::Arc;

use rayon::prelude::*;
use serde::Serialize;

use crate::data::prepare::Prepared;
use crate::datapath::arith::{with_arith, Arithmetic, WeightRow};
use crate::datapath::classify::{slice_weight, Classifier, Projected, ProjectionMode, SubSteps};
use crate::datapath::sample::{slice_footprint, step_exponents, WeightTable};
use crate::engine::emulator::delay::{delay_lengths, DelayLengths};
use crate::engine::emulator::skew::{padded_row, SkewedMemory, MAX_PIPELINES};
use crate::engine::emulator::timing::{frame_rate_from_cycles, frame_time_seconds, T_M_SECONDS};
use crate::engine::shearwarp::ShearWarpSettings;
use crate::geometry::camera::Camera;
use crate::geometry::shear::{BaseScale, Factorization};
use crate::geometry::warp::{BaseImage, Warp};
use crate::output::Image;
use crate::{Error, Result};

pub(crate) use i_stage::DelayKind;
pub(crate) use memory_read::{lane_position, row_rotation};

use i_stage::IStage;
use j_stage::{JContext, JStage};
use k_stage::{KContext, KStage, SampleSink};
use memory_read::{read_cycle, read_direct, AddressCounters, LevelMemory, Read};
use shear_block::{Ring, ShearInputs, SliceBlock};

/// The most base-plane columns that may share one i-stage window. Columns share a window where
/// their positions clamp to the level's edge (rays that leave the volume within a kernel's
/// reach of this slice), or where rays lie closer than a voxel of a coarse level. A lane's
/// i-stage has this many multiply-add chains.
pub(crate) const MAX_WINDOW_COLUMNS: usize = 32;
/// The words of the refusal of a view with more than [`MAX_WINDOW_COLUMNS`] rays in a window.
const WINDOW_LIMIT: &str = "rays per window";

/// Level slices one rayon task emulates on its own lanes (after its warm-up).
pub(crate) const SLAB_SLICES: usize = 16;

/// Slabs emulated between two read-backs of the pixels' opacity: a task per slab, their
/// samples buffered until the group is composited. Four tasks on two threads balance when one
/// core is slowed (two were 5-10 % slower on the shared 2-core machine once the samples had
/// shrunk to 12 bytes; with 16-byte samples the halved buffers had paid).
const GROUP_SLABS: usize = 4;

/// Cycles from a sample leaving the k-stage to its composite: classification, compositing.
pub(crate) const COMPOSITE_CYCLES: u64 = 2;

/// Cycles from a sample leaving the k-stage to its composite with `n` sub-steps per slice
/// step (`--preintegrate`): the compositing block is a chain of `n` classify-and-composite
/// units, the `n - 1` values between the previous sample and this one first, one cycle each
/// after the first, pipelined so that it still takes a sample per cycle.
pub(crate) fn composite_cycles(n: u32) -> u64 {
    COMPOSITE_CYCLES + n.max(1) as u64 - 1
}

/// About how many bands of base-plane pixels the samples are sorted into for compositing in
/// parallel.
const BANDS: usize = 32;

/// The arithmetic of the lanes: a value, a weight and the multiply-add of the datapath.
pub(crate) trait Datapath: Sync {
    type V: Copy + Default + Send + Sync + PartialEq + std::fmt::Debug;
    type W: Copy + Default + Send + Sync + std::fmt::Debug;
    /// `acc + w v`, rounded as the datapath rounds.
    fn mac(&self, acc: Self::V, w: Self::W, v: Self::V) -> Self::V;
    /// `sum_l w_l v_l` in ascending `l` from zero: `mac` folded.
    fn dot(&self, w: &[Self::W], v: &[Self::V]) -> Self::V {
        w.iter()
            .zip(v)
            .fold(Self::V::default(), |acc, (&w, &v)| self.mac(acc, w, v))
    }
}

impl<A: Arithmetic> Datapath for A {
    type V = A::V;
    type W = A::W;
    #[inline]
    fn mac(&self, acc: A::V, w: A::W, v: A::V) -> A::V {
        Arithmetic::mac(self, acc, w, v)
    }
    #[inline]
    fn dot(&self, w: &[A::W], v: &[A::V]) -> A::V {
        Arithmetic::dot(self, w, v)
    }
}

/// Deliberate faults, for the control tests that show a faked delay is caught. Not for users.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Faults {
    /// Cycles added to the configured length of the j-, k-, folding and left-folding delays.
    pub length_error: [i64; 4],
    /// Feed this i-stage delay's consumers from memory directly instead of through the FIFO.
    pub bypass: Option<DelayKind>,
    /// Pass values sideways from two lanes over instead of the neighbour.
    pub skip_neighbour: bool,
}

/// Settings of the emulator: the datapath it emulates (the shear-warp engine's settings, of
/// which it uses the kernel, mip levels, arithmetic, base scale, sub-steps, mode and crop; the
/// hardware has no skipping, and no gradient stages, so `skip` and `simd` change nothing and
/// shading is refused by the renderer), and its hardware.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct EmulatorSettings {
    /// What is computed, as the shear-warp engine computes it.
    pub datapath: ShearWarpSettings,
    /// `N_p`, the hardware pipelines (1 to 64).
    pub pipelines: usize,
    /// Deliberate faults (none by default), for the control tests.
    pub faults: Faults,
}

impl Default for EmulatorSettings {
    fn default() -> Self {
        EmulatorSettings {
            datapath: ShearWarpSettings::default(),
            pipelines: 4,
            faults: Faults::default(),
        }
    }
}

/// The most valid words each delay of one level held at once, measured as the cycles ran (one
/// FIFO of each kind: the fullest of the lanes').
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FifoOccupancy {
    /// The j-delay's (one row of cycles).
    pub j_delay: usize,
    /// The k-delay's (one slice of cycles).
    pub k_delay: usize,
    /// The folding delay's.
    pub folding_delay: usize,
    /// The left-folding delay's.
    pub left_folding_delay: usize,
}

impl FifoOccupancy {
    fn max(self, o: FifoOccupancy) -> FifoOccupancy {
        FifoOccupancy {
            j_delay: self.j_delay.max(o.j_delay),
            k_delay: self.k_delay.max(o.k_delay),
            folding_delay: self.folding_delay.max(o.folding_delay),
            left_folding_delay: self.left_folding_delay.max(o.left_folding_delay),
        }
    }
}

/// What the emulated hardware did for one mip level.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct LevelCounters {
    /// The mip level (0 is the volume itself).
    pub level: u32,
    /// Level dims in normalized order.
    pub dims: [usize; 3],
    /// Level slices streamed through the lanes.
    pub slices: u64,
    /// Voxels read from the skewed memory.
    pub voxels_read: u64,
    /// Cycles the level took, counted per emulated cycle: its reads and its drain.
    pub cycles: u64,
    /// Of those, the cycles after the level's last read until its last sample left the k-stage.
    pub drain_cycles: u64,
    /// Delay lengths in cycles of the FIFOs as built for this level (from `delay_lengths`; 0
    /// where the level needs no such delay: one-tap kernels have no j- or k-delay, one fold per
    /// row no folding delay). This one is the j-delay's.
    pub j_delay: usize,
    /// The k-delay's length, likewise.
    pub k_delay: usize,
    /// The left-folding delay's length, likewise.
    pub left_folding_delay: usize,
    /// The folding delay's length, likewise.
    pub folding_delay: usize,
    /// The most valid words each delay held at once, measured.
    pub fifo_max_occupancy: FifoOccupancy,
    /// The most partial sums one k-delay FIFO held at once (its words carry one per ray).
    pub k_delay_max_entries: usize,
    /// The most rays waiting in the k-stage's join at once, measured.
    pub k_join_max_rays: usize,
    /// Rays that waited in the join for a partial sum that never came (0 unless a delay is
    /// mis-sized).
    pub k_join_unfinished: u64,
    /// The selectors' edge registers, in words.
    pub edge_register_words: usize,
}

/// What the emulated hardware did for one frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct EmulatorCounts {
    /// `N_p`, the hardware pipelines emulated.
    pub pipelines: usize,
    /// Cycles per frame, counted per emulated cycle: every level's, then the last composite.
    pub cycles: u64,
    /// Emulated lane-cycles (`cycles x N_p`).
    pub lane_cycles: u64,
    /// Cycles from the last voxel read to the last sample composited, observed.
    pub fill_latency: u64,
    /// The cycle of the frame's last read.
    pub last_read_cycle: u64,
    /// The cycle of the frame's last composite.
    pub last_composite_cycle: u64,
    /// Cycles in which two lanes addressed one module (must be 0).
    pub conflicts: u64,
    /// i-stage results (one per window column and row).
    pub i_outputs: u64,
    /// j-stage results (in-slice partial sums of rays).
    pub j_outputs: u64,
    /// k-stage results (samples of rays inside the volume, not opaque when their group began).
    pub samples_produced: u64,
    /// Samples composited (those of pixels not yet opaque).
    pub samples_composited: u64,
    /// The most columns one window served in one cycle.
    pub max_columns_per_window: usize,
    /// What each mip level the view read took, one entry per level in the order streamed.
    pub levels: Vec<LevelCounters>,
    /// The skewed memory's footprint, every level of the pyramid the view may read (object
    /// order dims; words of one voxel each).
    pub memory: Vec<crate::engine::emulator::skew::LevelFootprint>,
    /// Frame time at `T_m = 8 ns` per cycle (Eq. 10-12).
    pub frame_seconds: f64,
    /// Frame rate at `T_m = 8 ns` per cycle (Eq. 10-12).
    pub frame_rate_hz: f64,
    /// The base plane's width and height in pixels.
    pub base_size: [usize; 2],
    /// Base-plane rays per voxel (`--base-scale`, resolved).
    pub base_scale: u32,
    /// The principal axis of the view (0, 1, 2 for `x`, `y`, `z`).
    pub principal_axis: usize,
}

/// The read schedule of a slab's stream of level slices: the address counters (slice block,
/// row, fold) of every read cycle, kept for the cycles whose windows are still in flight (an
/// incremental counter, as the hardware's address generator, so no cycle divides).
pub(crate) struct Schedule {
    /// Cycles of reads: `blocks x slice_cycles`.
    pub reads_end: usize,
    pub fold: usize,
    pub rows: usize,
    /// The first own (not warm-up) block.
    pub own_from: usize,
    /// `(block, row, fold)` of read cycle `tau` at `tau mod HISTORY`.
    history: [(u32, u32, u32); HISTORY],
    /// The row's lane rotation ([`row_rotation`]) of read cycle `tau` at `tau mod HISTORY`.
    rotations: [u32; HISTORY],
    next: (u32, u32, u32),
    next_rotation: u32,
    n_p: u32,
}

/// Read cycles whose counters are kept: more than `folding + M + 2` for every kernel.
const HISTORY: usize = 32;

impl Schedule {
    pub fn new(reads_end: usize, fold: usize, rows: usize, own_from: usize, n_p: usize) -> Self {
        Schedule {
            reads_end,
            fold,
            rows,
            own_from,
            history: [(0, 0, 0); HISTORY],
            rotations: [0; HISTORY],
            next: (0, 0, 0),
            next_rotation: 0,
            n_p: n_p as u32,
        }
    }

    /// Counts read cycle `tau` (called once per cycle, in order) and returns its counters.
    #[inline]
    pub fn advance(&mut self, tau: usize) -> (usize, usize, usize) {
        let now = self.next;
        self.history[tau % HISTORY] = now;
        self.rotations[tau % HISTORY] = self.next_rotation;
        debug_assert_eq!(
            self.next_rotation as usize,
            row_rotation(self.next.1 as usize, self.n_p as usize)
        );
        let (mut b, mut r, mut c) = now;
        c += 1;
        if c as usize == self.fold {
            c = 0;
            r += 1;
            // The rotation falls by one per row, from N_p - 1 back round after 0.
            self.next_rotation = match self.next_rotation {
                0 => self.n_p - 1,
                x => x - 1,
            };
            if r as usize == self.rows {
                r = 0;
                b += 1;
                self.next_rotation = 0;
            }
        }
        self.next = (b, r, c);
        (now.0 as usize, now.1 as usize, now.2 as usize)
    }

    /// The counters of read cycle `tau`, one of the last [`HISTORY`] counted.
    #[inline]
    pub fn at(&self, tau: usize) -> (usize, usize, usize) {
        let (b, r, c) = self.history[tau % HISTORY];
        (b as usize, r as usize, c as usize)
    }

    /// The lane rotation of read cycle `tau`'s row, one of the last [`HISTORY`] counted.
    #[inline]
    pub fn rotation(&self, tau: usize) -> usize {
        self.rotations[tau % HISTORY] as usize
    }

    /// A stream-wide row number of read cycle `tau` (the edge registers' tag).
    #[inline]
    pub fn row_tag(&self, tau: usize) -> u64 {
        let (b, r, _) = self.history[tau % HISTORY];
        b as u64 * self.rows as u64 + r as u64 + 1
    }
}

/// `(&mut v[a], &v[b])` for `a != b`.
pub(crate) fn pair_mut<T>(v: &mut [T], a: usize, b: usize) -> (&mut T, &T) {
    assert_ne!(a, b, "a FIFO does not feed itself");
    if a < b {
        let (lo, hi) = v.split_at_mut(b);
        (&mut lo[a], &hi[0])
    } else {
        let (lo, hi) = v.split_at_mut(a);
        (&mut hi[0], &lo[b])
    }
}

/// Sees the registers at the start of every cycle (after the reads): the trace's hook.
pub(crate) trait Observer<V> {
    fn cycle(&mut self, u: usize, reads: &[Read<V>], i_stage: &IStage<V>);
}

/// The observer that records nothing.
struct NoObserver;
impl<V> Observer<V> for NoObserver {
    #[inline]
    fn cycle(&mut self, _: usize, _: &[Read<V>], _: &IStage<V>) {}
}

/// One slab: a stream of level slices on one set of lanes.
pub(crate) struct SlabJob<'a, 't, D: Datapath> {
    pub d: &'a D,
    pub memory: &'a LevelMemory<D::V>,
    pub skew: &'a SkewedMemory,
    pub ring: Ring,
    pub lengths: DelayLengths,
    pub blocks: Vec<SliceBlock<'t, D::W>>,
    pub own_from: usize,
    pub j: JContext<'a>,
    pub k: Option<KContext<'a>>,
    /// The global cycle of the stream's first read.
    pub cycle0: u64,
    /// Count the cycles after the last read (the level's last slab).
    pub count_drain: bool,
    pub faults: Faults,
}

/// What one slab counted.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct SlabCounters {
    pub reads: u64,
    pub conflicts: u64,
    pub i_outputs: u64,
    pub j_outputs: u64,
    pub samples: u64,
    pub cycles: u64,
    pub drain_cycles: u64,
    pub occupancy: FifoOccupancy,
    pub k_entries: usize,
    pub join_rays: usize,
    pub join_unfinished: u64,
    pub edge_words: usize,
    pub max_columns: usize,
    /// The global cycle of the slab's last read of its own slices.
    pub last_read: Option<u64>,
    /// The delays' lengths as built (j, k, folding, left-folding).
    pub depths: [usize; 4],
}

/// One set of `N_p` lanes: their i-, j- and k-stages with every delay. A thread emulates a slab
/// on one set; the sets are kept for the frame and re-sized for each slab's level.
pub(crate) struct Lanes<V> {
    i: IStage<V>,
    j: JStage<V>,
    k: KStage<V>,
}

impl<V: Copy + Default> Lanes<V> {
    pub fn new() -> Self {
        Lanes {
            i: IStage::new(),
            j: JStage::new(),
            k: KStage::new(),
        }
    }
}

/// Runs a slab cycle by cycle on `lanes` until its pipeline is empty: the clock, and each block
/// once per cycle, each reading the registers the blocks before it latched in the last cycle.
pub(crate) fn run_slab<D: Datapath>(
    job: &SlabJob<'_, '_, D>,
    lanes: &mut Lanes<D::V>,
    observer: &mut dyn Observer<D::V>,
    sink: &mut SampleSink<D::V>,
) -> SlabCounters {
    let ring = job.ring;
    let (n_p, m, folding) = (ring.n_p, ring.taps, ring.folding);
    let slice_cycles = ring.fold * job.j.nj;
    let mut sched = Schedule::new(
        job.blocks.len() * slice_cycles,
        ring.fold,
        job.j.nj,
        job.own_from,
        n_p,
    );
    let err = job.faults.length_error;
    let sized = |len: usize, e: i64| (len as i64 + e).max(0) as usize;
    let mut used_paths: Vec<usize> = job
        .blocks
        .iter()
        .flat_map(|b| b.columns.iter())
        .flat_map(|c| c.src[..m].iter())
        .filter_map(|s| match s {
            shear_block::TapSource::Ring(path) => Some(*path as usize),
            _ => None,
        })
        .collect();
    used_paths.sort_unstable();
    used_paths.dedup();
    // Step 0: the lanes sized for the slab's level (Table 2, generalised): set_depth on every
    // delay, which also clears it.
    let Lanes {
        i: i_stage,
        j: j_stage,
        k: k_stage,
    } = lanes;
    i_stage.configure(
        ring,
        (sized(1, err[2]), sized(job.lengths.left_folding, err[3])),
        used_paths,
        job.faults,
    );
    // The buses' widths: the most columns of a window, and the most rays a window completes.
    let columns = job
        .blocks
        .iter()
        .map(|b| b.max_columns)
        .max()
        .unwrap_or(0)
        .max(1);
    let rays = job
        .blocks
        .iter()
        .map(|b| {
            b.max_columns
                * b.row_start
                    .windows(2)
                    .map(|w| (w[1] - w[0]) as usize)
                    .max()
                    .unwrap_or(0)
        })
        .max()
        .unwrap_or(0)
        .max(1);
    j_stage.configure(
        n_p,
        m,
        sized(job.lengths.j_delay, err[0]),
        columns,
        job.faults.skip_neighbour,
    );
    let pixels = job.k.as_ref().map_or(0, |k| k.bw * k.f.base_size[1]);
    k_stage.configure(n_p, m, sized(job.lengths.k_delay, err[1]), rays, pixels);
    let mut k_stage = job.k.as_ref().map(|_| k_stage);
    let mut reads = vec![Read::default(); n_p];
    let mut addresses = AddressCounters::default();
    let mut c = SlabCounters::default();
    let own_start = job.own_from * slice_cycles;
    // The bypass fault's direct read: the voxel lane p read at cycle tau.
    let (reads_end, fold) = (sched.reads_end, ring.fold);
    let direct = move |p: usize, tau: usize| {
        if tau >= reads_end {
            return D::V::default();
        }
        let (b, t) = (tau / slice_cycles, tau % slice_cycles);
        let (r, fc) = (t / fold, t % fold);
        let i = lane_position(p, r, fc, n_p);
        read_direct(job.memory, job.skew, (job.blocks[b].s, r, i))
    };
    let mut u = 0usize;
    loop {
        let reading = u < sched.reads_end;
        // The k-stage takes the last read's results at reads_end - 1 + folding + M + 1, and
        // every ray of a slice completes by then (its partial sums leave the k-delays within
        // the slice's cycles).
        let in_flight = u <= sched.reads_end + folding + m;
        if !in_flight {
            break;
        }
        // Step 1: memory.
        if reading {
            let (b, r, fc) = sched.advance(u);
            let conflicts = read_cycle(
                job.memory,
                job.skew,
                n_p,
                (job.blocks[b].s, r, fc),
                sched.rotation(u),
                &mut addresses,
                &mut reads,
            );
            if b >= job.own_from {
                c.conflicts += conflicts;
                let valid = reads.iter().filter(|r| r.valid).count() as u64;
                c.reads += valid;
                if valid > 0 {
                    c.last_read = Some(job.cycle0 + u as u64);
                }
            }
        } else {
            reads.fill(Read::default());
        }
        observer.cycle(u, &reads, i_stage);
        // Step 5: the k-stage takes the j-stage results latched last cycle.
        if let (Some(k), Some(ctx)) = (k_stage.as_mut(), job.k.as_ref()) {
            let s_k = u
                .checked_sub(folding + m + 1)
                .filter(|&tau| tau < sched.reads_end)
                .map(|tau| sched.at(tau).0)
                .filter(|&b| b >= job.own_from);
            k.step(
                job.d,
                &j_stage.out,
                &j_stage.out_block,
                &job.blocks,
                ctx,
                s_k,
                u32::try_from(u).expect("a slab streams fewer than 2^32 cycles"),
                sink,
            );
        }
        // Step 4: the j-stage takes the i-stage results latched last cycle.
        c.j_outputs += j_stage.step(job.d, i_stage, &job.blocks, &job.j, job.own_from);
        // Step 3: the i-stage (with the shear block's schedule of step 2).
        c.i_outputs += i_stage.step(job.d, u, &reads, &sched, &job.blocks, &direct);
        // The clock: own slices' read cycles, and the drain of a level's last slab.
        if u >= own_start && (reading || job.count_drain) {
            c.cycles += 1;
            if !reading {
                c.drain_cycles += 1;
            }
        }
        u += 1;
    }
    c.samples = sink.count;
    let occ = i_stage.occupancy();
    let (k_words, k_entries) = k_stage.as_ref().map_or((0, 0), |k| k.max_words());
    c.occupancy = FifoOccupancy {
        j_delay: j_stage.max_words(),
        k_delay: k_words,
        folding_delay: occ.folding,
        left_folding_delay: occ.left_folding,
    };
    c.k_entries = k_entries;
    c.join_rays = k_stage.as_ref().map_or(0, |k| k.max_waiting());
    c.join_unfinished = k_stage.as_ref().map_or(0, |k| k.unfinished());
    c.edge_words = i_stage.edge_words();
    let (folding_depth, left_depth) = i_stage.depths();
    c.depths = [
        j_stage.depth(),
        k_stage.as_ref().map_or(0, |k| k.depth()),
        folding_depth,
        left_depth,
    ];
    c
}

/// The emulated frame: the base-plane image and the counters, in `settings.datapath.arith`.
pub(crate) fn composite_base_plane(
    f: &Factorization,
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    settings: &EmulatorSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(BaseImage, EmulatorCounts)> {
    with_arith!(settings.datapath.arith, |arith| emulate(
        arith, f, prepared, classifier, settings, needed, progress
    ))
}

/// A sample slice of a level: (k, first level slice, last level slice, weights).
type LevelSample<'t, W> = (i64, i64, usize, &'t WeightRow<W>);

/// What the compositing block keeps for the frame: every base-plane pixel's state, the
/// exponents of its step lengths, its last sample (for the values between slices), and the
/// pixels of a projection mode; composited in bands of `band_pixels`.
struct Compositing<A: Arithmetic> {
    pixels: Vec<A::Pixel>,
    prev: Vec<(A::V, u32)>,
    projected: Vec<Projected>,
    exponents: Vec<(f32, f32)>,
    steps: SubSteps,
    mode: ProjectionMode,
    /// The block's latency: a chain of N units, or the projection block's one.
    latency: u64,
    band_pixels: usize,
    nk: i64,
}

impl<A: Arithmetic> Compositing<A> {
    fn new(
        arith: &A,
        f: &Factorization,
        classifier: &Classifier,
        settings: &EmulatorSettings,
    ) -> Self {
        let [bw, bh] = f.base_size;
        let steps = SubSteps::new(settings.datapath.preintegrate);
        let mode = settings.datapath.mode;
        let latency = if mode == ProjectionMode::Composite {
            composite_cycles(steps.n())
        } else {
            COMPOSITE_CYCLES
        };
        let exponents = (0..bw * bh)
            .map(|idx| {
                let (u, v) = f.base_position(idx % bw, idx / bw);
                step_exponents(f, classifier, &steps, u, v)
            })
            .collect();
        Compositing {
            pixels: vec![arith.new_pixel(); bw * bh],
            prev: vec![(A::V::default(), u32::MAX); bw * bh],
            projected: vec![Projected::default(); bw * bh],
            exponents,
            steps,
            mode,
            latency,
            // Bands of a power of two of pixels, about BANDS of them, composited in parallel.
            band_pixels: (bw * bh).div_ceil(BANDS).max(1).next_power_of_two(),
            nk: f.dims[2] as i64,
        }
    }

    /// Step 6: classification and compositing of the samples of `sinks`, in slab order, bands
    /// in parallel. Returns the samples composited and the cycle of the last composite.
    fn composite(
        &mut self,
        arith: &A,
        classifier: &Classifier,
        sinks: &[SampleSink<A::V>],
    ) -> (u64, Option<u64>) {
        let (band_pixels, exponents, steps, mode, nk, latency) = (
            self.band_pixels,
            &self.exponents,
            &self.steps,
            self.mode,
            self.nk,
            self.latency,
        );
        let composite_latency = latency;
        let results: Vec<(u64, Option<u64>)> = self
            .pixels
            .par_chunks_mut(band_pixels)
            .zip(self.prev.par_chunks_mut(band_pixels))
            .zip(self.projected.par_chunks_mut(band_pixels))
            .enumerate()
            .map(|(band, ((chunk, prev), projected))| {
                let start = band * band_pixels;
                let (mut composited, mut last) = (0u64, None::<u64>);
                for sink in sinks {
                    // The index of the band's last composited sample: its cycle is the
                    // band's last composite (the cycles do not decrease along a band).
                    let mut last_at = None;
                    for (i, s) in sink.bands[band].iter().enumerate() {
                        let at = s.idx as usize - start;
                        let pixel = &mut chunk[at];
                        if arith.is_opaque(pixel) {
                            continue;
                        }
                        let (r_full, r_half) = exponents[s.idx as usize];
                        if mode != ProjectionMode::Composite {
                            // The projection block: the mode's update, no classification.
                            let w = slice_weight(s.k as i64, nk);
                            projected[at].add(mode, arith.sample_value(s.value), w);
                            composited += 1;
                            last_at = Some(i);
                            continue;
                        }
                        if steps.between_slices() {
                            // The segment from the ray's sample at the previous slice.
                            let (p, pk) = prev[at];
                            if s.k > 0 && pk == s.k - 1 {
                                arith.composite_between(
                                    pixel, classifier, p, s.value, steps, r_full,
                                );
                            }
                            prev[at] = (s.value, s.k);
                        }
                        let r = crate::datapath::classify::slice_exponent(
                            s.k as i64, nk, r_full, r_half,
                        );
                        arith.composite(pixel, classifier, s.value, r);
                        composited += 1;
                        last_at = Some(i);
                    }
                    if let Some(i) = last_at {
                        let cycle = sink.cycles[band][i] as u64;
                        last = last.max(Some(sink.cycle0 + cycle + composite_latency));
                    }
                }
                (composited, last)
            })
            .collect();
        results
            .into_iter()
            .fold((0, None), |(n, last), (c, l)| (n + c, last.max(l)))
    }

    /// The base-plane image of the `needed` pixels.
    fn base_image(
        &self,
        arith: &A,
        classifier: &Classifier,
        f: &Factorization,
        needed: &[Option<(usize, usize)>],
    ) -> BaseImage {
        let [bw, bh] = f.base_size;
        let mut base = BaseImage::new(bw, bh);
        for (b, row) in needed.iter().enumerate() {
            if let Some((lo, hi)) = row {
                for a in *lo..=*hi {
                    base.pixels[b * bw + a] = if self.mode == ProjectionMode::Composite {
                        arith.rgba(&self.pixels[b * bw + a])
                    } else {
                        self.projected[b * bw + a].rgba(self.mode, classifier)
                    };
                }
            }
        }
        base
    }
}

/// One level of the frame in the emulator: its skewed memory, ring and delay lengths
/// (Table 2), the sample slices that read it and the level slices they read, and the slabs
/// those slices stream in.
struct LevelPlan<'t, A: Arithmetic> {
    level: u32,
    memory: LevelMemory<A::V>,
    ring: Ring,
    lengths: DelayLengths,
    ks: Vec<LevelSample<'t, A::W>>,
    s_lo: usize,
    s_hi: usize,
    slabs: Vec<(usize, usize)>,
}

impl<'t, A: Arithmetic> LevelPlan<'t, A> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        arith: &A,
        settings: &EmulatorSettings,
        f: &Factorization,
        prepared: &Prepared<'_>,
        skew: &SkewedMemory,
        table: &'t WeightTable<A::W>,
        levels: &[u32],
        level: u32,
    ) -> Self {
        let (n_p, m, nk) = (settings.pipelines, table.taps(), f.dims[2] as i64);
        let memory =
            memory_read::level_memory(arith, settings.datapath.arith, f, prepared, skew, level);
        let g = memory.geometry;
        let [ni, nj, nkl] = g.dims;
        let px = padded_row(ni, n_p);
        let lengths = delay_lengths([ni, nj, nkl], n_p, m);
        let ring = Ring {
            n_p,
            ni,
            px,
            fold: px / n_p,
            taps: m,
            folding: lengths.folding,
            selectors: true,
        };
        let ks: Vec<LevelSample<'_, A::W>> = (0..nk)
            .filter(|&k| levels[k as usize] == level)
            .map(|k| {
                let (first, w) = slice_footprint(table, &g, k);
                let last = (first + m as i64 - 1).clamp(0, nkl as i64 - 1) as usize;
                (k, first, last, w)
            })
            .collect();
        let s_lo = ks
            .iter()
            .map(|x| x.1.clamp(0, nkl as i64 - 1))
            .min()
            .unwrap_or(0) as usize;
        let s_hi = ks.iter().map(|x| x.2).max().unwrap_or(0);
        let slabs = (s_lo..=s_hi)
            .step_by(SLAB_SLICES)
            .map(|s0| (s0, (s0 + SLAB_SLICES).min(s_hi + 1)))
            .collect();
        LevelPlan {
            level,
            memory,
            ring,
            lengths,
            ks,
            s_lo,
            s_hi,
            slabs,
        }
    }
}

/// Adds the counters of a group's slabs to the frame's and the level's.
fn add_slab_counters(
    counts: &mut EmulatorCounts,
    level_counters: &mut LevelCounters,
    outs: &[SlabCounters],
) {
    for c in outs {
        counts.conflicts += c.conflicts;
        counts.i_outputs += c.i_outputs;
        counts.j_outputs += c.j_outputs;
        counts.samples_produced += c.samples;
        counts.max_columns_per_window = counts.max_columns_per_window.max(c.max_columns);
        level_counters.voxels_read += c.reads;
        level_counters.cycles += c.cycles;
        level_counters.drain_cycles += c.drain_cycles;
        level_counters.fifo_max_occupancy = level_counters.fifo_max_occupancy.max(c.occupancy);
        level_counters.k_delay_max_entries = level_counters.k_delay_max_entries.max(c.k_entries);
        level_counters.k_join_max_rays = level_counters.k_join_max_rays.max(c.join_rays);
        level_counters.k_join_unfinished += c.join_unfinished;
        level_counters.edge_register_words = c.edge_words;
        // The lengths of the FIFOs as the slabs built them (the same for every slab of
        // a level).
        [
            level_counters.j_delay,
            level_counters.k_delay,
            level_counters.folding_delay,
            level_counters.left_folding_delay,
        ] = c.depths;
        counts.last_read_cycle = counts.last_read_cycle.max(c.last_read.unwrap_or(0));
    }
}

/// [`composite_base_plane`] in the arithmetic `arith`: level by level, the slabs of each
/// group of slices streamed through the lanes in parallel (steps 1-5), then their samples
/// composited (step 6).
fn emulate<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    settings: &EmulatorSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(BaseImage, EmulatorCounts)> {
    let pyramid = prepared.pyramid();
    let n_p = settings.pipelines;
    if n_p == 0 || n_p > MAX_PIPELINES {
        return Err(Error::InvalidSetting(format!(
            "--pipelines {n_p} must be between 1 and {MAX_PIPELINES}"
        )));
    }
    let table = WeightTable::new(settings.datapath.kernel, arith);
    let m = table.taps();
    let top = if settings.datapath.mip {
        pyramid.top_level()
    } else {
        0
    };
    let nk = f.dims[2] as i64;
    let levels: Vec<u32> = (0..nk).map(|k| f.level_of_slice(k, top)).collect();
    let mut levels_used = levels.clone();
    levels_used.dedup();
    let [bw, bh] = f.base_size;
    let skew = SkewedMemory::for_pyramid(n_p, pyramid.base().dims(), top + 1)?;
    let mut state = Compositing::new(arith, f, classifier, settings);
    // The columns any row needs: the shear block computes these.
    let cols = needed
        .iter()
        .flatten()
        .fold((usize::MAX, 0), |(lo, hi), &(a, b)| (lo.min(a), hi.max(b)));
    let mut counts = EmulatorCounts {
        memory: skew.footprint(),
        pipelines: n_p,
        base_size: f.base_size,
        base_scale: f.base_scale as u32,
        principal_axis: f.permutation.axes[2],
        ..Default::default()
    };
    let mut clock = 0u64;
    let mut last_composite: Option<u64> = None;
    // The lanes of the slabs of a group, kept for the frame: each slab re-sizes its set's
    // delays for its level.
    let mut lane_sets: Vec<Lanes<A::V>> = (0..GROUP_SLABS).map(|_| Lanes::new()).collect();
    // The sample buffers of a group's slabs, kept for the frame (no new pages per group or
    // level).
    let mut sinks: Vec<SampleSink<A::V>> = (0..GROUP_SLABS)
        .map(|_| SampleSink::new(bw * bh, state.band_pixels))
        .collect();
    for (done, &level) in levels_used.iter().enumerate() {
        let plan = LevelPlan::new(arith, settings, f, prepared, &skew, &table, &levels, level);
        let LevelPlan {
            ref memory,
            ring,
            lengths,
            s_lo,
            s_hi,
            ..
        } = plan;
        let nj = memory.geometry.dims[1];
        let nkl = memory.geometry.dims[2];
        let shear = ShearInputs {
            f,
            table: &table,
            geometry: &memory.geometry,
            ring,
            ks: &plan.ks,
            cols,
            needed,
        };
        let slice_cycles = ring.fold * nj;
        let slabs = &plan.slabs;
        let mut level_counters = LevelCounters {
            level: plan.level,
            dims: memory.geometry.dims,
            ..Default::default()
        };
        let level_start = clock;
        for (g_idx, group) in slabs.chunks(GROUP_SLABS).enumerate() {
            let opaque: Vec<bool> = state.pixels.iter().map(|p| arith.is_opaque(p)).collect();
            let last_group = (g_idx + 1) * GROUP_SLABS >= slabs.len();
            // Steps 1-5 of every slab of the group, one task each.
            let outs: Vec<Result<SlabCounters>> = group
                .par_iter()
                .zip(sinks.par_iter_mut().zip(lane_sets.par_iter_mut()))
                .enumerate()
                .map(|(i, (&(s0, s1), (sink, lanes)))| {
                    let warm = s0.saturating_sub(m - 1).max(s_lo);
                    let blocks: Vec<SliceBlock<'_, A::W>> = (warm..s1)
                        .map(|s| shear_block::shear_slice(&shear, s))
                        .collect();
                    if let Some(b) = blocks.iter().find(|b| b.max_columns > MAX_WINDOW_COLUMNS) {
                        return Err(Error::InvalidSetting(format!(
                            "the emulator's i-stage serves at most {MAX_WINDOW_COLUMNS} {WINDOW_LIMIT}, \
                             and this view puts {} in one (level {level}, slice {}, \
                             base scale {}); lower --base-scale or use --engine shearwarp",
                            b.max_columns, b.s, f.base_scale
                        )));
                    }
                    let job = SlabJob {
                        d: arith,
                        memory,
                        skew: &skew,
                        ring,
                        lengths,
                        blocks,
                        own_from: s0 - warm,
                        j: JContext {
                            nj,
                            bw,
                            needed,
                            opaque: &opaque,
                        },
                        k: Some(KContext::new(f, nkl, &opaque)),
                        cycle0: level_start + ((warm - s_lo) * slice_cycles) as u64,
                        count_drain: last_group && i + 1 == group.len(),
                        faults: settings.faults,
                    };
                    sink.clear(job.cycle0);
                    let mut c = run_slab(&job, lanes, &mut NoObserver, sink);
                    c.max_columns = job.blocks.iter().map(|b| b.max_columns).max().unwrap_or(0);
                    Ok(c)
                })
                .collect();
            let outs: Vec<SlabCounters> = outs.into_iter().collect::<Result<_>>()?;
            let (composited, last) = state.composite(arith, classifier, &sinks[..group.len()]);
            counts.samples_composited += composited;
            last_composite = last_composite.max(last);
            add_slab_counters(&mut counts, &mut level_counters, &outs);
        }
        level_counters.slices = (s_hi + 1 - s_lo) as u64;
        clock += level_counters.cycles;
        counts.levels.push(level_counters);
        progress(done as u64 + 1, levels_used.len() as u64);
    }
    // The last samples' classification and compositing.
    counts.cycles = clock + state.latency;
    counts.lane_cycles = counts.cycles * n_p as u64;
    counts.last_composite_cycle = last_composite.unwrap_or(0);
    counts.fill_latency = counts
        .last_composite_cycle
        .saturating_sub(counts.last_read_cycle);
    counts.frame_seconds = frame_time_seconds(counts.cycles, T_M_SECONDS);
    counts.frame_rate_hz = frame_rate_from_cycles(counts.cycles, T_M_SECONDS);
    Ok((state.base_image(arith, classifier, f, needed), counts))
}

/// Loads levels `levels` of the pyramid into the skewed memory of `n_p` modules, in the
/// datapath's arithmetic `arith`, kept in `prepared` for every later frame
/// (`Renderer::prepare`; a frame loads what is missing itself).
pub(crate) fn load_memory(
    prepared: &Prepared<'_>,
    levels: &[u32],
    n_p: usize,
    arith: crate::datapath::arith::Arith,
) -> Result<()> {
    let Some(&top) = levels.iter().max() else {
        return Ok(());
    };
    let skew = SkewedMemory::for_pyramid(n_p, prepared.pyramid().base().dims(), top + 1)?;
    with_arith!(arith, |a| {
        for &level in levels {
            memory_read::skewed_modules(a, arith, prepared, &skew, level);
        }
    });
    Ok(())
}

/// Renders with the emulator: factor, emulate the base plane, warp (as the shear-warp engine).
pub(crate) fn render(
    prepared: &Prepared<'_>,
    camera: &Camera,
    classifier: &Classifier,
    settings: &EmulatorSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, EmulatorCounts)> {
    if settings.datapath.owned.is_some() || prepared.window().is_some() {
        return Err(Error::InvalidSetting(
            "the emulator renders whole volumes only: a brick or a window of the volume \
             (sort-last rendering) renders with --engine shearwarp"
                .into(),
        ));
    }
    let volume: &Arc<crate::Volume> = prepared.pyramid().base();
    let (dims, spacing) = (volume.dims(), volume.spacing());
    let mut scale = settings
        .datapath
        .base_scale
        .resolve(dims, spacing, camera)?;
    loop {
        let f = Factorization::with_base_scale(dims, spacing, camera, scale)?
            .cropped(settings.datapath.crop)?;
        let warp = Warp::new(&f, camera);
        let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
        match composite_base_plane(&f, prepared, classifier, settings, &needed, progress) {
            // `auto` asks for the base plane matched to the image; where the i-stage cannot
            // hold that many rays in a window, it takes the densest one it can (the counters
            // report which: render the shear-warp engine at that scale for the same bits).
            Err(Error::InvalidSetting(m))
                if settings.datapath.base_scale == BaseScale::Auto
                    && scale > 1
                    && m.contains(WINDOW_LIMIT) =>
            {
                scale -= 1;
            }
            result => {
                let (base, counts) = result?;
                return Ok((warp.warp(&base), counts));
            }
        }
    }
}
