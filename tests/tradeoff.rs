//! `sampar-cli tradeoff`: the quick run's files, the Pareto flags, and the reference being the
//! most accurate of all.

use std::sync::Arc;

use sampar::data::procedural::Scene;
use sampar::datapath::transfer::TransferFunction;
use sampar::geometry::camera::Camera;
use sampar::lab::tradeoff::{self, median, pareto_front, CSV_HEADER};
use sampar::render::Engine;
use sampar::Pyramid;
use sampar_cli::run;

use crate::common::TempDir;

fn args(list: &[&str]) -> Vec<String> {
    std::iter::once("sampar-cli")
        .chain(list.iter().copied())
        .map(String::from)
        .collect()
}

#[test]
fn quick_run_writes_csv_png_and_svg() {
    let dir = TempDir::new("tradeoff-quick");
    let out = dir.path("out");
    let out_s = out.to_string_lossy().into_owned();
    run(args(&[
        "tradeoff",
        "--quick",
        "--scene-size",
        "32",
        "--quiet",
        "--out",
        &out_s,
    ]))
    .unwrap();
    // The CSV: the header, then one row per configuration of the quick grid, in order.
    let csv = std::fs::read_to_string(out.join("tradeoff.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], CSV_HEADER);
    assert_eq!(
        lines[0],
        "engine,kernel,mip,step,spp,pipelines,median_seconds,psnr_db,rmse,max_error,pareto,arith,base_scale,preintegrate,shade"
    );
    let grid = tradeoff::grid(true, None);
    assert_eq!(lines.len(), 1 + grid.len(), "{csv}");
    let expected_starts = [
        "shearwarp,nearest,on,,,,",
        "shearwarp,lagrange3,on,,,,",
        "emulator,lagrange2,on,,,4,",
        "raycast,trilinear,off,2,1,,",
        "raycast,trilinear,off,1,1,,",
    ];
    let mut on_front = 0;
    for (line, start) in lines[1..].iter().zip(expected_starts) {
        assert!(line.starts_with(start), "{line} should start with {start}");
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), 15, "{line}");
        assert_eq!(fields[14], "off", "{line}");
        let seconds: f64 = fields[6].parse().unwrap();
        let psnr: f64 = fields[7].parse().unwrap();
        let rmse: f64 = fields[8].parse().unwrap();
        let max_error: f64 = fields[9].parse().unwrap();
        assert!(seconds > 0.0 && seconds.is_finite(), "{line}");
        assert!(psnr.is_finite() && psnr > 10.0, "{line}");
        assert!(rmse > 0.0 && rmse <= max_error, "{line}");
        match fields[10] {
            "true" => on_front += 1,
            "false" => {}
            other => panic!("pareto field {other}"),
        }
    }
    // The fastest configuration is never dominated.
    assert!(on_front >= 1);
    // The PNG and the SVG.
    let png = std::fs::read(out.join("tradeoff.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(png.len() < 200_000, "{} bytes", png.len());
    let svg = std::fs::read_to_string(out.join("tradeoff.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(80)]);
    assert!(svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("Pareto front") && svg.contains("RMSE"));
    // Nothing else (no temporary files left behind).
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["tradeoff.csv", "tradeoff.png", "tradeoff.svg"]);
}

#[test]
fn runs_zero_is_refused() {
    let dir = TempDir::new("tradeoff-runs0");
    let out = dir.path("out").to_string_lossy().into_owned();
    let err = run(args(&[
        "tradeoff",
        "--quick",
        "--scene-size",
        "16",
        "--runs",
        "0",
        "--out",
        &out,
    ]))
    .unwrap_err();
    assert_eq!(err.exit_code(), 2);
    assert!(err.to_string().contains("--runs 0"), "{err}");
}

#[test]
fn pareto_flags_on_hand_made_points() {
    // (time, error): lower is better on both.
    let points = [
        (1.0, 10.0), // fastest: on the front
        (2.0, 5.0),  // on
        (3.0, 6.0),  // dominated by (2, 5)
        (4.0, 1.0),  // on
        (5.0, 1.0),  // as accurate as (4, 1), slower: not strictly beaten on error, so on
        (2.0, 7.0),  // as fast as (2, 5) but worse: (1, 10) is faster but worse; on
        (6.0, 0.5),  // most accurate: on
        (7.0, 2.0),  // dominated by (4, 1)
        (f64::NAN, 0.1),
    ];
    let flags = pareto_front(&points);
    assert_eq!(
        flags,
        [true, true, false, true, true, true, true, false, false]
    );
    // A point beaten on only one coordinate stays; beaten on both, it goes.
    assert_eq!(pareto_front(&[(1.0, 2.0), (2.0, 1.0)]), [true, true]);
    assert_eq!(pareto_front(&[(1.0, 1.0), (2.0, 2.0)]), [true, false]);
    assert_eq!(pareto_front(&[(1.0, 1.0), (1.0, 1.0)]), [true, true]);
    assert!(pareto_front(&[]).is_empty());
}

#[test]
fn median_of_runs() {
    assert_eq!(median(&[0.3, 0.1, 0.2]), 0.2);
    assert_eq!(median(&[0.4, 0.1, 0.3, 0.2]), 0.25);
    assert_eq!(median(&[7.0]), 7.0);
}

#[test]
fn the_reference_beats_or_equals_every_configuration() {
    let volume = Scene::Blobs.generate([24, 24, 24]).unwrap();
    let camera = Camera::framing(&volume, None, false, 30.0, 40, 40).unwrap();
    let tf = TransferFunction::preset("blobs").unwrap();
    let pyramid = Pyramid::new(Arc::new(volume));
    let reference = tradeoff::reference_settings(true, Some(2));
    // The quick grid, and the reference itself measured as one more configuration (rendered
    // with another thread count: the image must not depend on it).
    let mut configs = tradeoff::grid(true, Some(2));
    let mut itself = reference;
    itself.threads = Some(1);
    configs.push(itself);
    let report = tradeoff::run(&pyramid, &camera, &tf, &configs, &reference, 1, &|_| {}).unwrap();
    assert_eq!(report.rows.len(), configs.len());
    let own = report.rows.last().unwrap();
    assert_eq!(own.rmse, 0.0);
    assert_eq!(own.max_error, 0.0);
    assert_eq!(own.psnr_db, f64::INFINITY);
    // Nothing is more accurate than the reference, so it is on the front.
    assert!(own.pareto);
    for r in &report.rows[..report.rows.len() - 1] {
        assert!(r.rmse >= own.rmse, "{}", tradeoff::label(&r.settings));
        assert!(r.psnr_db <= own.psnr_db);
        assert!(
            r.rmse > 0.0,
            "{} equals the reference",
            tradeoff::label(&r.settings)
        );
    }
    // The emulator computes the shear-warp engine's bits, so its errors are those of the same
    // kernel and mip on the shear-warp engine (lagrange2 is not in the quick grid: render it).
    let emu = report
        .rows
        .iter()
        .find(|r| r.settings.engine == Engine::Emulator)
        .unwrap();
    let mut sw = emu.settings;
    sw.engine = Engine::ShearWarp;
    let again = tradeoff::run(&pyramid, &camera, &tf, &[sw], &reference, 1, &|_| {}).unwrap();
    assert_eq!(again.rows[0].rmse, emu.rmse);
    assert_eq!(again.rows[0].max_error, emu.max_error);
}

#[test]
fn flags_that_change_every_row_are_refused_not_ignored() {
    for (flag, value) in [
        ("--mode", "mip"),
        ("--crop", "0,5,0,5,0,5"),
        ("--preintegrate", "2"),
        ("--base-scale", "2"),
    ] {
        crate::common::fails(
            &["tradeoff", "--quick", "--scene-size", "8", flag, value],
            &[flag, "does not apply to tradeoff", &format!("drop {flag}")],
        );
    }
}

#[test]
fn shaded_tradeoff_lights_every_row_and_its_reference() {
    let dir = TempDir::new("tradeoff-shaded");
    let out = dir.path("out");
    let out_s = out.to_string_lossy().into_owned();
    run(args(&[
        "tradeoff",
        "--quick",
        "--scene-size",
        "24",
        "--size",
        "32,32",
        "--quiet",
        "--shade",
        "on",
        "--out",
        &out_s,
    ]))
    .unwrap();
    let csv = std::fs::read_to_string(out.join("tradeoff.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    // The quick grid without the emulator (it does not shade), every row lit.
    assert_eq!(rows.len(), tradeoff::grid(true, None).len() - 1, "{csv}");
    for line in &rows {
        assert!(!line.starts_with("emulator"), "{line}");
        assert!(line.ends_with(",on"), "{line}");
        let db: f64 = line.split(',').nth(7).unwrap().parse().unwrap();
        assert!(db > 20.0, "{line}: against a shaded reference");
    }
}
