//! The sample-order ray caster (§6 of the paper: its comparison renderer), the project's ground
//! truth.
//!
//! Each ray is clipped to the box of voxel centres, the clipped segment of length `L` is cut
//! into `n = ceil(L / step)` equal steps of length `d = L / n`, and the trilinearly interpolated
//! field is sampled at the middle of each step (the midpoint rule: for a constant field the
//! accumulated transmittance is exactly `(1 - a)^(L / unit)`). Classification and compositing
//! follow `docs/conventions.md`, accumulated in `f64`. Rays are independent, so the image is
//! the same bits on any number of threads.

use glam::DVec3;
use rayon::prelude::*;

use crate::data::pyramid::Pyramid;
use crate::data::volume::Volume;
use crate::datapath::classify::ProjectionMode;
use crate::datapath::shade::{flat_threshold, lit_f64, Shading};
use crate::datapath::transfer::{opacity_for_length, TransferFunction};
use crate::geometry::camera::{Camera, Projection, Ray};
use crate::output::Image;
use crate::{Error, Result};

/// Compositing stops once the transmittance falls below this: what is left could change no
/// channel by more than about one `f32` ulp of 1.
pub const TERMINATION_TRANSMITTANCE: f64 = 1.0 / (1u64 << 24) as f64;

/// The smallest step the ray caster takes, in units of the smallest spacing: below it a ray
/// would take billions of samples.
pub const MIN_STEP: f64 = 1e-3;

/// Settings of the ray caster.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaycastSettings {
    /// Step length in units of the smallest spacing (default 0.5).
    pub step: f64,
    /// `spp x spp` rays per pixel, on a regular sub-pixel grid, averaged.
    pub spp: usize,
    /// The paper's comparison renderer with mip levels (§6, Fig. 10f): each sample reads the
    /// level `floor(log2 M)` of its pixel footprint `M` (in voxels), trilinearly.
    pub mip: bool,
    /// Compositing, or a maximum, minimum or mean intensity projection (`--mode`).
    pub mode: ProjectionMode,
    /// Render only what lies in this world box (`--crop`): the rays are clipped to it.
    pub crop: Option<crate::geometry::shear::Crop>,
    /// Gradient shading (`--shade`, `shade.rs`), the same model in `f64`.
    pub shading: Option<Shading>,
}

impl Default for RaycastSettings {
    fn default() -> Self {
        RaycastSettings {
            step: 0.5,
            spp: 1,
            mip: false,
            mode: ProjectionMode::Composite,
            crop: None,
            shading: None,
        }
    }
}

/// What a ray-cast render counted.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RaycastCounts {
    pub rays: u64,
    pub samples: u64,
}

/// The scalar field: the volume as `f32`, trilinear on the box of voxel centres.
pub struct Field {
    dims: [usize; 3],
    spacing: DVec3,
    /// World position of voxel (0, 0, 0): 0 for a volume, `(D - 1)/2` level-0 voxels for mip
    /// level `L` (`D = 2^L`), whose voxels average blocks of `D` voxels.
    origin: DVec3,
    values: Vec<f32>,
}

impl Field {
    /// The field of a volume.
    pub fn new(volume: &Volume) -> Field {
        Field {
            dims: volume.dims(),
            spacing: DVec3::from_array(volume.spacing()),
            origin: DVec3::ZERO,
            values: volume.data().to_f32(),
        }
    }

    /// The field of mip level `level` of `pyramid`, placed in the level-0 world.
    pub fn of_level(pyramid: &Pyramid, level: u32) -> Field {
        let base = DVec3::from_array(pyramid.base().spacing());
        let d = (1u64 << level) as f64;
        let mut field = Field::new(pyramid.level(level));
        field.spacing = base * d;
        field.origin = base * ((d - 1.0) * 0.5);
        field
    }

    /// The box of voxel centres, `[0, (n - 1) s]`.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        let hi = DVec3::new(
            (self.dims[0] - 1) as f64,
            (self.dims[1] - 1) as f64,
            (self.dims[2] - 1) as f64,
        ) * self.spacing;
        (DVec3::ZERO, hi)
    }

    /// Trilinear interpolation at world position `p` (clamped into the box).
    #[inline]
    pub fn sample(&self, p: DVec3) -> f64 {
        let q = (p - self.origin) / self.spacing;
        let mut base = [0usize; 3];
        let mut frac = [0f64; 3];
        for a in 0..3 {
            let n = self.dims[a];
            let x = q[a].clamp(0.0, (n - 1) as f64);
            let i = (x.floor() as usize).min(n.saturating_sub(2));
            base[a] = i;
            frac[a] = x - i as f64;
        }
        let (nx, nxy) = (self.dims[0], self.dims[0] * self.dims[1]);
        let step = [
            usize::from(self.dims[0] > 1),
            if self.dims[1] > 1 { nx } else { 0 },
            if self.dims[2] > 1 { nxy } else { 0 },
        ];
        let o = base[0] + nx * base[1] + nxy * base[2];
        let v = |di: usize, dj: usize, dk: usize| {
            self.values[o + di * step[0] + dj * step[1] + dk * step[2]] as f64
        };
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let (fx, fy, fz) = (frac[0], frac[1], frac[2]);
        let c00 = lerp(v(0, 0, 0), v(1, 0, 0), fx);
        let c10 = lerp(v(0, 1, 0), v(1, 1, 0), fx);
        let c01 = lerp(v(0, 0, 1), v(1, 0, 1), fx);
        let c11 = lerp(v(0, 1, 1), v(1, 1, 1), fx);
        lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz)
    }
}

impl Field {
    /// The gradient at voxel `(i, j, k)` (`shade.rs`: central differences in world units,
    /// one-sided at the faces, 0 along an axis of one voxel), in `f64`.
    fn voxel_gradient(&self, p: [usize; 3]) -> [f64; 3] {
        let (nx, nxy) = (self.dims[0], self.dims[0] * self.dims[1]);
        let at = |q: [usize; 3]| self.values[q[0] + nx * q[1] + nxy * q[2]] as f64;
        std::array::from_fn(|a| {
            let n = self.dims[a];
            if n < 2 {
                return 0.0;
            }
            let with = |x: usize| {
                let mut q = p;
                q[a] = x;
                at(q)
            };
            let c = p[a];
            let s = self.spacing[a];
            if c == 0 {
                (with(1) - with(0)) / s
            } else if c == n - 1 {
                (with(n - 1) - with(n - 2)) / s
            } else {
                (with(c + 1) - with(c - 1)) / (2.0 * s)
            }
        })
    }

    /// The gradient at world position `p`: the voxel gradients interpolated trilinearly, as
    /// [`Field::sample`] interpolates the values.
    pub fn gradient(&self, p: DVec3) -> [f64; 3] {
        let q = (p - self.origin) / self.spacing;
        let mut base = [0usize; 3];
        let mut frac = [0f64; 3];
        let mut next = [0usize; 3];
        for a in 0..3 {
            let n = self.dims[a];
            let x = q[a].clamp(0.0, (n - 1) as f64);
            let i = (x.floor() as usize).min(n.saturating_sub(2));
            base[a] = i;
            frac[a] = x - i as f64;
            next[a] = (i + 1).min(n - 1);
        }
        let corner = |di: bool, dj: bool, dk: bool| {
            let pick = |a: usize, up: bool| if up { next[a] } else { base[a] };
            self.voxel_gradient([pick(0, di), pick(1, dj), pick(2, dk)])
        };
        let lerp =
            |a: [f64; 3], b: [f64; 3], t: f64| std::array::from_fn(|c| a[c] + (b[c] - a[c]) * t);
        let (fx, fy, fz) = (frac[0], frac[1], frac[2]);
        let c00 = lerp(corner(false, false, false), corner(true, false, false), fx);
        let c10 = lerp(corner(false, true, false), corner(true, true, false), fx);
        let c01 = lerp(corner(false, false, true), corner(true, false, true), fx);
        let c11 = lerp(corner(false, true, true), corner(true, true, true), fx);
        lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz)
    }
}

/// A ray caster's shading: the coefficients and the flat threshold.
#[derive(Clone, Copy, Debug)]
pub struct RayShade {
    pub shading: Shading,
    pub flat: f64,
}

/// Where a ray's samples come from: one field, or the mip level of each sample's footprint.
pub enum Fields<'a> {
    Single(&'a Field),
    Mip {
        levels: &'a [Field],
        /// The pixel footprint in level-0 voxels at ray parameter `t`: `a + b |t - t_eye|`.
        footprint: (f64, f64),
    },
}

impl Fields<'_> {
    #[inline]
    fn at(&self, t: f64) -> &Field {
        match self {
            Fields::Single(f) => f,
            Fields::Mip { levels, footprint } => {
                let m = footprint.0 + footprint.1 * t.abs();
                let level = if m >= 2.0 {
                    m.log2().floor() as usize
                } else {
                    0
                };
                &levels[level.min(levels.len() - 1)]
            }
        }
    }
}

/// The bytes of the `f32` fields [`render`] makes of `pyramid`'s levels (`mip`: every level;
/// else level 0 alone), without making them.
#[allow(dead_code)] // no caller in the crate or its tests
pub fn field_bytes(pyramid: &Pyramid, mip: bool) -> u64 {
    let top = if mip { pyramid.top_level() } else { 0 };
    (0..=top)
        .map(|l| {
            pyramid
                .level_dims(l)
                .iter()
                .map(|&n| n as u64)
                .product::<u64>()
                * 4
        })
        .fold(0, u64::saturating_add)
}

/// Composites one ray front to back; returns premultiplied RGBA and the number of samples.
#[allow(dead_code)] // no caller in the crate or its tests
pub fn cast_ray(field: &Field, tf: &TransferFunction, ray: &Ray, step: f64) -> ([f64; 4], u64) {
    cast_ray_in(&Fields::Single(field), field.bounds(), tf, ray, step, None)
}

/// The part of `ray` inside `bounds` cut into `n` equal steps of length `d` no longer than
/// `step`, from `t0`: `None` when the ray misses the box or meets it in a single point (a flat
/// box seen edge-on has no length: nothing accumulates).
fn ray_steps(bounds: (DVec3, DVec3), ray: &Ray, step: f64) -> Option<(f64, u64, f64)> {
    let (t0, t1) = ray.clip_to_box(bounds.0, bounds.1)?;
    let length = t1 - t0;
    if length <= 0.0 {
        return None;
    }
    let n = (length / step).ceil().max(1.0) as u64;
    Some((t0, n, length / n as f64))
}

/// [`cast_ray`] over the box `bounds` with the samples taken from `fields`, shaded by `shade`
/// (the light `l = -dir / |dir|`: from the sample back along the ray to the eye, or `-f` in
/// parallel).
pub fn cast_ray_in(
    fields: &Fields,
    bounds: (DVec3, DVec3),
    tf: &TransferFunction,
    ray: &Ray,
    step: f64,
    shade: Option<&RayShade>,
) -> ([f64; 4], u64) {
    // Step 1: cut the segment into equal steps no longer than `step`.
    let Some((t0, n, d)) = ray_steps(bounds, ray, step) else {
        return ([0.0; 4], 0);
    };
    let unit = tf.unit();
    let (mut c, mut t) = ([0.0f64; 3], 1.0f64);
    let mut taken = 0;
    // Step 2: classify and composite the midpoint of every step, front to back.
    for s in 0..n {
        let t_s = t0 + (s as f64 + 0.5) * d;
        let p = ray.origin + ray.dir * t_s;
        let field = fields.at(t_s);
        let mut rgba = tf.evaluate(field.sample(p));
        taken += 1;
        let alpha = opacity_for_length(rgba[3], d, unit);
        if let Some(sh) = shade.filter(|_| alpha > 0.0) {
            let l = (-ray.dir.normalize()).to_array();
            let (a, s) = lit_f64(field.gradient(p), l, sh.flat, &sh.shading);
            for ch in rgba.iter_mut().take(3) {
                *ch = *ch * a + s;
            }
        }
        if alpha > 0.0 {
            for ch in 0..3 {
                c[ch] += t * alpha * rgba[ch];
            }
            t *= 1.0 - alpha;
            if t < TERMINATION_TRANSMITTANCE {
                break;
            }
        }
    }
    ([c[0], c[1], c[2], 1.0 - t], taken)
}

/// A projection mode's pixel for one ray (`f64`): the maximum, minimum or mean of the field at
/// the midpoints of the equal steps of [`cast_ray_in`] (the midpoint rule for the mean), its
/// colour from the transfer function itself, opacity 1; transparent black for a ray that
/// misses the box or meets it in a single point. Returns the pixel and the samples taken.
pub fn project_ray_in(
    fields: &Fields,
    bounds: (DVec3, DVec3),
    tf: &TransferFunction,
    ray: &Ray,
    step: f64,
    mode: ProjectionMode,
) -> ([f64; 4], u64) {
    let Some((t0, n, d)) = ray_steps(bounds, ray, step) else {
        return ([0.0; 4], 0);
    };
    let (mut max, mut min, mut sum) = (f64::NEG_INFINITY, f64::INFINITY, 0.0);
    for s in 0..n {
        let t_s = t0 + (s as f64 + 0.5) * d;
        let v = fields.at(t_s).sample(ray.origin + ray.dir * t_s);
        max = max.max(v);
        min = min.min(v);
        sum += v;
    }
    let v = match mode {
        ProjectionMode::Mip => max,
        ProjectionMode::Minip => min,
        _ => sum / n as f64,
    };
    let rgba = tf.evaluate(v);
    ([rgba[0], rgba[1], rgba[2], 1.0], n)
}

/// Renders the base of `pyramid` with the ray caster (and its levels, with `settings.mip`).
/// `progress(done, total)` is called as rows finish.
pub fn render(
    pyramid: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    settings: &RaycastSettings,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<(Image, RaycastCounts)> {
    if !(settings.step.is_finite() && settings.step >= MIN_STEP) {
        return Err(Error::InvalidSetting(format!(
            "--step {} must be a finite number of at least {MIN_STEP} (in units of the smallest spacing)",
            settings.step
        )));
    }
    if settings.spp == 0 || settings.spp > 64 {
        return Err(Error::InvalidSetting(format!(
            "--spp {} must be between 1 and 64",
            settings.spp
        )));
    }
    let volume: &Volume = pyramid.base();
    // Step 0: the fields the rays read, built once before them: level 0, and with mip levels
    // every level a footprint can reach (level 0 among them, made once: see
    // `field_bytes`, the estimate of these copies).
    let levels: Vec<Field> = if settings.mip {
        (0..=pyramid.top_level())
            .map(|l| Field::of_level(pyramid, l))
            .collect()
    } else {
        vec![Field::new(volume)]
    };
    let field = &levels[0];
    // The footprint of one pixel, in level-0 voxels (of the smallest spacing), at distance t.
    let min_spacing_all = volume
        .spacing()
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    let footprint = match camera.projection() {
        Projection::Perspective { fov_deg } => (
            0.0,
            2.0 * (fov_deg.to_radians() * 0.5).tan() / camera.height() as f64 / min_spacing_all,
        ),
        Projection::Parallel { scale } => {
            (2.0 * scale / camera.height() as f64 / min_spacing_all, 0.0)
        }
    };
    let fields = if settings.mip {
        Fields::Mip {
            levels: &levels,
            footprint,
        }
    } else {
        Fields::Single(field)
    };
    let bounds = match settings.crop {
        None => field.bounds(),
        Some(c) => {
            let (lo, hi) = field.bounds();
            let (lo, hi) = (
                lo.max(DVec3::from_array(c.lo)),
                hi.min(DVec3::from_array(c.hi)),
            );
            if (0..3).any(|a| lo[a] > hi[a]) {
                return Err(Error::InvalidSetting(format!(
                    "the crop box {:?} .. {:?} leaves nothing of the volume, whose voxel \
                     centres span {:?} .. {:?}; give a box that overlaps it",
                    c.lo,
                    c.hi,
                    field.bounds().0.to_array(),
                    field.bounds().1.to_array()
                )));
            }
            (lo, hi)
        }
    };
    let min_spacing = volume
        .spacing()
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    let step = settings.step * min_spacing;
    let shade = settings.shading.map(|shading| RayShade {
        shading,
        flat: flat_threshold(volume.value_range()),
    });
    let (w, h) = (camera.width(), camera.height());
    let spp = settings.spp;
    let mut image = Image::new(w, h);
    let counts: Vec<RaycastCounts> = image
        .pixels_mut()
        .par_chunks_mut(w)
        .enumerate()
        .map(|(py, row)| {
            let mut counts = RaycastCounts::default();
            for (px, out) in row.iter_mut().enumerate() {
                let mut acc = [0.0f64; 4];
                for b in 0..spp {
                    for a in 0..spp {
                        let x = px as f64 + (a as f64 + 0.5) / spp as f64;
                        let y = py as f64 + (b as f64 + 0.5) / spp as f64;
                        let ray = camera.ray_at(x, y);
                        let (rgba, n) = match settings.mode {
                            ProjectionMode::Composite => {
                                cast_ray_in(&fields, bounds, tf, &ray, step, shade.as_ref())
                            }
                            mode => project_ray_in(&fields, bounds, tf, &ray, step, mode),
                        };
                        counts.samples += n;
                        counts.rays += 1;
                        for ch in 0..4 {
                            acc[ch] += rgba[ch];
                        }
                    }
                }
                let norm = 1.0 / (spp * spp) as f64;
                *out = acc.map(|v| (v * norm) as f32);
            }
            progress(1, h as u64);
            counts
        })
        .collect();
    let total = counts
        .iter()
        .fold(RaycastCounts::default(), |a, c| RaycastCounts {
            rays: a.rays + c.rays,
            samples: a.samples + c.samples,
        });
    Ok((image, total))
}
