//! Delay FIFOs (§5.1, Table 2): exact delays, per-level depth, and the Table 2 lengths.

use crate::engine::emulator::delay::{delay_lengths, DelayLengths, DelayLine};
use proptest::prelude::*;

/// The output stream of an ideal delay of `d`: `d` defaults, then the input.
fn delayed(input: &[i32], d: usize) -> Vec<i32> {
    (0..input.len())
        .map(|t| if t >= d { input[t - d] } else { 0 })
        .collect()
}

proptest! {
    #![proptest_config(super::common::proptest_config(64))]

    #[test]
    fn fifo_delays_by_exactly_its_depth(
        d in 0usize..20,
        input in prop::collection::vec(any::<i32>(), 0..100),
    ) {
        let mut line = DelayLine::new(d);
        prop_assert_eq!(line.depth(), d);
        let out: Vec<i32> = input.iter().map(|&x| line.step(x)).collect();
        prop_assert_eq!(out, delayed(&input, d));
    }

    #[test]
    fn set_depth_changes_the_delay_and_clears(
        first in 0usize..20,
        second in 0usize..20,
        input in prop::collection::vec(1..i32::MAX, 1..80),
    ) {
        // Capacity of the longest level, then switch levels.
        let mut line = DelayLine::with_capacity(first);
        for &x in &input {
            line.step(x);
        }
        line.set_depth(second);
        prop_assert_eq!(line.depth(), second);
        prop_assert!(line.capacity() >= second);
        // Nothing of the old level leaks out: the first `second` outputs are defaults.
        let out: Vec<i32> = input.iter().map(|&x| line.step(x)).collect();
        prop_assert_eq!(out, delayed(&input, second));
    }
}

#[test]
fn clear_empties_the_line() {
    let mut line = DelayLine::new(3);
    for x in 1..=5 {
        line.step(x);
    }
    line.clear();
    let out: Vec<i32> = (10..16).map(|x| line.step(x)).collect();
    assert_eq!(out, [0, 0, 0, 10, 11, 12]);
}

#[test]
fn depth_zero_passes_through() {
    let mut line = DelayLine::new(0);
    assert_eq!([4, 5, 6].map(|x| line.step(x)), [4, 5, 6]);
}

#[test]
fn cubes_match_table2_adaptive_column_with_erratum() {
    // V = 2^n, level factor D = 2^L, N_p | V/D: Table 2 adaptive, k-delay (V/D)^2/N_p. The
    // folding delay is Table 2's 1 where the paper's assumptions hold: a 3-tap kernel reaches
    // one fold ahead (M - 1 <= N_p) and there is a next fold (V/D > N_p); Fig. 5's special case
    // V/D = N_p has one fold a row and no folding delay.
    for n in 0..=10u32 {
        let v = 1usize << n;
        for l in 0..=n {
            let vd = v >> l;
            for n_p in [1usize, 2, 4, 8, 16, 32, 64] {
                if !vd.is_multiple_of(n_p) {
                    continue;
                }
                if n_p < 2 {
                    continue;
                }
                let got = delay_lengths([vd, vd, vd], n_p, 3);
                let table2 = DelayLengths {
                    j_delay: vd / n_p,
                    k_delay: vd * vd / n_p,
                    left_folding: vd / n_p,
                    folding: if vd > n_p { 1 } else { 0 },
                };
                assert_eq!(got, table2, "V={v} D={} N_p={n_p}", 1 << l);
            }
        }
    }
}

#[test]
fn d1_matches_table2_non_adaptive_column() {
    // D = 1: V/N_p, V^2/N_p, V/N_p, 1.
    for (v, n_p) in [(256, 4), (512, 32), (1024, 64), (8, 4)] {
        let got = delay_lengths([v, v, v], n_p, 3);
        assert_eq!(
            (got.j_delay, got.k_delay, got.left_folding, got.folding),
            (v / n_p, v * v / n_p, v / n_p, 1)
        );
    }
    // V = N_p (Fig. 5, Table 1): one fold a row, so no folding delay.
    assert_eq!(delay_lengths([4, 4, 4], 4, 3).folding, 0);
    // The printed (V^2/D)/N_p would differ from (V/D)^2/N_p: V = 16, D = 2, N_p = 4 gives 32,
    // not the 16 a level slice of 8x8 voxels takes to read.
    assert_eq!(delay_lengths([8, 8, 8], 4, 3).k_delay, 16);
}

#[test]
fn general_levels_use_the_padded_row() {
    // nx' = 5, ny' = 3, N_p = 4: px = 8, two cycles a row, six a slice.
    let l = delay_lengths([5, 3, 7], 4, 3);
    assert_eq!(
        (l.j_delay, l.k_delay, l.left_folding, l.folding),
        (2, 6, 2, 1)
    );
    // Coarse level below N_p: px = N_p, one cycle a row.
    let l = delay_lengths([2, 2, 2], 4, 3);
    assert_eq!((l.j_delay, l.k_delay, l.folding), (1, 2, 0));
}

#[test]
fn folding_delay_counts_the_folds_a_window_reaches() {
    // A window of M taps reaches ceil((M - 1) / N_p) folds ahead, at most to the row's last.
    for (m, n_p, folds, want) in [
        (2, 4, 8, 1),
        (3, 2, 8, 1),
        (4, 2, 8, 2),
        (4, 1, 8, 3),
        (8, 1, 8, 7),
        (8, 1, 4, 3),
        (1, 4, 8, 0),
    ] {
        let l = delay_lengths([folds * n_p, 4, 4], n_p, m);
        assert_eq!(l.folding, want, "M={m} N_p={n_p} folds={folds}");
    }
}
