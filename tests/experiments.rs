//! `sampar-cli paper --quick`: the Fig. 10 experiments, their files, their error table and the
//! anti-aliasing claim; and the image metrics on known images.

use std::path::PathBuf;

use sampar::lab::experiments::{self, PaperConfig};
use sampar::metrics::{max_abs_error, psnr, rmse};
use sampar::output::Image;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sampar-paper-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The PSNR floor of each image, in dB, at the quick sizes.
///
/// Each floor sits above what a blank (transparent) image scores against the same reference, and
/// every image must also beat the blank one by 3 dB (both checked in
/// `library_run_agrees_with_its_tables`), so an image passes only when it shows the right thing
/// in the right place; each floor is below the errors that sampling and filtering legitimately
/// cause:
///
/// - (a) the flat opaque cube: all error sits on the silhouette, where shear-warp's slices step;
///   20 dB is an RMSE of 0.1.
/// - (b, c) the opaque checker, two colours 0.8 apart per channel: nearest without mip levels
///   aliases by design (about 13 dB), and the box filter blurs the checker to its mean; 10 dB.
/// - (d, e) the 64^3 phantom's metal edges are HU steps of 2500, which shear-warp's discrete
///   slices render with visible staircases at this small size (about 18 dB; the 256^3 run scores
///   about 25 dB), and the translucent phantom leaves much of the image dark (blank: ~14 dB); 16 dB.
/// - (f) ray caster against ray caster, differing only by step and mip levels: 30 dB.
fn floor_db(id: char) -> f64 {
    match id {
        'a' => 20.0,
        'b' | 'c' => 10.0,
        'd' | 'e' => 16.0,
        _ => 30.0,
    }
}

#[test]
fn quick_paper_run_writes_every_file_and_the_claim_holds() {
    let dir = temp_dir("quick");
    let out = dir.to_str().unwrap().to_string();
    sampar_cli::run(["sampar-cli", "paper", "--out", &out, "--quick"]).unwrap();
    // Every image, its PNG preview and its reference preview.
    for id in 'a'..='f' {
        for suffix in [".exr", ".png", "-ref.png"] {
            let p = dir.join(format!("fig10{id}{suffix}"));
            assert!(p.is_file(), "{} missing", p.display());
        }
        let image = Image::read_exr(&dir.join(format!("fig10{id}.exr"))).unwrap();
        assert_eq!((image.width(), image.height()), (96, 96));
    }
    // The markdown table: six rows and the margin sentence.
    let md = std::fs::read_to_string(dir.join("table.md")).unwrap();
    let rows = md.lines().filter(|l| l.starts_with("| (")).count();
    assert_eq!(rows, 6, "table.md:\n{md}");
    assert!(md.contains("the claim holds"), "table.md:\n{md}");
    // The CSV: a header and six rows, every PSNR finite and above its floor.
    let csv = std::fs::read_to_string(dir.join("table.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 7, "table.csv:\n{csv}");
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (c_id, c_psnr) = (col("image"), col("psnr_db"));
    let mut by_id = std::collections::BTreeMap::new();
    for line in &lines[1..] {
        let f: Vec<&str> = line.split(',').collect();
        let id = f[c_id].chars().next().unwrap();
        let p: f64 = f[c_psnr].parse().unwrap();
        assert!(p.is_finite(), "({id}) PSNR {p}");
        assert!(
            p > floor_db(id),
            "({id}) PSNR {p} dB below {} dB",
            floor_db(id)
        );
        by_id.insert(id, p);
    }
    assert_eq!(by_id.keys().collect::<String>(), "abcdef");
    // The anti-aliasing claim: the box filter on mip levels is closer to the reference.
    let margin = by_id[&'c'] - by_id[&'b'];
    assert!(margin > 0.5, "(c) - (b) = {margin} dB");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn library_run_agrees_with_its_tables() {
    let report = experiments::run(&PaperConfig::quick(), &|_| {}).unwrap();
    assert_eq!(report.outcomes.len(), 6);
    let margin = report.aliasing_margin_db().unwrap();
    assert!(margin > 0.5, "margin {margin}");
    for o in &report.outcomes {
        // The stored errors are the metrics of the stored images.
        assert_eq!(o.psnr, psnr(&o.image, &o.reference).unwrap());
        assert!(o.rmse > 0.0 && o.max_abs_error >= o.rmse);
    }
    // (f) takes about 258/256 samples per edge voxel along the centre ray.
    let f = report.get('f').unwrap();
    assert!(f.settings.raycast.mip && f.settings.raycast.step > 0.0);
    assert_eq!(
        report.get('b').unwrap().camera,
        report.get('c').unwrap().camera
    );
    assert!(experiments::table_csv(&report).lines().count() == 7);
    // The floors separate real images from broken ones: a blank image is far below them.
    for o in &report.outcomes {
        let blank = Image::new(o.reference.width(), o.reference.height());
        let p = psnr(&blank, &o.reference).unwrap();
        let id = o.experiment.id;
        assert!(p < floor_db(id), "({id}) a blank image scores {p} dB");
        assert!(
            o.psnr > p + 3.0,
            "({id}) {} dB, barely above blank {p} dB",
            o.psnr
        );
    }
}

#[test]
fn metrics_on_known_images() {
    let a = Image::from_pixels(2, 1, vec![[0.0; 4], [0.5, 0.5, 0.5, 1.0]]);
    assert_eq!(psnr(&a, &a).unwrap(), f64::INFINITY);
    assert_eq!(rmse(&a, &a).unwrap(), 0.0);
    assert_eq!(max_abs_error(&a, &a).unwrap(), 0.0);
    // One channel off by 0.5 out of 8: MSE = 0.25 / 8, PSNR = 10 log10(32).
    let mut b = a.clone();
    b.pixels_mut()[1][3] = 0.5;
    let mse: f64 = 0.25 / 8.0;
    assert!((rmse(&b, &a).unwrap() - mse.sqrt()).abs() < 1e-12);
    assert!((psnr(&b, &a).unwrap() - 10.0 * 32f64.log10()).abs() < 1e-9);
    assert_eq!(max_abs_error(&b, &a).unwrap(), 0.5);
    // Different sizes are refused, not compared.
    let c = Image::new(1, 2);
    assert!(psnr(&a, &c).is_err() && rmse(&a, &c).is_err() && max_abs_error(&a, &c).is_err());
}
