//! Which inner loops run (`--simd`), and how `auto` picks them: by measuring, on this CPU,
//! the lane types it has, because the fastest differs between CPUs (gathers, masked stores
//! and 512-bit instructions cost very differently on Intel's and AMD's cores). Every lane
//! type gives the same bits, so the choice changes only the time.

use std::sync::OnceLock;
use std::time::Instant;

use super::{Lanes, Liveness, RowUse, Segments};
use crate::datapath::arith::{FloatArith, WeightRow};
use crate::datapath::classify::{Classifier, SubSteps};
use crate::datapath::kernel::MAX_TAPS;
use crate::engine::shearwarp::layout::CHUNK;

/// The inner loops of the `f32` datapath (`--simd`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum LaneChoice {
    /// The fastest vector lanes this CPU has, measured once per process (`fastest`).
    #[default]
    Auto,
    /// The portable scalar loops, lane by lane through the arithmetic (`off`).
    Scalar,
    /// The vector kernels on eight AVX2 lanes.
    Avx2,
    /// The vector kernels on sixteen AVX-512 lanes.
    Avx512,
    /// The vector kernels on sixteen lanes of plain Rust arrays (any machine).
    Portable,
}

impl LaneChoice {
    /// `auto` (or `on`), `off`, `avx2`, `avx512` or `portable`.
    pub fn parse(text: &str) -> crate::Result<LaneChoice> {
        match text.to_ascii_lowercase().as_str() {
            "auto" | "on" => Ok(LaneChoice::Auto),
            "off" | "scalar" => Ok(LaneChoice::Scalar),
            "avx2" => Ok(LaneChoice::Avx2),
            "avx512" => Ok(LaneChoice::Avx512),
            "portable" => Ok(LaneChoice::Portable),
            _ => Err(crate::Error::InvalidSetting(format!(
                "--simd {text:?}: say auto, off, avx2, avx512 or portable"
            ))),
        }
    }

    /// The name [`LaneChoice::parse`] reads.
    pub fn name(self) -> &'static str {
        match self {
            LaneChoice::Auto => "auto",
            LaneChoice::Scalar => "off",
            LaneChoice::Avx2 => "avx2",
            LaneChoice::Avx512 => "avx512",
            LaneChoice::Portable => "portable",
        }
    }

    /// True when this CPU runs these lanes.
    pub fn available(self) -> bool {
        match self {
            LaneChoice::Avx2 => super::avx2().is_some(),
            LaneChoice::Avx512 => super::avx512().is_some(),
            _ => true,
        }
    }

    /// The lanes to run: `Auto` resolved (`fastest`), the others as they are.
    pub fn resolve(self) -> LaneChoice {
        match self {
            LaneChoice::Auto => fastest(),
            other => other,
        }
    }

    /// An error naming the flag when this CPU lacks these lanes.
    pub fn check(self) -> crate::Result<()> {
        if self.available() {
            return Ok(());
        }
        Err(crate::Error::InvalidSetting(format!(
            "--simd {}: this CPU lacks those instructions; give --simd auto (the fastest lanes \
             it has), portable or off (the image is the same bits with every one)",
            self.name()
        )))
    }
}

/// The fastest vector lanes of this CPU: where it has more than one kind, each runs the same
/// short synthetic workload (a row's partial sums and compositing with sub-steps, a few
/// milliseconds) in alternating rounds, and the least time wins; `SAMPAR_SIMD` (a
/// [`LaneChoice`] name) overrides the measurement. Measured once per process.
pub fn fastest() -> LaneChoice {
    static CHOICE: OnceLock<LaneChoice> = OnceLock::new();
    *CHOICE.get_or_init(|| {
        if let Some(forced) = std::env::var("SAMPAR_SIMD")
            .ok()
            .and_then(|s| LaneChoice::parse(&s).ok())
            .filter(|c| *c != LaneChoice::Auto && c.available())
        {
            return forced;
        }
        let candidates: Vec<LaneChoice> = [LaneChoice::Avx512, LaneChoice::Avx2]
            .into_iter()
            .filter(|c| c.available())
            .collect();
        match candidates.len() {
            0 => LaneChoice::Portable,
            1 => candidates[0],
            _ => measure(&candidates),
        }
    })
}

/// The candidate with the least time over alternating rounds of [`workload`].
fn measure(candidates: &[LaneChoice]) -> LaneChoice {
    let mut best = vec![f64::INFINITY; candidates.len()];
    for _ in 0..5 {
        for (c, choice) in candidates.iter().enumerate() {
            let start = Instant::now();
            let ran = match choice {
                #[cfg(target_arch = "x86_64")]
                LaneChoice::Avx2 => super::avx2().map(|l| workload(&l)),
                #[cfg(target_arch = "x86_64")]
                LaneChoice::Avx512 => super::avx512().map(|l| workload(&l)),
                _ => None,
            };
            if ran.is_some() {
                best[c] = best[c].min(start.elapsed().as_secs_f64());
            }
        }
    }
    let at = (0..candidates.len())
        .min_by(|&a, &b| best[a].total_cmp(&best[b]))
        .unwrap_or(0);
    candidates[at]
}

/// A short run of the kernels the frames spend their time in: the partial sums of a row of
/// 256 columns over two tap rows, and its compositing with two values between slices, 64
/// times over. Returns a checksum so that nothing is optimised away.
fn workload<L: Lanes<FloatArith>>(lanes: &L) -> f32 {
    const SPAN: usize = 256;
    let arith = FloatArith;
    let tf = crate::datapath::transfer::TransferFunction::new(
        vec![
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [60.0, 0.0, 0.0, 0.0, 0.0],
            [120.0, 0.9, 0.6, 0.4, 0.05],
            [255.0, 1.0, 1.0, 1.0, 0.3],
        ],
        1.0,
    )
    .expect("a transfer function");
    let classifier = Classifier::new(&tf, (0.0, 255.0), 0.0);
    let steps = SubSteps::new(3);
    let row_len = SPAN / 2 + 2 * crate::engine::shearwarp::layout::ROW_PAD + 32;
    let rows: Vec<Vec<f32>> = (0..2)
        .map(|m| {
            (0..row_len)
                .map(|i| ((i * 37 + m * 11) % 256) as f32)
                .collect()
        })
        .collect();
    let idx: Vec<i32> = (0..SPAN).map(|c| (c / 2) as i32 + 1).collect();
    let chunk_idx: Vec<(i32, i32)> = idx.chunks(CHUNK).map(|c| (c[0], c[CHUNK - 1])).collect();
    let w: Vec<f32> = (0..2 * SPAN)
        .map(|i| if i < SPAN { 0.75 } else { 0.25 })
        .collect();
    let wj = WeightRow {
        w: [0.5; MAX_TAPS],
        len: 2,
    };
    let refs: Vec<&[f32]> = rows.iter().map(|r| r.as_slice()).collect();
    let taps = super::RowTaps {
        rows: &refs,
        m: 2,
        idx: &idx,
        chunk_idx: &chunk_idx,
        w: &w,
        stride: SPAN,
        wj: &wj,
    };
    let uses = RowUse {
        segments: true,
        gradients: false,
        projection: false,
    };
    let mut row = lanes.new_row(&arith, SPAN, uses);
    let mut plane = vec![0f32; SPAN];
    let r = vec![0.01f32; SPAN];
    let words = SPAN.div_ceil(64);
    let chunk_words = (SPAN / CHUNK).div_ceil(64);
    let wk = WeightRow {
        w: [1.0; MAX_TAPS],
        len: 1,
    };
    let mut sum = 0.0;
    for k in 0..64u32 {
        let mut chunks = vec![!0u64 >> (64 - SPAN / CHUNK); chunk_words];
        lanes.partials_row(&arith, &taps, &mut chunks, &mut plane);
        let work = vec![!0u64 >> (64 - SPAN / CHUNK); chunk_words];
        let mut live = vec![!0u64; words];
        let mut live_chunks = vec![!0u64; chunk_words];
        let mut opaque_at = vec![u32::MAX; SPAN];
        let liveness = Liveness {
            live: &mut live,
            chunks: &mut live_chunks,
            opaque_at: &mut opaque_at,
            k,
        };
        let (composited, _) = lanes.composite_row(
            &arith,
            &mut row,
            &[&plane],
            &wk,
            &classifier,
            &r,
            (0, SPAN - 1),
            &work,
            Some(Segments {
                steps: &steps,
                r: &r,
            }),
            liveness,
        );
        sum += composited as f32 + plane[k as usize];
    }
    sum + lanes.rgba(&arith, &row, 7)[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every name parses back to its choice, `on` and `scalar` are aliases, and an unknown
    /// name is refused with the names that work.
    #[test]
    fn lane_choices_parse_by_name() {
        for c in [
            LaneChoice::Auto,
            LaneChoice::Scalar,
            LaneChoice::Avx2,
            LaneChoice::Avx512,
            LaneChoice::Portable,
        ] {
            assert_eq!(LaneChoice::parse(c.name()).unwrap(), c);
        }
        assert_eq!(LaneChoice::parse("on").unwrap(), LaneChoice::Auto);
        assert_eq!(LaneChoice::parse("scalar").unwrap(), LaneChoice::Scalar);
        let e = LaneChoice::parse("sse9").unwrap_err().to_string();
        assert!(e.contains("auto, off, avx2, avx512 or portable"), "{e}");
    }

    /// `auto` resolves to lanes this CPU has, never to itself or to the scalar loops.
    #[test]
    fn auto_resolves_to_vector_lanes_the_cpu_has() {
        let c = LaneChoice::Auto.resolve();
        assert!(c.available(), "{c:?}");
        assert!(!matches!(c, LaneChoice::Auto | LaneChoice::Scalar), "{c:?}");
        // The workload runs on every lane type the CPU has and gives the same checksum.
        let portable = workload(&super::super::portable());
        assert_eq!(workload(&super::super::Scalar), portable);
        #[cfg(target_arch = "x86_64")]
        {
            if let Some(l) = super::super::avx2() {
                assert_eq!(workload(&l), portable);
            } else {
                println!("skipped: the AVX2 workload (this CPU has no AVX2)");
            }
            if let Some(l) = super::super::avx512() {
                assert_eq!(workload(&l), portable);
            } else {
                println!("skipped: the AVX-512 workload (this CPU has no AVX-512)");
            }
        }
    }
}
