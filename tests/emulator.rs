//! The emulator: bit-exact against the shear-warp engine, cycle counts, FIFO depths, the
//! paper's Table 1.

use glam::DVec3;
use proptest::prelude::*;
use sampar::engine::emulator::trace::{trace, TraceSettings};
use sampar::render::{Engine, RenderSettings};
use sampar::settings::BaseScale;
use sampar::settings::{Arith, FixedFormat};
use sampar::{Kernel, Volume, VoxelData, VoxelType};

use crate::common::*;

fn settings(
    engine: Engine,
    kernel: Kernel,
    mip: bool,
    pipelines: usize,
    threads: usize,
) -> RenderSettings {
    let mut s = RenderSettings {
        engine,
        pipelines,
        threads: Some(threads),
        ..Default::default()
    };
    s.shearwarp.kernel = kernel;
    s.shearwarp.mip = mip;
    // The paper's hardware: its slices alone (sub-steps add N - 1 cycles of compositing).
    s.shearwarp.preintegrate = 1;
    s
}

#[test]
fn emulator_equals_shearwarp_on_the_smooth_scene() {
    let p = pyramid(smooth_blobs([24, 20, 18], [1.0, 1.2, 0.9]));
    let tf = smooth_tf();
    for parallel in [false, true] {
        for kernel in [Kernel::Lagrange2, Kernel::Lagrange3, Kernel::Nearest] {
            let camera = view(p.base(), DVec3::new(0.4, -0.3, 1.0), parallel, 40);
            let a = render_with(
                &p,
                &camera,
                &tf,
                &settings(Engine::ShearWarp, kernel, true, 4, 2),
            );
            let b = render_with(
                &p,
                &camera,
                &tf,
                &settings(Engine::Emulator, kernel, true, 4, 2),
            );
            assert!(
                same_bits(&a, &b),
                "parallel={parallel} {kernel:?}: rmse {}",
                rmse(&a, &b)
            );
        }
    }
}

/// A small random volume of type `ty` from a seed (values spread over the type's range).
fn random_volume(dims: [usize; 3], ty: VoxelType, seed: u64, spacing: [f64; 3]) -> Volume {
    let n = dims.iter().product::<usize>();
    let mut rng = crate::common::seeded_rng(seed);
    let mut next = || crate::common::unit_f64(&mut rng);
    // Smooth-ish: a random field plus a gradient, so every view has structure.
    let raw: Vec<f64> = (0..n)
        .map(|idx| {
            let i = idx % dims[0];
            0.6 * next() + 0.4 * i as f64 / dims[0].max(1) as f64
        })
        .collect();
    let data = match ty {
        VoxelType::U8 => VoxelData::U8(raw.iter().map(|x| (x * 255.0) as u8).collect()),
        VoxelType::U16 => VoxelData::U16(raw.iter().map(|x| (x * 65535.0) as u16).collect()),
        VoxelType::I16 => {
            VoxelData::I16(raw.iter().map(|x| (x * 65535.0 - 32768.0) as i16).collect())
        }
        VoxelType::F32 => VoxelData::F32(raw.iter().map(|&x| x as f32).collect()),
    };
    Volume::new(dims, spacing, data).unwrap()
}

/// A transfer function over the range of type `ty`.
fn tf_for(ty: VoxelType) -> sampar::datapath::transfer::TransferFunction {
    let (lo, hi) = match ty {
        VoxelType::U8 => (0.0, 255.0),
        VoxelType::U16 => (0.0, 65535.0),
        VoxelType::I16 => (-32768.0, 32767.0),
        VoxelType::F32 => (0.0, 1.0),
    };
    let at = |t: f64| lo + (hi - lo) * t;
    sampar::datapath::transfer::TransferFunction::new(
        vec![
            [at(0.2), 0.0, 0.0, 0.0, 0.0],
            [at(0.5), 0.2, 0.5, 0.9, 0.15],
            [at(0.8), 1.0, 0.6, 0.2, 0.6],
        ],
        1.0,
    )
    .unwrap()
}

fn kernel_strategy() -> impl Strategy<Value = Kernel> {
    prop_oneof![
        Just(Kernel::Nearest),
        Just(Kernel::Lagrange2),
        Just(Kernel::Lagrange3),
        Just(Kernel::Box3),
        (2usize..=8).prop_map(|taps| Kernel::Sinc { taps }),
    ]
}

fn arith_strategy() -> impl Strategy<Value = Arith> {
    prop_oneof![
        Just(Arith::F32),
        (
            4u32..=24,
            4u32..=24,
            0u32..=12,
            6u32..=16,
            8u32..=24,
            0u32..=30
        )
            .prop_map(|(weight, acc, voxel, color, trans, extra)| {
                Arith::Fixed(FixedFormat {
                    voxel,
                    weight,
                    acc,
                    acc_bits: (acc + 2 + extra).min(62),
                    color,
                    trans,
                })
            }),
    ]
}

proptest! {
    #![proptest_config(proptest_config(48))]

    /// The emulator's image equals the shear-warp engine's bit for bit, in f32 and in fixed
    /// point of random widths: every voxel type,
    /// parallel and perspective on every principal axis (near and far eyes, so coarse mip
    /// levels are used), every kernel, mip on and off, N_p 1..16, 1..4 threads.
    #[test]
    fn emulator_is_bit_exact(
        dims in prop::array::uniform3(1usize..14),
        ty in prop_oneof![Just(VoxelType::U8), Just(VoxelType::U16), Just(VoxelType::I16), Just(VoxelType::F32)],
        seed in any::<u64>(),
        axis in 0usize..6,
        off in prop::array::uniform2(-0.6f64..0.6),
        parallel in any::<bool>(),
        gap in 0.05f64..8.0,
        kernel in kernel_strategy(),
        mip in any::<bool>(),
        pipelines in 1usize..=16,
        threads in 1usize..=4,
        aniso in any::<bool>(),
        arith in arith_strategy(),
        scale in prop_oneof![Just(BaseScale::Auto), (1u32..=4).prop_map(BaseScale::Fixed)],
        preintegrate in prop_oneof![Just(1u32), 2u32..=5],
        crop in prop::option::of((prop::array::uniform3(-0.2f64..0.5), prop::array::uniform3(0.5f64..1.2))),
    ) {
        let spacing = if aniso { [0.9, 1.3, 0.7] } else { [1.0; 3] };
        let volume = random_volume(dims, ty, seed, spacing);
        let tf = tf_for(ty);
        // A direction with principal component along `axis`, slightly off-axis.
        let mut d = [off[0], off[1], 0.0];
        d.rotate_right(axis % 3);
        d[axis % 3] = if axis < 3 { 1.0 } else { -1.0 };
        let dir = DVec3::from_array(d);
        let p = pyramid(volume);
        let camera = if parallel {
            view(p.base(), dir, true, 24)
        } else {
            // The eye `gap` world units in front of the face it looks at: small gaps make
            // M = 1 + k/k0 large, so deep slices read coarse mip levels.
            let centre = DVec3::from_array(p.base().centre());
            let half = 0.5 * p.base().extent()[axis % 3];
            let eye = centre + dir * (half + gap);
            camera_at(eye, centre, sampar::geometry::camera::Projection::Perspective { fov_deg: 70.0 }, 24)
        };
        let mut s_sw = settings(Engine::ShearWarp, kernel, mip, pipelines, threads);
        s_sw.shearwarp.arith = arith;
        s_sw.shearwarp.base_scale = scale;
        s_sw.shearwarp.preintegrate = preintegrate;
        let mut s_em = settings(Engine::Emulator, kernel, mip, pipelines, threads);
        s_em.shearwarp.arith = arith;
        s_em.shearwarp.base_scale = scale;
        s_em.shearwarp.preintegrate = preintegrate;
        // A crop box overlapping the volume, as fractions of its extent.
        let crop = crop.map(|(lo, hi)| {
            let e = p.base().extent();
            sampar::settings::Crop::new([lo[0] * e[0], hi[0] * e[0], lo[1] * e[1], hi[1] * e[1], lo[2] * e[2], hi[2] * e[2]]).unwrap()
        });
        s_sw.shearwarp.crop = crop;
        s_em.shearwarp.crop = crop;
        let mut sw = sampar::render::render(&p, &camera, &tf, &s_sw, &|_, _| {});
        let em = sampar::render::render(&p, &camera, &tf, &s_em, &|_, _| {});
        // Where the emulator's `auto` had to take a lower scale (its i-stage holds at most 32
        // rays a window), compare with the direct engine at that scale.
        if let (Ok((_, sa)), Ok((_, sb))) = (&sw, &em) {
            let (a, b) = (
                sa.engine_counters.base_scale().unwrap(),
                sb.engine_counters.base_scale().unwrap(),
            );
            if a != b {
                prop_assert_eq!(scale, BaseScale::Auto);
                prop_assert!(b < a, "{} then {}", a, b);
                s_sw.shearwarp.base_scale = BaseScale::Fixed(b);
                sw = sampar::render::render(&p, &camera, &tf, &s_sw, &|_, _| {});
            }
        }
        match (sw, em) {
            (Ok((a, sa)), Ok((b, sb))) => {
                prop_assert!(same_bits(&a, &b), "images differ: rmse {}", rmse(&a, &b));
                let counters = crate::common::counters_json(&sb);
                prop_assert_eq!(counters["conflicts"].as_u64(), Some(0));
                // Every ray completes, and no FIFO holds more words than its length.
                for l in counters["levels"].as_array().unwrap() {
                    prop_assert_eq!(l["k_join_unfinished"].as_u64(), Some(0));
                    for (occ, len) in [
                        ("j_delay", "j_delay"),
                        ("k_delay", "k_delay"),
                        ("folding_delay", "folding_delay"),
                        ("left_folding_delay", "left_folding_delay"),
                    ] {
                        prop_assert!(
                            l["fifo_max_occupancy"][occ].as_u64() <= l[len].as_u64(),
                            "{} holds more than its length", occ
                        );
                    }
                }
                prop_assert_eq!(sa.samples, sb.samples, "samples composited");
            }
            (Err(a), Err(b)) => prop_assert_eq!(a.to_string(), b.to_string()),
            // The emulator's one refusal of its own: more rays in a window than its i-stage
            // serves (tiny volumes, many base rays per voxel), naming the limit and the fix.
            (Ok(_), Err(b))
                if matches!(scale, BaseScale::Fixed(s) if s > 1)
                    && b.to_string().contains("rays per window") =>
            {
                prop_assert!(b.to_string().contains("lower --base-scale"), "{}", b);
            }
            (a, b) => prop_assert!(false, "one engine failed: {:?} / {:?}", a.err(), b.err()),
        }
    }
}

/// The paper's Table 1, as printed: (time, location, pipes 0..3).
const TABLE_1: &[(usize, &str, [&str; 4])] = &[
    (1, "W0-D", ["v000", "v100", "v200", "v300"]),
    (
        1,
        "W0-c",
        ["(-, -, -)", "(-, -, -)", "(-, -, -)", "(-, -, -)"],
    ),
    (2, "W0-D", ["v310", "v010", "v110", "v210"]),
    (
        2,
        "W0-c",
        [
            "(v000, 0, 0)",
            "(v100, 0, 0)",
            "(v200, 0, 0)",
            "(v300, 0, 0)",
        ],
    ),
    (
        2,
        "W1-c",
        ["(-, -, -)", "(-, -, -)", "(-, -, -)", "(-, -, -)"],
    ),
    (3, "W0-D", ["v220", "v320", "v020", "v120"]),
    (
        3,
        "W0-c",
        [
            "(v310, 0, 0)",
            "(v010, 0, 0)",
            "(v110, 0, 0)",
            "(v210, 0, 0)",
        ],
    ),
    (
        3,
        "W1-c",
        [
            "(v000, v100, 0)",
            "(v100, v200, 0)",
            "(v200, v300, 0)",
            "(v300, v000, 0)",
        ],
    ),
    (4, "W0-D", ["v130", "v230", "v330", "v030"]),
    (
        4,
        "W0-c",
        [
            "(v220, 0, 0)",
            "(v320, 0, 0)",
            "(v020, 0, 0)",
            "(v120, 0, 0)",
        ],
    ),
    (
        4,
        "W1-c",
        [
            "(v310, v010, 0)",
            "(v010, v110, 0)",
            "(v110, v210, 0)",
            "(v210, v310, 0)",
        ],
    ),
    (5, "W0-D", ["v001", "v101", "v201", "v301"]),
    (
        5,
        "W0-c",
        [
            "(v130, 0, 0)",
            "(v230, 0, 0)",
            "(v330, 0, 0)",
            "(v030, 0, 0)",
        ],
    ),
    (
        5,
        "W1-c",
        [
            "(v220, v320, 0)",
            "(v320, v020, 0)",
            "(v020, v120, 0)",
            "(v120, v220, 0)",
        ],
    ),
    (
        5,
        "W2-c",
        [
            "(v310, v010, v110)",
            "(v010, v110, v210)",
            "(v110, v210, v310)",
            "(v210, v310, v010)",
        ],
    ),
];

#[test]
fn golden_trace_table_1_is_printed_by_the_cli_format() {
    // The first five cycles of `sampar-cli trace` contain Table 1's rows.
    let steps = trace(&TraceSettings::default()).unwrap();
    let table = sampar::engine::emulator::trace::format_table(&steps[..5]);
    assert!(
        table.contains("| 5 | W0-D | v001 | v101 | v201 | v301 |"),
        "{table}"
    );
    assert!(table.contains(
        "|  | W2-c | (v310, v010, v110) | (v010, v110, v210) | (v110, v210, v310) | (v210, v310, v010) |"
    ));
    assert!(table.contains("|  | W0-c | (-, -, -) | (-, -, -) | (-, -, -) | (-, -, -) |"));
}

#[test]
fn golden_trace_reproduces_table_1() {
    let trace = trace(&TraceSettings::default()).unwrap();
    for &(time, location, pipes) in TABLE_1 {
        let step = &trace[time - 1];
        assert_eq!(step.time, time);
        for (p, expect) in pipes.iter().enumerate() {
            let lane = &step.lanes[p];
            let got = match location {
                "W0-D" => lane.w0_d_name(),
                stage => lane.stage_name(stage[1..2].parse().unwrap()),
            };
            assert_eq!(&got, expect, "time {time} {location} pipe {p}");
        }
    }
}

#[test]
fn cube_without_mip_takes_v3_over_np_cycles_plus_the_drain() {
    // Eq. 10: V^3 / N_p cycles for a V^3 frame, plus the pipeline's drain.
    for (v, n_p, parallel) in [
        (16usize, 4usize, true),
        (16, 4, false),
        (12, 8, true),
        (8, 1, true),
    ] {
        let p = pyramid(smooth_blobs([v, v, v], [1.0; 3]));
        let camera = view(p.base(), DVec3::new(0.2, 0.1, 1.0), parallel, 32);
        let (_, stats) = sampar::render::render(
            &p,
            &camera,
            &smooth_tf(),
            &settings(Engine::Emulator, Kernel::Lagrange2, false, n_p, 2),
            &|_, _| {},
        )
        .unwrap();
        let c = &crate::common::counters_json(&stats);
        let fill = c["fill_latency"].as_u64().unwrap();
        let drain = c["levels"][0]["drain_cycles"].as_u64().unwrap();
        let padded = v.div_ceil(n_p) * n_p;
        // The reads, the last slice's drain through the stages, classification and compositing.
        let expect = (v * v * padded / n_p) as u64 + drain + 2;
        assert!(fill <= drain + 2, "the last composite is within the frame");
        assert_eq!(
            c["cycles"].as_u64().unwrap(),
            expect,
            "V={v} N_p={n_p} parallel={parallel}"
        );
        assert_eq!(c["conflicts"].as_u64().unwrap(), 0);
        assert_eq!(
            c["levels"][0]["voxels_read"].as_u64().unwrap(),
            (v * v * v) as u64
        );
    }
}

#[test]
fn fifo_depths_follow_table_2_per_level() {
    // Table 2, adaptive column with the erratum: j-delay (V/D)/N_p, k-delay (V/D)^2/N_p,
    // left-folding (V/D)/N_p, folding 1.
    let v = 64usize;
    let n_p = 4usize;
    let p = pyramid(smooth_blobs([v, v, v], [1.0; 3]));
    let centre = DVec3::from_array(p.base().centre());
    let camera = camera_at(
        centre + DVec3::new(0.0, 0.0, -(v as f64) * 0.5 - 2.0),
        centre,
        sampar::geometry::camera::Projection::Perspective { fov_deg: 60.0 },
        32,
    );
    let (_, stats) = sampar::render::render(
        &p,
        &camera,
        &smooth_tf(),
        &settings(Engine::Emulator, Kernel::Lagrange2, true, n_p, 2),
        &|_, _| {},
    )
    .unwrap();
    let counters = crate::common::counters_json(&stats);
    let levels = counters["levels"].as_array().unwrap();
    assert!(levels.len() >= 3, "a close eye uses several levels");
    for l in levels {
        let d = 1usize << l["level"].as_u64().unwrap();
        let edge = v / d;
        if edge < n_p {
            continue; // below N_p the row is padded to N_p (docs/skew.md)
        }
        assert_eq!(l["j_delay"].as_u64().unwrap() as usize, edge / n_p);
        assert_eq!(l["k_delay"].as_u64().unwrap() as usize, edge * edge / n_p);
        assert_eq!(
            l["left_folding_delay"].as_u64().unwrap() as usize,
            edge / n_p
        );
        // One fold a row (V/D = N_p, Fig. 5) needs no folding delay.
        let folding = if edge > n_p { 1 } else { 0 };
        assert_eq!(l["folding_delay"].as_u64().unwrap(), folding);
    }
}

#[test]
fn emulator_counts_do_not_depend_on_threads() {
    // An opaque-ish transfer function, so that early opacity (which skips work) is exercised:
    // the counters must still not depend on the thread count (review finding).
    let p = pyramid(smooth_blobs([20, 20, 20], [1.0; 3]));
    let camera = view(p.base(), DVec3::new(0.3, 0.2, 1.0), false, 32);
    let tf = sampar::datapath::transfer::TransferFunction::new(
        vec![[0.05, 0.0, 0.0, 0.0, 0.0], [0.3, 1.0, 0.5, 0.2, 0.95]],
        1.0,
    )
    .unwrap();
    let run = |threads| {
        let (image, stats) = sampar::render::render(
            &p,
            &camera,
            &tf,
            &settings(Engine::Emulator, Kernel::Lagrange3, true, 3, threads),
            &|_, _| {},
        )
        .unwrap();
        (image, crate::common::counters_json(&stats))
    };
    let (a, ca) = run(1);
    assert!(
        a.pixels().iter().filter(|q| q[3] > 0.99).count() > 20,
        "some pixels turn opaque"
    );
    for threads in [2, 4, 8] {
        let (b, cb) = run(threads);
        assert!(same_bits(&a, &b));
        assert_eq!(ca, cb, "{threads} threads changed the counters");
    }
}

/// The skewed memory holds the volume across frames, as the hardware's does: `prepare` loads
/// the view's levels once, later frames and other views reuse them (no more bytes), another
/// pipeline count or arithmetic gets its own, and every frame has the bits of a renderer
/// that loaded nothing before.
#[test]
fn the_skewed_memory_is_loaded_once_and_kept_across_frames() {
    use sampar::render::Renderer;
    let p = pyramid(smooth_blobs([24, 20, 18], [1.0, 1.2, 0.9]));
    let tf = smooth_tf();
    let s = settings(Engine::Emulator, Kernel::Lagrange2, true, 4, 2);
    let renderer = Renderer::new(&p, &tf, &s).unwrap();
    assert_eq!(
        renderer.prepared().skewed_bytes(),
        0,
        "nothing before prepare"
    );
    let near = view(p.base(), DVec3::new(0.4, -0.3, 1.0), false, 40);
    let other = view(p.base(), DVec3::new(-1.0, 0.2, 0.3), false, 40);
    renderer.prepare(&near).unwrap();
    let loaded = renderer.prepared().skewed_bytes();
    assert!(loaded > 0, "prepare loads the view's levels");
    let first = renderer.render(&near, &|_, _| {}).unwrap().0;
    let second = renderer.render(&near, &|_, _| {}).unwrap().0;
    let turned = renderer.render(&other, &|_, _| {}).unwrap().0;
    assert!(same_bits(&first, &second));
    // The other view reads the same levels (or coarser ones, loaded on first use).
    let after = renderer.prepared().skewed_bytes();
    assert!(after >= loaded);
    renderer.render(&other, &|_, _| {}).unwrap();
    assert_eq!(
        renderer.prepared().skewed_bytes(),
        after,
        "a frame loads nothing twice"
    );
    // Fresh renderers (nothing loaded) give the same bits.
    for (camera, image) in [(&near, &first), (&other, &turned)] {
        let fresh = render_with(&p, camera, &tf, &s);
        assert!(same_bits(image, &fresh));
    }
    // Three pipelines are another memory beside the first.
    let mut s3 = s;
    s3.pipelines = 3;
    let three = Renderer::with_prepared(renderer.prepared().clone(), &tf, &s3).unwrap();
    three.prepare(&near).unwrap();
    assert!(three.prepared().skewed_bytes() > after);
    let image = three.render(&near, &|_, _| {}).unwrap().0;
    assert!(same_bits(&image, &render_with(&p, &near, &tf, &s3)));
    assert!(same_bits(&image, &first), "N_p changes no bit");
}
