//! The shear-warp datapath computed ray by ray, sample by sample, as the first release did: the
//! test oracle of the object-order engine (`shearwarp`). It is not an engine of its own (no
//! command line reaches it); tests compare the engine's images with its images bit for bit.

use std::sync::OnceLock;

use rayon::prelude::*;

use crate::data::pyramid::{LevelField, Pyramid};
use crate::datapath::arith::Arithmetic;
use crate::datapath::classify::{
    slice_exponent, slice_weight, Classifier, Projected, ProjectionMode, SubSteps,
};
use crate::datapath::kernel::MAX_TAPS;
use crate::datapath::sample::{
    sample_at, slice_partial, step_exponents, LevelGeometry, WeightTable,
};
use crate::engine::shearwarp::{ShearWarpCounts, ShearWarpSettings};
use crate::geometry::shear::Factorization;
use crate::geometry::warp::BaseImage;

/// A mip level's voxels as datapath values, made on first use in a render.
pub struct LevelFields<'a, A: Arithmetic> {
    pyramid: &'a Pyramid,
    arith: &'a A,
    fields: Vec<OnceLock<LevelField<A::V>>>,
}

impl<'a, A: Arithmetic> LevelFields<'a, A> {
    pub fn new(pyramid: &'a Pyramid, arith: &'a A) -> LevelFields<'a, A> {
        LevelFields {
            pyramid,
            arith,
            fields: (0..=pyramid.top_level()).map(|_| OnceLock::new()).collect(),
        }
    }

    /// Level `l` permuted into the normalized axes of `f`.
    pub fn get(&self, l: u32, f: &Factorization) -> &LevelField<A::V> {
        self.fields[l as usize].get_or_init(|| {
            let vol = self.pyramid.level(l);
            let odims = vol.dims();
            let ndims = f.permutation.permute(odims);
            let data = vol.data();
            let mut values = Vec::with_capacity(vol.len());
            let axes = f.permutation.axes;
            let mut p = [0usize; 3];
            for k in 0..ndims[2] {
                let kk = if f.permutation.flip {
                    ndims[2] - 1 - k
                } else {
                    k
                };
                for j in 0..ndims[1] {
                    for i in 0..ndims[0] {
                        p[axes[0]] = i;
                        p[axes[1]] = j;
                        p[axes[2]] = kk;
                        values.push(
                            self.arith
                                .voxel(data.get_f32(p[0] + odims[0] * (p[1] + odims[1] * p[2]))),
                        );
                    }
                }
            }
            LevelField {
                dims: ndims,
                values,
            }
        })
    }
}

/// A few recent in-slice partial sums of one ray, keyed by (level, slice).
struct PartialCache<V> {
    entries: [(u32, usize, V); 2 * MAX_TAPS],
    next: usize,
}

impl<V: Copy + Default> PartialCache<V> {
    fn new() -> PartialCache<V> {
        PartialCache {
            entries: [(u32::MAX, 0, V::default()); 2 * MAX_TAPS],
            next: 0,
        }
    }

    #[inline]
    fn get(&mut self, level: u32, s: usize, compute: impl FnOnce() -> V) -> V {
        if let Some(e) = self.entries.iter().find(|e| e.0 == level && e.1 == s) {
            return e.2;
        }
        let b = compute();
        self.entries[self.next] = (level, s, b);
        self.next = (self.next + 1) % self.entries.len();
        b
    }
}

/// The base-plane image of a view: every needed pixel composited over every slice, front to
/// back. `needed[b]` gives the columns of base row `b` that the warp reads.
pub fn composite_base_plane<A: Arithmetic>(
    arith: &A,
    f: &Factorization,
    pyramid: &Pyramid,
    classifier: &Classifier,
    settings: &ShearWarpSettings,
    needed: &[Option<(usize, usize)>],
    progress: &(dyn Fn(u64, u64) + Sync),
) -> (BaseImage, ShearWarpCounts) {
    let [bw, bh] = f.base_size;
    let table = WeightTable::new(settings.kernel, arith);
    let fields = LevelFields::new(pyramid, arith);
    let top = if settings.mip { pyramid.top_level() } else { 0 };
    let nk = f.dims[2] as i64;
    let steps = SubSteps::new(settings.preintegrate);
    let mode = settings.mode;
    let levels: Vec<u32> = (0..nk).map(|k| f.level_of_slice(k, top)).collect();
    let mut levels_used = levels.clone();
    levels_used.dedup();
    // Build the levels the view needs up front, so that rendering threads only read them.
    let geometries: Vec<LevelGeometry> = (0..=top)
        .map(|l| LevelGeometry::new(f, l, f.permutation.permute(pyramid.level_dims(l))))
        .collect();
    for &l in &levels_used {
        fields.get(l, f);
    }
    let mut base = BaseImage::new(bw, bh);
    let taps2 = (table.taps() as u64).pow(2);
    let rows: Vec<(u64, u64)> = base
        .pixels
        .par_chunks_mut(bw)
        .enumerate()
        .map(|(b, row)| {
            let Some((lo, hi)) = needed[b] else {
                progress(1, bh as u64);
                return (0, 0);
            };
            let (mut samples, mut partials) = (0u64, 0u64);
            for (a, out) in row.iter_mut().enumerate().take(hi + 1).skip(lo) {
                let (u, v) = f.base_position(a, b);
                let (r_full, r_half) = step_exponents(f, classifier, &steps, u, v);
                let mut pixel = arith.new_pixel();
                let mut cache = PartialCache::new();
                // The ray's last sample and its slice, for the values between slices.
                let mut prev: Option<(A::V, i64)> = None;
                let mut projected = Projected::default();
                for k in 0..nk {
                    let level = levels[k as usize];
                    let field = fields.get(level, f);
                    let geometry = &geometries[level as usize];
                    let partial = |s: usize| {
                        cache.get(level, s, || {
                            partials += 1;
                            slice_partial(arith, f, &table, field, geometry, u, v, s)
                        })
                    };
                    let Some(s) = sample_at(arith, f, &table, geometry, u, v, k, partial) else {
                        continue;
                    };
                    samples += 1;
                    if mode != ProjectionMode::Composite {
                        projected.add(mode, arith.sample_value(s), slice_weight(k, nk));
                        continue;
                    }
                    if let Some((p, pk)) = prev.filter(|_| steps.between_slices()) {
                        if pk == k - 1 {
                            arith.composite_between(&mut pixel, classifier, p, s, &steps, r_full);
                        }
                    }
                    prev = Some((s, k));
                    let r = slice_exponent(k, nk, r_full, r_half);
                    arith.composite(&mut pixel, classifier, s, r);
                    if arith.is_opaque(&pixel) {
                        break;
                    }
                }
                *out = if mode == ProjectionMode::Composite {
                    arith.rgba(&pixel)
                } else {
                    projected.rgba(mode, classifier)
                };
            }
            progress(1, bh as u64);
            (samples, partials)
        })
        .collect();
    let samples: u64 = rows.iter().map(|r| r.0).sum();
    let partials: u64 = rows.iter().map(|r| r.1).sum();
    let counts = ShearWarpCounts {
        samples,
        slice_partials: partials,
        voxel_reads: partials * taps2,
        base_size: f.base_size,
        base_scale: f.base_scale as u32,
        base_rows_composited: needed.iter().filter(|r| r.is_some()).count() as u64,
        principal_axis: f.permutation.axes[2],
        levels_used,
        levels_built: pyramid.levels_built(),
        pyramid_overhead_bytes: pyramid.overhead_bytes(),
        ..Default::default()
    };
    (base, counts)
}

/// Renders with the ray-order datapath: factor, composite the base plane ray by ray, warp.
pub fn render(
    pyramid: &Pyramid,
    classifier: &Classifier,
    camera: &crate::geometry::camera::Camera,
    settings: &ShearWarpSettings,
) -> crate::Result<(crate::output::Image, ShearWarpCounts)> {
    if settings.shading.is_some() {
        return Err(crate::Error::InvalidSetting(
            "the ray-order datapath does not shade; render shaded with the shear-warp engine"
                .into(),
        ));
    }
    let volume = pyramid.base();
    let f = Factorization::for_view(volume.dims(), volume.spacing(), camera, settings.base_scale)?
        .cropped(settings.crop)?
        .owned(settings.owned)?;
    let warp = crate::geometry::warp::Warp::new(&f, camera);
    let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
    let (base, counts) = crate::datapath::arith::with_arith!(settings.arith, |arith| {
        composite_base_plane(
            arith,
            &f,
            pyramid,
            classifier,
            settings,
            &needed,
            &|_, _| {},
        )
    });
    Ok((warp.warp(&base), counts))
}
