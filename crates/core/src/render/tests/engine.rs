//! The object-order engine against the ray-order oracle: the same bits with skipping on or off,
//! any lanes, threads, kernel, arithmetic, base scale, sub-steps and crop (the oracle's part of
//! `tests/engine.rs`).

use super::common::*;
use crate::data::procedural::Scene;
use crate::datapath::transfer::TransferFunction;
use crate::geometry::camera::{Camera, Projection};
use crate::output::Image;
use crate::render::{self, Engine, RenderSettings, RenderStats};
use crate::settings::BaseScale;
use crate::settings::LaneChoice;
use crate::settings::{Arith, FixedFormat};
use crate::{Kernel, Pyramid, Volume};
use glam::DVec3;
use proptest::prelude::*;

fn settings(
    kernel: Kernel,
    arith: Arith,
    skip: bool,
    simd: bool,
    threads: usize,
) -> RenderSettings {
    let mut s = RenderSettings {
        engine: Engine::ShearWarp,
        threads: Some(threads),
        ..Default::default()
    };
    s.shearwarp.kernel = kernel;
    s.shearwarp.arith = arith;
    s.shearwarp.skip = skip;
    s.shearwarp.lanes = if simd {
        LaneChoice::Auto
    } else {
        LaneChoice::Scalar
    };
    s
}

fn run(
    p: &Pyramid,
    camera: &Camera,
    tf: &TransferFunction,
    s: &RenderSettings,
) -> (Image, RenderStats) {
    render::render(p, camera, tf, s, &|_, _| {}).unwrap()
}

/// The ray-order oracle's image of the same view.
fn oracle(p: &Pyramid, camera: &Camera, tf: &TransferFunction, s: &RenderSettings) -> Image {
    let classifier = s.shearwarp.classifier(tf, p.base().value_range());
    crate::engine::shearwarp::oracle::render(p, &classifier, camera, &s.shearwarp)
        .unwrap()
        .0
}

/// A transfer function with transparent ends and a zero-opacity gap in the middle:
/// transparent below 40, visible 40-90, transparent 90-160, visible 160-230, transparent above.
fn gapped_tf() -> TransferFunction {
    TransferFunction::new(
        vec![
            [40.0, 0.0, 0.0, 0.0, 0.0],
            [60.0, 0.2, 0.5, 0.9, 0.2],
            [90.0, 0.0, 0.0, 0.0, 0.0],
            [160.0, 0.0, 0.0, 0.0, 0.0],
            [200.0, 1.0, 0.5, 0.1, 0.5],
            [230.0, 0.0, 0.0, 0.0, 0.0],
        ],
        1.0,
    )
    .unwrap()
}

/// A 32^3 volume of `value(i, j, k)` seen through [`gapped_tf`] by the shear-warp engine
/// (lagrange2, skipping on) with 1 and then 3 sub-steps: for each, asserts that more than 3/4
/// of the samples were skipped with the same bits as skipping off, and passes the image and
/// settings to `more` for the test's own checks.
fn assert_mostly_skipped_and_exact(
    value: impl Fn(usize, usize, usize) -> f32 + Sync,
    more: impl Fn(&Pyramid, &Camera, &TransferFunction, &RenderSettings, &Image),
) {
    let v = Volume::from_fn_f32([32, 32, 32], [1.0; 3], value).unwrap();
    let p = pyramid(v);
    let tf = gapped_tf();
    let camera = view(p.base(), DVec3::new(0.3, 0.2, -1.0), false, 32);
    for preintegrate in [1, 3] {
        let mut on = settings(Kernel::Lagrange2, Arith::F32, true, true, 2);
        on.shearwarp.preintegrate = preintegrate;
        let (image, stats) = run(&p, &camera, &tf, &on);
        more(&p, &camera, &tf, &on, &image);
        let skipped = stats.engine_counters.shear_warp().unwrap().skipped_empty;
        assert!(
            skipped > stats.samples * 3 / 4,
            "N {preintegrate}: skipped {skipped} of {}",
            stats.samples
        );
        let mut off = on;
        off.shearwarp.skip = false;
        assert!(
            same_bits(&image, &run(&p, &camera, &tf, &off).0),
            "N {preintegrate}: skipping changed the image"
        );
    }
}

/// Empty-space skipping tests every transparent core, not only the one that holds the data's
/// minimum: a volume whose bulk lies in a zero-opacity gap in the middle of the transfer
/// function (and whose minimum is visible, so no core holds it) is mostly skipped, with the
/// same bits as without skipping and as the ray-order oracle. Before, nothing was skipped.
#[test]
fn skipping_passes_over_a_transparent_gap_in_the_middle_of_the_transfer_function() {
    // 125 (in gapped_tf's 90-160 gap) everywhere, a ball of 200 and a corner voxel of 60
    // (both visible; 60 is the minimum).
    let value = |i, j, k| {
        let d = DVec3::new(i as f64, j as f64, k as f64) - DVec3::splat(15.5);
        if (i, j, k) == (0, 0, 0) {
            60.0
        } else if d.length() < 6.0 {
            200.0
        } else {
            125.0
        }
    };
    assert_mostly_skipped_and_exact(value, |p, camera, tf, on, image| {
        let n = on.shearwarp.preintegrate;
        let alpha = image.pixels().iter().map(|q| q[3]).fold(0.0f32, f32::max);
        assert!(alpha > 0.3, "N {n}: the ball shows: alpha {alpha}");
        assert!(
            same_bits(image, &oracle(p, camera, tf, on)),
            "N {n}: the ray-order oracle differs"
        );
    });
}

/// Two transparent cores, each holding half of the volume (the slices below the middle in the
/// background core below 40, those above in the 90-160 gap): skipping must use both, with one
/// sample per slice step and with sub-steps. With the background core alone, at most about
/// half the samples would be skipped.
#[test]
fn skipping_uses_every_core_that_holds_part_of_the_volume() {
    let value = |i, j, k| {
        let d = DVec3::new(i as f64, j as f64, k as f64) - DVec3::splat(15.5);
        if d.length() < 5.0 {
            200.0
        } else if k < 16 {
            10.0
        } else {
            125.0
        }
    };
    assert_mostly_skipped_and_exact(value, |_, _, _, _, _| {});
}

fn arith_strategy() -> impl Strategy<Value = Arith> {
    prop_oneof![
        Just(Arith::F32),
        (4u32..=16, 6u32..=16).prop_map(|(weight, acc)| Arith::Fixed(FixedFormat {
            weight,
            acc,
            ..FixedFormat::default()
        })),
    ]
}

proptest! {
    #![proptest_config(proptest_config(24))]

    /// The object-order engine's image is the ray-order oracle's, bit for bit, with skipping
    /// on or off, scalar, portable, AVX2 or AVX-512 lanes, 1 to 3 threads, every kernel, both arithmetics, near
    /// and far eyes (mip levels) and parallel views on every axis, base scales and sub-steps.
    #[test]
    fn object_order_equals_the_ray_order_oracle(
        size in 6usize..24,
        axis in 0usize..6,
        off in prop::array::uniform2(-0.6f64..0.6),
        parallel in any::<bool>(),
        gap in 0.5f64..40.0,
        kernel in prop_oneof![
            Just(Kernel::Nearest), Just(Kernel::Lagrange2), Just(Kernel::Lagrange3),
            Just(Kernel::Box3), (2usize..=8).prop_map(|taps| Kernel::Sinc { taps })
        ],
        arith in arith_strategy(),
        skip in any::<bool>(),
        lanes in 0usize..5,
        threads in 1usize..=3,
        gapped in any::<bool>(),
        scale in prop_oneof![Just(BaseScale::Auto), (1u32..=4).prop_map(BaseScale::Fixed)],
        preintegrate in prop_oneof![Just(1u32), 2u32..=5],
        crop in prop::option::of((prop::array::uniform3(-0.2f64..0.5), prop::array::uniform3(0.5f64..1.2))),
    ) {
        let p = pyramid(Scene::Shell.generate([size, size + 3, size + 1]).unwrap());
        let tf = if gapped { gapped_tf() } else { TransferFunction::preset("shell").unwrap() };
        let mut d = [off[0], off[1], 0.0];
        d.rotate_right(axis % 3);
        d[axis % 3] = if axis < 3 { 1.0 } else { -1.0 };
        let dir = DVec3::from_array(d);
        let camera = if parallel {
            view(p.base(), dir, true, 28)
        } else {
            let centre = DVec3::from_array(p.base().centre());
            let half = 0.5 * p.base().extent()[axis % 3];
            camera_at(centre + dir * (half + gap), centre, Projection::Perspective { fov_deg: 60.0 }, 28)
        };
        // Scalar, the fastest lanes, the portable sixteen lanes, AVX2 or AVX-512 (the last two
        // where the CPU has them, else the portable lanes).
        let mut s = settings(kernel, arith, skip, lanes > 0, threads);
        s.shearwarp.lanes = [
            LaneChoice::Scalar,
            LaneChoice::Auto,
            LaneChoice::Portable,
            LaneChoice::Avx2,
            LaneChoice::Avx512,
        ][lanes];
        if !s.shearwarp.lanes.available() {
            s.shearwarp.lanes = LaneChoice::Portable;
        }
        s.shearwarp.base_scale = scale;
        s.shearwarp.preintegrate = preintegrate;
        // A crop box overlapping the volume, as fractions of its extent.
        s.shearwarp.crop = crop.map(|(lo, hi)| {
            let e = p.base().extent();
            crate::settings::Crop::new([lo[0] * e[0], hi[0] * e[0], lo[1] * e[1], hi[1] * e[1], lo[2] * e[2], hi[2] * e[2]]).unwrap()
        });
        let image = match render::render(&p, &camera, &tf, &s, &|_, _| {}) {
            Ok((image, _)) => image,
            // A crop box between two voxel centres holds no sample: refused, as it should be.
            Err(e) if s.shearwarp.crop.is_some() && e.to_string().contains("leaves nothing") => {
                return Ok(());
            }
            Err(e) => panic!("{e}"),
        };
        let reference = oracle(&p, &camera, &tf, &s);
        prop_assert!(same_bits(&image, &reference), "rmse {}", rmse(&image, &reference));
    }
}

/// A near eye on the far side of an axis that 4 does not divide: coarse level slices are
/// centred in front of the base plane, some behind the eye, where the rays cross and the
/// slice's footprints fall as the base row and column rise. The band's row cache and the
/// empty-chunk test must not assume they rise (CI's proptest found the first as an overflow).
#[test]
fn level_slices_behind_a_near_eye_are_read_mirrored_without_loss() {
    // Data only in the face nearest the eye (y = 44, 45 = 4 * 11 + 1), with a bright square
    // off centre, so only a mirrored coarse slice holds what deep samples see.
    let dims = [21, 45, 19];
    let data = (0..dims.iter().product::<usize>())
        .map(|n| {
            let (i, j, k) = (n % dims[0], n / dims[0] % dims[1], n / (dims[0] * dims[1]));
            match (j, i < 8 && k > 10) {
                (44, true) => 255u8,
                (44, false) => 90,
                _ => 0,
            }
        })
        .collect();
    let p = pyramid(Volume::new(dims, [1.0; 3], crate::VoxelData::U8(data)).unwrap());
    let tf = TransferFunction::new(
        vec![[4.0, 0.0, 0.0, 0.0, 0.0], [40.0, 1.0, 0.8, 0.2, 0.6]],
        1.0,
    )
    .unwrap();
    let centre = DVec3::from_array(p.base().centre());
    for (gap, off) in [(0.05, [0.1, 0.3]), (0.2, [-0.3, 0.2]), (0.4, [0.25, -0.25])] {
        let dir = DVec3::new(off[0], 1.0, off[1]);
        let half = 0.5 * p.base().extent()[1];
        let camera = camera_at(
            centre + dir * (half + gap),
            centre,
            // A wide view, so mirrored slices span several chunks.
            Projection::Perspective { fov_deg: 150.0 },
            96,
        );
        for kernel in [Kernel::Lagrange2, Kernel::Lagrange3] {
            let on = settings(kernel, Arith::F32, true, true, 2);
            let (a, sa) = run(&p, &camera, &tf, &on);
            let (b, sb) = run(
                &p,
                &camera,
                &tf,
                &settings(kernel, Arith::F32, false, true, 1),
            );
            assert!(
                same_bits(&a, &b),
                "gap {gap} {kernel:?}: skipping changed the image"
            );
            assert_eq!(sa.samples, sb.samples);
            assert!(
                same_bits(&a, &oracle(&p, &camera, &tf, &on)),
                "gap {gap} {kernel:?}"
            );
        }
    }
}
