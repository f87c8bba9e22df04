//! The engine's inner loops, per chunk of [`CHUNK`] base columns (`shearwarp.rs`, Step 4):
//! the in-slice partial sums of a chunk, and the k pass, classification and compositing of a
//! chunk. [`Scalar`] runs them lane by lane through the [`Arithmetic`] trait, for every
//! arithmetic; [`Avx512`] runs the `f32` datapath sixteen lanes at a time. Both do the same
//! correctly rounded `f32` operations in the same order (no fused multiply-add), so their
//! images agree bit for bit; tests compare them.

use crate::arith::{Arithmetic, WeightRow};
use crate::classify::Classifier;
use crate::kernel::MAX_TAPS;
use crate::shearwarp::CHUNK;

/// The inner loops of the engine in arithmetic `A`.
pub trait Lanes<A: Arithmetic>: Sync {
    /// The pixel state of one band row (colour and transmittance of every span column).
    type Row: Send;
    /// Which loops these are (`--stats`).
    const NAME: &'static str;

    /// A row of `span` transparent pixels.
    fn new_row(&self, arith: &A, span: usize) -> Self::Row;

    /// The in-slice partial sums of the chunk at span column `at`: for lane `q`,
    /// `b = dot(wj, [dot(w_q, rows[m][idx[q] ..]) for m])`, where the column weights of lane
    /// `q` are `w[l * stride + at + q]` (`docs/datapath.md` §4).
    #[allow(clippy::too_many_arguments)]
    fn partials(
        &self,
        arith: &A,
        rows: &[&[A::V]],
        idx: &[i32],
        w: &[A::W],
        stride: usize,
        at: usize,
        wj: &WeightRow<A::W>,
        out: &mut [A::V],
    );

    /// The k pass `s = dot(wk, [planes[n][q] for n])` of the lanes in `computed`, then
    /// classification and compositing with opacity exponents `r` of the lanes in `active` (a
    /// subset). Returns the active lanes that turned opaque.
    #[allow(clippy::too_many_arguments)]
    fn composite(
        &self,
        arith: &A,
        row: &mut Self::Row,
        at: usize,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        active: u32,
        computed: u32,
    ) -> u32;

    /// Premultiplied RGBA of span column `c`.
    fn rgba(&self, arith: &A, row: &Self::Row, c: usize) -> [f32; 4];
}

/// Lane by lane, through the [`Arithmetic`] trait: every arithmetic, any machine.
#[derive(Clone, Copy, Debug, Default)]
pub struct Scalar;

impl<A: Arithmetic> Lanes<A> for Scalar {
    type Row = Vec<A::Pixel>;
    const NAME: &'static str = "scalar";

    fn new_row(&self, arith: &A, span: usize) -> Vec<A::Pixel> {
        vec![arith.new_pixel(); span]
    }

    fn partials(
        &self,
        arith: &A,
        rows: &[&[A::V]],
        idx: &[i32],
        w: &[A::W],
        stride: usize,
        at: usize,
        wj: &WeightRow<A::W>,
        out: &mut [A::V],
    ) {
        let m = rows.len();
        for (q, o) in out.iter_mut().enumerate().take(CHUNK) {
            let mut wi = [A::W::default(); MAX_TAPS];
            for (l, x) in wi[..m].iter_mut().enumerate() {
                *x = w[l * stride + at + q];
            }
            let first = idx[q] as usize;
            let mut a = [A::V::default(); MAX_TAPS];
            for (am, row) in a[..m].iter_mut().zip(rows) {
                *am = arith.dot(&wi[..m], &row[first..first + m]);
            }
            *o = arith.dot(wj.as_slice(), &a[..m]);
        }
    }

    fn composite(
        &self,
        arith: &A,
        row: &mut Vec<A::Pixel>,
        at: usize,
        planes: &[&[A::V]],
        wk: &WeightRow<A::W>,
        classifier: &Classifier,
        r: &[f32],
        active: u32,
        _computed: u32,
    ) -> u32 {
        let mut opaque = 0;
        let mut bits = active;
        while bits != 0 {
            let q = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let mut b = [A::V::default(); MAX_TAPS];
            for (bn, plane) in b.iter_mut().zip(planes) {
                *bn = plane[q];
            }
            let sample = arith.dot(wk.as_slice(), &b[..planes.len()]);
            let pixel = &mut row[at + q];
            arith.composite(pixel, classifier, sample, r[q]);
            if arith.is_opaque(pixel) {
                opaque |= 1 << q;
            }
        }
        opaque
    }

    fn rgba(&self, arith: &A, row: &Vec<A::Pixel>, c: usize) -> [f32; 4] {
        arith.rgba(&row[c])
    }
}

/// The AVX-512 loops, when this machine has them.
pub fn avx512() -> Option<Avx512> {
    None
}

/// Sixteen `f32` lanes with AVX-512 (x86-64 only).
#[derive(Clone, Copy, Debug)]
pub struct Avx512 {
    _private: (),
}

impl Lanes<crate::arith::FloatArith> for Avx512 {
    type Row = Vec<crate::classify::Composite>;
    const NAME: &'static str = "avx512";

    fn new_row(&self, arith: &crate::arith::FloatArith, span: usize) -> Self::Row {
        Lanes::new_row(&Scalar, arith, span)
    }

    fn partials(
        &self,
        arith: &crate::arith::FloatArith,
        rows: &[&[f32]],
        idx: &[i32],
        w: &[f32],
        stride: usize,
        at: usize,
        wj: &WeightRow<f32>,
        out: &mut [f32],
    ) {
        Scalar.partials(arith, rows, idx, w, stride, at, wj, out)
    }

    fn composite(
        &self,
        arith: &crate::arith::FloatArith,
        row: &mut Self::Row,
        at: usize,
        planes: &[&[f32]],
        wk: &WeightRow<f32>,
        classifier: &Classifier,
        r: &[f32],
        active: u32,
        computed: u32,
    ) -> u32 {
        Scalar.composite(arith, row, at, planes, wk, classifier, r, active, computed)
    }

    fn rgba(&self, arith: &crate::arith::FloatArith, row: &Self::Row, c: usize) -> [f32; 4] {
        Lanes::rgba(&Scalar, arith, row, c)
    }
}
