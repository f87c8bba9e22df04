//! Transfer-function evaluation, presets, and refusal of bad functions.

use sampar::datapath::transfer::{opacity_for_length, TransferFunction};
use sampar::Error;

fn tf() -> TransferFunction {
    TransferFunction::from_json(
        r#"{"points": [[0, 0, 0, 0, 0], [10, 1, 0.5, 0, 0.5], [10, 0, 1, 0, 1], [20, 0, 0, 1, 0.2]], "unit": 2.0}"#,
    )
    .unwrap()
}

#[test]
fn interpolates_linearly_and_clamps() {
    let tf = tf();
    assert_eq!(tf.evaluate(-5.0), [0.0, 0.0, 0.0, 0.0]);
    assert_eq!(tf.evaluate(5.0), [0.5, 0.25, 0.0, 0.25]);
    assert_eq!(tf.evaluate(15.0), [0.0, 0.5, 0.5, 0.6]);
    assert_eq!(tf.evaluate(99.0), [0.0, 0.0, 1.0, 0.2]);
    assert_eq!(tf.unit(), 2.0);
}

#[test]
fn a_step_is_right_continuous() {
    let tf = tf();
    assert_eq!(tf.evaluate(10.0), [0.0, 1.0, 0.0, 1.0]);
    let below = tf.evaluate(10.0 - 1e-9);
    assert!((below[0] - 1.0).abs() < 1e-9 && (below[3] - 0.5).abs() < 1e-9);
}

#[test]
fn unit_defaults_to_one() {
    let tf = TransferFunction::from_json(r#"{"points": [[0, 1, 1, 1, 0.5]]}"#).unwrap();
    assert_eq!(tf.unit(), 1.0);
}

#[test]
fn opacity_correction_for_step_length() {
    assert_eq!(opacity_for_length(0.0, 3.0, 1.0), 0.0);
    assert_eq!(opacity_for_length(1.0, 0.1, 1.0), 1.0);
    assert!((opacity_for_length(0.5, 1.0, 1.0) - 0.5).abs() < 1e-15);
    assert!((opacity_for_length(0.5, 2.0, 1.0) - 0.75).abs() < 1e-15);
    assert!((opacity_for_length(0.5, 1.0, 2.0) - (1.0 - 0.5f64.sqrt())).abs() < 1e-15);
}

#[test]
fn presets_load() {
    for name in TransferFunction::preset_names() {
        let tf = TransferFunction::preset(name).unwrap();
        assert!(tf.visible_range().is_some(), "{name} is invisible");
    }
    assert!(TransferFunction::load("ct-bone").is_ok());
}

#[test]
fn bad_functions_are_refused() {
    let cases = [
        (r#"{"points": []}"#, "no control points"),
        (
            r#"{"points": [[5, 0, 0, 0, 0], [1, 0, 0, 0, 0]]}"#,
            "not sorted",
        ),
        (r#"{"points": [[0, 2, 0, 0, 0]]}"#, "outside [0, 1]"),
        (r#"{"points": [[0, 0, 0, 0, 0]], "unit": 0}"#, "unit"),
        (r#"{"pts": 3}"#, "not a transfer function"),
        (r#"[1, 2"#, "not a transfer function"),
    ];
    for (json, expect) in cases {
        match TransferFunction::from_json(json) {
            Err(Error::TransferFunction(m)) => assert!(m.contains(expect), "{json}: {m}"),
            other => panic!("{json}: expected a transfer-function error, got {other:?}"),
        }
    }
    match TransferFunction::load("no-such-preset") {
        Err(e) => assert!(e.to_string().contains("presets:")),
        Ok(_) => panic!("unknown preset accepted"),
    }
}

#[test]
fn histogram_default_hides_the_background() {
    let volume = sampar::data::procedural::Scene::Phantom
        .generate([32, 32, 32])
        .unwrap();
    let tf = TransferFunction::from_histogram(&volume);
    assert_eq!(tf.evaluate(-1000.0)[3], 0.0, "air must be transparent");
    assert!(tf.evaluate(1500.0)[3] > 0.05, "metal must show");
}
