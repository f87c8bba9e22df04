//! Separable resampling kernels and the 3D convolution of §4.3 (Eq. 3-5).
//!
//! A sample at the sheared position `(î, ĵ, k̂)` is a weighted sum over an `M x M x M` block of
//! voxels (Eq. 3). With separable weights `w_lmn = w_l w_m w_n` the sum becomes three nested 1D
//! sums (Eq. 4), one per axis, each weight a function of the distance between the sample and its
//! tap (Eq. 5). This module fixes, once for the whole project:
//!
//! * where the `M` taps of a sample sit ([`Kernel::footprint`]),
//! * the `M` weights for a given phase ([`Kernel::weights`]),
//! * the order in which the products are summed ([`dot1`], [`convolve_separable`]), which the
//!   hardware emulator has to reproduce bit for bit.
//!
//! # The tap rule
//!
//! For a sample at position `x` (in the grid's own voxel units) and a kernel of `M` taps:
//!
//! ```text
//! t     = x - M/2
//! first = floor(t) + 1
//! phase = t - floor(t)                 in [0, 1)
//! tap l (l = 0 .. M-1) is voxel first + l, at offset d_l = x - (first + l) = (M/2 - 1) + phase - l
//! ```
//!
//! So `M = 2` takes `floor(x)` and `floor(x) + 1` with `phase = frac(x)` (trilinear
//! interpolation), `M = 1` rounds half up, and `M = 3` takes the nearest voxel and its two
//! neighbours. This is the paper's `i_c = i - floor(M/2)` (Eq. 3) written for a real position: the
//! taps are the `M` voxels whose offsets lie in `[-M/2, M/2)`. Because every offset is a function of
//! the phase alone, the weights are too: the shear-warp engine computes `t` and the phase in fixed
//! point and calls [`Kernel::weights`] with the phase.

use crate::{Error, Result};
use std::f64::consts::PI;

/// The most taps per axis any kernel has (the sinc's upper size).
pub const MAX_TAPS: usize = 8;

/// A separable resampling kernel: the 1D weight function `W` of Eq. 5, applied on each axis.
///
/// The paper names nearest neighbour, the 2x2x2 and 3x3x3 Lagrange formulas, the 3x3x3 box filter
/// and the sinc (§4.3, §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// One tap, the nearest voxel (half rounds up).
    Nearest,
    /// Two taps, linear Lagrange interpolation: trilinear in 3D (the paper's 2x2x2 Lagrange).
    Lagrange2,
    /// Three taps, quadratic Lagrange interpolation through the nearest voxel and its neighbours
    /// (the paper's 3x3x3 Lagrange).
    Lagrange3,
    /// Three taps of equal weight 1/3: the paper's 3x3x3 box filter, which blurs (anti-aliasing).
    Box3,
    /// A Lanczos-windowed sinc of `taps` taps (`2 ..= MAX_TAPS`), window half-width `taps / 2`.
    Sinc {
        /// The taps, `2 ..= MAX_TAPS`.
        taps: usize,
    },
}

/// The weights of one 1D pass: `w[..len]` are the `M` tap weights, the rest zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    /// The tap weights, zero past `len`.
    pub w: [f32; MAX_TAPS],
    /// `M`, the taps in use.
    pub len: usize,
}

impl Weights {
    /// Makes weights from a slice of at most [`MAX_TAPS`] values.
    pub fn from_slice(w: &[f32]) -> Weights {
        assert!(
            w.len() <= MAX_TAPS,
            "at most {MAX_TAPS} weights, got {}",
            w.len()
        );
        let mut out = Weights {
            w: [0.0; MAX_TAPS],
            len: w.len(),
        };
        out.w[..w.len()].copy_from_slice(w);
        out
    }

    /// The `M` weights.
    #[inline]
    pub fn as_slice(&self) -> &[f32] {
        &self.w[..self.len]
    }

    /// Their number, `M`.
    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    /// True for no weights (never for a kernel's weights).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// `sin(pi x) / (pi x)`, 1 at 0.
fn sinc(x: f64) -> f64 {
    if x == 0.0 {
        1.0
    } else {
        let px = PI * x;
        px.sin() / px
    }
}

impl Kernel {
    /// Every kernel name [`Kernel::parse`] accepts.
    pub const NAMES: [&'static str; 5] = ["nearest", "lagrange2", "lagrange3", "box3", "sinc"];

    /// A sinc kernel of `taps` taps, checked to be in `2 ..= MAX_TAPS`.
    pub fn sinc(taps: usize) -> Result<Kernel> {
        if (2..=MAX_TAPS).contains(&taps) {
            Ok(Kernel::Sinc { taps })
        } else {
            Err(Error::InvalidSetting(format!(
                "kernel 'sinc' needs a size from 2 to {MAX_TAPS} taps, got {taps}"
            )))
        }
    }

    /// The kernel called `name` (case-insensitive; one of [`Kernel::NAMES`]). `size` is the number
    /// of taps: required for `sinc`, and for the others optional but then equal to their fixed size.
    pub fn parse(name: &str, size: Option<usize>) -> Result<Kernel> {
        let kernel = match name.trim().to_ascii_lowercase().as_str() {
            "nearest" => Kernel::Nearest,
            "lagrange2" => Kernel::Lagrange2,
            "lagrange3" => Kernel::Lagrange3,
            "box3" => Kernel::Box3,
            "sinc" => {
                let Some(taps) = size else {
                    return Err(Error::InvalidSetting(format!(
                        "kernel 'sinc' needs a size (its number of taps, 2 to {MAX_TAPS})"
                    )));
                };
                return Kernel::sinc(taps);
            }
            _ => {
                return Err(Error::InvalidSetting(format!(
                    "unknown kernel '{name}': use one of {}",
                    Kernel::NAMES.join(", ")
                )))
            }
        };
        match size {
            Some(s) if s != kernel.taps() => Err(Error::InvalidSetting(format!(
                "kernel '{}' has {} taps, not {s}; only 'sinc' takes a size",
                kernel.name(),
                kernel.taps()
            ))),
            _ => Ok(kernel),
        }
    }

    /// `M`, the number of taps per axis.
    pub fn taps(self) -> usize {
        match self {
            Kernel::Nearest => 1,
            Kernel::Lagrange2 => 2,
            Kernel::Lagrange3 | Kernel::Box3 => 3,
            Kernel::Sinc { taps } => taps,
        }
    }

    /// The kernel's name as [`Kernel::parse`] takes it (the sinc's size is not part of it).
    pub fn name(self) -> String {
        match self {
            Kernel::Nearest => "nearest",
            Kernel::Lagrange2 => "lagrange2",
            Kernel::Lagrange3 => "lagrange3",
            Kernel::Box3 => "box3",
            Kernel::Sinc { .. } => "sinc",
        }
        .to_string()
    }

    /// Where the `M` taps start for a sample at position `x` (in the grid's own voxel units), and
    /// the phase in `[0, 1)`: the tap rule of the module documentation. Tap `l` is grid index
    /// `first + l`. `x` must be finite.
    pub fn footprint(self, x: f64) -> (i64, f64) {
        debug_assert!(x.is_finite(), "footprint of a non-finite position {x}");
        // Step 1: shift by half the footprint, so the taps are the voxels at offsets [-M/2, M/2).
        let t = x - self.taps() as f64 * 0.5;
        // Step 2: split into the integer start and the phase.
        let f = t.floor();
        let phase = t - f;
        // A tiny negative t gives t - floor(t) = 1 after rounding: that is phase 0 of the next
        // start, which keeps the phase in [0, 1).
        if phase >= 1.0 {
            (f as i64 + 2, 0.0)
        } else {
            (f as i64 + 1, phase)
        }
    }

    /// The offset `d_l = (M/2 - 1) + phase - l` of tap `l` from the sample (Eq. 5's
    /// `î - (i_c + l)`).
    #[inline]
    pub fn tap_offset(self, phase: f64, l: usize) -> f64 {
        (self.taps() as f64 * 0.5 - 1.0) + phase - l as f64
    }

    /// The continuous kernel `W(d)` of Eq. 5, `d` the sample's offset from the tap, with support
    /// `[-M/2, M/2)` (half-open like the tap rule, which matters for the discontinuous kernels).
    /// The sinc here is the raw windowed sinc; [`Kernel::weights`] normalises it to sum 1.
    pub fn weight_at(self, d: f64) -> f64 {
        let half = self.taps() as f64 * 0.5;
        if !(-half..half).contains(&d) {
            return 0.0;
        }
        match self {
            Kernel::Nearest => 1.0,
            Kernel::Lagrange2 => 1.0 - d.abs(),
            // The centre tap's basis polynomial on [-1/2, 1/2), the outer taps' beyond.
            Kernel::Lagrange3 => {
                if (-0.5..0.5).contains(&d) {
                    1.0 - d * d
                } else {
                    let a = d.abs();
                    (a - 1.0) * (a - 2.0) * 0.5
                }
            }
            Kernel::Box3 => 1.0 / 3.0,
            Kernel::Sinc { .. } => sinc(d) * sinc(d / half),
        }
    }

    /// The `M` weights for phase `phase` in `[0, 1)`: `w_l = W(d_l)` (Eq. 5), computed in `f64`
    /// and rounded to `f32`. They depend on the phase only.
    ///
    /// * nearest: `[1]`;
    /// * lagrange2: `[1 - p, p]`;
    /// * lagrange3: with `u = d_1 = p - 1/2` the centre tap's offset, the quadratic Lagrange basis
    ///   through nodes -1, 0, 1: `[u(u-1)/2, 1 - u^2, u(u+1)/2]`;
    /// * box3: `[1/3, 1/3, 1/3]` (their `f32` sum is exactly 1);
    /// * sinc: the Lanczos window `W(d) = sinc(d) sinc(d/a)`, `a = M/2`, `|d| < a`, normalised in
    ///   `f64` so the weights sum to 1 (a constant volume stays constant), then rounded.
    ///
    /// Panics on a `Sinc` with a size outside `2 ..= MAX_TAPS` (build it with [`Kernel::sinc`] or
    /// [`Kernel::parse`]).
    pub fn weights(self, phase: f64) -> Weights {
        let m = self.taps();
        assert!(
            (1..=MAX_TAPS).contains(&m),
            "kernel {self:?} has {m} taps; the sizes are 1 to {MAX_TAPS}"
        );
        let mut w = [0.0f64; MAX_TAPS];
        match self {
            Kernel::Nearest => w[0] = 1.0,
            Kernel::Lagrange2 => {
                w[0] = 1.0 - phase;
                w[1] = phase;
            }
            Kernel::Lagrange3 => {
                // The centre tap is the nearest voxel; u is the sample's offset from it.
                let u = phase - 0.5;
                w[0] = u * (u - 1.0) * 0.5;
                w[1] = 1.0 - u * u;
                w[2] = u * (u + 1.0) * 0.5;
            }
            Kernel::Box3 => w[..3].fill(1.0 / 3.0),
            Kernel::Sinc { .. } => {
                // Evaluate the window at each tap's offset, then normalise: the truncated sinc
                // does not sum to 1 by itself, and a kernel that does not would modulate a
                // constant field.
                for (l, wl) in w[..m].iter_mut().enumerate() {
                    *wl = self.weight_at(self.tap_offset(phase, l));
                }
                let sum: f64 = w[..m].iter().sum();
                for wl in &mut w[..m] {
                    *wl /= sum;
                }
            }
        }
        let mut out = Weights {
            w: [0.0; MAX_TAPS],
            len: m,
        };
        for (o, &wl) in out.w[..m].iter_mut().zip(&w[..m]) {
            *o = wl as f32;
        }
        out
    }

    /// How far a sample of the separable 3D convolution can lie outside the range of its taps,
    /// as a fraction of that range on each side: with `N` the largest sum of negative weights
    /// over the phases (1024 steps, as the engines' weight table), one pass widens a range by
    /// `1 + 2N`, three passes by `(1 + 2N)^3`, so the overshoot is `((1 + 2N)^3 - 1) / 2`. 0 for
    /// kernels without negative weights (nearest, lagrange2, box3).
    pub fn overshoot(self) -> f64 {
        let steps = 1024;
        let negative = (0..=steps)
            .map(|n| {
                let w = self.weights(n as f64 / steps as f64);
                w.as_slice()
                    .iter()
                    .filter(|&&x| x < 0.0)
                    .map(|&x| -(x as f64))
                    .sum::<f64>()
            })
            .fold(0.0, f64::max);
        ((1.0 + 2.0 * negative).powi(3) - 1.0) * 0.5
    }

    /// The taps and weights for a sample at `x`: [`Kernel::footprint`] then [`Kernel::weights`].
    pub fn taps_at(self, x: f64) -> (i64, Weights) {
        let (first, phase) = self.footprint(x);
        (first, self.weights(phase))
    }
}

impl std::fmt::Display for Kernel {
    /// The name, with the size for the sinc (`sinc4`): the form [`std::str::FromStr`] reads.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Kernel::Sinc { taps } => write!(f, "sinc{taps}"),
            k => f.write_str(&k.name()),
        }
    }
}

impl std::str::FromStr for Kernel {
    type Err = Error;
    /// A kernel name; the sinc carries its size, `sinc4` or `sinc:4`.
    fn from_str(s: &str) -> Result<Kernel> {
        let lower = s.trim().to_ascii_lowercase();
        if let Some(rest) = lower.strip_prefix("sinc") {
            let digits = rest.strip_prefix(':').unwrap_or(rest);
            if digits.is_empty() {
                return Kernel::parse("sinc", None);
            }
            return match digits.parse::<usize>() {
                Ok(taps) => Kernel::sinc(taps),
                Err(_) => Err(Error::InvalidSetting(format!(
                    "kernel '{s}': the sinc's size must be a number of taps, e.g. sinc4"
                ))),
            };
        }
        Kernel::parse(&lower, None)
    }
}

/// One 1D pass of Eq. 4: `sum_{l=0}^{M-1} w_l v_l`, the project's order of sums.
///
/// Accumulated in `f32` in ascending `l`, starting from `0.0`, as plain `acc = acc + w_l * v_l`:
/// the product rounded, then the sum rounded, no fused multiply-add (Rust never contracts
/// `acc += w * v` into one). That is the order a chain of multiply-add stages produces. `w` and
/// `v` must have the same length.
#[inline]
pub fn dot1(w: &[f32], v: &[f32]) -> f32 {
    debug_assert_eq!(
        w.len(),
        v.len(),
        "dot1 of {} weights and {} values",
        w.len(),
        v.len()
    );
    let mut acc = 0.0f32;
    for (&wl, &vl) in w.iter().zip(v) {
        acc += wl * vl;
    }
    acc
}

/// The separable 3D convolution of Eq. 4, in the order of the paper's three serial 1D passes
/// (App. A, Eq. A.2):
///
/// 1. the i-pass `a_{m,n} = dot1(wi, v_{., m, n})` for every `(m, n)`, `n` outer, `m` inner;
/// 2. the j-pass `b_n = dot1(wj, a_{., n})` for every `n`;
/// 3. the k-pass `s = dot1(wk, b)`.
///
/// Each pass sums as [`dot1`]. `fetch(l, m, n)` gives the voxel at tap `(l, m, n)`; it is called
/// once per tap, `n` slowest and `l` fastest. The three axes may have different sizes.
pub fn convolve_separable(
    wi: &Weights,
    wj: &Weights,
    wk: &Weights,
    mut fetch: impl FnMut(usize, usize, usize) -> f32,
) -> f32 {
    let (mi, mj, mk) = (wi.len, wj.len, wk.len);
    let mut row = [0.0f32; MAX_TAPS];
    let mut a = [0.0f32; MAX_TAPS];
    let mut b = [0.0f32; MAX_TAPS];
    for (n, bn) in b[..mk].iter_mut().enumerate() {
        // i-pass: one result per scanline m of slice n.
        for (m, am) in a[..mj].iter_mut().enumerate() {
            for (l, r) in row[..mi].iter_mut().enumerate() {
                *r = fetch(l, m, n);
            }
            *am = dot1(wi.as_slice(), &row[..mi]);
        }
        // j-pass: combine the scanlines of slice n.
        *bn = dot1(wj.as_slice(), &a[..mj]);
    }
    // k-pass: combine the slices.
    dot1(wk.as_slice(), &b[..mk])
}

/// The direct `M^3` convolution of Eq. 3 with `w_lmn = wi_l wj_m wk_n`, summed in `f64` (in the
/// same `n`, `m`, `l` order) and rounded to `f32` once: a reference for tests and the bench. It
/// agrees with [`convolve_separable`] to a few `f32` ulps of `sum |w_lmn v_lmn|`.
pub fn convolve_direct(
    wi: &Weights,
    wj: &Weights,
    wk: &Weights,
    mut fetch: impl FnMut(usize, usize, usize) -> f32,
) -> f32 {
    let mut acc = 0.0f64;
    for n in 0..wk.len {
        for m in 0..wj.len {
            for l in 0..wi.len {
                let w = wi.w[l] as f64 * wj.w[m] as f64 * wk.w[n] as f64;
                acc += w * fetch(l, m, n) as f64;
            }
        }
    }
    acc as f32
}
