//! Timing model (§5.2, Eq. 10-12, Table 3).

use sampar::engine::emulator::timing::{
    format_table3, frame_rate_feasible, frame_rate_from_cycles, frame_time_seconds,
    max_volume_edge, samples_per_pipeline_per_second, table3, T_M_SECONDS,
};

const FRAME_RATES: [u32; 3] = [30, 20, 10];
const PIPELINES: [u32; 6] = [2, 4, 8, 16, 32, 64];

#[test]
fn table3_matches_the_paper_exactly() {
    let expected: Vec<Vec<u64>> = vec![
        vec![203, 255, 322, 405, 511, 644],
        vec![232, 292, 368, 464, 585, 737],
        vec![292, 368, 464, 585, 737, 928],
    ];
    assert_eq!(T_M_SECONDS, 8e-9);
    assert_eq!(table3(&FRAME_RATES, &PIPELINES, T_M_SECONDS), expected);
}

#[test]
fn table3_is_rounded_to_nearest_not_floored() {
    // 202.74 -> 203 and 321.83 -> 322 (floor would give 202 and 321).
    assert!(max_volume_edge(2.0, 30.0, T_M_SECONDS) < 203.0);
    assert!(max_volume_edge(8.0, 30.0, T_M_SECONDS) < 322.0);
}

#[test]
fn format_table3_is_a_markdown_table_in_the_papers_layout() {
    let s = format_table3(&FRAME_RATES, &PIPELINES, T_M_SECONDS);
    let lines: Vec<&str> = s.lines().collect();
    assert_eq!(lines[0], "| N_f \\ N_p | 2 | 4 | 8 | 16 | 32 | 64 |");
    assert_eq!(lines[1], "| --- | --- | --- | --- | --- | --- | --- |");
    assert_eq!(lines[2], "| 30 | 203 | 255 | 322 | 405 | 511 | 644 |");
    assert_eq!(lines[4], "| 10 | 292 | 368 | 464 | 585 | 737 | 928 |");
    assert_eq!(lines.len(), 5);
}

#[test]
fn headline_claims_hold_within_rounding() {
    // 256^3 with 4, 512^3 with 32, 1024^3 with 256 pipelines at 30 Hz: the exact edges are
    // 255.4, 510.9 and 1021.7, each within 0.7 % of the claim, and each claimed volume runs at
    // 29.8 Hz, not 30 (Eq. 11 is missed by 0.66 %).
    for (v, n_p) in [(256.0, 4.0), (512.0, 32.0), (1024.0, 256.0)] {
        let edge = max_volume_edge(n_p, 30.0, T_M_SECONDS);
        assert!(edge < v && edge > 0.993 * v, "V={v} N_p={n_p}: {edge}");
        assert!(!frame_rate_feasible(v, 30.0, n_p, T_M_SECONDS));
        assert!(frame_rate_feasible(v, 29.8, n_p, T_M_SECONDS));
        let n_s = samples_per_pipeline_per_second(v, 30.0, n_p);
        assert!((n_s * T_M_SECONDS - 1.0066).abs() < 1e-4);
        // Twice the pipelines do reach 30 Hz.
        assert!(frame_rate_feasible(v, 30.0, 2.0 * n_p, T_M_SECONDS));
    }
    // 255^3 fits 4 pipelines at 30 Hz.
    assert!(frame_rate_feasible(255.0, 30.0, 4.0, T_M_SECONDS));
}

#[test]
fn eq11_boundary() {
    // At the Eq. 12 edge N_s T_m = 1 exactly: feasible; 0.1 % more is not.
    for n_p in PIPELINES {
        for n_f in FRAME_RATES {
            let (n_p, n_f) = (n_p as f64, n_f as f64);
            let edge = max_volume_edge(n_p, n_f, T_M_SECONDS);
            assert!(frame_rate_feasible(edge, n_f, n_p, T_M_SECONDS));
            assert!(!frame_rate_feasible(edge * 1.001, n_f, n_p, T_M_SECONDS));
        }
    }
    // An exact case: 100^3 on one pipeline of 1 us at 1 Hz is 10^6 samples, 1 s.
    assert!(frame_rate_feasible(100.0, 1.0, 1.0, 1e-6));
    assert!(!frame_rate_feasible(101.0, 1.0, 1.0, 1e-6));
}

#[test]
fn eq10_samples_per_pipeline() {
    assert_eq!(samples_per_pipeline_per_second(8.0, 10.0, 4.0), 1280.0);
}

#[test]
fn frame_time_from_cycles() {
    // 256^3 / 4 cycles of 8 ns: 33.55 ms, 29.8 Hz.
    let cycles = 256u64.pow(3) / 4;
    assert!((frame_time_seconds(cycles, T_M_SECONDS) - 0.033554432).abs() < 1e-12);
    assert!((frame_rate_from_cycles(cycles, T_M_SECONDS) - 29.802322).abs() < 1e-5);
    assert!(frame_rate_from_cycles(0, T_M_SECONDS).is_infinite());
}
