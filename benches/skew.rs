//! Skewed-memory address generation (Eq. 7-9), per voxel.
//!
//! [`SkewedMemory::address`] for every voxel of a 64^3 level (level 0 of a one-level
//! [`SkewedMemory::for_pyramid`] over a 64^3 base), `i` fastest as the pipelines read a slice
//! row by row, for `N_p = 4` and `N_p = 16` (ids `skew/address/4`, `skew/address/16`). The
//! module and index of every address are folded into one sum that goes to `black_box`, so no
//! address is optimised away. Throughput is one element per voxel.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sampar::engine::emulator::skew::SkewedMemory;

const N: usize = 64;

fn skew(c: &mut Criterion) {
    let mut group = c.benchmark_group("skew");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements((N * N * N) as u64));
    for n_p in [4usize, 16] {
        let memory = SkewedMemory::for_pyramid(n_p, [N; 3], 1).expect("skewed memory");
        group.bench_with_input(BenchmarkId::new("address", n_p), &memory, |b, memory| {
            b.iter(|| {
                let memory = black_box(memory);
                let mut sum = 0usize;
                for k in 0..N {
                    for j in 0..N {
                        for i in 0..N {
                            let a = memory.address(0, i, j, k);
                            sum = sum.wrapping_add(a.module ^ a.index);
                        }
                    }
                }
                sum
            })
        });
    }
    group.finish();
}

criterion_group!(benches, skew);
criterion_main!(benches);
