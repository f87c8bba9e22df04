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
//! Table 2 (adaptive column, level with factor `D`), with READING.md's erratum for the k-delay
//! (a level slice holds `(V/D)^2` voxels, not `V^2/D`):
//!
//! | delay | Table 2, adaptive | here, level `nx' x ny'` |
//! | --- | --- | --- |
//! | j-delay | `(V/D)/N_p` | `px/N_p` |
//! | k-delay | `(V/D)^2/N_p` | `(px/N_p) ny'` |
//! | left-folding | `(V/D)/N_p` | `px/N_p` |
//! | folding | `1` | `1` |
//!
//! with `px = ceil(nx'/N_p) N_p` the padded row of [`crate::skew`]: the pipelines read one padded
//! row in `px/N_p` cycles and one slice in `(px/N_p) ny'` cycles, so these are the times between a
//! voxel and its neighbour in the next scanline and the next slice.

use crate::skew::padded_row;

/// A circular FIFO addressed by a single pointer for read and write (the paper's variable delay
/// element): push a value, get the one pushed `depth` cycles before (`T::default()` until
/// filled).
///
/// Each [`DelayLine::step`] reads the word under the pointer, writes the input there and advances
/// the pointer modulo `depth`: the word comes back round after exactly `depth` steps.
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

    /// The value the next [`DelayLine::step`] will return (the oldest word), without stepping.
    /// For depth 0 there is no stored word: returns `T::default()`.
    pub fn peek(&self) -> T {
        if self.depth == 0 {
            T::default()
        } else {
            self.buf[self.ptr]
        }
    }

    /// The word pushed `d` steps before the most recent one (`d = 0`: the most recent), for
    /// `d < depth`: a tap of the delay line, as a shift register offers.
    pub fn tap(&self, d: usize) -> T {
        assert!(
            d < self.depth,
            "tap {d} of a delay line of depth {}",
            self.depth
        );
        self.buf[(self.ptr + 2 * self.depth - 1 - d) % self.depth]
    }

    /// Empties the line: the next `depth` outputs are `T::default()`.
    pub fn clear(&mut self) {
        self.buf.fill(T::default());
        self.ptr = 0;
    }
}

/// The delay lengths of Table 2 (adaptive column, with READING.md's erratum: k-delay
/// `(V/D)^2/N_p`, not `(V^2/D)/N_p`), generalised to a level of dims `nx' x ny'` and the padded
/// row `px` of [`crate::skew`]: j-delay `px/N_p`, k-delay `(px/N_p) ny'`, left-folding `px/N_p`,
/// folding `1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DelayLengths {
    pub j_delay: usize,
    pub k_delay: usize,
    pub left_folding: usize,
    pub folding: usize,
}

/// The delay lengths (Table 2, generalised) for a level of `level_dims = [nx', ny', nz']` read by
/// `n_p` pipelines. `nz'` does not enter: no delay spans more than a slice.
///
/// Panics if `n_p` is 0.
pub fn delay_lengths(level_dims: [usize; 3], n_p: usize) -> DelayLengths {
    assert!(
        n_p > 0,
        "delay lengths: the number of pipelines must be > 0"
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
        // Folding: the left half of a fold enters one slot early (Fig. 7 b), whatever V is.
        folding: 1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_zero_is_a_wire() {
        let mut d = DelayLine::<u8>::new(0);
        assert_eq!(d.step(7), 7);
    }

    #[test]
    fn fig8_lengths() {
        // Fig. 8: V = 8 (V >= N_p), N_p = 4: j-delay V/4, k-delay V^2/4.
        let l = delay_lengths([8, 8, 8], 4);
        assert_eq!(
            (l.j_delay, l.k_delay, l.left_folding, l.folding),
            (2, 16, 2, 1)
        );
    }
}
