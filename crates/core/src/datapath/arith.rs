//! The datapath's arithmetic: `f32` (the default), or fixed point with configurable widths
//! (§7 of the paper leaves this as future work). The shear-warp engine and the emulator are
//! generic over [`Arithmetic`], so both compute the same operations in either mode, and their
//! images agree bit for bit in every mode.
//!
//! Fixed-point rules (`docs/datapath.md`, "Fixed point"):
//!
//! - every datapath value (voxel, partial sum, sample) is a signed integer with `acc` fraction
//!   bits, saturated to `acc_bits` bits (sign included) after every addition;
//! - a voxel enters rounded to `voxel` fraction bits (integer volumes are exact), then
//!   widened to `acc` fraction bits;
//! - a weight is rounded to `weight` fraction bits, and the largest weight of each row absorbs
//!   the rounding residue, so that every row sums to exactly one;
//! - a multiply-add computes the product exactly (in 128 bits), rounds it to `acc` fraction
//!   bits (round half up: add half, shift right), and adds it with saturation;
//! - colour and opacity are rounded to `color` fraction bits. The transmittance `T` and the
//!   accumulated colour have `trans` fraction bits. `T alpha` is rounded once and serves both
//!   `C += (T alpha) rgb` and `T -= T alpha`, so `C <= 1 - T` holds exactly.

use crate::datapath::classify::{between_f32, Classifier, Composite, SubSteps};
use crate::datapath::kernel::{dot1, Weights, MAX_TAPS};
use crate::datapath::shade::Lit;
use crate::{Error, Result};

/// Runs `$body` with `$a` bound to the datapath of `$arith` (an [`Arith`]): `&FloatArith` or
/// `&FixedArith` of its widths. The one place the two arithmetics are told apart for code that
/// is generic over [`Arithmetic`].
macro_rules! with_arith {
    ($arith:expr, |$a:ident| $body:expr) => {
        match $arith {
            $crate::datapath::arith::Arith::F32 => {
                let $a = &$crate::datapath::arith::FloatArith;
                $body
            }
            $crate::datapath::arith::Arith::Fixed(format) => {
                let $a = &$crate::datapath::arith::FixedArith::new(format);
                $body
            }
        }
    };
}
pub(crate) use with_arith;

/// The arithmetic the user asks for (`--arith`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Arith {
    /// `f32` throughout (the default).
    #[default]
    F32,
    /// Fixed point of these widths, rounded as the hardware rounds.
    Fixed(FixedFormat),
}

/// Widths of the fixed-point datapath, in bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FixedFormat {
    /// Fraction bits of voxel values as they enter (float volumes are rounded to this).
    pub voxel: u32,
    /// Fraction bits of kernel weights.
    pub weight: u32,
    /// Fraction bits of accumulators (partial sums and samples).
    pub acc: u32,
    /// Total width of accumulators, sign included (saturation bound).
    pub acc_bits: u32,
    /// Fraction bits of colour and opacity.
    pub color: u32,
    /// Fraction bits of transmittance and accumulated colour.
    pub trans: u32,
}

impl Default for FixedFormat {
    fn default() -> Self {
        FixedFormat {
            voxel: 8,
            weight: 12,
            acc: 12,
            acc_bits: 40,
            color: 12,
            trans: 16,
        }
    }
}

impl Arith {
    /// Parses `f32`, `fixed` (the default widths), `fixed:W,A` (weight and accumulator fraction
    /// bits) or `fixed:weight=12,acc=16,accbits=40,voxel=8,color=12,trans=16` (any subset).
    pub fn parse(text: &str) -> Result<Arith> {
        let bad = |why: String| {
            Error::InvalidSetting(format!(
                "--arith {text}: {why}; use f32, fixed, fixed:WEIGHT,ACC or \
                 fixed:weight=12,acc=12,accbits=40,voxel=8,color=12,trans=16"
            ))
        };
        if text == "f32" {
            return Ok(Arith::F32);
        }
        let Some(rest) = text.strip_prefix("fixed") else {
            return Err(bad("unknown arithmetic".into()));
        };
        let mut f = FixedFormat::default();
        let rest = rest.strip_prefix(':').unwrap_or(rest);
        if !rest.is_empty() {
            let parts: Vec<&str> = rest.split(',').collect();
            let number = |s: &str| {
                s.trim()
                    .parse::<u32>()
                    .map_err(|_| bad(format!("'{s}' is not a whole number")))
            };
            if parts.iter().all(|p| !p.contains('=')) {
                if parts.len() != 2 {
                    return Err(bad("the short form takes two widths".into()));
                }
                f.weight = number(parts[0])?;
                f.acc = number(parts[1])?;
            } else {
                for p in parts {
                    let (key, value) = p
                        .split_once('=')
                        .ok_or_else(|| bad(format!("'{p}' is not key=value")))?;
                    let v = number(value)?;
                    match key.trim() {
                        "voxel" => f.voxel = v,
                        "weight" => f.weight = v,
                        "acc" => f.acc = v,
                        "accbits" => f.acc_bits = v,
                        "color" => f.color = v,
                        "trans" => f.trans = v,
                        other => return Err(bad(format!("unknown width '{other}'"))),
                    }
                }
            }
        }
        f.check().map_err(bad)?;
        Ok(Arith::Fixed(f))
    }

    /// The name as `--arith` takes it.
    pub fn name(&self) -> String {
        match self {
            Arith::F32 => "f32".into(),
            Arith::Fixed(f) => format!(
                "fixed:weight={},acc={},accbits={},voxel={},color={},trans={}",
                f.weight, f.acc, f.acc_bits, f.voxel, f.color, f.trans
            ),
        }
    }
}

impl FixedFormat {
    /// Refuses widths the datapath cannot hold.
    pub fn check(&self) -> std::result::Result<(), String> {
        if !(1..=30).contains(&self.weight) {
            return Err("weight fraction bits must be 1 to 30".into());
        }
        if self.acc > 40 || self.voxel > 40 {
            return Err("accumulator and voxel fraction bits must be at most 40".into());
        }
        if !(self.acc + 2..=62).contains(&self.acc_bits) {
            return Err(
                "accumulator width must be 2 more than its fraction bits, at most 62".into(),
            );
        }
        if !(1..=30).contains(&self.color) || !(1..=30).contains(&self.trans) {
            return Err("colour and transmittance fraction bits must be 1 to 30".into());
        }
        Ok(())
    }
}

/// A row of `M` weights in an arithmetic.
#[derive(Clone, Copy, Debug)]
pub struct WeightRow<W> {
    pub w: [W; MAX_TAPS],
    pub len: usize,
}

impl<W> WeightRow<W> {
    pub fn as_slice(&self) -> &[W] {
        &self.w[..self.len]
    }
}

/// The operations of the datapath, in one arithmetic.
pub trait Arithmetic: Sync + Send {
    /// A datapath value: voxel, partial sum or sample.
    type V: Copy + Default + Send + Sync + PartialEq + std::fmt::Debug + 'static;
    /// A kernel weight.
    type W: Copy + Default + Send + Sync + PartialEq + std::fmt::Debug;
    /// A base-plane pixel being composited.
    type Pixel: Copy + Send + Sync;

    /// A kernel's weights (computed in `f64`, rounded to `f32`) in this arithmetic.
    fn weight_row(&self, w: &Weights) -> WeightRow<Self::W>;
    /// The single weight 1.
    #[allow(dead_code)] // no caller in the crate or its tests
    fn unit_row(&self) -> WeightRow<Self::W>;
    /// A voxel as it enters the datapath.
    fn voxel(&self, v: f32) -> Self::V;
    /// `sum_l w_l v_l`, in ascending `l`, from zero.
    fn dot(&self, w: &[Self::W], v: &[Self::V]) -> Self::V;
    /// One multiply-add of [`Arithmetic::dot`]: `acc + w v`, rounded as `dot` rounds each
    /// term, so that folding `mac` over the taps from zero gives `dot` bit for bit (the
    /// emulator's systolic i-stage adds one tap per cycle).
    fn mac(&self, acc: Self::V, w: Self::W, v: Self::V) -> Self::V;
    /// A transparent pixel.
    fn new_pixel(&self) -> Self::Pixel;
    fn is_opaque(&self, p: &Self::Pixel) -> bool;
    /// Classifies `sample` and composites it with opacity exponent `r`.
    fn composite(&self, p: &mut Self::Pixel, classifier: &Classifier, sample: Self::V, r: f32);
    /// [`Arithmetic::composite`] with the classified colour shaded by `lit()` (`shade.rs`):
    /// `c' = c a + s` in `f32`, opacity unchanged. `lit` is evaluated only for a sample with
    /// opacity above 0 (a transparent one adds nothing whatever its colour).
    fn composite_lit(
        &self,
        p: &mut Self::Pixel,
        classifier: &Classifier,
        sample: Self::V,
        r: f32,
        lit: impl FnOnce() -> Lit,
    );
    /// Value `j` (0-based: `v_{j+1}`) between a ray's samples `prev` and `sample` of
    /// [`SubSteps`], never beyond either end.
    fn between(&self, prev: Self::V, sample: Self::V, j: usize, steps: &SubSteps) -> Self::V;
    /// Composites the values between `prev` and `sample` ([`SubSteps`], not `sample` itself)
    /// with sub-step exponent `r`, in order.
    #[inline]
    fn composite_between(
        &self,
        p: &mut Self::Pixel,
        classifier: &Classifier,
        prev: Self::V,
        sample: Self::V,
        steps: &SubSteps,
        r: f32,
    ) {
        for j in 0..steps.weights().len() {
            let v = self.between(prev, sample, j, steps);
            self.composite(p, classifier, v, r);
        }
    }
    /// A sample as the `f32` value the classification table reads.
    fn sample_value(&self, v: Self::V) -> f32;
    /// A weight as a number.
    fn weight_value(&self, w: Self::W) -> f64;
    /// True for a weight of exactly 0 (its product is an exact 0 whatever the value).
    fn is_zero_weight(&self, w: Self::W) -> bool {
        w == Self::W::default()
    }
    /// A bound on how far rounding can move a sample of `taps`-tap kernels from the exact
    /// convolution of the datapath's voxels, beyond a relative `2^-12` (data units).
    fn rounding_bound(&self, taps: usize) -> f64;
    /// True when values up to `magnitude` pass through the datapath without saturating.
    fn holds(&self, magnitude: f64) -> bool;
    /// Premultiplied RGBA.
    fn rgba(&self, p: &Self::Pixel) -> [f32; 4];
}

/// `f32` throughout (`docs/datapath.md` sections 4 and 5).
#[derive(Clone, Copy, Debug, Default)]
pub struct FloatArith;

impl Arithmetic for FloatArith {
    type V = f32;
    type W = f32;
    type Pixel = Composite;

    fn weight_row(&self, w: &Weights) -> WeightRow<f32> {
        WeightRow { w: w.w, len: w.len }
    }
    fn unit_row(&self) -> WeightRow<f32> {
        let mut w = [0.0; MAX_TAPS];
        w[0] = 1.0;
        WeightRow { w, len: 1 }
    }
    #[inline]
    fn voxel(&self, v: f32) -> f32 {
        v
    }
    #[inline]
    fn dot(&self, w: &[f32], v: &[f32]) -> f32 {
        dot1(w, v)
    }
    #[inline]
    fn mac(&self, acc: f32, w: f32, v: f32) -> f32 {
        acc + w * v
    }
    fn new_pixel(&self) -> Composite {
        Composite::default()
    }
    #[inline]
    fn is_opaque(&self, p: &Composite) -> bool {
        p.is_opaque()
    }
    #[inline]
    fn composite(&self, p: &mut Composite, classifier: &Classifier, sample: f32, r: f32) {
        let (rgb, alpha) = classifier.classify(sample, r);
        p.add(rgb, alpha);
    }
    #[inline]
    fn composite_lit(
        &self,
        p: &mut Composite,
        classifier: &Classifier,
        sample: f32,
        r: f32,
        lit: impl FnOnce() -> Lit,
    ) {
        let (rgb, alpha) = classifier.classify(sample, r);
        if alpha > 0.0 {
            p.add(lit().apply(rgb), alpha);
        }
    }
    #[inline]
    fn between(&self, prev: f32, sample: f32, j: usize, steps: &SubSteps) -> f32 {
        between_f32(prev, sample, steps.weights()[j])
    }
    #[inline]
    fn sample_value(&self, v: f32) -> f32 {
        v
    }
    fn weight_value(&self, w: f32) -> f64 {
        w as f64
    }
    fn rounding_bound(&self, _taps: usize) -> f64 {
        // f32 rounding is relative: the 2^-12 covers it (3 passes of at most 8 terms each).
        0.0
    }
    fn holds(&self, magnitude: f64) -> bool {
        magnitude < f32::MAX as f64 / 4.0
    }
    fn rgba(&self, p: &Composite) -> [f32; 4] {
        p.rgba()
    }
}

/// Fixed point with the widths of a [`FixedFormat`] (the module's rules).
#[derive(Clone, Copy, Debug)]
pub struct FixedArith {
    pub format: FixedFormat,
    max: i64,
}

/// A pixel in fixed point: colour and transmittance with `trans` fraction bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FixedPixel {
    pub c: [i64; 3],
    pub t: i64,
}

/// `x / 2^s` rounded half up (`s >= 0`).
#[inline]
fn round_shift(x: i128, s: u32) -> i128 {
    if s == 0 {
        x
    } else {
        (x + (1i128 << (s - 1))) >> s
    }
}

/// `x 2^frac` rounded half up, as an integer.
#[inline]
fn quantize(x: f64, frac: u32) -> i64 {
    (x * (1u64 << frac) as f64 + 0.5).floor() as i64
}

impl FixedArith {
    pub fn new(format: FixedFormat) -> FixedArith {
        FixedArith {
            format,
            max: (1i64 << (format.acc_bits - 1)) - 1,
        }
    }

    #[inline]
    fn saturate(&self, x: i128) -> i64 {
        x.clamp(-(self.max as i128), self.max as i128) as i64
    }

    /// A datapath value as a number in data units.
    pub fn value(&self, v: i64) -> f64 {
        v as f64 / (1u64 << self.format.acc) as f64
    }
}

impl Arithmetic for FixedArith {
    type V = i64;
    type W = i64;
    type Pixel = FixedPixel;

    fn weight_row(&self, w: &Weights) -> WeightRow<i64> {
        let mut row = WeightRow {
            w: [0i64; MAX_TAPS],
            len: w.len,
        };
        for (q, &x) in row.w.iter_mut().zip(w.as_slice()) {
            *q = quantize(x as f64, self.format.weight);
        }
        // The largest weight takes the residue: every row sums to exactly one.
        let one = 1i64 << self.format.weight;
        let sum: i64 = row.w[..w.len].iter().sum();
        if let Some(big) = (0..w.len).max_by_key(|&l| (row.w[l].abs(), std::cmp::Reverse(l))) {
            row.w[big] += one - sum;
        }
        row
    }
    fn unit_row(&self) -> WeightRow<i64> {
        let mut w = [0i64; MAX_TAPS];
        w[0] = 1i64 << self.format.weight;
        WeightRow { w, len: 1 }
    }
    #[inline]
    fn voxel(&self, v: f32) -> i64 {
        let q = quantize(v as f64, self.format.voxel) as i128;
        let widened = if self.format.acc >= self.format.voxel {
            q << (self.format.acc - self.format.voxel)
        } else {
            round_shift(q, self.format.voxel - self.format.acc)
        };
        self.saturate(widened)
    }
    #[inline]
    fn dot(&self, w: &[i64], v: &[i64]) -> i64 {
        let mut acc = 0i64;
        for (&wl, &vl) in w.iter().zip(v) {
            let term = round_shift(wl as i128 * vl as i128, self.format.weight);
            acc = self.saturate(acc as i128 + term);
        }
        acc
    }
    #[inline]
    fn mac(&self, acc: i64, w: i64, v: i64) -> i64 {
        let term = round_shift(w as i128 * v as i128, self.format.weight);
        self.saturate(acc as i128 + term)
    }
    fn new_pixel(&self) -> FixedPixel {
        FixedPixel {
            c: [0; 3],
            t: 1i64 << self.format.trans,
        }
    }
    #[inline]
    fn is_opaque(&self, p: &FixedPixel) -> bool {
        (p.t as f64)
            < (1u64 << self.format.trans) as f64
                * crate::datapath::classify::OPAQUE_TRANSMITTANCE as f64
    }
    fn composite(&self, p: &mut FixedPixel, classifier: &Classifier, sample: i64, r: f32) {
        self.composite_lit(p, classifier, sample, r, || Lit::UNSHADED);
    }
    fn composite_lit(
        &self,
        p: &mut FixedPixel,
        classifier: &Classifier,
        sample: i64,
        r: f32,
        lit: impl FnOnce() -> Lit,
    ) {
        let cf = self.format.color;
        let (rgb, alpha) = classifier.classify(self.sample_value(sample), r);
        // Unshaded, `c 1 + 0` is `c` exactly: the same bits as before shading existed.
        let rgb = if alpha > 0.0 { lit().apply(rgb) } else { rgb };
        let q = rgb.map(|c| quantize(c as f64, cf).clamp(0, 1i64 << cf));
        let alpha = quantize(alpha as f64, cf).clamp(0, 1i64 << cf);
        if alpha == 0 {
            return;
        }
        let ta = round_shift(p.t as i128 * alpha as i128, cf) as i64;
        for (c, &x) in p.c.iter_mut().zip(&q) {
            *c += round_shift(ta as i128 * x as i128, cf) as i64;
        }
        p.t = (p.t - ta).max(0);
    }
    #[inline]
    fn between(&self, prev: i64, sample: i64, j: usize, steps: &SubSteps) -> i64 {
        // prev + floor((sample - prev) (j + 1) / N): integers, exact, between the ends.
        let d = (sample as i128 - prev as i128) * (j as i128 + 1);
        (prev as i128 + d.div_euclid(steps.n() as i128)) as i64
    }
    fn weight_value(&self, w: i64) -> f64 {
        w as f64 / (1u64 << self.format.weight) as f64
    }
    fn rounding_bound(&self, taps: usize) -> f64 {
        // Each product rounds by half an accumulator step (three passes of `taps` terms, with
        // weight sums up to 2 in magnitude), and a voxel by half a voxel step.
        let acc = (-(self.format.acc as f64)).exp2();
        let voxel = (-(self.format.voxel as f64)).exp2();
        6.0 * taps as f64 * acc + 2.0 * voxel
    }
    fn holds(&self, magnitude: f64) -> bool {
        magnitude * 4.0 < self.value(self.max)
    }
    #[inline]
    fn sample_value(&self, v: i64) -> f32 {
        // The integer to f32 (one rounding), then an exact scaling by a power of two.
        v as f32 * f32::from_bits((127 - self.format.acc) << 23)
    }
    fn rgba(&self, p: &FixedPixel) -> [f32; 4] {
        let s = (1u64 << self.format.trans) as f64;
        [
            (p.c[0] as f64 / s) as f32,
            (p.c[1] as f64 / s) as f32,
            (p.c[2] as f64 / s) as f32,
            (1.0 - p.t as f64 / s) as f32,
        ]
    }
}
