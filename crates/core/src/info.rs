//! What `sampar-cli info` (and the Python binding's `Volume.info()`) says of a volume: dims,
//! type, spacing, extent, orientation, value range, quantiles and a histogram.

use crate::data::volume::Volume;

/// The text `sampar-cli info` prints.
pub fn describe(v: &Volume) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let [nx, ny, nz] = v.dims();
    let [sx, sy, sz] = v.spacing();
    let (lo, hi) = v.value_range();
    let hist = v.histogram(16);
    let _ = writeln!(s, "dims      {nx} x {ny} x {nz} ({} voxels)", v.len());
    let _ = writeln!(s, "type      {}", v.voxel_type());
    let _ = writeln!(s, "spacing   {sx} x {sy} x {sz}");
    match v.orientation() {
        Some(o) => {
            let (centre, _) = crate::geometry::camera::bounding_sphere(v);
            let world = |p: glam::DVec3| {
                let p = o.world_from_native_point(p);
                format!("({:.3}, {:.3}, {:.3})", p.x, p.y, p.z)
            };
            let _ = writeln!(
                s,
                "extent    {:?} (box of voxel centres, along the voxel axes)",
                v.extent()
            );
            let _ = writeln!(
                s,
                "orientation {}: voxel axes point {}{}; voxel 0,0,0 at {}, centre at {}{}",
                o.source(),
                o.axis_codes(),
                if o.is_anatomical() { " (RAS+ mm)" } else { "" },
                world(glam::DVec3::ZERO),
                world(centre),
                if o.signed_permutation().is_some() {
                    ""
                } else {
                    ", oblique"
                }
            );
        }
        None => {
            let _ = writeln!(s, "extent    {:?} (world box of voxel centres)", v.extent());
            let _ = writeln!(s, "orientation none: world = index x spacing");
        }
    }
    let _ = writeln!(s, "range     {lo} .. {hi}");
    let full = v.histogram(256);
    let _ = writeln!(
        s,
        "quantiles 1%: {:.6}  50%: {:.6}  99%: {:.6}; Otsu threshold {:.6}",
        full.quantile(0.01),
        full.quantile(0.5),
        full.quantile(0.99),
        full.otsu_threshold()
    );
    let _ = writeln!(s, "histogram (16 bins, log scale):");
    let max = hist.counts.iter().cloned().max().unwrap_or(1).max(1) as f64;
    for (b, &c) in hist.counts.iter().enumerate() {
        let bar = if c == 0 {
            0
        } else {
            (1.0 + 39.0 * (c as f64).ln_1p() / max.ln_1p()) as usize
        };
        let _ = writeln!(
            s,
            "  {:>14.4} {:>12} {}",
            hist.bin_start(b),
            c,
            "#".repeat(bar)
        );
    }
    s
}
