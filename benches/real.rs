//! Whole frames of real scans: a clinical head CT and a head MRI, unshaded and shaded, at the
//! defaults and at the paper's datapath (`--base-scale 1 --preintegrate 1`), on 1 and 2
//! threads, everything camera-independent prepared once beforehand (as `render --repeat`).
//!
//! The frames are those of `benches/real-frames.json`, which `scripts/vtk_compare.py` also
//! renders in VTK: files from the cache that `scripts/fetch-data.sh` fills (`$SAMPAR_DATA`,
//! else `$XDG_CACHE_HOME/sampar-data`, else `~/.cache/sampar-data`), read with their
//! orientation ignored (index x spacing is the world), 512x512, perspective, fov 30.
//! Without the files the bench says so and measures nothing.
//!
//! Ids: `real/{frame}/{default,paper}/{threads}`. Throughput is the samples computed per frame,
//! so criterion's rate is computed samples per second.

use std::hint::black_box;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use glam::DVec3;
use sampar::data::pyramid::Pyramid;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::{Camera, Projection};
use sampar::io::RawOptions;
use sampar::render::{RenderSettings, Renderer};
use sampar::settings::BaseScale;
use sampar::settings::Shading;

/// The cache folder of `scripts/fetch-data.sh`.
fn data_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("SAMPAR_DATA") {
        return PathBuf::from(d);
    }
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"));
    cache.join("sampar-data")
}

/// One frame of `real-frames.json`.
struct Frame {
    name: String,
    file: PathBuf,
    tf: String,
    shade: bool,
    camera: Camera,
}

fn frames() -> Vec<Frame> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/real-frames.json");
    let text = std::fs::read_to_string(path).expect("benches/real-frames.json");
    let json: serde_json::Value = serde_json::from_str(&text).expect("real-frames.json is JSON");
    let size = &json["size"];
    let (w, h) = (size[0].as_u64().unwrap(), size[1].as_u64().unwrap());
    let fov = json["fov_deg"].as_f64().unwrap();
    let vec3 = |v: &serde_json::Value| {
        DVec3::new(
            v[0].as_f64().unwrap(),
            v[1].as_f64().unwrap(),
            v[2].as_f64().unwrap(),
        )
    };
    json["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| Frame {
            name: f["name"].as_str().unwrap().to_string(),
            file: data_dir().join(f["file"].as_str().unwrap()),
            tf: f["tf"].as_str().unwrap().to_string(),
            shade: f["shade"].as_bool().unwrap(),
            camera: Camera::new(
                vec3(&f["eye"]),
                vec3(&f["target"]),
                vec3(&f["up"]),
                Projection::Perspective { fov_deg: fov },
                w as usize,
                h as usize,
            )
            .expect("camera"),
        })
        .collect()
}

fn real(c: &mut Criterion) {
    let frames = frames();
    let missing: Vec<String> = frames
        .iter()
        .filter(|f| !f.file.exists())
        .map(|f| f.file.display().to_string())
        .collect();
    if !missing.is_empty() {
        println!(
            "real: skipped: {} missing (run scripts/fetch-data.sh to fetch the scans)",
            missing.join(", ")
        );
        return;
    }
    let options = RawOptions {
        ignore_orientation: true,
        ..Default::default()
    };
    let mut loaded: Vec<(PathBuf, Arc<Pyramid>)> = Vec::new();
    for frame in &frames {
        let pyramid = match loaded.iter().find(|(p, _)| *p == frame.file) {
            Some((_, p)) => p.clone(),
            None => {
                let volume = sampar::io::load(&frame.file, &options).expect("a real scan");
                let p = Arc::new(Pyramid::new(Arc::new(volume)));
                loaded.push((frame.file.clone(), p.clone()));
                p
            }
        };
        let tf = TransferFunction::load(&frame.tf).expect("transfer function");
        let mut group = c.benchmark_group(format!("real/{}", frame.name));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(4));
        for (id, scale, sub_steps) in [
            ("default", None, None),
            ("paper", Some(BaseScale::Fixed(1)), Some(1)),
        ] {
            for threads in [1, 2] {
                let mut settings = RenderSettings {
                    threads: Some(threads),
                    ..Default::default()
                };
                if let Some(s) = scale {
                    settings.shearwarp.base_scale = s;
                }
                if let Some(n) = sub_steps {
                    settings.shearwarp.preintegrate = n;
                }
                settings.shearwarp.shading = frame.shade.then(Shading::default);
                let renderer = Renderer::new(&pyramid, &tf, &settings).expect("renderer");
                renderer.prepare(&frame.camera).expect("prepare");
                let (_, stats) = renderer.render(&frame.camera, &|_, _| {}).expect("render");
                let computed = stats
                    .engine_counters
                    .shear_warp()
                    .map_or(stats.samples, |c| c.samples_computed);
                group.throughput(Throughput::Elements(computed));
                group.bench_function(
                    BenchmarkId::from_parameter(format!("{id}/{threads}")),
                    |b| {
                        b.iter(|| {
                            black_box(renderer.render(&frame.camera, &|_, _| {}).expect("render"))
                        })
                    },
                );
            }
        }
        group.finish();
    }
}

criterion_group!(benches, real);
criterion_main!(benches);
