//! Building a whole mip pyramid, against a plain copy of the volume's voxels.
//!
//! For a 128^3 and a 256^3 volume of `u8` (`Scene::Blobs`) and of `i16` (`Scene::Phantom`),
//! each generated once:
//!
//! - `pyramid/<type>/build/<n>`: a fresh [`Pyramid`] over the volume and `level(top_level())`,
//!   which builds every level `1 ..= top` from the one below (the 2x2x2 mean, on
//!   `available_parallelism` threads for the large levels);
//! - `pyramid/<type>/copy/<n>`: `clone()` of the base voxel `Vec`, the memory-bandwidth baseline.
//!
//! Throughput is the base volume's bytes (`n^3` times the voxel size) in both, so the two lines
//! compare directly: building levels `1 ..= top` reads the base once and writes about a seventh
//! of it, while the copy reads and writes the base once. Dropping the result is left out of the
//! timing in both.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sampar::data::procedural::Scene;
use sampar::data::pyramid::Pyramid;

const SIZES: [usize; 2] = [128, 256];

fn pyramid(c: &mut Criterion) {
    for (name, scene) in [("u8", Scene::Blobs), ("i16", Scene::Phantom)] {
        let mut group = c.benchmark_group(format!("pyramid/{name}"));
        group
            .sample_size(10)
            .warm_up_time(Duration::from_secs(1))
            .measurement_time(Duration::from_secs(2));
        for n in SIZES {
            let volume = Arc::new(scene.generate([n, n, n]).expect("volume"));
            let bytes = (volume.len() * volume.voxel_type().size()) as u64;
            group.throughput(Throughput::Bytes(bytes));
            group.bench_with_input(BenchmarkId::new("build", n), &volume, |b, volume| {
                b.iter_with_large_drop(|| {
                    let pyramid = Pyramid::new(Arc::clone(black_box(volume)));
                    pyramid.level(pyramid.top_level());
                    pyramid
                })
            });
            group.bench_with_input(BenchmarkId::new("copy", n), &volume, |b, volume| {
                b.iter_with_large_drop(|| black_box(volume).data().clone())
            });
        }
        group.finish();
    }
}

criterion_group!(benches, pyramid);
criterion_main!(benches);
