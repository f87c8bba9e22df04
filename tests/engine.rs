//! The object-order engine. Same bits as the ray-order oracle and the emulator, with
//! skipping on or off, SIMD or scalar lanes, on any thread count; skipping that saves work on
//! empty data and changes nothing where a skip would have mattered.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/engine.rs`.

use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::output::Image;
use sampar::render::{self, Engine, RenderSettings, RenderStats};
use sampar::settings::LaneChoice;
use sampar::settings::{Arith, FixedFormat};
use sampar::{Kernel, Pyramid, Volume};

use crate::common::*;

const KERNELS: [Kernel; 5] = [
    Kernel::Nearest,
    Kernel::Lagrange2,
    Kernel::Lagrange3,
    Kernel::Box3,
    Kernel::Sinc { taps: 4 },
];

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

/// The shell scene at 48^3 and a close perspective view (mip levels 0-2) and a parallel one.
fn shell_views() -> (Pyramid, Vec<Camera>) {
    let p = pyramid(Scene::Shell.generate([48; 3]).unwrap());
    let centre = DVec3::from_array(p.base().centre());
    let close = camera_at(
        centre + DVec3::new(6.0, 4.0, 30.0),
        centre,
        Projection::Perspective { fov_deg: 70.0 },
        40,
    );
    let far = view(p.base(), DVec3::new(0.4, 0.3, 1.0), false, 40);
    let parallel = view(p.base(), DVec3::new(-0.35, 1.0, 0.25), true, 40);
    (p, vec![close, far, parallel])
}

#[test]
fn skipping_on_and_off_give_the_same_bits_for_every_kernel_and_arithmetic() {
    let (p, cameras) = shell_views();
    let tfs = [TransferFunction::preset("shell").unwrap(), gapped_tf()];
    let ariths = [Arith::F32, Arith::Fixed(FixedFormat::default())];
    for tf in &tfs {
        for camera in &cameras {
            for kernel in KERNELS {
                for arith in ariths {
                    let (on, s_on) = run(&p, camera, tf, &settings(kernel, arith, true, true, 2));
                    let (off, s_off) =
                        run(&p, camera, tf, &settings(kernel, arith, false, true, 2));
                    assert!(
                        same_bits(&on, &off),
                        "{kernel:?} {arith:?}: skipping changed the image (rmse {})",
                        rmse(&on, &off)
                    );
                    assert_eq!(s_on.samples, s_off.samples, "{kernel:?} {arith:?}");
                }
            }
        }
    }
}

#[test]
fn simd_and_scalar_lanes_give_the_same_bits() {
    let (p, cameras) = shell_views();
    let tf = TransferFunction::preset("shell").unwrap();
    for camera in &cameras {
        for kernel in KERNELS {
            for skip in [true, false] {
                let (simd, st) = run(
                    &p,
                    camera,
                    &tf,
                    &settings(kernel, Arith::F32, skip, true, 2),
                );
                let (scalar, ss) = run(
                    &p,
                    camera,
                    &tf,
                    &settings(kernel, Arith::F32, skip, false, 1),
                );
                assert!(same_bits(&simd, &scalar), "{kernel:?} skip={skip}");
                assert_eq!(ss.engine_counters.shear_warp().unwrap().lanes, "scalar");
                assert_eq!(st.samples, ss.samples);
            }
        }
    }
}

#[test]
fn every_vector_lane_type_gives_the_same_bits_as_the_scalar_lanes() {
    let (p, cameras) = shell_views();
    let tf = TransferFunction::preset("shell").unwrap();
    for lanes in vector_lanes() {
        for camera in &cameras {
            for kernel in KERNELS {
                for skip in [true, false] {
                    let mut s = settings(kernel, Arith::F32, skip, true, 2);
                    s.shearwarp.lanes = lanes;
                    let (vector, sv) = run(&p, camera, &tf, &s);
                    let (scalar, ss) = run(
                        &p,
                        camera,
                        &tf,
                        &settings(kernel, Arith::F32, skip, false, 1),
                    );
                    assert!(
                        same_bits(&vector, &scalar),
                        "{lanes:?} {kernel:?} skip={skip}"
                    );
                    let ran = sv.engine_counters.shear_warp().unwrap().lanes;
                    assert_eq!(ran, lanes.name(), "the lanes asked for ran");
                    assert_eq!(sv.samples, ss.samples);
                }
            }
        }
    }
}

#[test]
fn skipping_saves_most_samples_on_empty_data_and_counts_them() {
    let (p, cameras) = shell_views();
    let tf = TransferFunction::preset("shell").unwrap();
    // Sub-steps between slices make a slice next to a visible one worth computing:
    // with the default 3 skipping saves less (48 % here), with the slices alone more than half.
    let mut three = settings(Kernel::Lagrange2, Arith::F32, true, true, 2);
    three.shearwarp.preintegrate = 3;
    let (_, s3) = run(&p, &cameras[1], &tf, &three);
    let empty3 = s3.engine_counters.shear_warp().unwrap().skipped_empty;
    assert!(
        empty3 > s3.samples * 2 / 5,
        "skipped {empty3} of {}",
        s3.samples
    );
    let mut plain = settings(Kernel::Lagrange2, Arith::F32, true, true, 2);
    plain.shearwarp.preintegrate = 1;
    let (_, s) = run(&p, &cameras[1], &tf, &plain);
    let c = s.engine_counters.shear_warp().unwrap();
    let samples = s.samples;
    let (computed, empty) = (c.samples_computed, c.skipped_empty);
    assert!(empty > samples / 2, "skipped {empty} of {samples}");
    assert!(computed < samples / 2, "computed {computed} of {samples}");
    assert_eq!(
        computed,
        samples - empty,
        "every datapath sample is computed or skipped"
    );
    plain.shearwarp.skip = false;
    let (_, s_off) = run(&p, &cameras[1], &tf, &plain);
    assert_eq!(s_off.engine_counters.shear_warp().unwrap().skipped_empty, 0);
    assert!(s_off.engine_counters.shear_warp().unwrap().samples_computed >= samples);
}

/// The control case for exact skipping: slices that alternate between the two transparent
/// ends of a transfer function whose middle is visible. Every voxel reads a zero-opacity
/// entry, but a sample between two slices (box3, coarse levels) lands in the visible middle:
/// a skip that looked at voxels one by one instead of their hull would lose it.
#[test]
fn a_sample_between_transparent_slices_of_different_ends_is_not_skipped() {
    let v = Volume::from_fn_f32(
        [16, 16, 16],
        [1.0; 3],
        |_, _, k| {
            if k % 2 == 0 {
                0.0
            } else {
                250.0
            }
        },
    )
    .unwrap();
    let p = pyramid(v);
    // Transparent below 50 and above 200, visible in between.
    let tf = TransferFunction::new(
        vec![
            [50.0, 0.0, 0.0, 0.0, 0.0],
            [125.0, 1.0, 1.0, 1.0, 0.5],
            [200.0, 0.0, 0.0, 0.0, 0.0],
        ],
        1.0,
    )
    .unwrap();
    let camera = camera_at(
        DVec3::new(7.5, 7.5, -40.0),
        DVec3::new(7.5, 7.5, 7.5),
        Projection::Parallel { scale: 10.0 },
        24,
    );
    let (on, _) = run(
        &p,
        &camera,
        &tf,
        &settings(Kernel::Box3, Arith::F32, true, true, 2),
    );
    let (off, _) = run(
        &p,
        &camera,
        &tf,
        &settings(Kernel::Box3, Arith::F32, false, true, 2),
    );
    assert!(same_bits(&on, &off));
    let alpha = on.pixels().iter().map(|q| q[3]).fold(0.0f32, f32::max);
    assert!(
        alpha > 0.5,
        "the samples between slices are visible: alpha {alpha}"
    );
}

#[test]
fn one_renderer_renders_many_views_as_single_renders_do() {
    // An orbit that visits all three principal axes, with one renderer keeping its prepared
    // data, gives each frame the bits of a fresh single render.
    let p = pyramid(Scene::Shell.generate([32, 28, 36]).unwrap());
    let tf = TransferFunction::preset("shell").unwrap();
    let s = settings(Kernel::Lagrange2, Arith::F32, true, true, 2);
    let renderer = render::Renderer::new(&p, &tf, &s).unwrap();
    let mut axes = std::collections::BTreeSet::new();
    for d in [
        DVec3::new(0.2, 0.3, 1.0),
        DVec3::new(1.0, 0.2, -0.3),
        DVec3::new(0.3, -1.0, 0.2),
        DVec3::new(0.2, 0.3, 1.0),
    ] {
        for parallel in [false, true] {
            let camera = view(p.base(), d, parallel, 32);
            renderer.prepare(&camera).unwrap();
            let (a, stats) = renderer.render(&camera, &|_, _| {}).unwrap();
            let (b, _) = run(&p, &camera, &tf, &s);
            assert!(same_bits(&a, &b), "{d:?} parallel={parallel}");
            axes.insert(
                stats
                    .engine_counters
                    .shear_warp()
                    .unwrap()
                    .principal_axis
                    .to_string(),
            );
        }
    }
    assert_eq!(axes.len(), 3, "{axes:?}");
    // Another visit of a view prepares nothing new: the copies for x and y were made once.
    let bytes = renderer.prepared().copy_bytes();
    assert!(bytes > 0);
    let camera = view(p.base(), DVec3::new(1.0, 0.2, -0.3), false, 32);
    renderer.prepare(&camera).unwrap();
    assert_eq!(renderer.prepared().copy_bytes(), bytes);
}
