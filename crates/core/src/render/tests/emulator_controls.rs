//! The emulator's control tests: deliberate faults (a mis-sized, bypassed or skipped delay)
//! break the image, and the measured occupancy, latency and cycles follow the schedule (the
//! part of `tests/emulator_controls.rs` that needs the faults).

use super::common::*;
use crate::datapath::transfer::TransferFunction;
use crate::engine::emulator::{DelayKind, Faults};
use crate::render::{Engine, RenderSettings, Renderer};
use crate::Kernel;
use glam::DVec3;

fn settings(engine: Engine, kernel: Kernel, n_p: usize) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        pipelines: n_p,
        threads: Some(2),
        ..Default::default()
    };
    s.shearwarp.kernel = kernel;
    // The paper's hardware: its slices alone (sub-steps add N - 1 cycles of compositing).
    s.shearwarp.preintegrate = 1;
    s
}

/// An almost transparent transfer function: every sample is composited, none turns a pixel
/// opaque, so the last window's samples are the frame's last composites.
fn faint_tf() -> TransferFunction {
    TransferFunction::new(
        vec![[0.0, 0.2, 0.4, 0.6, 0.01], [1.0, 1.0, 0.8, 0.6, 0.02]],
        1.0,
    )
    .unwrap()
}

/// Renders with the emulator with `faults` and returns the image and its counters.
fn emulate(
    p: &crate::data::pyramid::Pyramid,
    camera: &crate::geometry::camera::Camera,
    tf: &TransferFunction,
    kernel: Kernel,
    n_p: usize,
    faults: Faults,
) -> (crate::output::Image, serde_json::Value) {
    let renderer = Renderer::new(p, tf, &settings(Engine::Emulator, kernel, n_p))
        .unwrap()
        .with_faults(faults);
    renderer.prepare(camera).unwrap();
    let (image, stats) = renderer.render(camera, &|_, _| {}).unwrap();
    (image, super::common::counters_json(&stats))
}

#[test]
fn mis_sized_delays_break_the_image() {
    // An oblique perspective view, the 3-tap kernel (windows that start left of the row use the
    // left-folding delay) and N_p = 4 < V (windows span folds: the folding delay).
    let p = pyramid(smooth_blobs([24, 20, 18], [1.0; 3]));
    let tf = smooth_tf();
    let camera = view(p.base(), DVec3::new(0.35, -0.25, 1.0), false, 40);
    let kernel = Kernel::Lagrange3;
    let reference = render_with(&p, &camera, &tf, &settings(Engine::ShearWarp, kernel, 4));
    let (good, counters) = emulate(&p, &camera, &tf, kernel, 4, Faults::default());
    assert!(
        same_bits(&reference, &good),
        "the emulator as built is exact"
    );
    for level in counters["levels"].as_array().unwrap() {
        assert_eq!(level["k_join_unfinished"], 0);
    }
    // (The k-delay is checked below: the join absorbs its misalignment, and its measured size
    // shows it.)
    for (delay, name) in [(0, "j-delay"), (2, "folding"), (3, "left-folding")] {
        for error in [-1, 1] {
            let mut faults = Faults::default();
            faults.length_error[delay] = error;
            let (bad, _) = emulate(&p, &camera, &tf, kernel, 4, faults);
            assert!(
                !same_bits(&reference, &bad),
                "a {name} FIFO {error:+} cycle off went unnoticed"
            );
        }
    }
}

#[test]
fn a_lane_reading_past_its_neighbour_breaks_the_image() {
    let p = pyramid(smooth_blobs([20, 20, 20], [1.0; 3]));
    let tf = smooth_tf();
    let camera = view(p.base(), DVec3::new(0.2, 0.3, -1.0), true, 32);
    for kernel in [Kernel::Lagrange2, Kernel::Lagrange3] {
        let reference = render_with(&p, &camera, &tf, &settings(Engine::ShearWarp, kernel, 4));
        let faults = Faults {
            skip_neighbour: true,
            ..Default::default()
        };
        let (bad, _) = emulate(&p, &camera, &tf, kernel, 4, faults);
        assert!(!same_bits(&reference, &bad), "{kernel:?}");
    }
}

/// The measured occupancy of an axis-aligned parallel frame of a `v^3` cube (`N_p | V`, so no
/// padding bubbles), derived from the schedule: every read is a valid voxel, so the folding
/// delay holds 1 word and the left-folding delay a row's `V/N_p`; every window has a column (the
/// 3-tap window of the voxel at 0 wraps to the last slot), so the j-delay holds `V/N_p`; every
/// row but row 0 ends some ray's j-window, so the k-delay holds `(V - 1) V/N_p` words.
fn derived_occupancy(v: usize, n_p: usize) -> serde_json::Value {
    let fold = v / n_p;
    serde_json::json!({
        "folding_delay": 1,
        "left_folding_delay": fold,
        "j_delay": fold,
        "k_delay": (v - 1) * fold,
    })
}

#[test]
fn measured_occupancy_follows_the_schedule_and_catches_a_bypass() {
    let v = 16;
    let n_p = 4;
    let p = pyramid(smooth_blobs([v, v, v], [1.0; 3]));
    let tf = faint_tf();
    let camera = view(p.base(), DVec3::Z, true, 2 * v);
    let kernel = Kernel::Lagrange3;
    let reference = render_with(&p, &camera, &tf, &settings(Engine::ShearWarp, kernel, n_p));
    let (good, counters) = emulate(&p, &camera, &tf, kernel, n_p, Faults::default());
    assert!(same_bits(&reference, &good));
    let level = &counters["levels"][0];
    assert_eq!(level["fifo_max_occupancy"], derived_occupancy(v, n_p));
    // Rays do not move in an axis-aligned parallel view: every ray's partial sums leave the
    // k-delays together with its j-stage result (the paper's path), and none waits in the join.
    assert_eq!(level["k_join_max_rays"], 0);
    // A k-delay one cycle short or long misaligns every ray: they all go through the join (or,
    // at a slice's edge, never complete).
    for error in [-1, 1] {
        let mut faults = Faults::default();
        faults.length_error[1] = error;
        let (image, counters) = emulate(&p, &camera, &tf, kernel, n_p, faults);
        let level = &counters["levels"][0];
        assert!(
            level["k_join_max_rays"].as_u64().unwrap() > 0 || !same_bits(&reference, &image),
            "a k-delay {error:+} cycle off went unnoticed"
        );
    }
    // Bypassing a delay (its consumers read memory directly) gives the right image, so only the
    // measured occupancy shows it: the check above fails.
    for (kind, field) in [
        (DelayKind::Folding, "folding_delay"),
        (DelayKind::LeftFolding, "left_folding_delay"),
    ] {
        let faults = Faults {
            bypass: Some(kind),
            ..Default::default()
        };
        let (bypassed, counters) = emulate(&p, &camera, &tf, kernel, n_p, faults);
        assert!(
            same_bits(&reference, &bypassed),
            "{kind:?}: reading memory is exact"
        );
        let measured = &counters["levels"][0]["fifo_max_occupancy"];
        assert_ne!(
            *measured,
            derived_occupancy(v, n_p),
            "{kind:?} bypass unnoticed"
        );
        assert_eq!(measured[field], 0, "{kind:?}");
    }
}

#[test]
fn fill_latency_and_cycles_follow_the_pipeline_depth() {
    // Derivation (docs/skew.md): the frame's V^3 voxels take V^3/N_p read cycles. The last
    // read's window starts after the folding delay (Table 2's 1, or 0 when V = N_p: one fold a
    // row), adds its first tap in the cycle it starts and one more in each of the next M - 1
    // (Table 1), then the j-stage, the k-stage, classification and compositing take a cycle
    // each: the last composite comes folding + (M - 1) + 4 = folding + M + 3 cycles after the
    // last read, and the frame ends there.
    for (v, n_p, kernel) in [
        (16usize, 4usize, Kernel::Lagrange2),
        (16, 4, Kernel::Lagrange3),
        (12, 3, Kernel::Lagrange3),
        (16, 2, Kernel::Lagrange3),
        (8, 1, Kernel::Lagrange2),
        (8, 8, Kernel::Lagrange3),
    ] {
        let p = pyramid(smooth_blobs([v, v, v], [1.0; 3]));
        let camera = view(p.base(), DVec3::Z, true, 2 * v);
        let (_, c) = emulate(&p, &camera, &faint_tf(), kernel, n_p, Faults::default());
        let m = kernel.taps() as u64;
        let folding = if v > n_p { 1 } else { 0 };
        let reads = (v * v * v / n_p) as u64;
        let case = format!("V={v} N_p={n_p} {kernel:?}");
        assert_eq!(c["last_read_cycle"], reads - 1, "{case}");
        assert_eq!(c["fill_latency"], folding + m + 3, "{case}");
        assert_eq!(c["cycles"], reads + folding + m + 3, "{case}");
        assert_eq!(c["levels"][0]["drain_cycles"], folding + m + 1, "{case}");
        assert_eq!(c["lane_cycles"], (reads + folding + m + 3) * n_p as u64);
    }
}

#[test]
fn many_slabs_and_groups_stay_exact_on_any_thread_count() {
    // 100 slices along the view: 7 slabs of 16 (each after its warm-up) in 2 groups of up to 4,
    // with the pixels' opacity read back between the groups. The proptest's volumes are too small
    // for more than one slab.
    let p = pyramid(smooth_blobs([30, 26, 100], [1.0; 3]));
    let tf = TransferFunction::new(
        vec![[0.05, 0.0, 0.0, 0.0, 0.0], [0.3, 1.0, 0.5, 0.2, 0.9]],
        1.0,
    )
    .unwrap();
    for (direction, parallel) in [
        (DVec3::new(0.15, -0.1, 1.0), false),
        (DVec3::new(-0.2, 0.25, -1.0), true),
    ] {
        let camera = view(p.base(), direction, parallel, 48);
        for kernel in [Kernel::Lagrange2, Kernel::Lagrange3] {
            let reference = render_with(&p, &camera, &tf, &settings(Engine::ShearWarp, kernel, 4));
            let mut first = None;
            for threads in [1, 2, 3] {
                let mut s = settings(Engine::Emulator, kernel, 4);
                s.threads = Some(threads);
                let (image, stats) =
                    crate::render::render(&p, &camera, &tf, &s, &|_, _| {}).unwrap();
                let case = format!("{kernel:?} parallel={parallel} threads={threads}");
                assert!(same_bits(&reference, &image), "{case}");
                let c = super::common::counters_json(&stats);
                let slices: u64 = c["levels"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|l| l["slices"].as_u64().unwrap())
                    .sum();
                assert!(slices > 64, "{case}: {slices} slices");
                for l in c["levels"].as_array().unwrap() {
                    assert_eq!(l["k_join_unfinished"], 0, "{case}");
                }
                match &first {
                    None => first = Some(c),
                    Some(f) => assert_eq!(f, &c, "{case}: counters"),
                }
            }
        }
    }
}
