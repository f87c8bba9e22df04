//! Delay FIFOs of the folded pipeline (paper §5.1, Fig. 7-8, Table 2).
//!
//! The j-stage of the convolution needs the previous scanline's partial sums, the k-stage the
//! previous slice's, and folding a beam of `V` voxels onto `N_p` pipelines shifts the left half by
//! one or by a scanline. Each is a delay element whose length depends on the level being read, so
//! the paper builds it as a circular FIFO with one pointer for read and write: the wrap-around
//! address sets the delay.
//!
//! ## Delay lengths, generalised
//!
//! Table 2 (adaptive column, level with factor `D`), with a correction of the k-delay (`docs/skew.md` §4)
//! (a level slice holds `(V/D)^2` voxels, not `V^2/D`):
//!
//! | delay | Table 2, adaptive | here, level `nx' x ny'` |
//! | --- | --- | --- |
//! | j-delay | `(V/D)/N_p` | `px/N_p` |
//! | k-delay | `(V/D)^2/N_p` | `(px/N_p) ny'` |
//! | left-folding | `(V/D)/N_p` | `px/N_p` |
//! | folding | `1` | `1` |
//!
//! with `px = ceil(nx'/N_p) N_p` the padded row of [`crate::engine::emulator::skew`]: the pipelines read one padded
//! row in `px/N_p` cycles and one slice in `(px/N_p) ny'` cycles, so these are the times between a
//! voxel and its neighbour in the next scanline and the next slice.

use crate::engine::emulator::skew::padded_row;

/// A circular FIFO addressed by a single pointer for read and write (the paper's variable delay
/// element): push a value, get the one pushed `depth` cycles before (`T::default()` until
/// filled).
///
/// Each [`DelayLine::step`] reads the word under the pointer, writes the input there and advances
/// the pointer modulo `depth`: the word comes back round after exactly `depth` steps.
#[cfg(test)]
#[derive(Clone, Debug)]
pub struct DelayLine<T> {
    /// Storage; the first `depth` words are in use (the rest is the unused capacity of a longer
    /// level).
    buf: Vec<T>,
    /// The wrap-around address: the delay in cycles.
    depth: usize,
    /// The single read/write pointer, `< depth` (0 when `depth` is 0).
    ptr: usize,
}

#[cfg(test)]
impl<T: Copy + Default> DelayLine<T> {
    /// A delay line of `depth` cycles. Depth 0 passes the value through in the same cycle.
    pub fn new(depth: usize) -> Self {
        DelayLine {
            buf: vec![T::default(); depth],
            depth,
            ptr: 0,
        }
    }

    /// A delay line sized for delays up to `max_depth` (the longest level), at depth `max_depth`.
    pub fn with_capacity(max_depth: usize) -> Self {
        Self::new(max_depth)
    }

    /// Sets the delay for a new level (the paper changes the FIFO's maximum address) and clears
    /// the contents: values of the previous level must not leak into this one. Grows the storage
    /// if `depth` exceeds the capacity.
    pub fn set_depth(&mut self, depth: usize) {
        if depth > self.buf.len() {
            self.buf.resize(depth, T::default());
        }
        self.depth = depth;
        self.clear();
    }

    /// The delay in cycles.
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// The largest depth the storage holds without growing.
    pub fn capacity(&self) -> usize {
        self.buf.len()
    }

    /// One clock cycle: takes `input`, returns the input of `depth` cycles ago.
    #[inline]
    pub fn step(&mut self, input: T) -> T {
        // Depth 0 is a wire.
        if self.depth == 0 {
            return input;
        }
        // Read, then write, the same word; then advance the single pointer.
        let out = std::mem::replace(&mut self.buf[self.ptr], input);
        self.ptr += 1;
        if self.ptr == self.depth {
            self.ptr = 0;
        }
        out
    }

    /// Empties the line: the next `depth` outputs are `T::default()`.
    pub fn clear(&mut self) {
        self.buf.fill(T::default());
        self.ptr = 0;
    }
}

/// The delay lengths of Table 2 (adaptive column, with the k-delay corrected as `docs/skew.md` §4 says:
/// `(V/D)^2/N_p`, not `(V^2/D)/N_p`), generalised to a level of dims `nx' x ny'`, the padded
/// row `px` of [`crate::engine::emulator::skew`] and an `M`-tap kernel: j-delay `px/N_p`, k-delay `(px/N_p) ny'`,
/// left-folding `px/N_p`, folding `min(ceil((M-1)/N_p), px/N_p - 1)`.
///
/// This is the one source of these lengths: the emulator sizes its FIFOs from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DelayLengths {
    pub j_delay: usize,
    pub k_delay: usize,
    pub left_folding: usize,
    pub folding: usize,
}

/// The delay lengths (Table 2, generalised) for a level of `level_dims = [nx', ny', nz']` read by
/// `n_p` pipelines with a `taps`-tap kernel. `nz'` does not enter: no delay spans more than a
/// slice.
///
/// The folding delay is Table 2's `1` whenever the paper's assumptions hold (`M - 1 <= N_p`, so a
/// window reaches at most one fold ahead, and `V > N_p`, so there is a next fold). With fewer
/// pipelines a window reaches `ceil((M-1)/N_p)` folds ahead; with one fold per row (`V <= N_p`,
/// Fig. 5's special case) no tap comes from another fold and the delay is `0`.
///
/// Panics if `n_p` or `taps` is 0.
pub fn delay_lengths(level_dims: [usize; 3], n_p: usize, taps: usize) -> DelayLengths {
    assert!(
        n_p > 0 && taps > 0,
        "delay lengths: the number of pipelines and of taps must be > 0"
    );
    let [nx, ny, _] = level_dims;
    // Cycles to read one padded row with N_p pipelines.
    let row = padded_row(nx, n_p) / n_p;
    DelayLengths {
        // Next scanline: one row later.
        j_delay: row,
        // Next slice: ny' rows later.
        k_delay: row * ny,
        // Left-folding: V/N_p in Fig. 7, the time of one row, so it follows the padded row.
        left_folding: row,
        // Folding: the taps of a window's last fold enter this many cycles after its first.
        folding: (taps - 1).div_ceil(n_p).min(row - 1),
    }
}

/// The same delay in every lane: `lanes` FIFOs of `depth` words marked valid or a bubble, each
/// lane's its own storage, stepped together by one address counter (as identical FIFOs driven
/// by one address generator), each counting the valid words it holds. One step moves every
/// lane's word. (The i-stage's folding and left-folding delays.)
#[derive(Clone, Debug, Default)]
pub struct LaneDelays<T> {
    lanes: usize,
    depth: usize,
    ptr: usize,
    /// Word `d` of lane `p` at `buf[d * lanes + p]`.
    buf: Vec<(T, bool)>,
    /// Valid words each lane holds now.
    held: Vec<usize>,
    /// The most valid words one lane held at once.
    max_held: usize,
}

impl<T: Copy + Default> LaneDelays<T> {
    /// Sets `lanes` FIFOs of `depth` cycles (0 passes the input through) and clears them and
    /// their occupancy counts.
    pub fn set_depth(&mut self, lanes: usize, depth: usize) {
        self.lanes = lanes;
        self.depth = depth;
        self.ptr = 0;
        self.buf.clear();
        self.buf.resize(lanes * depth, (T::default(), false));
        self.held.clear();
        self.held.resize(lanes, 0);
        self.max_held = 0;
    }

    pub fn depth(&self) -> usize {
        self.depth
    }

    /// One clock cycle: lane `p` takes `words[p]` and `words[p]` becomes the word it took
    /// `depth` cycles ago.
    #[inline]
    pub fn step(&mut self, words: &mut [(T, bool)]) {
        if self.depth == 0 {
            return; // a wire
        }
        let row = &mut self.buf[self.ptr * self.lanes..(self.ptr + 1) * self.lanes];
        for ((word, stored), held) in words.iter_mut().zip(row).zip(&mut self.held) {
            std::mem::swap(word, stored);
            *held = *held + stored.1 as usize - word.1 as usize;
            self.max_held = self.max_held.max(*held);
        }
        self.ptr = if self.ptr + 1 == self.depth {
            0
        } else {
            self.ptr + 1
        };
    }

    /// The valid words lane `p` holds now.
    pub fn held(&self, p: usize) -> usize {
        self.held[p]
    }

    /// The most valid words one lane held at once.
    pub fn max_held(&self) -> usize {
        self.max_held
    }
}

/// A delay line of words of up to `width` entries and a tag (a `width`-wide bus of which a word
/// uses its first entries): push a word each cycle, and the word pushed `depth` cycles before
/// is on the output until the next cycle. One storage word per cycle of delay, addressed by a
/// single pointer as a [`DelayLine`], plus the output register: the word leaving is read where
/// it is stored ([`WordDelay::output`]), so the next FIFO of a chain or the stage after takes it
/// without a copy. The wrap-around address sets the delay.
///
/// A word of one entry (nearly every word: one ray per window) is stored in a plane of one
/// entry per slot, a wider word in a plane of `width` entries per slot; so the cycles of a
/// delay as long as a slice touch one entry each, not a bus.
#[derive(Clone, Debug)]
pub struct WordDelay<E, G> {
    width: usize,
    depth: usize,
    /// The slot on the output this cycle (written `depth` cycles ago); the next cycle writes
    /// its input there and outputs the slot after it.
    out: usize,
    /// Each slot's entry count and tag.
    meta: Vec<(u32, G)>,
    /// The entry of each one-entry word, by slot.
    single: Vec<E>,
    /// `(depth + 1) x width` entries: the words of two or more.
    wide: Vec<E>,
    /// Non-empty words and entries held (not counting the output register), and the most held
    /// at once.
    words: usize,
    held: usize,
    max_words: usize,
    max_entries: usize,
}

impl<E: Copy + Default, G: Copy + Default> WordDelay<E, G> {
    /// A delay of `depth` cycles for words of up to `width` entries.
    pub fn new(depth: usize, width: usize) -> Self {
        let mut d = WordDelay {
            width: 0,
            depth: 0,
            out: 0,
            meta: Vec::new(),
            single: Vec::new(),
            wide: Vec::new(),
            words: 0,
            held: 0,
            max_words: 0,
            max_entries: 0,
        };
        d.set_depth(depth, width);
        d
    }

    pub fn depth(&self) -> usize {
        self.depth
    }

    /// Sets the delay and the bus width for a new level, and clears the contents and the
    /// occupancy counts.
    pub fn set_depth(&mut self, depth: usize, width: usize) {
        self.depth = depth;
        self.width = width;
        // The output register is the slot after the one written first: slot 0 at cycle 0.
        self.out = depth;
        self.meta.clear();
        self.meta.resize(depth + 1, (0, G::default()));
        // (An entry is read only from a slot whose count says it was written since: the
        // planes need room, not clearing.)
        let grow = |plane: &mut Vec<E>, len: usize| {
            if plane.len() < len {
                plane.resize(len, E::default());
            }
        };
        grow(&mut self.single, depth + 1);
        if width > 1 {
            grow(&mut self.wide, (depth + 1) * width);
        }
        self.words = 0;
        self.held = 0;
        self.max_words = 0;
        self.max_entries = 0;
    }

    /// Makes `delays` `n` word delays, each set to `depth` and `width` (and cleared).
    pub fn set_all(delays: &mut Vec<Self>, n: usize, depth: usize, width: usize) {
        delays.resize_with(n, || WordDelay::new(0, 0));
        for d in delays.iter_mut() {
            d.set_depth(depth, width);
        }
    }

    /// One clock cycle: pushes the word `(input, tag)`; the word of `depth` cycles ago goes on
    /// the output ([`WordDelay::output`]) and its tag is returned (`G::default()` for an empty
    /// word). Depth 0 outputs `input` itself. Panics if `input` is wider than the bus.
    #[inline(always)]
    pub fn step(&mut self, input: &[E], tag: G) -> G {
        assert!(
            input.len() <= self.width,
            "a word of {} entries on a bus of {}",
            input.len(),
            self.width
        );
        // Write into last cycle's output slot (its word has been taken), output the next.
        let w = self.out;
        let o = if w == self.depth { 0 } else { w + 1 };
        self.out = o;
        let n_in = input.len();
        if n_in == 0 && self.meta[w].0 == 0 && self.meta[o].0 == 0 {
            return G::default(); // a bubble in, a bubble out, a bubble overwritten
        }
        match n_in {
            0 => {}
            1 => self.single[w] = input[0],
            n => self.wide[w * self.width..w * self.width + n].copy_from_slice(input),
        }
        self.meta[w] = (n_in as u32, tag);
        let (n_out, tag_out) = self.meta[o];
        let n_out = n_out as usize;
        self.words = self.words + (n_in > 0) as usize - (n_out > 0) as usize;
        self.held = self.held + n_in - n_out;
        self.max_words = self.max_words.max(self.words);
        self.max_entries = self.max_entries.max(self.held);
        if n_out > 0 {
            tag_out
        } else {
            G::default()
        }
    }

    /// The word on the output: the one pushed `depth` steps ago (empty before that).
    #[inline]
    pub fn output(&self) -> &[E] {
        let o = self.out;
        match self.meta[o].0 as usize {
            0 => &[],
            1 => std::slice::from_ref(&self.single[o]),
            n => &self.wide[o * self.width..o * self.width + n],
        }
    }

    /// The most non-empty words held at once (compare with the depth).
    pub fn max_words(&self) -> usize {
        self.max_words
    }

    /// The most entries held at once.
    pub fn max_entries(&self) -> usize {
        self.max_entries
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lane_delays_delay_each_lane_by_its_depth_and_count_what_it_holds() {
        let mut d = LaneDelays::<u32>::default();
        d.set_depth(3, 2);
        let mut seen = Vec::new();
        for t in 0..8u32 {
            // Lane p's word at cycle t is 10 t + p, valid on even cycles for lane 0 only.
            let mut words: Vec<(u32, bool)> =
                (0..3).map(|p| (10 * t + p, p > 0 || t % 2 == 0)).collect();
            d.step(&mut words);
            seen.push(words);
        }
        for (t, words) in seen.iter().enumerate() {
            for (p, &w) in words.iter().enumerate() {
                let want = t
                    .checked_sub(2)
                    .map_or((0, false), |s| ((10 * s + p) as u32, p > 0 || s % 2 == 0));
                assert_eq!(w, want, "cycle {t}, lane {p}");
            }
        }
        assert_eq!((d.held(0), d.held(1), d.max_held()), (1, 2, 2));
        let mut wire = LaneDelays::<u32>::default();
        wire.set_depth(2, 0);
        let mut words = [(5, true), (6, false)];
        wire.step(&mut words);
        assert_eq!(words, [(5, true), (6, false)]);
    }

    #[test]
    fn word_delay_delays_words_by_depth() {
        let mut d = WordDelay::<u8, u8>::new(2, 2);
        assert_eq!(d.step(&[1, 2], 7), 0);
        assert!(d.output().is_empty());
        assert_eq!(d.step(&[], 0), 0);
        assert!(d.output().is_empty());
        assert_eq!(d.step(&[3], 9), 7);
        assert_eq!(d.output(), [1, 2]);
        assert_eq!(d.step(&[], 0), 0);
        assert!(d.output().is_empty());
        assert_eq!(d.step(&[], 0), 9);
        assert_eq!(d.output(), [3]);
        assert_eq!((d.max_words(), d.max_entries()), (1, 2));
    }

    #[test]
    fn word_delay_of_depth_zero_outputs_its_input() {
        let mut d = WordDelay::<u8, u8>::new(0, 3);
        assert_eq!(d.step(&[4, 5, 6], 1), 1);
        assert_eq!(d.output(), [4, 5, 6]);
        assert_eq!(d.step(&[], 0), 0);
        assert!(d.output().is_empty());
        assert_eq!((d.max_words(), d.max_entries()), (0, 0));
    }

    #[test]
    fn word_delay_delays_every_word_by_its_depth_after_a_resize() {
        // A word pushed at cycle t is on the output at t + depth and nowhere else.
        for depth in [1usize, 2, 5] {
            let mut d = WordDelay::<u32, u32>::new(7, 3);
            d.set_depth(depth, 2);
            for t in 0..40u32 {
                let word: Vec<u32> = (0..t % 3).map(|e| t * 10 + e).collect();
                let tag = d.step(&word, t + 1);
                let sent = t.checked_sub(depth as u32).filter(|s| s % 3 > 0);
                let want: Vec<u32> =
                    sent.map_or(Vec::new(), |s| (0..s % 3).map(|e| s * 10 + e).collect());
                assert_eq!(d.output(), want, "depth {depth}, cycle {t}");
                assert_eq!(tag, sent.map_or(0, |s| s + 1), "depth {depth}, cycle {t}");
            }
        }
    }

    #[test]
    fn depth_zero_is_a_wire() {
        let mut d = DelayLine::<u8>::new(0);
        assert_eq!(d.step(7), 7);
    }

    #[test]
    fn fig8_lengths() {
        // Fig. 8: V = 8 (V >= N_p), N_p = 4: j-delay V/4, k-delay V^2/4.
        let l = delay_lengths([8, 8, 8], 4, 3);
        assert_eq!(
            (l.j_delay, l.k_delay, l.left_folding, l.folding),
            (2, 16, 2, 1)
        );
    }
}
