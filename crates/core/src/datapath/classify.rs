//! Classification and compositing, shared by the shear-warp engine and the emulator so that both
//! produce the same bits (`docs/datapath.md` §5).
//!
//! The transfer function is tabulated once per render over the values a sample can take, and a
//! sample is classified by reading its nearest table entry: colour `rgb` and `la = log2(1 - a)`.
//! The per-ray step correction `alpha = 1 - (1 - a)^r = 1 - 2^(r la)` is one multiply and
//! [`one_minus_exp2`], a fixed polynomial. Everything per sample is a correctly rounded `f32`
//! operation or an integer operation, in the order written here, so a SIMD lane and the scalar
//! emulator agree bit for bit. There is no `f64`, no `powf` and no search per sample.

use crate::datapath::transfer::TransferFunction;

/// Compositing of a base-plane pixel stops once its transmittance falls below this (the same
/// rule in every engine that composites slices): early ray termination is part of the datapath.
pub const OPAQUE_TRANSMITTANCE: f32 = 1.0 / (1u32 << 24) as f32;

/// The table covers its domain in at most this many steps (plus one entry): the step is the
/// smallest power of two that does. u8 data gets 16 entries per unit, CT data in HU one.
pub const TABLE_STEPS: usize = 4096;

/// `la` of an opaque entry (`a = 1`): finite, so that `r la` is never NaN, and far below
/// -126 so that `2^(r la)` is 0 for any exponent `r > 1e-28`.
pub const LA_OPAQUE: f32 = f32::MIN;

/// Coefficients of `(2^f - 1) / f` on `[-1/2, 1/2]`, lowest first: a degree-5 fit of the
/// relative error (1.8 ulp in `f32` with Horner's rule).
pub(crate) const EXP2M1_COEFFS: [f32; 6] = [
    std::f32::consts::LN_2,
    0.240_226_5,
    0.055_503_573,
    0.009_618_238,
    0.001_339_073_5,
    0.000_154_035_12,
];

/// `2^f - 1` for `f` in `[-1/2, 1/2]`: `f (c0 + f (c1 + ... + f c5))`, Horner's rule in `f32`,
/// no fused multiply-add. Exactly 0 at 0, and accurate in relative terms near 0 (tiny opacities
/// keep their digits).
#[inline(always)]
pub fn exp2m1_reduced(f: f32) -> f32 {
    let c = EXP2M1_COEFFS;
    let mut p = c[5];
    p = p * f + c[4];
    p = p * f + c[3];
    p = p * f + c[2];
    p = p * f + c[1];
    p = p * f + c[0];
    f * p
}

/// `alpha = 1 - 2^x` for `x <= 0` (`x = r la`), the datapath's opacity correction:
///
/// 1. `x < -126` (or NaN): `alpha = 1`;
/// 2. `n = floor(x + 1/2)`, computed as `trunc(x + 1/2)` (an integer conversion) less one where
///    that lies above, and `f = x - n` in `[-1/2, 1/2]` (exact);
/// 3. `n = 0`: `alpha = 0 - (2^f - 1)`; `n < 0`: `alpha = 1 - 2^n (1 + (2^f - 1))`, where `2^n`
///    is built from its exponent bits, so the product is exact.
///
/// The result lies in `[0, 1]` without a clamp: for `n = 0`, `f <= 0` and the polynomial has
/// the sign of `f`; for `n < 0`, `2^n (1 + e) < 0.71`. `x = 0` gives exactly `+0`, so a
/// zero-opacity entry never changes a pixel.
#[inline(always)]
pub fn one_minus_exp2(x: f32) -> f32 {
    // Step 1: far below, everything is absorbed (and 2^n would be subnormal).
    if x < -126.0 || x.is_nan() {
        return 1.0;
    }
    // Step 2: n = floor(x + 1/2) by truncation and correction, f = x - n.
    let y = x + 0.5;
    let t = y as i32;
    let n = if (t as f32) > y { t - 1 } else { t };
    let f = x - n as f32;
    let e = exp2m1_reduced(f);
    // Step 3: the two cases, 2^n from its bits.
    if n == 0 {
        0.0 - e
    } else {
        let scale = f32::from_bits(((n + 127) as u32) << 23);
        1.0 - scale * (1.0 + e)
    }
}

/// The opacity of a step whose table entry has `la = log2(1 - a)`, for the ray's opacity
/// exponent `r` (step length over the unit length): `1 - 2^(r la)`.
#[inline(always)]
pub fn corrected_opacity(la: f32, r: f32) -> f32 {
    one_minus_exp2(r * la)
}

/// The transfer function tabulated for one render (`docs/datapath.md` §5).
///
/// Entry `e` stands for the value `t0 + e h`, `h` a power of two, over the domain of values a
/// sample can take (the data's range widened by the kernel's overshoot, cut to the transfer
/// function's control points, beyond which it is constant). A sample `s` reads entry
/// `min(max((s - t0) / h + 1/2, 0), n - 1)` truncated: its nearest entry.
#[derive(Clone, Debug)]
pub struct Classifier {
    t0: f32,
    inv_step: f32,
    last: f32,
    /// Colour of each entry, one array per channel (so SIMD lanes can gather them).
    pub(crate) red: Vec<f32>,
    pub(crate) green: Vec<f32>,
    pub(crate) blue: Vec<f32>,
    /// `log2(1 - a)` of each entry: 0 for `a = 0`, [`LA_OPAQUE`] for `a = 1`.
    pub(crate) la: Vec<f32>,
    /// The same entries interleaved, `[r, g, b, la]` each (16 bytes: one vector load per lane
    /// where gathers are slow).
    pub(crate) entries: Vec<[f32; 4]>,
    /// `visible_before[e]`: entries before `e` with `la != 0`.
    visible_before: Vec<u32>,
    /// `1 / unit`, applied to step lengths.
    inv_unit: f64,
    /// The transfer function itself, for [`Classifier::exact`].
    tf: TransferFunction,
    step: f64,
    /// Classify by the transfer function itself instead of the table (the measuring reference).
    exact: bool,
}

impl Classifier {
    /// Tabulates `tf` for samples of data whose voxels lie in `data_range`, read through a
    /// kernel that overshoots its taps' range by `overshoot` times that range on each side
    /// (0 for kernels without negative weights).
    pub fn new(tf: &TransferFunction, data_range: (f64, f64), overshoot: f64) -> Classifier {
        // Step 1: the domain: what samples can reach, cut to the control points.
        let (lo, hi) = data_range;
        let (lo, hi) = if lo.is_finite() && hi.is_finite() && lo <= hi {
            (lo, hi)
        } else {
            (0.0, 0.0)
        };
        let widen = overshoot.max(0.0) * (hi - lo);
        let points = tf.points();
        let (p_first, p_last) = (points[0][0], points[points.len() - 1][0]);
        let mut t0 = (lo - widen).max(p_first);
        let mut t1 = (hi + widen).min(p_last);
        if t1 < t0 {
            // The data lie wholly beyond one end, where the function is constant.
            let v = if hi + widen < p_first {
                p_first
            } else {
                p_last
            };
            t0 = v;
            t1 = v;
        }
        // Step 2: the step, the smallest power of two that covers the domain in
        // TABLE_STEPS steps, and the entries.
        let span = t1 - t0;
        let step = if span > 0.0 {
            (span / TABLE_STEPS as f64).log2().ceil().exp2()
        } else {
            1.0
        };
        let t0 = (t0 / step).floor() * step;
        let n = (((t1 - t0) / step).ceil() as usize + 1).max(1);
        let mut c = Classifier {
            t0: t0 as f32,
            inv_step: (1.0 / step) as f32,
            last: (n - 1) as f32,
            red: Vec::with_capacity(n),
            entries: Vec::with_capacity(n),
            green: Vec::with_capacity(n),
            blue: Vec::with_capacity(n),
            la: Vec::with_capacity(n),
            visible_before: Vec::with_capacity(n + 1),
            inv_unit: 1.0 / tf.unit(),
            tf: tf.clone(),
            step,
            exact: false,
        };
        let mut visible = 0u32;
        for e in 0..n {
            let rgba = tf.evaluate(t0 + e as f64 * step);
            c.red.push(rgba[0] as f32);
            c.green.push(rgba[1] as f32);
            c.blue.push(rgba[2] as f32);
            let la = if rgba[3] <= 0.0 {
                0.0
            } else if rgba[3] >= 1.0 {
                LA_OPAQUE
            } else {
                (1.0 - rgba[3]).log2() as f32
            };
            c.la.push(la);
            c.entries
                .push([rgba[0] as f32, rgba[1] as f32, rgba[2] as f32, la]);
            c.visible_before.push(visible);
            visible += (la != 0.0) as u32;
        }
        c.visible_before.push(visible);
        c
    }

    /// The same classifier, but classifying by the transfer function itself in `f64` with
    /// `powf` ([`Classifier::exact`]): the reference that the table's error is measured against.
    /// Only the scalar paths of the engines run it.
    pub fn into_exact(mut self) -> Classifier {
        self.exact = true;
        self
    }

    /// True for the measuring reference of [`Classifier::into_exact`].
    pub fn is_exact(&self) -> bool {
        self.exact
    }

    /// Colour and opacity of sample `s` for opacity exponent `r`: the nearest entry's colour and
    /// `1 - 2^(r la)` (or the exact values, for the measuring reference).
    #[inline(always)]
    pub fn classify(&self, s: f32, r: f32) -> ([f32; 3], f32) {
        if self.exact {
            return self.exact(s, r);
        }
        let (rgb, la) = self.lookup(s);
        // A transparent entry: `1 - 2^(r 0)` is exactly +0 for every finite `r`, so the
        // exponential need not run (a transparent sample is the common case in empty space).
        if la == 0.0 && r.is_finite() {
            return (rgb, 0.0);
        }
        (rgb, corrected_opacity(la, r))
    }

    /// Entries in the table.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.la.len()
    }

    /// Never empty (one entry at least); for clippy's sake.
    #[allow(dead_code)] // no caller in the crate or its tests
    pub fn is_empty(&self) -> bool {
        self.la.is_empty()
    }

    /// The value of entry 0 and the step between entries.
    #[cfg(test)]
    pub fn domain(&self) -> (f64, f64) {
        (self.t0 as f64, self.step)
    }

    /// The table entry of sample `s`: the nearest one, clamped to the table.
    #[inline(always)]
    pub fn entry(&self, s: f32) -> usize {
        let x = ((s - self.t0) * self.inv_step + 0.5)
            .max(0.0)
            .min(self.last);
        x as usize
    }

    /// True when some entry in `a ..= b` has non-zero opacity (entries, as
    /// [`Classifier::entry`] gives them, `a <= b < n`).
    #[inline]
    pub(crate) fn any_visible_entry(&self, a: usize, b: usize) -> bool {
        self.visible_before[b + 1] > self.visible_before[a]
    }

    /// The parameters of [`Classifier::entry`], `(t0, 1 / h, n - 1)`, for SIMD lanes.
    #[inline]
    pub(crate) fn entry_params(&self) -> (f32, f32, f32) {
        (self.t0, self.inv_step, self.last)
    }

    /// Colour and `la` of sample `s`.
    #[inline(always)]
    pub fn lookup(&self, s: f32) -> ([f32; 3], f32) {
        let e = self.entry(s);
        ([self.red[e], self.green[e], self.blue[e]], self.la[e])
    }

    /// True when some sample value in `[lo, hi]` reads an entry of non-zero opacity.
    #[cfg(test)]
    #[inline]
    pub fn any_visible(&self, lo: f32, hi: f32) -> bool {
        self.any_visible_entry(self.entry(lo), self.entry(hi))
    }

    /// The maximal runs of zero-opacity entries, as value intervals `[lo, hi]` such that every
    /// sample in one reads a zero-opacity entry (their ends are the entries' rounding bounds,
    /// pulled in by one step's hundredth so that rounding of the bound itself cannot matter).
    pub fn transparent_intervals(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        let n = self.la.len();
        let mut e = 0;
        while e < n {
            if self.la[e] != 0.0 {
                e += 1;
                continue;
            }
            let start = e;
            while e < n && self.la[e] == 0.0 {
                e += 1;
            }
            let margin = self.step * 0.01;
            let lo = if start == 0 {
                f64::NEG_INFINITY
            } else {
                self.t0 as f64 + (start as f64 - 0.5) * self.step + margin
            };
            let hi = if e == n {
                f64::INFINITY
            } else {
                self.t0 as f64 + (e as f64 - 0.5) * self.step - margin
            };
            if lo < hi {
                out.push((lo, hi));
            }
        }
        out
    }

    /// The exact classification in `f64` (the transfer function itself and `powf`), used only
    /// to measure what the table costs in accuracy.
    pub fn exact(&self, s: f32, r: f32) -> ([f32; 3], f32) {
        let rgba = self.tf.evaluate(s as f64);
        let alpha = crate::datapath::transfer::opacity_for_length(rgba[3], r as f64, 1.0);
        (
            [rgba[0] as f32, rgba[1] as f32, rgba[2] as f32],
            alpha as f32,
        )
    }

    /// The opacity exponent of a step of world length `d`: `d / unit`, rounded to `f32`.
    pub fn exponent(&self, d: f64) -> f32 {
        (d * self.inv_unit) as f32
    }

    /// `1 / unit`, by which [`Classifier::exponent`] scales a length.
    #[allow(dead_code)] // no caller in the crate or its tests
    pub fn inv_unit(&self) -> f64 {
        self.inv_unit
    }
}

/// The opacity exponent of sample slice `k` of `nk`: the first and last slices stand for half
/// a step each (the trapezoid rule, so that a ray through the whole box accumulates exactly its
/// length), and a volume one slice thick has no length at all (the box of voxel centres is
/// flat: nothing accumulates, as in the ray caster).
#[inline]
pub fn slice_exponent(k: i64, nk: i64, full: f32, half: f32) -> f32 {
    if nk <= 1 {
        0.0
    } else if k == 0 || k == nk - 1 {
        half
    } else {
        full
    }
}

/// The most sub-steps per slice step that `--preintegrate` takes.
pub const MAX_PREINTEGRATE: u32 = 16;

/// Sub-steps per slice step by default (`render`): the knee of the trade on the benchmark
/// frame (`docs/tradeoff.md`: the 256^3 shell at 512^2, 43.7 dB with 1, 52.2 dB with 3, at
/// 1.7 times the frame time). `paper`, `timing`, `bits` and `trace` use 1.
pub const DEFAULT_PREINTEGRATE: u32 = 3;

/// The inter-slice sub-samples of `--preintegrate N` (`docs/datapath.md` §5b).
///
/// Between a ray's samples `p` at slice `k - 1` and `s` at slice `k` the value is taken linear
/// along the ray, and the segment is integrated in `N` sub-steps of length `l / N` by the
/// trapezoid rule: the `N - 1` values `v_j = p + (s - p) w_j`, `w_j = j / N` (`j = 1 .. N - 1`),
/// then `s` itself. Each value is classified and composited as a sample of opacity exponent
/// `r / N` (`r` the step's), and the slices whose sample stands for half a step
/// ([`slice_exponent`]) give `s` half of that. `v_j` is computed in `f32` as
/// `min(max(p + (s - p) w_j, min(p, s)), max(p, s))`, three roundings and a clamp that keeps it
/// between its ends, so a segment whose ends lie in one transparent core stays in it and
/// empty-space skipping stays exact. A segment exists only where the ray has a sample at
/// `k - 1`: a ray entering the box through a side starts with its first slice. `N = 1` is the
/// plain slice sampling, bit for bit.
#[derive(Clone, Debug, PartialEq)]
pub struct SubSteps {
    n: u32,
    /// `w_j = j / N` for `j = 1 .. N - 1`, correctly rounded.
    weights: Vec<f32>,
}

impl SubSteps {
    /// `n` sub-steps per slice step, 1 to [`MAX_PREINTEGRATE`] (clamped).
    pub fn new(n: u32) -> SubSteps {
        let n = n.clamp(1, MAX_PREINTEGRATE);
        SubSteps {
            n,
            weights: (1..n).map(|j| j as f32 / n as f32).collect(),
        }
    }

    /// Sub-steps per slice step.
    pub fn n(&self) -> u32 {
        self.n
    }

    /// True when there are values between the slices (`N > 1`).
    pub fn between_slices(&self) -> bool {
        self.n > 1
    }

    /// `w_j` for `j = 1 .. N - 1`, in order.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// The opacity exponents of a ray whose slice step has world length `ell`: of a sub-step,
    /// `exponent(ell / N)`, and of half of one, `exponent(0.5 (ell / N))` (for `N = 1` those of
    /// the plain slice step).
    pub fn exponents(&self, classifier: &Classifier, ell: f64) -> (f32, f32) {
        let h = ell / self.n as f64;
        (classifier.exponent(h), classifier.exponent(0.5 * h))
    }

    /// [`SubSteps::exponents`] of a row of rays whose slice steps have the squared in-slice
    /// lengths `x2[c] + y2` and the squared slice spacing `z2`, into `full` and `half`: the
    /// step length `sqrt((x2 + y2) + z2)` of `Factorization::step_length_from` and the same
    /// operations in `f64`, in a loop the compiler vectorizes (AVX2 where the CPU has it).
    pub fn row_exponents(
        &self,
        classifier: &Classifier,
        (x2, y2, z2): (&[f64], f64, f64),
        full: &mut [f32],
        half: &mut [f32],
    ) {
        let (n, inv) = (self.n as f64, classifier.inv_unit);
        row_exponents_lanes(x2, (y2, z2, n, inv), full, half);
    }
}

/// [`SubSteps::row_exponents`]: per ray `ell = sqrt((x2 + y2) + z2)`, `h = ell / n`, then
/// `h / unit` and `(0.5 h) / unit` rounded to `f32` (`Classifier::exponent`); with a clone
/// compiled for AVX2 (four rays per `f64` vector) where the CPU has it.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn row_exponents_lanes(
    x2: &[f64],
    (y2, z2, n, inv): (f64, f64, f64, f64),
    full: &mut [f32],
    half: &mut [f32],
) {
    for ((&x, f), h) in x2.iter().zip(full.iter_mut()).zip(half.iter_mut()) {
        let ell = ((x + y2) + z2).sqrt();
        let step = ell / n;
        *f = (step * inv) as f32;
        *h = ((0.5 * step) * inv) as f32;
    }
}

/// `v_j` of [`SubSteps`] in `f32`: `min(max(p + (s - p) w, min(p, s)), max(p, s))`.
#[inline(always)]
pub fn between_f32(p: f32, s: f32, w: f32) -> f32 {
    let v = p + (s - p) * w;
    v.max(p.min(s)).min(p.max(s))
}

/// What a ray's samples make of its pixel (`--mode`): front-to-back compositing, or
/// the maximum, minimum or mean of the sampled value, mapped through the transfer function's
/// colour at the end with opacity 1 where the ray has a sample (`docs/conventions.md`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ProjectionMode {
    /// Front-to-back emission-absorption compositing (the default).
    #[default]
    Composite,
    /// Maximum intensity projection.
    Mip,
    /// Minimum intensity projection.
    Minip,
    /// The mean of the value along the ray (the trapezoid rule over its samples).
    Average,
}

impl ProjectionMode {
    /// `composite`, `mip`, `minip` or `average`.
    pub fn parse(s: &str) -> crate::Result<ProjectionMode> {
        match s.to_ascii_lowercase().as_str() {
            "composite" => Ok(ProjectionMode::Composite),
            "mip" | "max" => Ok(ProjectionMode::Mip),
            "minip" | "min" => Ok(ProjectionMode::Minip),
            "average" | "mean" => Ok(ProjectionMode::Average),
            _ => Err(crate::Error::InvalidSetting(format!(
                "--mode {s:?}: say composite, mip, minip or average"
            ))),
        }
    }

    /// The name `parse` reads.
    pub fn name(self) -> &'static str {
        match self {
            ProjectionMode::Composite => "composite",
            ProjectionMode::Mip => "mip",
            ProjectionMode::Minip => "minip",
            ProjectionMode::Average => "average",
        }
    }
}

/// The weight of sample slice `k` of `nk` in [`ProjectionMode::Average`]: the trapezoid rule,
/// as the opacity exponents ([`slice_exponent`]): half at the first and last slices (exact for a
/// value linear between slices), 1 for a volume one slice thick.
#[inline]
pub fn slice_weight(k: i64, nk: i64) -> f32 {
    if nk > 1 && (k == 0 || k == nk - 1) {
        0.5
    } else {
        1.0
    }
}

/// A pixel of a projection mode other than compositing: the running maximum, minimum or
/// weighted sum of its samples, and their total weight (0 before the first).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Projected {
    pub acc: f32,
    pub weight: f32,
}

impl Projected {
    /// Adds sample value `v` of weight `w` (`f32`, in this order): `acc = v` for the first
    /// sample of `mip` and `minip`, then `max(acc, v)` or `min(acc, v)`; `acc = acc + w v` for
    /// `average`; `weight = weight + w`.
    #[inline(always)]
    pub fn add(&mut self, mode: ProjectionMode, v: f32, w: f32) {
        let first = self.weight == 0.0;
        self.acc = match mode {
            ProjectionMode::Mip if !first => self.acc.max(v),
            ProjectionMode::Minip if !first => self.acc.min(v),
            ProjectionMode::Average => self.acc + w * v,
            _ => v,
        };
        self.weight += w;
    }

    /// The pixel, premultiplied: the colour of the table entry of the value (for `average`,
    /// `acc / weight`, one correctly rounded division) with opacity 1, or transparent black for
    /// a ray without samples.
    pub fn rgba(&self, mode: ProjectionMode, classifier: &Classifier) -> [f32; 4] {
        if self.weight == 0.0 {
            return [0.0; 4];
        }
        let v = match mode {
            ProjectionMode::Average => self.acc / self.weight,
            _ => self.acc,
        };
        let (rgb, _) = classifier.classify(v, 0.0);
        [rgb[0], rgb[1], rgb[2], 1.0]
    }
}

/// A pixel being composited front to back: `C += T alpha rgb`, `T *= 1 - alpha`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Composite {
    pub c: [f32; 3],
    pub t: f32,
}

impl Default for Composite {
    fn default() -> Self {
        Composite {
            c: [0.0; 3],
            t: 1.0,
        }
    }
}

impl Composite {
    /// Adds a sample of colour `rgb` and opacity `alpha`: `ta = T alpha`, `C += ta rgb`,
    /// `T *= 1 - alpha`. With `alpha = 0` this leaves every bit as it was, so engines may
    /// composite transparent samples or skip them.
    #[inline(always)]
    pub fn add(&mut self, rgb: [f32; 3], alpha: f32) {
        let ta = self.t * alpha;
        for (c, &x) in self.c.iter_mut().zip(&rgb) {
            *c += ta * x;
        }
        self.t *= 1.0 - alpha;
    }

    /// True once nothing behind can show (early ray termination).
    #[inline(always)]
    pub fn is_opaque(&self) -> bool {
        self.t < OPAQUE_TRANSMITTANCE
    }

    /// Premultiplied RGBA with `A = 1 - T`.
    pub fn rgba(&self) -> [f32; 4] {
        [self.c[0], self.c[1], self.c[2], 1.0 - self.t]
    }
}
