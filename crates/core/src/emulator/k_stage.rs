//! Step 5: the k-delay, the ray join and the k-stage (§4.4, Fig. 5 (a), Fig. 8, App. A:
//! `T_d3 = V^2/N_p`).
//!
//! Each lane has `M - 1` **k-delay** FIFOs of one level slice of cycles (`(px / N_p) ny'`,
//! Table 2 with the erratum), in series: the first takes the lane's j-stage results, the `n`-th
//! the `(n-1)`-th's output, so at every cycle the `n`-th output is what the lane's j-stage
//! produced `n` slices ago at the same point of the slice. (The read schedule does not rotate
//! with the slice, so no sideways pass is needed here.)
//!
//! **Ray join** (not drawn in the paper). The paper's k-stage combines the outputs of one slot
//! over `M` slices, which is the same ray only if rays do not move between slices. Here a ray's
//! position shifts with the shear (and, in perspective, grows with depth), so its partial sums of
//! consecutive slices leave the k-delays at slightly different cycles and lanes. The join is a
//! ray-addressed store beside the k-stage: each partial sum a ray needs for the sample slices
//! completing now is held there as it arrives (from the j-stage or a k-delay output), and the
//! ray's k-stage runs (all `M` taps in one cycle, direct form) in the cycle its last one arrives.
//! Its measured size is the most rays waiting at once (`k_join_max_rays` in `--stats`).

use super::shear_block::SliceBlock;
use super::Datapath;
use crate::delay::WordDelay;
use crate::kernel::MAX_TAPS;
use crate::shear::Factorization;

/// A sample leaving the k-stage: base pixel, sample slice, the cycle, the value.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Sample<V> {
    pub idx: u32,
    pub k: u32,
    pub cycle: u64,
    pub value: V,
}

/// A ray waiting in the join: the slice it waits in (`stamp`, 1-based), the partial sums it
/// needs and has, by slice offset.
#[derive(Clone, Copy)]
struct Waiting<V> {
    stamp: u32,
    need: u8,
    have: u8,
    vals: [V; MAX_TAPS],
}

/// The k-stage's inputs that do not change during a slab.
pub(crate) struct KContext<'a> {
    pub f: &'a Factorization,
    pub nkl: usize,
    pub bw: usize,
    pub opaque: &'a [bool],
}

/// Every lane's k-delays, the join and the samples produced.
pub(crate) struct KStage<V> {
    n_p: usize,
    taps: usize,
    /// FIFO `n` (1-based) of lane `p`: `fifos[p * (M - 1) + n - 1]`; the tag is the stream
    /// block + 1 of the word.
    fifos: Vec<WordDelay<(u32, V), u32>>,
    input: Vec<(u32, V)>,
    output: Vec<(u32, V)>,
    join: Vec<Waiting<V>>,
    waiting: usize,
    max_waiting: usize,
}

impl<V: Copy + Default> KStage<V> {
    pub fn new(n_p: usize, taps: usize, depth: usize, pixels: usize) -> Self {
        KStage {
            n_p,
            taps,
            fifos: (0..n_p * (taps - 1))
                .map(|_| WordDelay::new(depth))
                .collect(),
            input: Vec::new(),
            output: Vec::new(),
            join: vec![
                Waiting {
                    stamp: 0,
                    need: 0,
                    have: 0,
                    vals: [V::default(); MAX_TAPS],
                };
                pixels
            ],
            waiting: 0,
            max_waiting: 0,
        }
    }

    /// The most non-empty words and entries one k-delay FIFO held at once.
    pub fn max_words(&self) -> (usize, usize) {
        let w = self.fifos.iter().map(|f| f.max_words()).max().unwrap_or(0);
        let e = self
            .fifos
            .iter()
            .map(|f| f.max_entries())
            .max()
            .unwrap_or(0);
        (w, e)
    }

    pub fn max_waiting(&self) -> usize {
        self.max_waiting
    }

    pub fn busy(&self) -> bool {
        self.waiting > 0
    }

    /// One cycle: the k-delays take the j-stage results of last cycle (`j_out`, of stream block
    /// `j_block`), and the join takes them and the k-delay outputs; every ray whose partial sums
    /// are all there leaves as samples. `s_k` is the stream block whose sample slices complete
    /// now (`None` in the warm-up or before the first results), `cycle` the global clock.
    #[allow(clippy::too_many_arguments)]
    pub fn step<D: Datapath<V = V>>(
        &mut self,
        d: &D,
        j_out: &[Vec<(u32, V)>],
        j_block: &[u32],
        blocks: &[SliceBlock<'_, D::W>],
        ctx: &KContext<'_>,
        s_k: Option<usize>,
        cycle: u64,
        emit: &mut dyn FnMut(Sample<V>),
    ) {
        let m1 = self.taps - 1;
        for p in 0..self.n_p {
            // The k-delay chain, and each word into the join with its slice offset.
            self.input.clear();
            self.input.extend_from_slice(&j_out[p]);
            let mut tag = if j_out[p].is_empty() {
                0
            } else {
                j_block[p] + 1
            };
            if let Some(s) = s_k {
                self.join_word(d, 0, tag, blocks, ctx, s, cycle, emit);
            }
            for n in 1..=m1 {
                self.output.clear();
                let fifo = &mut self.fifos[p * m1 + n - 1];
                tag = fifo.step(&self.input, tag, &mut self.output);
                std::mem::swap(&mut self.input, &mut self.output);
                if let Some(s) = s_k {
                    self.join_word(d, n, tag, blocks, ctx, s, cycle, emit);
                }
            }
        }
    }

    /// The entries in `self.input`, partial sums of stream block `tag - 1`, arriving at the join
    /// from slice offset `n` while the sample slices of block `s` complete.
    #[allow(clippy::too_many_arguments)]
    fn join_word<D: Datapath<V = V>>(
        &mut self,
        d: &D,
        n: usize,
        tag: u32,
        blocks: &[SliceBlock<'_, D::W>],
        ctx: &KContext<'_>,
        s: usize,
        cycle: u64,
        emit: &mut dyn FnMut(Sample<V>),
    ) {
        if self.input.is_empty() || s < n || tag as usize != s - n + 1 {
            // A word of another slice than this offset's (a fault, or none) joins nothing.
            return;
        }
        let block = &blocks[s];
        if block.fires.is_empty() {
            return;
        }
        let m = self.taps;
        let stamp = s as u32 + 1;
        for &(idx, v) in &self.input {
            let w = &mut self.join[idx as usize];
            if w.stamp != stamp {
                *w = Waiting {
                    stamp,
                    need: need_mask(ctx, block, idx, m),
                    have: 0,
                    vals: [V::default(); MAX_TAPS],
                };
            }
            let bit = 1u8 << n;
            if w.need & bit == 0 || w.have & bit != 0 {
                continue;
            }
            if w.have == 0 {
                self.waiting += 1;
                self.max_waiting = self.max_waiting.max(self.waiting);
            }
            w.vals[n] = v;
            w.have |= bit;
            if w.have != w.need {
                continue;
            }
            // The ray's k-stage: one sample per completing slice it lies inside at.
            self.waiting -= 1;
            let vals = w.vals;
            w.need = 0;
            let (u, vv) = ray_of(ctx, idx);
            for &(k, first, wk) in &block.fires {
                if !ctx.f.sample_inside(u, vv, k) {
                    continue;
                }
                let mut taps = [V::default(); MAX_TAPS];
                for (q, tap) in taps[..m].iter_mut().enumerate() {
                    let t = (first + q as i64).clamp(0, ctx.nkl as i64 - 1) as usize;
                    *tap = vals[block.s - t];
                }
                emit(Sample {
                    idx,
                    k: k as u32,
                    cycle,
                    value: d.dot(wk.as_slice(), &taps[..m]),
                });
            }
        }
    }
}

/// The base-plane position of pixel `idx`.
#[inline]
fn ray_of(ctx: &KContext<'_>, idx: u32) -> (i64, i64) {
    let idx = idx as usize;
    ctx.f.base_position(idx % ctx.bw, idx / ctx.bw)
}

/// The slice offsets whose partial sums the ray of pixel `idx` needs for the sample slices
/// completing at `block`: those of the sample slices it lies inside at (none if it is opaque).
fn need_mask<W>(ctx: &KContext<'_>, block: &SliceBlock<'_, W>, idx: u32, m: usize) -> u8 {
    if ctx.opaque[idx as usize] {
        return 0;
    }
    let (u, v) = ray_of(ctx, idx);
    let mut need = 0u8;
    for &(k, first, _) in &block.fires {
        if ctx.f.sample_inside(u, v, k) {
            for q in 0..m {
                let t = (first + q as i64).clamp(0, ctx.nkl as i64 - 1) as usize;
                need |= 1 << (block.s - t);
            }
        }
    }
    need
}
