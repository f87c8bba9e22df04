//! The emulator moves every value through its delays and counts what it measures.
//!
//! Controls that fail when what they guard is faked (a mis-sized or bypassed delay, a lane that
//! reads past its neighbour), and the fill latency, cycle counts, FIFO occupancy and the
//! i-stage's registers checked against derivations made here from the paper's read schedule
//! (Table 1, Fig. 7, Table 2), not read back from the emulator.
//!
//! The tests of this part that need the core's internals are unit tests of the core:
//! `crates/core/src/render/tests/emulator_controls.rs`.

use sampar::engine::emulator::trace::{trace, TraceSettings};
use sampar::Kernel;

#[test]
fn trace_follows_the_read_schedule_with_folding() {
    // Each register of the trace against the schedule: lane p reads position
    // c N_p + ((p - r) mod N_p) of row r at fold c (Table 1's skew), and at the start of cycle
    // u its W_l-c holds the window read at u - 1 - folding - l with taps l' <= l at positions
    // w + l' (Table 1 with Fig. 7's folding delay).
    for (v, n_p, kernel) in [
        (4usize, 4usize, Kernel::Lagrange3),
        (8, 4, Kernel::Lagrange3),
        (16, 4, Kernel::Lagrange2),
        (12, 3, Kernel::Lagrange3),
        (8, 2, Kernel::Lagrange3),
    ] {
        let steps = trace(&TraceSettings {
            pipelines: n_p,
            size: v,
            kernel,
            slices: 2,
        })
        .unwrap();
        let m = kernel.taps();
        let fold = v / n_p;
        let folding = if fold > 1 { 1 } else { 0 };
        let reads = 2 * v * fold;
        let decode = |tau: usize| (tau / (v * fold), tau / fold % v, tau % fold);
        let position = |p: usize, r: usize, c: usize| c * n_p + (p + n_p - r % n_p) % n_p;
        let mut checked = 0;
        for step in &steps {
            let u = step.time - 1;
            for (p, lane) in step.lanes.iter().enumerate() {
                if u < reads {
                    let (s, r, c) = decode(u);
                    assert_eq!(lane.w0_d, Some([position(p, r, c), r, s]));
                }
                for l in 0..m {
                    let Some(tau) = u.checked_sub(1 + folding + l).filter(|&t| t < reads) else {
                        assert_eq!(lane.stages[l], None, "V={v} t={} p={p} l={l}", step.time);
                        continue;
                    };
                    let (s, r, c) = decode(tau);
                    let w = position(p, r, c);
                    if w + l >= v {
                        continue; // the raw ring wraps round the row (Table 1's pipe 3)
                    }
                    let want: Vec<_> = (0..m).map(|q| (q <= l).then_some([w + q, r, s])).collect();
                    assert_eq!(
                        lane.stages[l].as_ref(),
                        Some(&want),
                        "V={v} N_p={n_p} time {} pipe {p} W{l}-c",
                        step.time
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > reads, "V={v}: {checked} registers checked");
    }
}
