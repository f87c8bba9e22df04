//! # sampar-lab
//!
//! The measuring side of sampar: what the project reports about its engines rather than what
//! renders. Each module renders with `sampar-core` and compares against the f64 ray caster by
//! the metrics of `sampar_core::metrics`:
//!
//! - [`tradeoff`]: every knob's cost and error on one scene, its CSV table and its plot
//!   (`sampar-cli tradeoff`);
//! - [`experiments`]: the paper's Fig. 10 on procedural stand-ins (`sampar-cli paper`);
//! - [`fixedpoint`]: the fixed-point datapath's error as its widths shrink (`sampar-cli bits`).
//!
//! ```no_run
//! use sampar_lab::experiments::{self, PaperConfig};
//!
//! let report = experiments::run(&PaperConfig::quick(), &|line| eprintln!("{line}"))?;
//! print!("{}", experiments::table_markdown(&report));
//! # Ok::<(), sampar_core::Error>(())
//! ```

#![deny(missing_docs)]

pub mod experiments;
pub mod fixedpoint;
mod plot;
pub mod tradeoff;

/// `on` or `off`, as the flags and the tables write a switch.
pub(crate) fn on_off(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}
