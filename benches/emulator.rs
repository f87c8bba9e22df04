//! Emulated lane-cycles per second, against the shear-warp engine on the same frame.
//!
//! The goal: a 256^3 -> 512^2 frame within 1.5x of the emulator's 0.7-0.8 s from before
//! every delay became a FIFO. Two frames, each a `Scene::Blobs` volume under the default oblique
//! perspective view (30 degree fov), `Kernel::Lagrange2`, mip on, `N_p = 4`:
//!
//! - `emulator/128/<engine>/<threads>`: a 128^3 volume, a 256x256 image;
//! - `emulator/256/<engine>/<threads>`: a 256^3 volume, a 512x512 image.
//!
//! `<engine>` is `emulator` or `shearwarp`, `<threads>` 1 or 2. The throughput of every case is
//! the emulated hardware's lane-cycles for the frame (`engine_counters.emulator().counts.lane_cycles` of one
//! untimed emulator render: the cycles the emulator counted, times `N_p`), so the emulator's line
//! reads as emulated lane-cycles per second and the ratio of two lines' throughputs is the ratio
//! of their times. The
//! untimed render of each case also builds (and the pyramid caches) the mip levels it needs.
//! Each case is a whole frame of a second or more at 256^3, so the groups use flat sampling.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{
    criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use sampar::data::procedural::Scene;
use sampar::data::pyramid::Pyramid;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::Camera;
use sampar::render::{self, Engine, RenderSettings, Renderer};
use sampar::settings::BaseScale;
use sampar::settings::ShearWarpSettings;
use sampar::Kernel;

const PIPELINES: usize = 4;

/// `(voxels per axis, image side)`.
const FRAMES: [(usize, usize); 2] = [(128, 256), (256, 512)];

fn emulator(c: &mut Criterion) {
    let tf = TransferFunction::preset("blobs").expect("transfer function");
    for (n, side) in FRAMES {
        let volume = Scene::Blobs.generate([n, n, n]).expect("volume");
        let camera = Camera::framing(&volume, None, false, 30.0, side, side).expect("camera");
        let pyramid = Pyramid::new(Arc::new(volume));
        let settings = |engine: Engine, threads: usize| RenderSettings {
            engine,
            shearwarp: ShearWarpSettings {
                kernel: Kernel::Lagrange2,
                mip: true,
                // The paper's base plane, as the figures in the README were measured.
                base_scale: BaseScale::Fixed(1),
                preintegrate: 1,
                ..Default::default()
            },
            pipelines: PIPELINES,
            threads: Some(threads),
            ..Default::default()
        };
        let (_, stats) = render::render(
            &pyramid,
            &camera,
            &tf,
            &settings(Engine::Emulator, 1),
            &|_, _| {},
        )
        .expect("render");
        let lane_cycles = stats
            .engine_counters
            .emulator()
            .expect("the emulator counts lane-cycles")
            .counts
            .lane_cycles;

        let mut group = c.benchmark_group(format!("emulator/{n}"));
        group
            .sample_size(10)
            .sampling_mode(SamplingMode::Flat)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3))
            .throughput(Throughput::Elements(lane_cycles));
        for engine in [Engine::Emulator, Engine::ShearWarp] {
            for threads in [1usize, 2] {
                let settings = settings(engine, threads);
                let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
                renderer.prepare(&camera).expect("prepare");
                group.bench_function(BenchmarkId::new(engine.name(), threads), |b| {
                    b.iter(|| black_box(renderer.render(&camera, &|_, _| {}).expect("render")))
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, emulator);
criterion_main!(benches);
