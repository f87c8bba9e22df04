//! Gradient shading (`docs/conventions.md`, "Shading"): post-classification Phong with a headlight.
//!
//! - The gradient at each voxel centre is the central difference of the scalar in world units,
//!   `(v[i+1] - v[i-1]) / (2 s_x)`, one-sided `(v[1] - v[0]) / s_x` at the faces, 0 along an
//!   axis of one voxel; a mip level uses its own voxels and spacing `D s`
//!   ([`gradient_component`]).
//! - At a sample the gradient is interpolated with the kernel and taps of the value.
//! - `n = g / |g|`; below `1e-6` of the value range per world unit the sample is unshaded.
//!   The gradient is scaled by a power of two that brings its largest component near 1
//!   first, so that no square overflows or underflows whatever the spacing (down to
//!   `1e-30`) and the values.
//! - Between slices (`--preintegrate N`), each value of a segment is lit by the gradient
//!   between its ends' gradients, taken as the value is (`between`).
//! - `l` points from the sample to the eye (perspective: along the ray, back to the eye) or is
//!   `-f` (parallel); `d = |n · l|`.
//! - `c' = c (ka + kd d) + ks d^p`, opacity unchanged.
//!
//! The datapath ([`lit`]) is `f32` with correctly rounded `+ - * / sqrt` in the order written,
//! `d^p` by squaring ([`power`]); no libm call, so any engine that follows the order gets the
//! same bits. [`lit_f64`] is the same model in `f64` for the ray caster. A normal facing the
//! light has `d = 1`, so with the default coefficients `c' = c (0.1 + 0.7) + 0.2`; no gradient
//! leaves the colour unshaded (the unit test `lit_of_a_facing_normal_and_of_no_gradient`).

use crate::{Error, Result, Volume};

/// The highest specular power (`--specular-power`).
pub const MAX_SPECULAR_POWER: u32 = 128;

/// The threshold below which a gradient leaves its sample unshaded, as a fraction of the
/// volume's value range per world unit.
pub const FLAT_FRACTION: f64 = 1e-6;

/// The Phong coefficients: `c' = c (ambient + diffuse d) + specular d^power`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shading {
    /// The ambient coefficient (`--ambient`).
    pub ambient: f32,
    /// The diffuse coefficient (`--diffuse`).
    pub diffuse: f32,
    /// The specular coefficient (`--specular`).
    pub specular: f32,
    /// The specular power (`--specular-power`, at most `MAX_SPECULAR_POWER`).
    pub power: u32,
}

impl Default for Shading {
    /// VTK's volume-property defaults: 0.1, 0.7, 0.2, 10.
    fn default() -> Self {
        Shading {
            ambient: 0.1,
            diffuse: 0.7,
            specular: 0.2,
            power: 10,
        }
    }
}

impl Shading {
    /// Checks the coefficients: finite and at least 0, the power a whole number 1 to 128.
    pub fn check(&self) -> Result<()> {
        for (flag, v) in [
            ("--ambient", self.ambient),
            ("--diffuse", self.diffuse),
            ("--specular", self.specular),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidSetting(format!(
                    "{flag} {v}: give a finite coefficient of at least 0 (defaults: ambient 0.1, \
                     diffuse 0.7, specular 0.2)"
                )));
            }
        }
        if !(1..=MAX_SPECULAR_POWER).contains(&self.power) {
            return Err(Error::InvalidSetting(format!(
                "--specular-power {}: give a whole number from 1 to {MAX_SPECULAR_POWER} \
                 (default 10)",
                self.power
            )));
        }
        Ok(())
    }
}

/// What shading does to one sample's colour: `c' = c a + s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lit {
    /// `ka + kd d`.
    pub a: f32,
    /// `ks d^p`.
    pub s: f32,
}

impl Lit {
    /// The unshaded sample.
    pub const UNSHADED: Lit = Lit { a: 1.0, s: 0.0 };

    /// The shaded colour, `c a + s` per channel (two roundings).
    #[inline]
    pub fn apply(self, rgb: [f32; 3]) -> [f32; 3] {
        rgb.map(|c| c * self.a + self.s)
    }
}

/// The shading of a sample with interpolated gradient `g` seen along unit `l` (both in the
/// same frame), unshaded when `|g| <= flat` ([`flat_threshold`]) or `|g|` is not finite.
///
/// Order: unshaded unless every component is finite; `big = max(|gx|, max(|gy|, |gz|))`;
/// `h = g 2^q` per component, `2^q` the power of two of [`unit_scale`] that brings `big` into
/// `[1, 4)` (exact: no square below over- or underflows, whatever the spacing and the values);
/// `m = (hx hx + hy hy) + hz hz`; `len = sqrt(m)`; unshaded unless `big len > flat` (a zero
/// gradient gives 0 and is unshaded); `dot = (hx lx + hy ly) + hz lz`;
/// `d = min(|dot / len|, 1)`; `a = ka + kd d`; `d^p` by [`power`]; `s = ks d^p`. One division
/// and one square root.
#[inline]
pub fn lit(g: [f32; 3], l: [f32; 3], flat: f32, shading: &Shading) -> Lit {
    // Every component finite (a gradient that overflowed, or its NaN, is not lit).
    if !g.iter().all(|x| x.abs() < f32::INFINITY) {
        return Lit::UNSHADED;
    }
    let big = g[0].abs().max(g[1].abs().max(g[2].abs()));
    let q = unit_scale(big);
    let h = [g[0] * q, g[1] * q, g[2] * q];
    let m = (h[0] * h[0] + h[1] * h[1]) + h[2] * h[2];
    let len = m.sqrt();
    let size = big * len;
    if size.is_nan() || size <= flat {
        return Lit::UNSHADED;
    }
    let dot = (h[0] * l[0] + h[1] * l[1]) + h[2] * l[2];
    let d = (dot / len).abs().min(1.0);
    Lit {
        a: shading.ambient + shading.diffuse * d,
        s: shading.specular * power(d, shading.power),
    }
}

/// The power of two `2^(127 - e)` (at least `2^-126`) for `x >= 0` of biased exponent `e`:
/// `x 2^(127 - e)` lies in `[1, 2)` for normal `x` (in `[2, 4)` when `e = 254`), and the
/// product is exact. From the exponent bits alone, as the vector lanes compute it.
#[inline(always)]
pub fn unit_scale(x: f32) -> f32 {
    let e = (x.to_bits() >> 23) & 0xff;
    f32::from_bits(((254 - e as i32).max(1) as u32) << 23)
}

/// `d^p` by squaring and multiplying, the bits of `p` from the highest down (`p >= 1`):
/// `r = d`, then for each lower bit `r = r r`, and `r = r d` where the bit is set (`d^10` in
/// four multiplications).
#[inline(always)]
pub fn power(d: f32, p: u32) -> f32 {
    let mut r = d;
    for bit in (0..31 - p.max(1).leading_zeros()).rev() {
        r *= r;
        if p >> bit & 1 == 1 {
            r *= d;
        }
    }
    r
}

/// [`lit`] in `f64` (the ray caster's model), returning `(a, s)`.
pub fn lit_f64(g: [f64; 3], l: [f64; 3], flat: f64, shading: &Shading) -> (f64, f64) {
    if !g.iter().all(|x| x.abs() < f64::INFINITY) {
        return (1.0, 0.0);
    }
    let big = g[0].abs().max(g[1].abs().max(g[2].abs()));
    let h = g.map(|x| x / big);
    let len = ((h[0] * h[0] + h[1] * h[1]) + h[2] * h[2]).sqrt();
    let size = big * len;
    if size.is_nan() || size <= flat {
        return (1.0, 0.0);
    }
    let dot = (h[0] * l[0] + h[1] * l[1] + h[2] * l[2]) / len;
    let d = dot.abs().min(1.0);
    let mut dp = d;
    for _ in 1..shading.power {
        dp *= d;
    }
    (
        shading.ambient as f64 + shading.diffuse as f64 * d,
        shading.specular as f64 * dp,
    )
}

/// The flat-gradient threshold of a volume whose values span `range`: `1e-6 (hi - lo)` per
/// world unit, in `f64`.
pub fn flat_threshold(range: (f64, f64)) -> f64 {
    FLAT_FRACTION * (range.1 - range.0)
}

/// Component `axis` of the gradient of `volume` at every voxel centre, in object order, in
/// `f32`: `(v[i+1] - v[i-1]) / (2 s)` inside, `(v[1] - v[0]) / s` and `(v[n-1] - v[n-2]) / s`
/// at the faces, 0 along an axis of one voxel. The divisors are `2 s` and `s` rounded to `f32`
/// once; each difference is one `f32` subtraction of the voxels as `f32`.
#[cfg(test)]
pub fn gradient_component(volume: &Volume, axis: usize) -> Vec<f32> {
    let dims = volume.dims();
    let n = dims[axis];
    let stride = [1, dims[0], dims[0] * dims[1]][axis];
    let s = volume.spacing()[axis];
    let (two_s, one_s) = ((2.0 * s) as f32, s as f32);
    let data = volume.data();
    let slice = dims[0] * dims[1];
    let mut out = vec![0f32; volume.len()];
    if n < 2 {
        return out;
    }
    let fill = |k0: usize, o: &mut [f32]| {
        for (local, g) in o.iter_mut().enumerate() {
            let index = k0 * slice + local;
            let coordinate = [index % dims[0], index / dims[0] % dims[1], index / slice][axis];
            let at = |x: usize| data.get_f32(x);
            *g = if coordinate == 0 {
                (at(index + stride) - at(index)) / one_s
            } else if coordinate == n - 1 {
                (at(index) - at(index - stride)) / one_s
            } else {
                (at(index + stride) - at(index - stride)) / two_s
            };
        }
    };
    // Slabs of slices on scoped threads, not rayon: this runs inside a `OnceLock` that
    // rendering threads may wait on (`prepare.rs`, `pyramid.rs`).
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let per = dims[2].div_ceil(threads).max(1);
    std::thread::scope(|scope| {
        for (t, o) in out.chunks_mut(per * slice).enumerate() {
            let fill = &fill;
            scope.spawn(move || fill(t * per, o));
        }
    });
    out
}

/// The gradient at voxel `(i, j, k)` in `f64` (the ray caster's), by the same differences.
#[allow(dead_code)] // no caller in the crate or its tests
pub fn gradient_f64(volume: &Volume, i: usize, j: usize, k: usize) -> [f64; 3] {
    let dims = volume.dims();
    let s = volume.spacing();
    let p = [i, j, k];
    std::array::from_fn(|a| {
        let n = dims[a];
        if n < 2 {
            return 0.0;
        }
        let at = |x: usize| {
            let mut q = p;
            q[a] = x;
            volume.value(q[0], q[1], q[2]) as f64
        };
        let c = p[a];
        if c == 0 {
            (at(1) - at(0)) / s[a]
        } else if c == n - 1 {
            (at(n - 1) - at(n - 2)) / s[a]
        } else {
            (at(c + 1) - at(c - 1)) / (2.0 * s[a])
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The example of the module's documentation, as a unit test (the module is private).
    #[test]
    fn lit_of_a_facing_normal_and_of_no_gradient() {
        // A normal facing the light: d = 1, so c' = c (0.1 + 0.7) + 0.2.
        let shading = Shading::default();
        let l = lit([0.0, 0.0, 2.0], [0.0, 0.0, 1.0], 0.0, &shading);
        assert_eq!((l.a, l.s), (0.1 + 0.7, 0.2));
        assert!((l.apply([0.5; 3])[0] - 0.6).abs() < 1e-6);
        // No gradient: unshaded.
        assert_eq!(
            lit([0.0; 3], [0.0, 0.0, 1.0], 1e-12, &shading).apply([0.5; 3]),
            [0.5; 3]
        );
    }

    /// `unit_scale` is a power of two that brings every finite `x >= 0` of normal size into
    /// `[1, 4)` exactly (the product is `x` scaled, no rounding), at both ends of the range.
    #[test]
    fn unit_scale_brings_every_normal_magnitude_near_one_exactly() {
        for e in 1u32..=254 {
            for m in [0u32, 1, 0x40_0000, 0x7f_ffff] {
                let x = f32::from_bits(e << 23 | m);
                let q = unit_scale(x);
                assert_eq!(q.to_bits() & 0x7f_ffff, 0, "a power of two for {x:e}");
                let y = x * q;
                assert!((1.0..4.0).contains(&y), "{x:e} scaled to {y}");
                assert_eq!((y / q).to_bits(), x.to_bits(), "{x:e}: exact");
            }
        }
    }

    /// `power` gives `d^p` by squaring: exactly at powers of two, within a few ulp of the
    /// repeated product elsewhere, and `d` itself for `p = 1`.
    #[test]
    fn power_by_squaring_is_the_power() {
        assert_eq!(power(0.5, 10), 0.5f32.powi(10));
        assert_eq!(power(0.7, 1), 0.7);
        for p in 1..=128u32 {
            for d in [0.0f32, 0.25, 0.9, 0.999, 1.0] {
                let naive = (1..p).fold(d, |r, _| r * d) as f64;
                let got = power(d, p) as f64;
                assert!(
                    (got - naive).abs() <= 1e-5 * naive.max(1e-30),
                    "{d}^{p}: {got} {naive}"
                );
            }
        }
    }
}
