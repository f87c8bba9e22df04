//! Whole frames of the shear-warp engine: camera to finished image (compositing and warp),
//! everything camera-independent prepared once beforehand, as `render --orbit` and `--repeat`
//! do (`docs/datapath.md`, README "Measured").
//!
//! The scene is `Scene::Shell` at 256^3 (u8, mostly empty, its `shell` preset), 512x512, eye
//! 2.5 volume widths from the centre along (0.45, 0.35, 1), fov 30, lagrange2 with mip levels:
//!
//! - `frame/perspective/{skip,noskip,auto,default}/{1,2}`: that view;
//! - `frame/parallel/...`: the same direction in parallel, framing the volume;
//! - `frame/close/...`: an eye 0.15 widths from the front face with fov 60, so deep slices read
//!   mip levels 1-3.
//!
//! `skip` and `noskip` are the paper's base plane and slices (`--base-scale 1 --preintegrate 1`)
//! with skipping on and off; `auto` the matched base plane with the slices alone; `default`
//! what `render` does with no flags (the matched base plane and 3 sub-steps per slice step);
//! `shaded` that with gradient shading on (`--shade on`, its default coefficients).
//!
//! The last number is the thread count. Throughput is the datapath's samples per frame, so
//! criterion's rate is samples/s (its inverse, per thread, is the ns per sample).

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::DVec3;
use sampar::data::procedural::Scene;
use sampar::data::pyramid::Pyramid;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::render::{RenderSettings, Renderer};
use sampar::settings::BaseScale;
use sampar::settings::Shading;
use sampar::settings::DEFAULT_PREINTEGRATE;

const N: usize = 256;
const SIDE: usize = 512;

/// The three views of the module documentation.
pub fn views(volume: &sampar::Volume) -> Vec<(&'static str, Camera)> {
    let centre = DVec3::from_array(volume.centre());
    let dir = DVec3::new(0.45, 0.35, 1.0).normalize();
    let width = volume.extent()[0];
    let perspective = Camera::new(
        centre + dir * 2.5 * width,
        centre,
        DVec3::Y,
        Projection::Perspective { fov_deg: 30.0 },
        SIDE,
        SIDE,
    )
    .expect("camera");
    let parallel = Camera::framing(volume, Some(dir), true, 30.0, SIDE, SIDE).expect("camera");
    let close = Camera::new(
        centre + dir * (0.5 / dir.z + 0.15) * width,
        centre,
        DVec3::Y,
        Projection::Perspective { fov_deg: 60.0 },
        SIDE,
        SIDE,
    )
    .expect("camera");
    vec![
        ("perspective", perspective),
        ("parallel", parallel),
        ("close", close),
    ]
}

fn frame(c: &mut Criterion) {
    let volume = Scene::Shell.generate([N, N, N]).expect("volume");
    let tf = TransferFunction::preset("shell").expect("transfer function");
    let cameras = views(&volume);
    let pyramid = Pyramid::new(Arc::new(volume));
    for (name, camera) in &cameras {
        let mut group = c.benchmark_group(format!("frame/{name}"));
        group
            .sample_size(20)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(3));
        // The paper's base plane and slices with skipping on and off, the matched base plane
        // (`--base-scale auto`) with skipping on, and the default: that base plane
        // with sub-steps between the slices (`--preintegrate`).
        for (id, skip, scale, sub_steps, shade) in [
            ("skip", true, BaseScale::Fixed(1), 1, false),
            ("noskip", false, BaseScale::Fixed(1), 1, false),
            ("auto", true, BaseScale::Auto, 1, false),
            (
                "default",
                true,
                BaseScale::Auto,
                DEFAULT_PREINTEGRATE,
                false,
            ),
            ("shaded", true, BaseScale::Auto, DEFAULT_PREINTEGRATE, true),
        ] {
            for threads in [1, 2] {
                let mut settings = RenderSettings {
                    threads: Some(threads),
                    ..Default::default()
                };
                settings.shearwarp.skip = skip;
                settings.shearwarp.base_scale = scale;
                settings.shearwarp.preintegrate = sub_steps;
                settings.shearwarp.shading = shade.then(Shading::default);
                let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
                renderer.prepare(camera).expect("prepare");
                let (_, stats) = renderer.render(camera, &|_, _| {}).expect("render");
                group.throughput(Throughput::Elements(stats.samples));
                let id = format!("{id}/{threads}");
                group.bench_function(BenchmarkId::from_parameter(id), |b| {
                    b.iter(|| black_box(renderer.render(camera, &|_, _| {}).expect("render")))
                });
            }
        }
        group.finish();
    }
}

criterion_group!(benches, frame);
criterion_main!(benches);
