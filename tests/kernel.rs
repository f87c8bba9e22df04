//! Separable resampling kernels (Eq. 3-5): weights, the tap rule and the order of sums.

use proptest::prelude::*;
use sampar::datapath::kernel::{
    convolve_direct, convolve_separable, dot1, Kernel, Weights, MAX_TAPS,
};

/// Every kernel, the sinc at every size.
fn all_kernels() -> Vec<Kernel> {
    let mut k = vec![
        Kernel::Nearest,
        Kernel::Lagrange2,
        Kernel::Lagrange3,
        Kernel::Box3,
    ];
    k.extend((2..=MAX_TAPS).map(|taps| Kernel::Sinc { taps }));
    k
}

/// A kernel of `m` taps for `m` in 1..=8, cycling through those that have that size.
fn kernel_of_size(m: usize, pick: usize) -> Kernel {
    let of_size: Vec<Kernel> = all_kernels()
        .into_iter()
        .filter(|k| k.taps() == m)
        .collect();
    of_size[pick % of_size.len()]
}

/// `sum_l w_l f(first + l)` in f64.
fn interpolate(kernel: Kernel, x: f64, f: impl Fn(f64) -> f64) -> f64 {
    let (first, phase) = kernel.footprint(x);
    let w = kernel.weights(phase);
    w.as_slice()
        .iter()
        .enumerate()
        .map(|(l, &wl)| wl as f64 * f((first + l as i64) as f64))
        .sum()
}

#[test]
fn taps_and_names() {
    let expect = [
        (Kernel::Nearest, 1, "nearest"),
        (Kernel::Lagrange2, 2, "lagrange2"),
        (Kernel::Lagrange3, 3, "lagrange3"),
        (Kernel::Box3, 3, "box3"),
        (Kernel::Sinc { taps: 6 }, 6, "sinc"),
    ];
    for (k, m, name) in expect {
        assert_eq!(k.taps(), m);
        assert_eq!(k.name(), name);
        assert_eq!(k.weights(0.25).len(), m);
    }
}

#[test]
fn parse_accepts_names_and_sizes() {
    assert_eq!(Kernel::parse("nearest", None).unwrap(), Kernel::Nearest);
    assert_eq!(Kernel::parse("Lagrange2", None).unwrap(), Kernel::Lagrange2);
    assert_eq!(
        Kernel::parse("lagrange3", Some(3)).unwrap(),
        Kernel::Lagrange3
    );
    assert_eq!(Kernel::parse("box3", None).unwrap(), Kernel::Box3);
    assert_eq!(
        Kernel::parse("sinc", Some(4)).unwrap(),
        Kernel::Sinc { taps: 4 }
    );
    for k in all_kernels() {
        assert_eq!(k.to_string().parse::<Kernel>().unwrap(), k, "{k}");
    }
    assert_eq!(
        "sinc:5".parse::<Kernel>().unwrap(),
        Kernel::Sinc { taps: 5 }
    );
}

#[test]
fn parse_errors_are_clear() {
    let msg = |r: sampar::Result<Kernel>| r.unwrap_err().to_string();
    let e = msg(Kernel::parse("sinc", None));
    assert!(e.contains("needs a size"), "{e}");
    let e = msg(Kernel::parse("sinc", Some(1)));
    assert!(e.contains("2 to 8"), "{e}");
    let e = msg(Kernel::parse("sinc", Some(9)));
    assert!(e.contains("got 9"), "{e}");
    let e = msg(Kernel::parse("cubic", None));
    assert!(
        e.contains("unknown kernel 'cubic'") && e.contains("lagrange3"),
        "{e}"
    );
    let e = msg(Kernel::parse("box3", Some(5)));
    assert!(e.contains("3 taps, not 5"), "{e}");
    let e = msg("sinc".parse::<Kernel>());
    assert!(e.contains("needs a size"), "{e}");
    let e = msg("sincx".parse::<Kernel>());
    assert!(e.contains("number of taps"), "{e}");
    assert!(Kernel::sinc(0).is_err() && Kernel::sinc(8).is_ok());
}

#[test]
fn footprint_rule_cases() {
    // (M, x, first, phase): t = x - M/2, first = floor(t) + 1, phase = t - floor(t).
    let cases: [(usize, f64, i64, f64); 16] = [
        (1, 3.0, 3, 0.5),
        (1, 3.2, 3, 0.7),
        (1, 3.5, 4, 0.0),
        (1, 3.7, 4, 0.2),
        (2, 3.0, 3, 0.0),
        (2, 3.2, 3, 0.2),
        (2, 3.5, 3, 0.5),
        (2, 3.7, 3, 0.7),
        (3, 3.0, 2, 0.5),
        (3, 3.2, 2, 0.7),
        (3, 3.5, 3, 0.0),
        (3, 3.7, 3, 0.2),
        (4, 3.0, 2, 0.0),
        (4, 3.2, 2, 0.2),
        (4, 3.5, 2, 0.5),
        (4, 3.7, 2, 0.7),
    ];
    for (m, x, first, phase) in cases {
        let k = kernel_of_size(m, 0);
        let (f, p) = k.footprint(x);
        assert_eq!(f, first, "M={m} x={x}");
        assert!((p - phase).abs() < 1e-12, "M={m} x={x}: phase {p}");
        // The offsets of the taps are (M/2 - 1) + phase - l, and x - (first + l).
        for l in 0..m {
            let d = x - (first + l as i64) as f64;
            assert!((k.tap_offset(p, l) - d).abs() < 1e-12);
        }
    }
    // Negative positions follow the same rule.
    assert_eq!(Kernel::Lagrange2.footprint(-0.25), (-1, 0.75));
    assert_eq!(Kernel::Nearest.footprint(-0.5), (0, 0.0));
}

#[test]
fn footprint_phase_stays_below_one() {
    for k in all_kernels() {
        for x in [-1e-300, -1e-17, 1e-17, -3.0 - 1e-16] {
            let (first, p) = k.footprint(x);
            assert!((0.0..1.0).contains(&p), "{k} x={x}: phase {p}");
            let d0 = k.tap_offset(p, 0);
            assert!((x - first as f64 - d0).abs() < 1e-9, "{k} x={x}");
        }
    }
}

#[test]
fn lagrange_interpolates_at_nodes() {
    assert_eq!(Kernel::Lagrange2.weights(0.0).as_slice(), &[1.0, 0.0]);
    assert_eq!(Kernel::Lagrange2.weights(0.5).as_slice(), &[0.5, 0.5]);
    // u = phase - 1/2 = 0: the sample sits on the centre tap.
    let w = Kernel::Lagrange3.weights(0.5);
    assert_eq!(w.as_slice(), &[0.0, 1.0, 0.0]);
    assert_eq!(Kernel::Nearest.weights(0.3).as_slice(), &[1.0]);
    let b = Kernel::Box3.weights(0.9);
    assert_eq!(b.as_slice(), &[1.0 / 3.0; 3]);
    assert_eq!(b.w[0] + b.w[1] + b.w[2], 1.0);
}

#[test]
fn sinc_interpolates_at_nodes() {
    for taps in 2..=MAX_TAPS {
        let k = Kernel::Sinc { taps };
        // Phase where a tap sits exactly on the sample: 0 for even M, 1/2 for odd M.
        let phase = if taps % 2 == 0 { 0.0 } else { 0.5 };
        let (first, p) = k.footprint(10.0);
        assert_eq!(p, phase);
        let w = k.weights(p);
        for (l, &wl) in w.as_slice().iter().enumerate() {
            let on = first + l as i64 == 10;
            assert!(
                (wl - if on { 1.0 } else { 0.0 }).abs() < 1e-7,
                "{k} l={l}: {wl}"
            );
        }
    }
}

#[test]
fn nearest_picks_the_nearest_voxel() {
    for x in [0.0, 0.49, 0.5, 0.51, 2.2, 2.8, -1.3, -0.6, 7.5] {
        let (first, _) = Kernel::Nearest.footprint(x);
        assert_eq!(first, (x + 0.5f64).floor() as i64, "x={x}");
        assert!((x - first as f64).abs() <= 0.5);
    }
}

#[test]
fn weights_match_the_continuous_kernel() {
    for k in all_kernels() {
        for i in 0..32 {
            let p = i as f64 / 32.0;
            let w = k.weights(p);
            let raw: Vec<f64> = (0..k.taps())
                .map(|l| k.weight_at(k.tap_offset(p, l)))
                .collect();
            let sum: f64 = raw.iter().sum();
            for (l, &wl) in w.as_slice().iter().enumerate() {
                // The sinc is normalised; the others sum to 1 by themselves.
                let expect = if matches!(k, Kernel::Sinc { .. }) {
                    raw[l] / sum
                } else {
                    raw[l]
                };
                assert!((wl as f64 - expect).abs() < 1e-7, "{k} p={p} l={l}");
            }
        }
    }
}

#[test]
fn separable_sum_order_is_the_documented_one() {
    // Three 1D passes of dot1, i then j then k, with fetch called n-slowest, l-fastest.
    let wi = Kernel::Sinc { taps: 5 }.weights(0.3);
    let wj = Kernel::Lagrange3.weights(0.8);
    let wk = Kernel::Lagrange2.weights(0.1);
    let v = |l: usize, m: usize, n: usize| ((l * 7 + m * 3 + n * 11) % 13) as f32 * 0.37 - 1.1;
    let mut calls = Vec::new();
    let s = convolve_separable(&wi, &wj, &wk, |l, m, n| {
        calls.push((l, m, n));
        v(l, m, n)
    });
    let mut expect_calls = Vec::new();
    let b: Vec<f32> = (0..wk.len())
        .map(|n| {
            let a: Vec<f32> = (0..wj.len())
                .map(|m| {
                    let row: Vec<f32> = (0..wi.len())
                        .map(|l| {
                            expect_calls.push((l, m, n));
                            v(l, m, n)
                        })
                        .collect();
                    dot1(wi.as_slice(), &row)
                })
                .collect();
            dot1(wj.as_slice(), &a)
        })
        .collect();
    assert_eq!(s.to_bits(), dot1(wk.as_slice(), &b).to_bits());
    assert_eq!(calls, expect_calls);
}

#[test]
fn dot1_has_no_fused_multiply_add() {
    // (1 + e)(1 - e) = 1 - e^2 rounds to 1 in f32, so the plain sum gives 0; an FMA keeps -e^2.
    let a = 1.0 + f32::EPSILON;
    let b = 1.0 - f32::EPSILON;
    let w = [a, -1.0];
    let v = [b, 1.0];
    let plain = (0.0f32 + a * b) + -1.0;
    let fused = a.mul_add(b, -1.0);
    assert_ne!(plain.to_bits(), fused.to_bits());
    assert_eq!(dot1(&w, &v).to_bits(), plain.to_bits());
}

proptest! {
    #[test]
    fn weights_sum_to_one(pick in 0usize..11, phase in 0.0f64..1.0) {
        let k = all_kernels()[pick];
        let w = k.weights(phase);
        prop_assert_eq!(w.len(), k.taps());
        let sum: f64 = w.as_slice().iter().map(|&x| x as f64).sum();
        prop_assert!((sum - 1.0).abs() < 1e-6, "{} at {}: sum {}", k, phase, sum);
    }

    #[test]
    fn weights_depend_on_the_phase_only(pick in 0usize..11, x in -50.0f64..50.0, shift in -20i64..20) {
        let k = all_kernels()[pick];
        let (f0, p0) = k.footprint(x);
        let (f1, p1) = k.footprint(x + shift as f64);
        prop_assert_eq!(f1, f0 + shift);
        prop_assert!((p1 - p0).abs() < 1e-12);
    }

    #[test]
    fn lagrange2_reproduces_linear(x in -100.0f64..100.0, a in -10.0f64..10.0, b in -10.0f64..10.0) {
        let f = |t: f64| a * t + b;
        let s = interpolate(Kernel::Lagrange2, x, f);
        let scale = 1.0 + a.abs() * (x.abs() + 1.0) + b.abs();
        prop_assert!((s - f(x)).abs() < 1e-6 * scale, "{} vs {}", s, f(x));
    }

    #[test]
    fn lagrange3_reproduces_quadratic(x in -20.0f64..20.0, a in -5.0f64..5.0, b in -5.0f64..5.0, c in -5.0f64..5.0) {
        let f = |t: f64| a * t * t + b * t + c;
        let s = interpolate(Kernel::Lagrange3, x, f);
        let scale = 1.0 + a.abs() * (x.abs() + 1.0).powi(2) + b.abs() * (x.abs() + 1.0) + c.abs();
        prop_assert!((s - f(x)).abs() < 1e-6 * scale, "{} vs {}", s, f(x));
        // And linear functions, as a special case.
        let g = |t: f64| b * t + c;
        let s = interpolate(Kernel::Lagrange3, x, g);
        prop_assert!((s - g(x)).abs() < 1e-6 * scale);
    }

    #[test]
    fn sinc_is_symmetric(taps in 2usize..=MAX_TAPS, phase in 0.001f64..0.999) {
        // d_l(p) = -d_{M-1-l}(1-p), and W is even: the weights at 1-p are those at p reversed.
        let k = Kernel::Sinc { taps };
        let w = k.weights(phase);
        let r = k.weights(1.0 - phase);
        for l in 0..taps {
            prop_assert!((w.w[l] - r.w[taps - 1 - l]).abs() < 1e-6, "{} p={} l={}", k, phase, l);
        }
    }

    #[test]
    fn separable_equals_direct(
        m in 1usize..=MAX_TAPS,
        pick in 0usize..4,
        phases in proptest::array::uniform3(0.0f64..1.0),
        data in proptest::collection::vec(-1000.0f32..1000.0, MAX_TAPS * MAX_TAPS * MAX_TAPS),
    ) {
        let k = kernel_of_size(m, pick);
        let [wi, wj, wk] = phases.map(|p| k.weights(p));
        let v = |l: usize, mm: usize, n: usize| data[l + MAX_TAPS * (mm + MAX_TAPS * n)];
        let sep = convolve_separable(&wi, &wj, &wk, v);
        let dir = convolve_direct(&wi, &wj, &wk, v);
        // The magnitude is the sum of |terms|: the scale the rounding errors are relative to.
        let mut mag = 0.0f64;
        for n in 0..m {
            for mm in 0..m {
                for l in 0..m {
                    mag += (wi.w[l] as f64 * wj.w[mm] as f64 * wk.w[n] as f64 * v(l, mm, n) as f64).abs();
                }
            }
        }
        let ulp = f32::EPSILON as f64 * mag;
        prop_assert!(((sep - dir) as f64).abs() <= 4.0 * ulp, "{} M={}: {} vs {} (mag {})", k, m, sep, dir, mag);
    }

    #[test]
    fn convolution_of_a_constant_is_the_constant(pick in 0usize..11, phases in proptest::array::uniform3(0.0f64..1.0), c in -100.0f32..100.0) {
        let k = all_kernels()[pick];
        let [wi, wj, wk] = phases.map(|p| k.weights(p));
        let s = convolve_separable(&wi, &wj, &wk, |_, _, _| c);
        prop_assert!((s - c).abs() <= 1e-5 * c.abs().max(1.0));
    }
}

#[test]
fn weights_from_slice_round_trips() {
    let w = Weights::from_slice(&[0.25, 0.75]);
    assert_eq!(w.as_slice(), &[0.25, 0.75]);
    assert_eq!(w, Kernel::Lagrange2.weights(0.75));
}
