//! Separable versus direct `M x M x M` convolution, per sample.
//!
//! For `M = 2 ..= 7` (the sinc of `M` taps; its weights at a non-trivial phase on every axis),
//! one call of [`convolve_separable`] and one of [`convolve_direct`] over a `M^3` block of
//! pseudo-random `f32` values (fixed-seed LCG), read through a fetch closure as the renderer
//! reads voxels. Throughput is one element (one sample) per call.
//!
//! Ids: `convolution/separable/<M>` and `convolution/direct/<M>`, one group, so the report
//! lines up the two curves against `M`.
//!
//! What to expect. The paper's claim (App. A) is that the separable form needs `3M`
//! multiply-add *stages* in hardware (three pipelined 1D passes, each producing a result per
//! clock) against `M^3` for the direct form. In software, one isolated sample has no pipeline to
//! reuse partial sums between neighbouring samples: the separable form does `M^2` i-pass dots of
//! `M` terms, `M` j-pass dots and one k-pass dot, i.e. `M^3 + M^2 + M` multiply-adds, while the
//! direct form does `M^3` multiply-adds plus the `w_l w_m w_n` weight products (`2 M^3` more
//! multiplies) in `f64`. Both are dominated by the `M^3` fetches, so both curves should grow
//! roughly as `M^3`, the separable one by a constant factor cheaper (fewer multiplies, `f32`
//! instead of `f64`); the `3M` shape is a property of the pipeline, not of a single software
//! call.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use sampar::datapath::kernel::{convolve_direct, convolve_separable};
use sampar::{Kernel, Weights, MAX_TAPS};

/// A 64-bit linear congruential generator (Knuth's MMIX constants), for fixed test data.
struct Lcg(u64);

impl Lcg {
    fn next_f32(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        // The top 24 bits, as a value in [0, 1).
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

/// A `MAX_TAPS^3` block, `l` fastest.
fn block(seed: u64) -> Vec<f32> {
    let mut rng = Lcg(seed);
    (0..MAX_TAPS * MAX_TAPS * MAX_TAPS)
        .map(|_| rng.next_f32())
        .collect()
}

fn convolution(c: &mut Criterion) {
    let values = block(0x5A3D_2000);
    let at = |l: usize, m: usize, n: usize| values[(n * MAX_TAPS + m) * MAX_TAPS + l];

    let mut group = c.benchmark_group("convolution");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2))
        .throughput(Throughput::Elements(1));
    for m in 2..=7usize {
        let kernel = Kernel::sinc(m).expect("sinc size");
        let w: [Weights; 3] = [
            kernel.weights(0.25),
            kernel.weights(0.5),
            kernel.weights(0.75),
        ];
        group.bench_with_input(BenchmarkId::new("separable", m), &w, |b, w| {
            b.iter(|| {
                let [wi, wj, wk] = black_box(w);
                convolve_separable(wi, wj, wk, at)
            })
        });
        group.bench_with_input(BenchmarkId::new("direct", m), &w, |b, w| {
            b.iter(|| {
                let [wi, wj, wk] = black_box(w);
                convolve_direct(wi, wj, wk, at)
            })
        });
    }
    group.finish();
}

criterion_group!(benches, convolution);
criterion_main!(benches);
