//! `--preintegrate N` inside: the sub-steps and their weights, the values between slices, the
//! oracle's bits and the emulator's compositing chain (the white-box part of
//! `tests/preintegrate.rs`).

use super::common::*;
use crate::data::procedural::Scene;
use crate::datapath::arith::{Arith, Arithmetic, FixedArith, FixedFormat, FloatArith};
use crate::datapath::classify::{between_f32, SubSteps, MAX_PREINTEGRATE};
use crate::datapath::transfer::TransferFunction;
use crate::geometry::camera::{Camera, Projection};
use crate::output::Image;
use crate::render::{self, Engine, RenderSettings, RenderStats};
use crate::settings::BaseScale;
use crate::settings::LaneChoice;
use crate::settings::ShearWarpSettings;
use crate::{Kernel, Pyramid};
use glam::DVec3;
use proptest::prelude::*;

fn settings(engine: Engine, n: u32, scale: u32) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.preintegrate = n;
    s.shearwarp.base_scale = BaseScale::Fixed(scale);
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

fn oracle(p: &Pyramid, camera: &Camera, tf: &TransferFunction, s: &RenderSettings) -> Image {
    let classifier = s.shearwarp.classifier(tf, p.base().value_range());
    crate::engine::shearwarp::oracle::render(p, &classifier, camera, &s.shearwarp)
        .unwrap()
        .0
}

#[test]
fn sub_steps_are_j_over_n_and_their_exponents_add_up_to_the_step() {
    let classifier = ShearWarpSettings::default()
        .classifier(&TransferFunction::preset("shell").unwrap(), (0.0, 255.0));
    for n in 1..=MAX_PREINTEGRATE {
        let steps = SubSteps::new(n);
        assert_eq!(steps.n(), n);
        assert_eq!(steps.between_slices(), n > 1);
        let w = steps.weights();
        assert_eq!(w.len(), n as usize - 1);
        for (j, &wj) in w.iter().enumerate() {
            assert_eq!(wj, (j + 1) as f32 / n as f32);
            assert!(wj > 0.0 && wj < 1.0);
        }
        assert!(w.windows(2).all(|p| p[0] < p[1]));
        // N sub-steps of a step are the step; half a sub-step is half of one.
        for ell in [0.37, 1.0, 1.7320508] {
            let (full, half) = steps.exponents(&classifier, ell);
            let step = classifier.exponent(ell);
            assert!(
                (full * n as f32 - step).abs() <= step * 1e-6,
                "n {n} ell {ell}"
            );
            assert_eq!(half, classifier.exponent(0.5 * ell / n as f64));
            if n == 1 {
                assert_eq!((full, half), (step, classifier.exponent(0.5 * ell)));
            }
        }
    }
    // Out of range: clamped to 1 ..= MAX_PREINTEGRATE.
    assert_eq!(SubSteps::new(0).n(), 1);
    assert_eq!(SubSteps::new(1000).n(), MAX_PREINTEGRATE);
}

proptest! {
    #![proptest_config(proptest_config(2000))]

    /// A value between two samples never leaves the interval of its ends, in f32 and in fixed
    /// point: a segment whose ends lie in a transparent core stays in it (skipping is exact).
    #[test]
    fn values_between_slices_stay_between_their_ends(
        p in -1.0e6f32..1.0e6,
        s in -1.0e6f32..1.0e6,
        n in 2u32..=MAX_PREINTEGRATE,
        pi in -(1i64 << 40)..(1i64 << 40),
        si in -(1i64 << 40)..(1i64 << 40),
    ) {
        let steps = SubSteps::new(n);
        let (lo, hi) = (p.min(s), p.max(s));
        let mut last = p;
        for j in 0..steps.weights().len() {
            let v = FloatArith.between(p, s, j, &steps);
            prop_assert_eq!(v, between_f32(p, s, steps.weights()[j]));
            prop_assert!(v >= lo && v <= hi, "{} outside [{}, {}]", v, lo, hi);
            // Monotone along the segment.
            let rising = if s >= p { v >= last } else { v <= last };
            prop_assert!(rising, "{} after {}", v, last);
            last = v;
        }
        let fixed = FixedArith::new(FixedFormat::default());
        let (ilo, ihi) = (pi.min(si), pi.max(si));
        for j in 0..steps.weights().len() {
            let v = fixed.between(pi, si, j, &steps);
            prop_assert!(v >= ilo && v <= ihi);
        }
        // Exact where the segment is a multiple of N.
        let d = (si - pi) / n as i64 * n as i64;
        let v = fixed.between(pi, pi + d, 0, &steps);
        prop_assert_eq!(v, pi + d / n as i64);
    }
}

/// The shell at 32^3 with a close perspective view (mip levels), a far one and a parallel one.
fn shell_views() -> (Pyramid, Vec<Camera>) {
    let p = pyramid(Scene::Shell.generate([32, 35, 33]).unwrap());
    let centre = DVec3::from_array(p.base().centre());
    let close = camera_at(
        centre + DVec3::new(5.0, 3.0, 22.0),
        centre,
        Projection::Perspective { fov_deg: 70.0 },
        36,
    );
    let far = view(p.base(), DVec3::new(0.4, -0.3, 1.0), false, 36);
    let parallel = view(p.base(), DVec3::new(-0.35, 1.0, 0.25), true, 36);
    (p, vec![close, far, parallel])
}

#[test]
fn preintegrate_gives_the_same_bits_in_every_engine_lane_skip_and_thread_count() {
    let (p, cameras) = shell_views();
    let tf = TransferFunction::preset("shell").unwrap();
    let mut lanes = vec![LaneChoice::Scalar];
    lanes.extend(vector_lanes());
    for camera in &cameras {
        // 2, 3 and 4 sub-steps have loops of their own length in the AVX2 lanes; 7 takes the
        // loop of any length.
        for (n, kernel, scale, arith) in [
            (2, Kernel::Lagrange2, 1, Arith::F32),
            (3, Kernel::Box3, 2, Arith::F32),
            (7, Kernel::Lagrange2, 1, Arith::F32),
            (
                4,
                Kernel::Lagrange3,
                1,
                Arith::Fixed(FixedFormat::default()),
            ),
        ] {
            let mut s = settings(Engine::ShearWarp, n, scale);
            s.shearwarp.kernel = kernel;
            s.shearwarp.arith = arith;
            let (image, stats) = run(&p, camera, &tf, &s);
            assert_eq!(stats.engine_counters.shear_warp().unwrap().preintegrate, n);
            // Not the slice sampling's image: the sub-steps change it.
            let mut plain = s;
            plain.shearwarp.preintegrate = 1;
            assert!(!same_bits(&image, &run(&p, camera, &tf, &plain).0), "n {n}");
            let reference = oracle(&p, camera, &tf, &s);
            assert!(
                same_bits(&image, &reference),
                "oracle n {n}: rmse {}",
                rmse(&image, &reference)
            );
            for &lane in &lanes {
                for skip in [false, true] {
                    for threads in [1, 3] {
                        let mut t = s;
                        (t.shearwarp.lanes, t.shearwarp.skip) = (lane, skip);
                        t.threads = Some(threads);
                        let (other, _) = run(&p, camera, &tf, &t);
                        assert!(
                            same_bits(&image, &other),
                            "n {n} {lane:?} lanes skip {skip} threads {threads}: rmse {}",
                            rmse(&image, &other)
                        );
                    }
                }
            }
            let mut e = s;
            e.engine = Engine::Emulator;
            let (emulated, _) = run(&p, camera, &tf, &e);
            assert!(
                same_bits(&image, &emulated),
                "emulator n {n}: rmse {}",
                rmse(&image, &emulated)
            );
        }
    }
}

#[test]
fn the_emulator_composites_sub_steps_in_a_chain_of_n_units() {
    // Its last composite comes N - 1 cycles later; the reads and stages are as before.
    let p = pyramid(smooth_blobs([12, 10, 14], [1.0; 3]));
    let tf = smooth_tf();
    let camera = view(p.base(), DVec3::new(0.2, 0.1, 1.0), false, 20);
    let cycles = |n: u32| {
        let (_, s) = run(&p, &camera, &tf, &settings(Engine::Emulator, n, 1));
        let c = &s.engine_counters.emulator().unwrap().counts;
        (c.cycles, c.fill_latency, c.last_read_cycle)
    };
    let (c1, f1, r1) = cycles(1);
    for n in [2, 5] {
        let (c, f, r) = cycles(n);
        assert_eq!(r, r1, "n {n}: the reads");
        assert_eq!(c, c1 + n as u64 - 1, "n {n}: cycles");
        assert_eq!(f, f1 + n as u64 - 1, "n {n}: fill latency");
    }
    assert_eq!(
        crate::engine::emulator::composite_cycles(1),
        crate::engine::emulator::COMPOSITE_CYCLES
    );
}
