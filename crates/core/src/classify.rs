//! Classification and compositing in the datapath's `f32` arithmetic, shared by the shear-warp
//! engine and the emulator so that both produce the same bits (`docs/datapath.md`).

use crate::transfer::TransferFunction;

/// Compositing of a base-plane pixel stops once its transmittance falls below this (the same
/// rule in every engine that composites slices).
pub const OPAQUE_TRANSMITTANCE: f32 = 1.0 / (1u32 << 24) as f32;

/// Maps a sample to RGBA: the transfer function evaluated in `f64`, rounded to `f32`.
#[derive(Clone, Debug)]
pub struct Classifier {
    tf: TransferFunction,
    /// `1 / unit`, applied to step lengths.
    inv_unit: f64,
}

impl Classifier {
    pub fn new(tf: &TransferFunction) -> Classifier {
        Classifier {
            tf: tf.clone(),
            inv_unit: 1.0 / tf.unit(),
        }
    }

    /// RGBA of sample value `s` (raw data units).
    #[inline]
    pub fn classify(&self, s: f32) -> [f32; 4] {
        self.tf.evaluate(s as f64).map(|c| c as f32)
    }

    /// RGBA of a value in data units, in `f64` (the fixed-point path rounds it itself).
    #[inline]
    pub fn evaluate(&self, v: f64) -> [f64; 4] {
        self.tf.evaluate(v)
    }

    /// The opacity exponent of a step of world length `d`: `d / unit`, rounded to `f32`.
    pub fn exponent(&self, d: f64) -> f32 {
        (d * self.inv_unit) as f32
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

/// `alpha = 1 - (1 - a)^r` in `f32`, with `a = 1` exactly opaque and `a = 0` exactly clear.
#[inline]
pub fn corrected_opacity(a: f32, r: f32) -> f32 {
    if a >= 1.0 {
        1.0
    } else if a <= 0.0 || r <= 0.0 {
        0.0
    } else {
        1.0 - (1.0 - a).powf(r)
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
    /// Adds a classified sample with opacity exponent `r` (the corrected step length).
    #[inline]
    pub fn add(&mut self, rgba: [f32; 4], r: f32) {
        let alpha = corrected_opacity(rgba[3], r);
        if alpha > 0.0 {
            let ta = self.t * alpha;
            for (c, &x) in self.c.iter_mut().zip(&rgba[..3]) {
                *c += ta * x;
            }
            self.t *= 1.0 - alpha;
        }
    }

    /// True once nothing behind can show.
    #[inline]
    pub fn is_opaque(&self) -> bool {
        self.t < OPAQUE_TRANSMITTANCE
    }

    /// Premultiplied RGBA with `A = 1 - T`.
    pub fn rgba(&self) -> [f32; 4] {
        [self.c[0], self.c[1], self.c[2], 1.0 - self.t]
    }
}
