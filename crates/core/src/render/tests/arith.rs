//! The fixed-point datapath's weights and dot products (the white-box part of
//! `tests/arith.rs`).

use crate::datapath::arith::{Arithmetic, FixedArith, FixedFormat};
use crate::Kernel;

#[test]
fn fixed_weight_rows_sum_to_exactly_one() {
    for weight in [4u32, 8, 12, 20] {
        let a = FixedArith::new(FixedFormat {
            weight,
            ..FixedFormat::default()
        });
        for kernel in [
            Kernel::Lagrange2,
            Kernel::Lagrange3,
            Kernel::Box3,
            Kernel::Sinc { taps: 6 },
        ] {
            for n in 0..=32 {
                let row = a.weight_row(&kernel.weights(n as f64 / 32.0));
                assert_eq!(
                    row.as_slice().iter().sum::<i64>(),
                    1i64 << weight,
                    "{kernel:?} phase {n}/32"
                );
            }
        }
    }
}

#[test]
fn fixed_dot_rounds_half_up_and_saturates() {
    let a = FixedArith::new(FixedFormat {
        weight: 2,
        acc: 0,
        acc_bits: 8,
        ..FixedFormat::default()
    });
    // 0.25 * 2 = 0.5 rounds up to 1; 0.25 * 1 = 0.25 rounds to 0.
    assert_eq!(a.dot(&[1], &[2]), 1);
    assert_eq!(a.dot(&[1], &[1]), 0);
    assert_eq!(a.dot(&[1], &[-2]), 0); // -0.5 rounds half up to 0
                                       // 127 is the largest 8-bit value: sums saturate there.
    assert_eq!(a.dot(&[4, 4], &[100, 100]), 127);
    assert_eq!(a.dot(&[4, 4], &[-100, -100]), -127);
}
