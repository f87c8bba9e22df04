//! The classification table and its opacity (the white-box part of `tests/classify.rs`).

use crate::datapath::classify::{one_minus_exp2, Classifier, LA_OPAQUE};
use crate::datapath::transfer::TransferFunction;

#[test]
fn opacity_of_a_zero_exponent_is_exactly_zero_and_of_a_huge_one_exactly_one() {
    assert_eq!(one_minus_exp2(0.0).to_bits(), 0.0f32.to_bits());
    assert_eq!(one_minus_exp2(-0.0).to_bits(), 0.0f32.to_bits());
    assert_eq!(one_minus_exp2(-127.0), 1.0);
    assert_eq!(one_minus_exp2(f32::MIN), 1.0);
    assert_eq!(one_minus_exp2(f32::NEG_INFINITY), 1.0);
    // An opaque entry is opaque for any positive exponent.
    for r in [1e-20f32, 1e-3, 0.5, 1.0, 1e10] {
        assert_eq!(
            crate::datapath::classify::corrected_opacity(LA_OPAQUE, r),
            1.0,
            "r {r}"
        );
    }
}

#[test]
fn opacity_polynomial_is_accurate_to_a_few_ulps_and_keeps_tiny_opacities() {
    let mut worst_abs = 0.0f64;
    let mut worst_rel_tiny = 0.0f64;
    let mut x = -126.0f64;
    while x <= 0.0 {
        let got = one_minus_exp2(x as f32) as f64;
        let want = 1.0 - (x as f32 as f64).exp2();
        worst_abs = worst_abs.max((got - want).abs());
        x += 0.000_731;
    }
    for e in 1..=300 {
        let x = -(10f64.powf(-(e as f64) / 20.0)) as f32;
        let got = one_minus_exp2(x) as f64;
        let want = -(x as f64 * std::f64::consts::LN_2).exp_m1();
        worst_rel_tiny = worst_rel_tiny.max(((got - want) / want).abs());
    }
    println!("worst absolute error {worst_abs:e}, worst relative error near 0 {worst_rel_tiny:e}");
    // 4 ulps of 1 absolute; 4 ulps relative for small opacities.
    assert!(worst_abs < 4.0 * f32::EPSILON as f64, "{worst_abs:e}");
    assert!(
        worst_rel_tiny < 4.0 * f32::EPSILON as f64,
        "{worst_rel_tiny:e}"
    );
}

#[test]
fn opacity_is_in_unit_range_and_continuous_where_the_reduction_switches() {
    for n in -125..=0 {
        let at = n as f32 - 0.5;
        let below = one_minus_exp2(f32::from_bits(at.to_bits() + 1));
        let above = one_minus_exp2(f32::from_bits(at.to_bits() - 1));
        assert!(
            (below - above).abs() < 1e-6,
            "jump at {at}: {below} {above}"
        );
    }
    let mut x = -130.0f32;
    while x <= 0.0 {
        let a = one_minus_exp2(x);
        assert!((0.0..=1.0).contains(&a), "{x}: {a}");
        x += 0.0137;
    }
}

fn gapped_tf() -> TransferFunction {
    // Opaque-ish at low values, a zero-opacity gap in the middle, visible again above.
    TransferFunction::new(
        vec![
            [10.0, 0.2, 0.3, 0.8, 0.3],
            [60.0, 0.5, 0.5, 0.5, 0.1],
            [80.0, 0.0, 0.0, 0.0, 0.0],
            [150.0, 0.0, 0.0, 0.0, 0.0],
            [170.0, 1.0, 0.4, 0.1, 0.6],
            [255.0, 1.0, 1.0, 1.0, 1.0],
        ],
        1.0,
    )
    .unwrap()
}

#[test]
fn integer_control_points_fall_on_entries_of_u8_data() {
    let tf = gapped_tf();
    let c = Classifier::new(&tf, (0.0, 255.0), 0.0);
    let (t0, step) = c.domain();
    assert_eq!(step, 1.0 / 16.0, "u8 data: 16 entries per unit");
    assert!(c.len() <= crate::datapath::classify::TABLE_STEPS + 1);
    assert!(t0 <= 10.0);
    for p in tf.points() {
        let (rgb, la) = c.lookup(p[0] as f32);
        let want = tf.evaluate(p[0]);
        for ch in 0..3 {
            assert_eq!(rgb[ch], want[ch] as f32, "point {p:?}");
        }
        if want[3] == 0.0 {
            assert_eq!(la, 0.0);
        } else if want[3] < 1.0 {
            assert_eq!(la, (1.0 - want[3]).log2() as f32);
        } else {
            assert_eq!(la, LA_OPAQUE);
        }
    }
}

#[test]
fn visibility_queries_agree_with_reading_every_value() {
    let tf = gapped_tf();
    let c = Classifier::new(&tf, (0.0, 255.0), 0.0);
    let visible = |s: f32| c.lookup(s).1 != 0.0;
    let values: Vec<f32> = (0..=2700).map(|i| i as f32 * 0.1 - 5.0).collect();
    for (n, &lo) in values.iter().enumerate().step_by(7) {
        for &hi in values[n..].iter().step_by(13) {
            let brute = values
                .iter()
                .filter(|&&s| s >= lo && s <= hi)
                .any(|&s| visible(s));
            if c.any_visible(lo, hi) != brute {
                // The query is over the entries, the brute force over a grid of values: the
                // query may only err on the side of visible, where the grid misses an entry.
                assert!(c.any_visible(lo, hi), "[{lo}, {hi}]");
            }
        }
    }
    // Every value inside a transparent interval reads a zero-opacity entry; the gap is one.
    let intervals = c.transparent_intervals();
    assert!(
        intervals.iter().any(|&(lo, hi)| lo < 81.0 && hi > 149.0),
        "{intervals:?}"
    );
    for &(lo, hi) in &intervals {
        let (a, b) = (lo.max(-1e3), hi.min(1e3));
        let mut s = a;
        while s <= b {
            assert!(!visible(s as f32), "{s} in [{lo}, {hi}]");
            s += 0.01;
        }
        assert!(!c.any_visible(a as f32, b as f32));
    }
}
