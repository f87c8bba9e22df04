//! Thread scaling and volume scaling.
//!
//! Every frame here is a `Scene::Blobs` volume under the default oblique direction, a parallel
//! projection framing the volume, a 256x256 image, `Kernel::Lagrange2`, mip off (a parallel view
//! reads level 0 only), `N_p = 4` for the emulator. Throughput is the volume's voxels, `n^3`.
//!
//! - `scaling/threads/<engine>/<threads>`: a 128^3 frame rendered by `shearwarp` and by
//!   `emulator` on 1 and on 2 worker threads; the 1 -> 2 speed-up is the ratio of the medians.
//! - `scaling/volume/<n>`: the shear-warp engine (rayon's default thread count) for
//!   `n = 64, 96, 128, 192, 256`. Shear-warp does `~n^3` samples (an `n^2` intermediate image
//!   per slice, `n` slices) and a warp of the fixed 256x256 image, so the median time should
//!   grow close to `n^3`, a little slower at small `n` where the fixed warp weighs more. The
//!   exponent is read off the medians (least squares of `log t` against `log n`).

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

const SIDE: usize = 256;
const THREADS_N: usize = 128;
const VOLUME_N: [usize; 5] = [64, 96, 128, 192, 256];

fn frame(n: usize) -> (Pyramid, Camera) {
    let volume = Scene::Blobs.generate([n, n, n]).expect("volume");
    let camera = Camera::framing(&volume, None, true, 30.0, SIDE, SIDE).expect("camera");
    (Pyramid::new(Arc::new(volume)), camera)
}

fn settings(engine: Engine, threads: Option<usize>) -> RenderSettings {
    RenderSettings {
        engine,
        shearwarp: ShearWarpSettings {
            kernel: Kernel::Lagrange2,
            mip: false,
            base_scale: BaseScale::Fixed(1),
            preintegrate: 1,
            ..Default::default()
        },
        pipelines: 4,
        threads,
        ..Default::default()
    }
}

fn threads(c: &mut Criterion) {
    let tf = TransferFunction::preset("blobs").expect("transfer function");
    let (pyramid, camera) = frame(THREADS_N);
    let mut group = c.benchmark_group("scaling/threads");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .throughput(Throughput::Elements(pyramid.base().len() as u64));
    for engine in [Engine::ShearWarp, Engine::Emulator] {
        for threads in [1usize, 2] {
            let settings = settings(engine, Some(threads));
            let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
            renderer.prepare(&camera).expect("prepare");
            group.bench_function(BenchmarkId::new(engine.name(), threads), |b| {
                b.iter(|| black_box(renderer.render(&camera, &|_, _| {}).expect("render")))
            });
        }
    }
    group.finish();
}

fn volume(c: &mut Criterion) {
    let tf = TransferFunction::preset("blobs").expect("transfer function");
    let settings = settings(Engine::ShearWarp, None);
    let mut group = c.benchmark_group("scaling/volume");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for n in VOLUME_N {
        let (pyramid, camera) = frame(n);
        group.throughput(Throughput::Elements(pyramid.base().len() as u64));
        let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
        renderer.prepare(&camera).expect("prepare");
        group.bench_function(BenchmarkId::from_parameter(n), |b| {
            b.iter(|| black_box(renderer.render(&camera, &|_, _| {}).expect("render")))
        });
    }
    group.finish();
}

criterion_group!(benches, threads, volume);
criterion_main!(benches);
