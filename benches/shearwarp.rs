//! Shear-warp throughput in samples per second.
//!
//! A 256^3 `Scene::Phantom` volume (generated once) and a 512x512 image from the default oblique
//! direction, for every kernel the paper names: nearest, lagrange2, lagrange3, box3 and a 4-tap
//! sinc. Two groups:
//!
//! - `shearwarp/parallel/<kernel>`: parallel projection, mip off (every slice reads level 0);
//! - `shearwarp/perspective/<kernel>`: perspective (30 degree fov), mip on (Eq. 2, 6).
//!
//! Each case has its own `Renderer`, prepared for the view before timing (slice-ordered levels,
//! mip levels, occupancy), and the sample count comes from one untimed frame, so the timed loop
//! measures frames only.
//! Threads: rayon's default (one per core).

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sampar::data::procedural::Scene;
use sampar::data::pyramid::Pyramid;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::Camera;
use sampar::render::{Engine, RenderSettings, Renderer};
use sampar::settings::BaseScale;
use sampar::settings::ShearWarpSettings;
use sampar::Kernel;

const N: usize = 256;
const SIDE: usize = 512;

const KERNELS: [Kernel; 5] = [
    Kernel::Nearest,
    Kernel::Lagrange2,
    Kernel::Lagrange3,
    Kernel::Box3,
    Kernel::Sinc { taps: 4 },
];

fn shearwarp(c: &mut Criterion) {
    let scene = Scene::Phantom;
    let volume = scene.generate([N, N, N]).expect("volume");
    let tf = TransferFunction::preset(scene.preset()).expect("transfer function");
    let cameras = [
        (
            "parallel",
            Camera::framing(&volume, None, true, 30.0, SIDE, SIDE).expect("camera"),
            false,
        ),
        (
            "perspective",
            Camera::framing(&volume, None, false, 30.0, SIDE, SIDE).expect("camera"),
            true,
        ),
    ];
    let pyramid = Pyramid::new(Arc::new(volume));

    for (projection, camera, mip) in &cameras {
        let mut group = c.benchmark_group(format!("shearwarp/{projection}"));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3));
        for kernel in KERNELS {
            let settings = RenderSettings {
                engine: Engine::ShearWarp,
                shearwarp: ShearWarpSettings {
                    kernel,
                    mip: *mip,
                    base_scale: BaseScale::Fixed(1),
                    preintegrate: 1,
                    ..Default::default()
                },
                ..Default::default()
            };
            let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
            renderer.prepare(camera).expect("prepare");
            let (_, stats) = renderer.render(camera, &|_, _| {}).expect("render");
            group.throughput(Throughput::Elements(stats.samples));
            group.bench_function(BenchmarkId::from_parameter(kernel), |b| {
                b.iter(|| black_box(renderer.render(camera, &|_, _| {}).expect("render")))
            });
        }
        group.finish();
    }
}

criterion_group!(benches, shearwarp);
criterion_main!(benches);
