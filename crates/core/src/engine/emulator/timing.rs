//! Timing model of the architecture (paper §5.2, Eq. 10-12, Table 3, Fig. 9).
//!
//! Every stage is pipelined, so the pipeline cycle equals the memory access time `T_m` and each
//! pipeline produces one sample per cycle: the frame rate is bounded by how many voxels each
//! pipeline must read per second.
//!
//! ## Rounding and the headline claims
//!
//! Table 3 rounds Eq. 12 to the nearest integer (e.g. `cbrt(4 / (30 * 8 ns)) = 255.4 -> 255`,
//! `cbrt(2 / (20 * 8 ns)) = 232.08 -> 232`). The paper's headline "256^3 at 30 Hz with 4
//! pipelines" is therefore approximate: Eq. 11 gives `N_s T_m = 1.0066` for `V = 256`, so 4
//! pipelines reach 29.80 Hz, not 30. Likewise 512^3 with 32 pipelines (max edge 510.9, 29.80 Hz)
//! and 1024^3 with 256 (max edge 1021.8, 29.80 Hz). Each claim holds within 0.7 % of the edge.

/// The memory access time (pipeline cycle) of the paper: 8 ns, a 125 MHz SDRAM.
pub const T_M_SECONDS: f64 = 8e-9;

/// Samples each pipeline computes per second (Eq. 10): `N_s = V^3 N_f / N_p`.
pub fn samples_per_pipeline_per_second(v: f64, n_f: f64, n_p: f64) -> f64 {
    v * v * v * n_f / n_p
}

/// Whether `N_f` frames per second of a `V^3` volume fit in `N_p` pipelines of cycle `t_m`
/// (Eq. 11): `N_s T_m <= 1`.
///
/// A relative tolerance of `1e-12` absorbs floating-point rounding, so that the exact boundary
/// (e.g. `V` = [`max_volume_edge`]) counts as feasible.
pub fn frame_rate_feasible(v: f64, n_f: f64, n_p: f64, t_m: f64) -> bool {
    samples_per_pipeline_per_second(v, n_f, n_p) * t_m <= 1.0 + 1e-12
}

/// The largest volume edge `V` for `N_p` pipelines at `N_f` frames per second (Eq. 12):
/// `V = cbrt(N_p / (N_f T_m))`, not rounded.
pub fn max_volume_edge(n_p: f64, n_f: f64, t_m: f64) -> f64 {
    (n_p / (n_f * t_m)).cbrt()
}

/// Table 3: one row per frame rate, one column per pipeline count, each entry Eq. 12 rounded to
/// the nearest integer (as the paper's table is).
pub fn table3(frame_rates: &[u32], pipelines: &[u32], t_m: f64) -> Vec<Vec<u64>> {
    frame_rates
        .iter()
        .map(|&n_f| {
            pipelines
                .iter()
                .map(|&n_p| max_volume_edge(n_p as f64, n_f as f64, t_m).round() as u64)
                .collect()
        })
        .collect()
}

/// Table 3 as a plain-text (Markdown) table in the layout of the paper's Table 3:
/// a header `N_f \ N_p`, then one row per frame rate.
pub fn format_table3(frame_rates: &[u32], pipelines: &[u32], t_m: f64) -> String {
    let table = table3(frame_rates, pipelines, t_m);
    let mut out = String::from("| N_f \\ N_p |");
    for n_p in pipelines {
        out += &format!(" {n_p} |");
    }
    out += "\n| --- |";
    out += &" --- |".repeat(pipelines.len());
    out.push('\n');
    for (n_f, row) in frame_rates.iter().zip(&table) {
        out += &format!("| {n_f} |");
        for v in row {
            out += &format!(" {v} |");
        }
        out.push('\n');
    }
    out
}

/// Time of a frame of `cycles` pipeline cycles of `t_m` seconds each.
pub fn frame_time_seconds(cycles: u64, t_m: f64) -> f64 {
    cycles as f64 * t_m
}

/// Frames per second for a frame of `cycles` pipeline cycles of `t_m` seconds each (infinite for
/// zero cycles).
pub fn frame_rate_from_cycles(cycles: u64, t_m: f64) -> f64 {
    1.0 / frame_time_seconds(cycles, t_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq10_example() {
        // 256^3 at 30 Hz on 4 pipelines: 125.8 M samples per pipeline per second.
        let n_s = samples_per_pipeline_per_second(256.0, 30.0, 4.0);
        assert_eq!(n_s, 256.0f64.powi(3) * 7.5);
    }
}
