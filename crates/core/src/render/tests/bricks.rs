//! Sort-last rendering's core (`docs/bricks.md`): bricks own disjoint samples of one
//! factorization, and a brick rendered from its window of the volume has the bits of the whole
//! volume's render of that brick.

use std::sync::Arc;

use crate::data::brick::{cut, VoxelBox};
use crate::data::prepare::Prepared;
use crate::data::procedural::Scene;
use crate::datapath::classify::Classifier;
use crate::datapath::shade::Shading;
use crate::datapath::transfer::TransferFunction;
use crate::engine::shearwarp::{
    self, composite_base_plane, reach_of_views, window_for, ShearWarpCounts, ShearWarpSettings,
};
use crate::geometry::camera::{Camera, Projection};
use crate::geometry::shear::BaseScale;
use crate::geometry::warp::{BaseImage, Warp};
use crate::{Pyramid, Volume};
use glam::DVec3;

use super::common::*;

/// The base plane of `camera`'s view rendered from `prepared` with `settings`, and its counts.
fn base_plane(
    prepared: &Prepared<'_>,
    classifier: &Classifier,
    camera: &Camera,
    settings: &ShearWarpSettings,
) -> (BaseImage, ShearWarpCounts) {
    let f = shearwarp::factorization(prepared, camera, settings).expect("a view of the brick");
    let warp = Warp::new(&f, camera);
    let needed = warp.needed_columns(f.base_size[0], f.base_size[1]);
    let (base, counts, _) =
        composite_base_plane(prepared, classifier, &f, settings, &needed, &|_, _| {});
    (base, counts)
}

/// The settings of a brick's render: three sub-steps between slices (the default: segments
/// cross the bricks' faces) with shading, one sample a slice step without; a base plane of
/// one ray per voxel unless `auto`.
fn brick_settings(shade: bool, skip: bool, scale: BaseScale) -> ShearWarpSettings {
    ShearWarpSettings {
        preintegrate: if shade { 3 } else { 1 },
        shading: shade.then(Shading::default),
        skip,
        base_scale: scale,
        ..Default::default()
    }
}

/// A perspective camera at `eye` looking at `target`, with a wide field of view.
fn perspective(eye: DVec3, target: DVec3, size: usize) -> Camera {
    camera_at(eye, target, Projection::Perspective { fov_deg: 70.0 }, size)
}

/// The views of the tests for a volume of `dims` (spacing 1): parallel and perspective along
/// each principal axis (both ways along z), near eyes whose deep slices read level 1 or more,
/// and an eye between the splitting planes of `planes_x` (x indices).
fn views(volume: &Volume, planes_x: (f64, f64)) -> Vec<Camera> {
    let d = volume.dims().map(|n| n as f64);
    let centre = DVec3::new(d[0] - 1.0, d[1] - 1.0, d[2] - 1.0) * 0.5;
    let mut out = Vec::new();
    for (dir, parallel) in [
        (DVec3::new(1.0, 0.2, 0.15), true),
        (DVec3::new(-0.1, 1.0, 0.3), true),
        (DVec3::new(0.25, -0.3, 1.0), true),
        (DVec3::new(0.2, 0.1, -1.0), false),
        (DVec3::new(-1.0, 0.3, 0.2), false),
        (DVec3::new(0.1, -1.0, 0.35), false),
    ] {
        out.push(view(volume, dir, parallel, 48));
    }
    // Near eyes: slices deeper than the eye's distance read coarser levels.
    out.push(perspective(
        DVec3::new(centre.x + 3.0, centre.y - 2.0, -6.0),
        centre,
        48,
    ));
    out.push(perspective(
        DVec3::new(d[0] + 5.0, centre.y + 4.0, centre.z - 3.0),
        centre,
        48,
    ));
    // Very near and very wide: steep rays at coarse levels, whose partial sums in the level
    // slices around a deep sample lie voxels away from it (the drift of `window_for`).
    out.push(camera_at(
        DVec3::new(d[0] * 0.8, centre.y + 3.0, -2.5),
        DVec3::new(d[0] * 0.8, centre.y + 3.0, d[2]),
        Projection::Perspective { fov_deg: 150.0 },
        48,
    ));
    // Between the two x planes, in front of the z faces: rays cross both planes.
    let x = 0.5 * (planes_x.0 + planes_x.1);
    out.push(perspective(
        DVec3::new(x, centre.y, d[2] + 10.0),
        DVec3::new(x, centre.y, 0.0),
        48,
    ));
    out
}

/// `front` over `back`, premultiplied.
fn over(front: [f32; 4], back: [f32; 4]) -> [f32; 4] {
    let t = 1.0 - front[3];
    [0, 1, 2, 3].map(|c| front[c] + t * back[c])
}

/// The order of `whole.kd_split(n)` front to back for `camera` (eye or direction in voxel
/// indices, spacing 1).
fn front_to_back(whole: VoxelBox, n: usize, camera: &Camera) -> Vec<usize> {
    let parallel = matches!(camera.projection(), Projection::Parallel { .. });
    let (eye, forward) = (camera.eye(), camera.forward());
    whole
        .kd_front_to_back(n, &mut |axis, plane| {
            if parallel {
                forward[axis] > 0.0
            } else {
                eye[axis] < plane as f64
            }
        })
        .unwrap()
}

/// Faint enough that no pixel turns opaque: every sample of the whole render is composited,
/// so that each brick's count is its share.
fn faint_tf() -> TransferFunction {
    TransferFunction::new(
        vec![
            [0.05, 0.0, 0.0, 0.0, 0.0],
            [0.3, 0.2, 0.4, 0.9, 0.01],
            [0.6, 0.9, 0.6, 0.2, 0.03],
            [1.0, 1.0, 1.0, 0.8, 0.05],
        ],
        1.0,
    )
    .unwrap()
}

#[test]
fn bricks_partition_the_samples_and_their_base_planes_composite_into_the_whole_one() {
    let volume = smooth_blobs([60, 34, 30], [1.0; 3]);
    let pyramid = Pyramid::new(Arc::new(volume));
    let prepared = Prepared::new(&pyramid);
    let whole = VoxelBox::whole(pyramid.base().dims());
    let cameras = views(pyramid.base(), (20.0, 40.0));
    for (tf, faint) in [(faint_tf(), true), (smooth_tf(), false)] {
        for n in [2, 3, 4] {
            let bricks = whole.kd_split(n).unwrap();
            for (c, camera) in cameras.iter().enumerate() {
                for (shade, skip, steps) in [
                    (false, false, 3),
                    (false, true, 1),
                    (true, false, 3),
                    (false, true, 3),
                ] {
                    let settings = ShearWarpSettings {
                        preintegrate: steps,
                        ..brick_settings(shade, skip, BaseScale::Fixed(1))
                    };
                    let classifier = settings.classifier(&tf, prepared.value_range());
                    let (all, all_counts) = base_plane(&prepared, &classifier, camera, &settings);
                    let parts: Vec<(BaseImage, ShearWarpCounts)> = bricks
                        .iter()
                        .map(|&b| {
                            let owned = ShearWarpSettings {
                                owned: Some(b),
                                ..settings
                            };
                            base_plane(&prepared, &classifier, camera, &owned)
                        })
                        .collect();
                    let what =
                        format!("{n} bricks, view {c}, shade {shade}, skip {skip}, {steps} steps");
                    // Every sample of the whole render lies in exactly one brick; opaque
                    // pixels aside (the whole render stops at them), every one is counted.
                    let sum = |f: fn(&ShearWarpCounts) -> u64| -> u64 {
                        parts.iter().map(|(_, c)| f(c)).sum()
                    };
                    let on_box = |c: &ShearWarpCounts| c.samples + c.skipped_opaque;
                    if faint {
                        assert_eq!(sum(|c| c.samples), all_counts.samples, "{what}");
                    } else if skip {
                        assert_eq!(sum(on_box), on_box(&all_counts), "{what}");
                    }
                    // Front to back with over: the whole base plane, up to re-association
                    // (and the whole render's early termination, below 2^-24 of the rest).
                    let order = front_to_back(whole, n, camera);
                    let mut worst = 0f32;
                    for (p, want) in all.pixels.iter().enumerate() {
                        let got = order
                            .iter()
                            .fold([0f32; 4], |acc, &b| over(acc, parts[b].0.pixels[p]));
                        for ch in 0..4 {
                            worst = worst.max((got[ch] - want[ch]).abs());
                        }
                    }
                    assert!(worst < 1e-5, "{what}: off by {worst}");
                }
            }
        }
    }
}

/// Every brick of 2, 3 and 4 of a volume, rendered from its window with the window's own
/// pyramid, occupancy and slice copies, composites the same bits as the whole volume's
/// render of that brick: for parallel and perspective views along every principal axis, near
/// eyes reading mip levels 1 and up, an eye between two splitting planes, shading on and off,
/// skipping on and off.
#[test]
fn a_brick_rendered_from_its_window_has_the_bits_of_the_whole_volume_render_of_it() {
    let shell = Scene::Shell.generate([70, 44, 40]).unwrap();
    let blobs = smooth_blobs([66, 40, 36], [1.0; 3]);
    // Thin along z: few levels, so the windows' alignment adds little beyond the ghost voxels.
    let slab = smooth_blobs([64, 48, 10], [1.0; 3]);
    let mut coarse_levels = 0;
    for (volume, tf) in [
        (shell, TransferFunction::preset("shell").unwrap()),
        (blobs, smooth_tf()),
        (slab, smooth_tf()),
    ] {
        let dims = volume.dims();
        let range = volume.value_range();
        let cameras = views(&volume, (dims[0] as f64 / 3.0, dims[0] as f64 * 2.0 / 3.0));
        let volume = Arc::new(volume);
        let pyramid = Pyramid::new(volume.clone());
        let prepared = Prepared::new(&pyramid);
        let whole = VoxelBox::whole(dims);
        for (shade, skip, scale, steps) in [
            (false, true, BaseScale::Fixed(1), 1),
            (false, true, BaseScale::Fixed(1), 3),
            (true, true, BaseScale::Auto, 3),
            (true, false, BaseScale::Fixed(1), 3),
            (false, false, BaseScale::Fixed(2), 2),
        ] {
            let settings = ShearWarpSettings {
                preintegrate: steps,
                ..brick_settings(shade, skip, scale)
            };
            let classifier = settings.classifier(&tf, range);
            let reach = reach_of_views(dims, [1.0; 3], &cameras, &settings).unwrap();
            for n in [2, 3, 4] {
                for brick in whole.kd_split(n).unwrap() {
                    let window = window_for(brick, dims, &settings, &reach);
                    assert!(window.contains(&brick));
                    let cut = Pyramid::new(Arc::new(cut(&volume, window).unwrap()));
                    let windowed = Prepared::windowed(&cut, window.lo, dims, range).unwrap();
                    assert!(windowed.levels() >= reach.max_level, "{window:?}");
                    let owned = ShearWarpSettings {
                        owned: Some(brick),
                        ..settings
                    };
                    for (c, camera) in cameras.iter().enumerate() {
                        let what = format!(
                            "brick {brick:?} of {n}, window {window:?}, view {c}, shade \
                             {shade}, skip {skip}, scale {scale:?}, {steps} steps"
                        );
                        let (want, want_counts) =
                            base_plane(&prepared, &classifier, camera, &owned);
                        let (got, got_counts) = base_plane(&windowed, &classifier, camera, &owned);
                        assert_eq!(got_counts.samples, want_counts.samples, "{what}");
                        assert_eq!(got_counts.levels_used, want_counts.levels_used, "{what}");
                        coarse_levels += want_counts.levels_used.iter().any(|&l| l > 0) as usize;
                        let bits = |b: &BaseImage| -> Vec<[u32; 4]> {
                            b.pixels.iter().map(|p| p.map(f32::to_bits)).collect()
                        };
                        assert!(bits(&got) == bits(&want), "{what}: the bits differ");
                    }
                }
            }
        }
    }
    assert!(coarse_levels > 0, "no view read a coarse level");
}

/// A near, wide view of a thin volume reads few levels, so its windows are aligned to little,
/// but its steep rays take a deep sample's partial sums voxels away from the sample
/// (`window_for`'s drift): with the drift, every brick has the whole volume's bits; the
/// control, the same windows without it, differs.
#[test]
fn the_windows_of_steep_rays_hold_the_drift_of_their_partial_sums() {
    let volume = smooth_blobs([64, 48, 10], [1.0; 3]);
    let dims = volume.dims();
    let range = volume.value_range();
    let tf = smooth_tf();
    let camera = camera_at(
        DVec3::new(51.2, 26.5, -2.5),
        DVec3::new(51.2, 26.5, 9.0),
        Projection::Perspective { fov_deg: 150.0 },
        64,
    );
    let volume = Arc::new(volume);
    let pyramid = Pyramid::new(volume.clone());
    let prepared = Prepared::new(&pyramid);
    let mut differ = 0;
    for shade in [false, true] {
        let settings = brick_settings(shade, true, BaseScale::Fixed(1));
        let classifier = settings.classifier(&tf, range);
        let reach = reach_of_views(dims, [1.0; 3], &[camera], &settings).unwrap();
        assert!(reach.max_level >= 1 && reach.slope[0] > 2.0, "{reach:?}");
        let no_drift = crate::engine::shearwarp::ViewReach {
            slope: [0.0; 3],
            ..reach
        };
        for n in [2, 3, 4] {
            for brick in VoxelBox::whole(dims).kd_split(n).unwrap() {
                let owned = ShearWarpSettings {
                    owned: Some(brick),
                    ..settings
                };
                let (want, _) = base_plane(&prepared, &classifier, &camera, &owned);
                let bits = |b: &BaseImage| -> Vec<[u32; 4]> {
                    b.pixels.iter().map(|p| p.map(f32::to_bits)).collect()
                };
                for (r, control) in [(reach, false), (no_drift, true)] {
                    let window = window_for(brick, dims, &settings, &r);
                    let cut = Pyramid::new(Arc::new(cut(&volume, window).unwrap()));
                    let windowed = Prepared::windowed(&cut, window.lo, dims, range).unwrap();
                    let (got, _) = base_plane(&windowed, &classifier, &camera, &owned);
                    if control {
                        differ += (bits(&got) != bits(&want)) as usize;
                    } else {
                        assert!(bits(&got) == bits(&want), "{brick:?}, window {window:?}");
                    }
                }
            }
        }
    }
    assert!(
        differ > 0,
        "the control: without the drift no window falls short"
    );
}

/// The ghost widths `docs/bricks.md` quotes: lagrange2, slopes up to 1, level 0 alone.
#[test]
fn the_ghost_widths_of_the_default_kernel_are_three_and_four_voxels_with_shading() {
    let dims = [64, 64, 64];
    let brick = VoxelBox::new([16, 20, 24], [40, 44, 48]);
    let reach = crate::engine::shearwarp::ViewReach {
        max_level: 0,
        slope: [1.0; 3],
    };
    // With sub-steps the samples that start segments into the brick, one slice step out of
    // it (up to `ceil(slope) + 1` voxels), need their taps too: two voxels more a side.
    for (shade, steps, below, above) in [
        (true, 1, 3, 4),
        (false, 1, 2, 3),
        (true, 3, 5, 6),
        (false, 3, 4, 5),
    ] {
        let settings = ShearWarpSettings {
            preintegrate: steps,
            ..brick_settings(shade, true, BaseScale::Fixed(1))
        };
        let w = window_for(brick, dims, &settings, &reach);
        for a in 0..3 {
            assert_eq!(
                brick.lo[a] - w.lo[a],
                below,
                "shade {shade}, axis {a}: {w:?}"
            );
            assert_eq!(
                w.hi[a] - brick.hi[a],
                above,
                "shade {shade}, axis {a}: {w:?}"
            );
        }
    }
    // Aligned for level 2, clamped to the volume.
    let reach = crate::engine::shearwarp::ViewReach {
        max_level: 2,
        ..reach
    };
    let w = window_for(
        brick,
        dims,
        &brick_settings(true, true, BaseScale::Auto),
        &reach,
    );
    assert!(w.lo.iter().chain(&w.hi).all(|x| x % 4 == 0), "{w:?}");
    let edge = VoxelBox::new([0, 0, 50], [10, 64, 64]);
    let w = window_for(
        edge,
        dims,
        &brick_settings(true, true, BaseScale::Auto),
        &reach,
    );
    assert_eq!(
        (w.lo[0], w.lo[1], w.hi[1], w.hi[2]),
        (0, 0, 64, 64),
        "{w:?}"
    );
}

/// A quarter of a 128^3 volume, prepared from its window for views along the three axes with
/// shading and skipping, holds well under half of what the whole volume's preparation does.
#[test]
fn a_window_holds_memory_in_proportion_to_its_brick() {
    let dims = [128; 3];
    let volume = Arc::new(Scene::Shell.generate(dims).unwrap());
    let tf = TransferFunction::preset("shell").unwrap();
    let range = volume.value_range();
    let settings = brick_settings(true, true, BaseScale::Fixed(1));
    let classifier = settings.classifier(&tf, range);
    let cameras: Vec<Camera> = [DVec3::X, DVec3::Y, DVec3::new(0.1, 0.2, 1.0)]
        .into_iter()
        .map(|d| view(&volume, d, false, 64))
        .collect();
    let reach = reach_of_views(dims, [1.0; 3], &cameras, &settings).unwrap();
    let brick = VoxelBox::whole(dims).kd_split(4).unwrap()[0];
    let window = window_for(brick, dims, &settings, &reach);
    let whole_pyramid = Pyramid::new(volume.clone());
    let whole = Prepared::new(&whole_pyramid);
    let cut = Pyramid::new(Arc::new(cut(&volume, window).unwrap()));
    let windowed = Prepared::windowed(&cut, window.lo, dims, range).unwrap();
    let owned = ShearWarpSettings {
        owned: Some(brick),
        ..settings
    };
    for camera in &cameras {
        shearwarp::prepare_view(&whole, &classifier, camera, &settings).unwrap();
        shearwarp::prepare_view(&windowed, &classifier, camera, &owned).unwrap();
    }
    let (w, a) = (windowed.bytes(), whole.bytes());
    println!(
        "brick {brick:?}, window {window:?}: {w} bytes of the whole's {a} ({:.3}), reach \
         {reach:?}",
        w as f64 / a as f64
    );
    assert!(windowed.occupancy_bytes() > 0 && windowed.copy_bytes() > 0);
    assert!(
        (w as f64) < 0.4 * a as f64,
        "{w} bytes of {a}: not in proportion to a quarter"
    );
}

#[test]
fn bricks_and_windows_are_refused_where_they_cannot_render() {
    let dims = [40, 36, 32];
    let volume = Arc::new(smooth_blobs(dims, [1.0; 3]));
    let range = volume.value_range();
    let tf = smooth_tf();
    let camera = view(&volume, DVec3::new(0.2, 0.1, 1.0), false, 32);
    let brick = VoxelBox::new([0, 0, 0], [20, 36, 32]);
    let settings = brick_settings(false, true, BaseScale::Fixed(1));
    let classifier = settings.classifier(&tf, range);
    let reach = reach_of_views(dims, [1.0; 3], &[camera], &settings).unwrap();
    let window = window_for(brick, dims, &settings, &reach);
    let cut = Pyramid::new(Arc::new(cut(&volume, window).unwrap()));
    let windowed = Prepared::windowed(&cut, window.lo, dims, range).unwrap();
    let message = |r: crate::Result<()>| r.unwrap_err().to_string();
    // A window renders its brick only.
    let m = message(shearwarp::prepare_view(
        &windowed,
        &classifier,
        &camera,
        &settings,
    ));
    assert!(m.contains("ShearWarpSettings::owned"), "{m}");
    // Projections do not composite by over.
    let bad = ShearWarpSettings {
        owned: Some(brick),
        mode: crate::datapath::classify::ProjectionMode::Mip,
        ..settings
    };
    let whole_pyramid = Pyramid::new(volume.clone());
    let whole = Prepared::new(&whole_pyramid);
    let m = message(shearwarp::prepare_view(&whole, &classifier, &camera, &bad));
    assert!(m.contains("owned brick"), "{m}");
    // A window not aligned for the levels a view reads.
    let near = perspective(
        DVec3::new(20.0, 18.0, -4.0),
        DVec3::new(20.0, 18.0, 16.0),
        32,
    );
    let owned = ShearWarpSettings {
        owned: Some(brick),
        ..settings
    };
    let unaligned = VoxelBox::new([0, 0, 0], [23, 36, 32]);
    let cut = Pyramid::new(Arc::new(
        crate::data::brick::cut(&volume, unaligned).unwrap(),
    ));
    let odd = Prepared::windowed(&cut, unaligned.lo, dims, range).unwrap();
    assert_eq!(odd.levels(), 0);
    let m = message(shearwarp::prepare_view(&odd, &classifier, &near, &owned));
    assert!(m.contains("mip level"), "{m}");
    // A value range that is not the whole volume's.
    assert!(Prepared::windowed(&cut, unaligned.lo, dims, (0.0, 1e-3)).is_err());
    // The emulator and the ray caster render whole volumes.
    for engine in [
        crate::render::Engine::Emulator,
        crate::render::Engine::Raycast,
    ] {
        let mut s = crate::render::RenderSettings {
            engine,
            ..Default::default()
        };
        s.shearwarp.owned = Some(brick);
        let whole_pyramid = Pyramid::new(volume.clone());
        let m = crate::render::Renderer::new(&whole_pyramid, &tf, &s)
            .err()
            .expect("refused")
            .to_string();
        assert!(m.contains("--engine shearwarp"), "{m}");
    }
}
