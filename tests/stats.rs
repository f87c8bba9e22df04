//! The `--stats` file is typed end to end, has a schema version, and
//! `docs/stats.md` lists its fields exactly (both ways).

use std::collections::BTreeSet;

use sampar::counters::STATS_SCHEMA;
use sampar_cli::run;

use crate::common::{args, TempDir};

/// Every field path of `value`: `a.b`, and `a[].b` for the fields of an array's objects.
pub(crate) fn paths(value: &serde_json::Value, prefix: &str, out: &mut BTreeSet<String>) {
    match value {
        serde_json::Value::Object(map) => {
            for (key, v) in map {
                let path = if prefix.is_empty() {
                    key.clone()
                } else {
                    format!("{prefix}.{key}")
                };
                out.insert(path.clone());
                paths(v, &path, out);
            }
        }
        serde_json::Value::Array(items) => {
            for item in items.iter().filter(|i| i.is_object()) {
                paths(item, &format!("{prefix}[]"), out);
            }
        }
        _ => {}
    }
}

/// The field paths `docs/stats.md` documents: the first cell of each table row, in backticks.
/// `frames[].camera` and `frames[].engine_counters` stand for every field below `camera` and
/// `engine_counters` too.
pub(crate) fn documented() -> BTreeSet<String> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/stats.md"))
        .expect("docs/stats.md");
    let mut out = BTreeSet::new();
    for line in text.lines().filter(|l| l.starts_with("| `")) {
        let cell = line.split('|').nth(1).unwrap();
        for field in cell.split('`').skip(1).step_by(2) {
            out.insert(field.to_string());
        }
    }
    out
}

/// The paths of the stats file of `sampar-cli render` with `extra` flags.
fn stats_paths(extra: &[&str]) -> (BTreeSet<String>, serde_json::Value) {
    let dir = TempDir::new(&format!("stats-{}", extra.join("").replace('-', "")));
    let exr = dir.path("r.exr").to_string_lossy().into_owned();
    let json = dir.path("r.json").to_string_lossy().into_owned();
    let mut list = vec![
        "render",
        "--scene-size",
        "16",
        "--size",
        "16,16",
        "-o",
        &exr,
        "--stats",
        &json,
        "--quiet",
    ];
    list.extend_from_slice(extra);
    run(args(&list)).unwrap();
    let value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let mut out = BTreeSet::new();
    paths(&value, "", &mut out);
    // A frame of many holds a whole camera and counters: documented once, above.
    let out = out
        .into_iter()
        .filter(|p| {
            !(p.starts_with("frames[].camera.")
                || p.starts_with("frames[].engine_counters.")
                || p.starts_with("frames[].frame_phases."))
        })
        .collect();
    (out, value)
}

#[test]
fn stats_fields_are_documented_both_ways_and_carry_the_schema() {
    let docs = documented();
    let runs: [&[&str]; 5] = [
        &[],
        &["--engine", "emulator", "--repeat", "2"],
        &["--engine", "raycast", "--step", "1", "--parallel"],
        &["--scene", "head", "--shade", "on"],
        &["--orbit", "2"],
    ];
    let mut seen = BTreeSet::new();
    for extra in runs {
        let (fields, value) = stats_paths(extra);
        assert_eq!(value["schema"], STATS_SCHEMA, "{extra:?}");
        let undocumented: Vec<&String> = fields.difference(&docs).collect();
        assert!(
            undocumented.is_empty(),
            "{extra:?}: fields missing from docs/stats.md: {undocumented:?}"
        );
        seen.extend(fields);
    }
    // The `distributed` fields are written over several MPI ranks alone: tests/distributed.rs
    // checks them both ways.
    let unwritten: Vec<&String> = docs
        .difference(&seen)
        .filter(|p| !p.starts_with("distributed"))
        .collect();
    assert!(
        unwritten.is_empty(),
        "docs/stats.md lists fields no run wrote: {unwritten:?}"
    );
}

#[test]
fn counters_reach_the_caller_typed() {
    use sampar::counters::EngineCounters;
    use sampar::render::{render, Engine, RenderSettings};

    let volume = crate::common::smooth_blobs([12, 12, 12], [1.0; 3]);
    let camera = crate::common::view(&volume, glam::DVec3::Z, false, 16);
    let p = crate::common::pyramid(volume);
    let tf = crate::common::smooth_tf();
    for engine in [Engine::ShearWarp, Engine::Emulator, Engine::Raycast] {
        let settings = RenderSettings {
            engine,
            ..Default::default()
        };
        let (_, stats) = render(&p, &camera, &tf, &settings, &|_, _| {}).unwrap();
        assert_eq!(stats.schema, STATS_SCHEMA);
        match (&stats.engine_counters, engine) {
            (EngineCounters::ShearWarp(c), Engine::ShearWarp) => {
                assert_eq!(
                    c.samples_computed + c.skipped_empty,
                    stats.samples,
                    "every sample computed or skipped"
                );
            }
            (EngineCounters::Emulator(c), Engine::Emulator) => {
                assert_eq!(c.counts.samples_composited, stats.samples);
                assert_eq!(c.counts.lane_cycles, c.counts.cycles * 4);
            }
            (EngineCounters::Raycast(c), Engine::Raycast) => assert!(c.step > 0.0),
            (c, e) => panic!("{e:?} gave the counters {c:?}"),
        }
    }
}

#[test]
fn a_shear_warp_frame_is_split_into_setup_compositing_and_warp() {
    let (_, value) = stats_paths(&["--shade", "on"]);
    let phases = &value["frame_phases"];
    let part = |name: &str| {
        phases[name]
            .as_f64()
            .unwrap_or_else(|| panic!("{name}: {value}"))
    };
    let (setup, composite, warp) = (
        part("setup_seconds"),
        part("composite_seconds"),
        part("warp_seconds"),
    );
    let total = value["render_seconds"].as_f64().unwrap();
    // Each phase is measured, not zero, and together they are the frame (setup takes what
    // lies outside the engine's own timing).
    assert!(setup > 0.0 && composite > 0.0 && warp > 0.0, "{phases}");
    let sum = setup + composite + warp;
    assert!(
        (sum - total).abs() <= 1e-9 * total.max(1.0),
        "{sum} of {total}"
    );
    // The ray caster has no such phases.
    let (_, raycast) = stats_paths(&["--engine", "raycast", "--step", "1"]);
    assert!(raycast.get("frame_phases").is_none());
}
