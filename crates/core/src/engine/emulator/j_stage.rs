//! Step 4: the j-delay and the j-stage (§4.4, Fig. 5 (a), Fig. 8, App. A: `T_d2 = V/N_p`).
//!
//! Each lane has `M - 1` **j-delay** FIFOs of one row of cycles (`px / N_p`, Table 2). The
//! first takes the lane's own i-stage result; the `n`-th takes the left-hand neighbour's
//! `(n-1)`-th output, because the skew puts a position one lane further right in each row: so
//! the `n`-th output of lane `p - 1` is, at every cycle, the i-stage result of the same window
//! `n` rows up. The j-stage of lane `p` combines its own result and those outputs (the `M` rows of
//! a j-window, direct form: all taps in one cycle) for every ray whose j-window ends at this row.
//! A word is the window's [`super::MAX_WINDOW_COLUMNS`]-wide bus, of which only the columns in
//! use are stored.

use super::i_stage::IStage;
use super::shear_block::SliceBlock;
use super::{pair_mut, Datapath};
use crate::datapath::kernel::MAX_TAPS;
use crate::engine::emulator::delay::WordDelay;

/// The j-stage's inputs that do not change during a slab.
pub(crate) struct JContext<'a> {
    pub nj: usize,
    pub bw: usize,
    pub needed: &'a [Option<(usize, usize)>],
    pub opaque: &'a [bool],
}

/// Every lane's j-delays and j-stage output register.
pub(crate) struct JStage<V> {
    n_p: usize,
    taps: usize,
    /// FIFO `n` (1-based) of lane `p`: `fifos[p * (M - 1) + n - 1]`; its output this cycle
    /// is [`WordDelay::output`].
    fifos: Vec<WordDelay<V, ()>>,
    /// This cycle's j-stage results per lane: `(base pixel, in-slice partial sum)`.
    pub out: Vec<Vec<(u32, V)>>,
    /// The stream block of each lane's results.
    pub out_block: Vec<u32>,
    /// Each lane's left-hand neighbour (the one two to the left under the fault).
    left_of: Vec<usize>,
    skip_neighbour: bool,
}

impl<V: Copy + Default> JStage<V> {
    pub fn new() -> Self {
        JStage {
            n_p: 0,
            taps: 1,
            fifos: Vec::new(),
            out: Vec::new(),
            out_block: Vec::new(),
            left_of: Vec::new(),
            skip_neighbour: false,
        }
    }

    /// Sizes the lanes' j-delays for a level with `set_depth` (which clears them); `width` is
    /// the most columns a window serves in the slab (the bus width stored).
    pub fn configure(
        &mut self,
        n_p: usize,
        taps: usize,
        depth: usize,
        width: usize,
        skip_neighbour: bool,
    ) {
        let n = n_p * (taps - 1);
        WordDelay::set_all(&mut self.fifos, n, depth, width);
        self.out.resize_with(n_p, Vec::new);
        self.out.iter_mut().for_each(Vec::clear);
        self.out_block.clear();
        self.out_block.resize(n_p, 0);
        self.n_p = n_p;
        self.taps = taps;
        self.skip_neighbour = skip_neighbour;
        let hop = if skip_neighbour { 2 } else { 1 };
        self.left_of = (0..n_p).map(|p| (p + n_p - hop % n_p) % n_p).collect();
    }

    /// The most non-empty words one j-delay FIFO held at once.
    pub fn max_words(&self) -> usize {
        self.fifos.iter().map(|f| f.max_words()).max().unwrap_or(0)
    }

    /// The j-delay's length as built (0 when the kernel has one tap: no j-delay).
    pub fn depth(&self) -> usize {
        self.fifos.first().map_or(0, |f| f.depth())
    }

    /// One cycle: the j-delays take the i-stage results of last cycle, then each lane
    /// combines its window's rows for the rays completing there. Returns the j-stage results of
    /// own slices (blocks from `own_from`).
    pub fn step<D: Datapath<V = V>>(
        &mut self,
        d: &D,
        i_stage: &IStage<V>,
        blocks: &[SliceBlock<'_, D::W>],
        ctx: &JContext<'_>,
        own_from: usize,
    ) -> u64 {
        let (n_p, m1) = (self.n_p, self.taps - 1);
        // The j-delay chain: FIFO 1 takes the lane's own result, FIFO n the left-hand
        // neighbour's FIFO n - 1 output of this cycle.
        for n in 1..=m1 {
            for q in 0..n_p {
                let idx = q * m1 + n - 1;
                if n == 1 {
                    let io = &i_stage.out[q];
                    let input = if io.valid { i_stage.result(io) } else { &[] };
                    self.fifos[idx].step(input, ());
                } else {
                    // (FIFO n - 1 of every lane stepped first: its output is this cycle's.)
                    let src = self.left_of[q] * m1 + n - 2;
                    let (fifo, from) = pair_mut(&mut self.fifos, idx, src);
                    fifo.step(from.output(), ());
                }
            }
        }
        // The j-stage: rays whose j-window ends at the window's row.
        let mut outputs = 0;
        for p in 0..n_p {
            self.out[p].clear();
            let io = &i_stage.out[p];
            if !io.valid {
                continue;
            }
            let vals = i_stage.result(io);
            let block = &blocks[io.block as usize];
            let cols = block.slot(io.slot as usize);
            let row = io.row as i64;
            let from = self.left_of[p] * m1;
            for &(b, first, wj) in block.completing(io.row as usize) {
                let Some((lo, hi)) = ctx.needed[b as usize] else {
                    continue;
                };
                for (j, col) in cols.iter().enumerate().take(io.n as usize) {
                    let a = col.a as usize;
                    let idx = b as usize * ctx.bw + a;
                    if a < lo || a > hi || ctx.opaque[idx] {
                        continue;
                    }
                    let mut taps = [V::default(); MAX_TAPS];
                    for (mm, tap) in taps[..m1 + 1].iter_mut().enumerate() {
                        let q = (first + mm as i64).clamp(0, ctx.nj as i64 - 1);
                        let depth = (row - q) as usize;
                        *tap = if depth == 0 {
                            vals[j]
                        } else {
                            self.fifos[from + depth - 1]
                                .output()
                                .get(j)
                                .copied()
                                .unwrap_or_default()
                        };
                    }
                    self.out[p].push((idx as u32, d.dot(wj.as_slice(), &taps[..m1 + 1])));
                }
            }
            self.out_block[p] = io.block;
            if (io.block as usize) >= own_from {
                outputs += self.out[p].len() as u64;
            }
        }
        outputs
    }
}
