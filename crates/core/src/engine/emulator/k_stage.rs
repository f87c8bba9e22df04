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
use super::{pair_mut, Datapath};
use crate::datapath::kernel::MAX_TAPS;
use crate::engine::emulator::delay::WordDelay;
use crate::geometry::shear::Factorization;

/// A sample leaving the k-stage: base pixel, sample slice, the value. (Its cycle is kept beside
/// it: [`SampleSink::cycles`].)
#[derive(Clone, Copy, Debug)]
pub(crate) struct Sample<V> {
    pub idx: u32,
    pub k: u32,
    pub value: V,
}

/// A ray's place in the join: the slice it waits in (`stamp`, 1-based), the partial sums it
/// needs and has, by slice offset (bit masks). The sums are beside it in `KStage::sums`.
#[derive(Clone, Copy, Default)]
struct Waiting {
    stamp: u32,
    need: u8,
    have: u8,
}

/// The k-stage's inputs that do not change during a slab.
pub(crate) struct KContext<'a> {
    pub f: &'a Factorization,
    pub nkl: usize,
    pub bw: usize,
    bw_divisor: Divisor,
    pub opaque: &'a [bool],
}

impl<'a> KContext<'a> {
    pub fn new(f: &'a Factorization, nkl: usize, opaque: &'a [bool]) -> Self {
        KContext {
            f,
            nkl,
            bw: f.base_size[0],
            bw_divisor: Divisor::new(f.base_size[0]),
            opaque,
        }
    }
}

/// `n / d` and `n mod d` for 32-bit `n` by one multiply with `c = ceil(2^64 / d)` (exact for
/// every 32-bit `n` and `d > 1`: Lemire, Kaser and Kurz 2019), where a hardware divide per ray
/// would cost more than the ray's k-stage arithmetic.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Divisor {
    d: u32,
    c: u64,
}

impl Divisor {
    pub fn new(d: usize) -> Self {
        let d = u32::try_from(d.max(1)).expect("a base plane under 2^32 pixels wide");
        Divisor {
            d,
            c: if d == 1 { 0 } else { u64::MAX / d as u64 + 1 },
        }
    }

    /// `(n mod d, n / d)`.
    #[inline]
    pub fn rem_quot(self, n: u32) -> (usize, usize) {
        if self.d == 1 {
            return (0, n as usize);
        }
        let q = ((self.c as u128 * n as u128) >> 64) as u32;
        ((n - q * self.d) as usize, q as usize)
    }
}

/// Where the k-stage's samples go: sorted into bands of base-plane rows for compositing.
pub(crate) struct SampleSink<V> {
    pub bands: Vec<Vec<Sample<V>>>,
    /// The cycle (of the slab's stream: [`SampleSink::cycle0`] is the stream's first) each
    /// sample of `bands` left the k-stage, non-decreasing along a band. Kept apart, as only the
    /// last composited sample's is read.
    pub cycles: Vec<Vec<u32>>,
    /// Pixels per band: `1 << shift`.
    shift: u32,
    /// Samples produced.
    pub count: u64,
    /// The global cycle of the stream's cycle 0.
    pub cycle0: u64,
}

impl<V> SampleSink<V> {
    /// Bands of `band_pixels` pixels (a power of two) covering `pixels`.
    pub fn new(pixels: usize, band_pixels: usize) -> Self {
        assert!(band_pixels.is_power_of_two());
        let bands = pixels.div_ceil(band_pixels).max(1);
        SampleSink {
            bands: (0..bands).map(|_| Vec::new()).collect(),
            cycles: (0..bands).map(|_| Vec::new()).collect(),
            shift: band_pixels.trailing_zeros(),
            count: 0,
            cycle0: 0,
        }
    }
    /// Empties the bands, keeping their storage, for a stream starting at global cycle
    /// `cycle0`.
    pub fn clear(&mut self, cycle0: u64) {
        self.cycle0 = cycle0;
        for band in &mut self.bands {
            band.clear();
        }
        for band in &mut self.cycles {
            band.clear();
        }
        self.count = 0;
    }
    #[inline]
    fn push(&mut self, s: Sample<V>, cycle: u32) {
        let band = (s.idx >> self.shift) as usize;
        self.bands[band].push(s);
        let cycles = &mut self.cycles[band];
        debug_assert!(cycles.last().is_none_or(|&c| c <= cycle));
        cycles.push(cycle);
        self.count += 1;
    }
}

/// Every lane's k-delays and the join.
pub(crate) struct KStage<V> {
    n_p: usize,
    taps: usize,
    /// FIFO `n` (1-based) of lane `p`: `fifos[p * (M - 1) + n - 1]`; the tag is the stream
    /// block + 1 of the word. FIFO `n`'s output is the lane's word of slice offset `n`.
    fifos: Vec<WordDelay<(u32, V), u32>>,
    /// The tags of the words of the lane being stepped, by slice offset.
    tags: Vec<u32>,
    /// Which entries of the j-stage word met their ray at the same place of every k-delay
    /// output (the paper's path: the ray did not move).
    aligned: Vec<bool>,
    join: Vec<Waiting>,
    /// The partial sums held for each ray: `sums[idx * M + offset]`.
    sums: Vec<V>,
    waiting: usize,
    max_waiting: usize,
    /// The block whose rays wait now, and the rays of earlier blocks that never completed
    /// (0 unless a delay is mis-sized: a ray's partial sums all leave the k-delays within its
    /// slice's cycles).
    waiting_block: Option<usize>,
    unfinished: u64,
}

impl<V: Copy + Default> KStage<V> {
    pub fn new() -> Self {
        KStage {
            n_p: 0,
            taps: 1,
            fifos: Vec::new(),
            tags: Vec::new(),
            aligned: Vec::new(),
            join: Vec::new(),
            sums: Vec::new(),
            waiting: 0,
            max_waiting: 0,
            waiting_block: None,
            unfinished: 0,
        }
    }

    /// Sizes the lanes' k-delays for a level with `set_depth` (which clears them) and empties
    /// the join; `width` is the most j-stage results one lane produces in a cycle in the slab.
    pub fn configure(
        &mut self,
        n_p: usize,
        taps: usize,
        depth: usize,
        width: usize,
        pixels: usize,
    ) {
        WordDelay::set_all(&mut self.fifos, n_p * (taps - 1), depth, width);
        self.tags.clear();
        self.tags.resize(taps, 0);
        self.join.clear();
        self.join.resize(pixels, Waiting::default());
        self.sums.resize(pixels * taps, V::default());
        self.n_p = n_p;
        self.taps = taps;
        self.waiting = 0;
        self.max_waiting = 0;
        self.waiting_block = None;
        self.unfinished = 0;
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

    /// The k-delay's length as built (0 when the kernel has one tap: no k-delay).
    pub fn depth(&self) -> usize {
        self.fifos.first().map_or(0, |f| f.depth())
    }

    pub fn max_waiting(&self) -> usize {
        self.max_waiting
    }

    /// Rays that waited in the join for a partial sum that never came (must be 0).
    pub fn unfinished(&self) -> u64 {
        self.unfinished + self.waiting as u64
    }

    /// One cycle: the k-delays take the j-stage results of last cycle (`j_out`, of stream block
    /// `j_block`); then each lane's k-stage combines, for every ray, its partial sums of the
    /// last `M` slices: straight from the k-delay outputs where the ray sits at the same place
    /// of each (it did not move), else through the join. `s_k` is the stream block whose sample
    /// slices complete now (`None` in the warm-up), `cycle` the stream's clock.
    #[allow(clippy::too_many_arguments)]
    pub fn step<D: Datapath<V = V>>(
        &mut self,
        d: &D,
        j_out: &[Vec<(u32, V)>],
        j_block: &[u32],
        blocks: &[SliceBlock<'_, D::W>],
        ctx: &KContext<'_>,
        s_k: Option<usize>,
        cycle: u32,
        sink: &mut SampleSink<V>,
    ) {
        let (m, m1) = (self.taps, self.taps - 1);
        if s_k != self.waiting_block {
            // A new slice's sample slices: whoever still waits will not complete.
            self.unfinished += self.waiting as u64;
            self.waiting = 0;
            self.waiting_block = s_k;
        }
        // (The FIFOs are taken out for the cycle, so that the join can be written while their
        // outputs are read.)
        let mut fifos = std::mem::take(&mut self.fifos);
        for p in 0..self.n_p {
            // The k-delay chain: FIFO 1 takes the j-stage word, FIFO n FIFO n - 1's output.
            let mut tag = if j_out[p].is_empty() {
                0
            } else {
                j_block[p] + 1
            };
            self.tags[0] = tag;
            for n in 1..=m1 {
                let i = p * m1 + n - 1;
                tag = if n == 1 {
                    fifos[i].step(&j_out[p], tag)
                } else {
                    let (fifo, from) = pair_mut(&mut fifos, i, i - 1);
                    fifo.step(from.output(), tag)
                };
                self.tags[n] = tag;
            }
            let Some(s) = s_k else { continue };
            let block = &blocks[s];
            if block.fires.is_empty() {
                continue;
            }
            // The lane's words by slice offset: the j-stage's, then the k-delays' outputs.
            let lane = &fifos[p * m1..(p + 1) * m1];
            let word0: &[(u32, V)] = &j_out[p];
            let word = |n: usize| if n == 0 { word0 } else { lane[n - 1].output() };
            // A word belongs to offset n only if it carries slice s - n (else it is a fault).
            let valid = |n: usize, tag: u32| s >= n && tag as usize == s - n + 1;
            self.aligned.clear();
            self.aligned.resize(word0.len(), false);
            // (Offsets before the stream's first slice are never needed.)
            let reach = m.min(s + 1);
            let mut aligned = 0;
            if (0..reach).all(|n| valid(n, self.tags[n])) {
                for (i, &(idx, v0)) in word0.iter().enumerate() {
                    let same = (1..reach).all(|n| word(n).get(i).is_some_and(|e| e.0 == idx));
                    if !same {
                        continue;
                    }
                    self.aligned[i] = true;
                    aligned += 1;
                    let mut vals = [V::default(); MAX_TAPS];
                    vals[0] = v0;
                    for (n, val) in vals.iter_mut().enumerate().take(reach).skip(1) {
                        *val = word(n)[i].1;
                    }
                    if !ctx.opaque[idx as usize] {
                        fire(d, ctx, block, idx, &vals[..m], cycle, sink);
                    }
                }
            }
            // The rest through the join.
            if (0..m).all(|n| !valid(n, self.tags[n]) || word(n).len() == aligned) {
                continue; // every entry was the paper's path
            }
            for n in 0..m {
                if !valid(n, self.tags[n]) {
                    continue;
                }
                for (i, &(idx, v)) in word(n).iter().enumerate() {
                    if !self.aligned.get(i).copied().unwrap_or(false) {
                        self.join_entry(d, ctx, block, idx, n, v, cycle, sink);
                    }
                }
            }
        }
        self.fifos = fifos;
    }

    /// One partial sum arriving at the join: ray `idx`, slice offset `n`, while the sample
    /// slices of `block` complete. The ray's k-stage runs when its last one is there.
    #[allow(clippy::too_many_arguments)]
    fn join_entry<D: Datapath<V = V>>(
        &mut self,
        d: &D,
        ctx: &KContext<'_>,
        block: &SliceBlock<'_, D::W>,
        idx: u32,
        n: usize,
        v: V,
        cycle: u32,
        sink: &mut SampleSink<V>,
    ) {
        let m = self.taps;
        let stamp = block.s as u32 + 1;
        let w = &mut self.join[idx as usize];
        if w.stamp != stamp {
            *w = Waiting {
                stamp,
                need: need_mask(ctx, block, idx, m),
                have: 0,
            };
        }
        let bit = 1u8 << n;
        if w.need & bit == 0 || w.have & bit != 0 {
            return;
        }
        if w.have == 0 {
            self.waiting += 1;
            self.max_waiting = self.max_waiting.max(self.waiting);
        }
        let sums = &mut self.sums[idx as usize * m..(idx as usize + 1) * m];
        sums[n] = v;
        w.have |= bit;
        if w.have == w.need {
            self.waiting -= 1;
            w.need = 0;
            fire(d, ctx, block, idx, sums, cycle, sink);
        }
    }
}

/// The k-stage of one ray: one sample per completing slice it lies inside at, from its partial
/// sums by slice offset (`vals[n]`: slice `block.s - n`).
#[inline]
fn fire<D: Datapath>(
    d: &D,
    ctx: &KContext<'_>,
    block: &SliceBlock<'_, D::W>,
    idx: u32,
    vals: &[D::V],
    cycle: u32,
    sink: &mut SampleSink<D::V>,
) {
    let m = vals.len();
    let (u, v) = ray_of(ctx, idx);
    for &(k, first, wk) in &block.fires {
        if !ctx.f.sample_inside(u, v, k) {
            continue;
        }
        let mut taps = [D::V::default(); MAX_TAPS];
        for (q, tap) in taps[..m].iter_mut().enumerate() {
            let t = (first + q as i64).clamp(0, ctx.nkl as i64 - 1) as usize;
            *tap = vals[block.s - t];
        }
        let value = d.dot(wk.as_slice(), &taps[..m]);
        sink.push(
            Sample {
                idx,
                k: k as u32,
                value,
            },
            cycle,
        );
    }
}

/// The base-plane position of pixel `idx`.
#[inline]
fn ray_of(ctx: &KContext<'_>, idx: u32) -> (i64, i64) {
    let (a, b) = ctx.bw_divisor.rem_quot(idx);
    debug_assert_eq!((a, b), (idx as usize % ctx.bw, idx as usize / ctx.bw));
    ctx.f.base_position(a, b)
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

#[cfg(test)]
mod tests {
    use super::Divisor;

    #[test]
    fn the_divisor_divides_exactly_at_the_ends_of_32_bits() {
        for d in [
            1usize,
            2,
            3,
            7,
            255,
            256,
            513,
            4097,
            65_535,
            1 << 20,
            (1 << 31) + 1,
        ] {
            let div = Divisor::new(d);
            let mut x = 0x9E37_79B9u32;
            let ends = [0, 1, d as u32 - 1, d as u32, u32::MAX - 1, u32::MAX];
            for n in ends.into_iter().chain((0..2000).map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                x
            })) {
                let want = ((n as usize) % d, (n as usize) / d);
                assert_eq!(div.rem_quot(n), want, "{n} / {d}");
            }
        }
    }
}
