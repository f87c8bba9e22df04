//! The one-time work of the shear-warp engine, kept across frames (`prepare.rs`): the value
//! range and transfer-function table (`Renderer::new`), then for a view the slice-ordered copy
//! of its principal axis and the empty-space occupancy of the levels it reads
//! (`Renderer::prepare`).
//!
//! `prepare/{z,x}/1`: `Scene::Shell` 256^3 (u8), the default transfer function, a view down
//! `z` (level 0 borrowed, no copy) and down `x` (a permuted copy), on the machine's threads;
//! each iteration starts from a fresh pyramid whose levels are already built, so the mip
//! pyramid (benched in `pyramid`) is not counted.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::data::pyramid::Pyramid;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::Camera;
use sampar::render::{RenderSettings, Renderer};

fn prepare(c: &mut Criterion) {
    let volume = Arc::new(Scene::Shell.generate([256; 3]).expect("volume"));
    let tf = TransferFunction::preset("shell").expect("transfer function");
    let mut group = c.benchmark_group("prepare");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for (axis, dir) in [
        ("z", DVec3::new(0.3, 0.2, 1.0)),
        ("x", DVec3::new(1.0, 0.3, 0.2)),
    ] {
        let camera = Camera::framing(&volume, Some(dir), false, 30.0, 512, 512).expect("camera");
        // The paper's base plane, as the README's figures were measured.
        let mut settings = RenderSettings::default();
        settings.shearwarp.base_scale = sampar::settings::BaseScale::Fixed(1);
        settings.shearwarp.preintegrate = 1;
        group.bench_function(BenchmarkId::new(axis, 1), |b| {
            b.iter_batched(
                || {
                    let p = Pyramid::new(volume.clone());
                    for l in 0..=p.top_level() {
                        p.level(l);
                    }
                    p
                },
                |pyramid| {
                    let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
                    renderer.prepare(&camera).expect("prepare");
                    black_box(renderer.prepared().copy_bytes());
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, prepare);
criterion_main!(benches);
