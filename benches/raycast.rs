//! Ray-caster throughput in samples per second.
//!
//! A 128^3 `Scene::Blobs` volume, a 256x256 perspective view (30 degree fov, the default oblique
//! direction), step 0.5, one ray per pixel, no mip levels. The sample count is taken from one
//! untimed render, so criterion's throughput is trilinear samples per second. The same render
//! is timed on 1 and on 2 worker threads (ids `raycast/threads/1`, `raycast/threads/2`).

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sampar::data::procedural::Scene;
use sampar::data::pyramid::Pyramid;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::Camera;
use sampar::render::{self, Engine, RenderSettings};
use sampar::settings::RaycastSettings;

const N: usize = 128;
const SIDE: usize = 256;

fn raycast(c: &mut Criterion) {
    let volume = Scene::Blobs.generate([N, N, N]).expect("volume");
    let camera = Camera::framing(&volume, None, false, 30.0, SIDE, SIDE).expect("camera");
    let tf = TransferFunction::preset("blobs").expect("transfer function");
    let pyramid = Pyramid::new(Arc::new(volume));

    let mut group = c.benchmark_group("raycast");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for threads in [1usize, 2] {
        let settings = RenderSettings {
            engine: Engine::Raycast,
            raycast: RaycastSettings {
                step: 0.5,
                spp: 1,
                mip: false,
                ..Default::default()
            },
            threads: Some(threads),
            ..Default::default()
        };
        let (_, stats) =
            render::render(&pyramid, &camera, &tf, &settings, &|_, _| {}).expect("render");
        group.throughput(Throughput::Elements(stats.samples));
        group.bench_with_input(
            BenchmarkId::new("threads", threads),
            &settings,
            |b, settings| {
                b.iter(|| {
                    render::render(&pyramid, &camera, &tf, black_box(settings), &|_, _| {})
                        .expect("render")
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, raycast);
criterion_main!(benches);
