//! The core's layers have no cycle (`docs/architecture.md`): every `crate::` path in
//! `crates/core/src` is read, and a module may name only its own layer or one below it.
//!
//! Lowest first: the base (error, text, output, memory, cpu), `data`, `io`, `geometry`,
//! `datapath`, `engine`, and the facade on top (render, settings, estimate, counters, ...).
//! Inside `engine`, one engine does not use another except for the pieces named in
//! [`SHARED_ACROSS_ENGINES`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The layers, lowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Layer {
    Base,
    Data,
    Io,
    Geometry,
    Datapath,
    Engine,
    Facade,
}

/// The layer of each top-level module of the core. A module missing here fails the test, so
/// that a new module is placed on purpose.
fn layer_of(top: &str) -> Option<Layer> {
    Some(match top {
        "error" | "text" | "output" | "memory" | "cpu" => Layer::Base,
        "data" => Layer::Data,
        "io" => Layer::Io,
        "geometry" => Layer::Geometry,
        "datapath" => Layer::Datapath,
        "engine" => Layer::Engine,
        "render" | "settings" | "estimate" | "counters" | "info" | "framing" | "source"
        | "metrics" => Layer::Facade,
        _ => return None,
    })
}

/// What one engine may use of another: (user, used path prefix). The emulator is the hardware
/// of the shear-warp datapath and is configured by the same settings, so it takes them from
/// the engine that owns them rather than through a copy.
const SHARED_ACROSS_ENGINES: &[(&str, &str)] =
    &[("engine::emulator", "engine::shearwarp::ShearWarpSettings")];

fn core_src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/core/src")
}

/// The module path of a source file under `src`: `data/volume.rs` is `data::volume`,
/// `engine/shearwarp/mod.rs` is `engine::shearwarp`, `lib.rs` is the root.
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).expect("a file under src");
    let mut path: Vec<String> = rel
        .iter()
        .map(|c| c.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    if matches!(path.last().map(String::as_str), Some("mod" | "lib")) {
        path.pop();
    }
    path
}

/// The source without its comments, so that a doc link to a higher layer is not a use of it
/// (line comments only: the core has no block comments).
fn strip_comments(text: &str) -> String {
    text.lines()
        .map(|line| {
            let mut in_str = false;
            let b = line.as_bytes();
            for i in 0..b.len() {
                match b[i] {
                    b'"' if i == 0 || b[i - 1] != b'\\' => in_str = !in_str,
                    b'/' if !in_str && b.get(i + 1) == Some(&b'/') => return &line[..i],
                    _ => {}
                }
            }
            line
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Parses a use tree at the start of `s` (after `crate::`): `a::b::C`, `a::{b, c::D}`,
/// nested groups. Pushes each full path onto `out`.
fn parse_tree(s: &str, prefix: &[String], out: &mut Vec<Vec<String>>) -> usize {
    let mut path = prefix.to_vec();
    let mut i = 0;
    let bytes: Vec<char> = s.chars().collect();
    loop {
        while i < bytes.len() && bytes[i].is_whitespace() {
            i += 1;
        }
        if i < bytes.len() && bytes[i] == '{' {
            i += 1;
            loop {
                let rest: String = bytes[i..].iter().collect();
                i += parse_tree(&rest, &path, out);
                while i < bytes.len() && (bytes[i].is_whitespace() || bytes[i] == ',') {
                    i += 1;
                }
                if i >= bytes.len() || bytes[i] == '}' {
                    return i + 1;
                }
            }
        }
        let start = i;
        while i < bytes.len() && is_ident(bytes[i]) {
            i += 1;
        }
        let ident: String = bytes[start..i].iter().collect();
        if !ident.is_empty() && ident != "self" {
            path.push(ident);
        }
        if bytes.get(i) == Some(&':') && bytes.get(i + 1) == Some(&':') {
            i += 2;
            continue;
        }
        if path.len() > prefix.len() || prefix.is_empty() {
            out.push(path);
        } else if !prefix.is_empty() {
            out.push(prefix.to_vec());
        }
        return i;
    }
}

/// Every module path `text` names through `crate::` (or `$crate::` in a macro), with the
/// crate root's re-exports (`crate::Volume`) resolved to where they live, and every `super::`
/// chain that leaves the file's top-level folder.
fn paths_used(
    module: &[String],
    text: &str,
    reexports: &HashMap<String, Vec<String>>,
) -> Vec<Vec<String>> {
    let text = strip_comments(text);
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(at) = text[from..].find("crate::") {
        let at = from + at;
        from = at + "crate::".len();
        let before = text[..at].chars().next_back();
        if before.is_some_and(|c| is_ident(c) || c == ':') {
            continue;
        }
        let mut found = Vec::new();
        parse_tree(&text[from..], &[], &mut found);
        for mut path in found {
            if let Some(real) = path.first().and_then(|first| reexports.get(first)) {
                path.splice(0..1, real.iter().cloned());
            }
            out.push(path);
        }
    }
    // A `super` chain counted from the file's own module: one that reaches the crate root is a
    // way around the `crate::` rule and is reported as a path to the module it names.
    for (at, _) in text.match_indices("super::") {
        if text[..at]
            .chars()
            .next_back()
            .is_some_and(|c| is_ident(c) || c == ':')
        {
            continue;
        }
        let mut rest = &text[at..];
        let mut depth = module.len();
        while let Some(r) = rest.strip_prefix("super::") {
            rest = r;
            depth = depth.saturating_sub(1);
        }
        if depth == 0 && module.len() > 1 {
            let mut found = Vec::new();
            parse_tree(rest, &[], &mut found);
            out.extend(found);
        }
    }
    out
}

/// The crate root's `pub use` re-exports: name -> the path it stands for.
fn root_reexports(lib: &str) -> HashMap<String, Vec<String>> {
    let mut map = HashMap::new();
    for line in strip_comments(lib).lines() {
        let Some(rest) = line.trim().strip_prefix("pub use ") else {
            continue;
        };
        let mut found = Vec::new();
        parse_tree(rest.trim_end_matches(';'), &[], &mut found);
        for path in found {
            if let Some(name) = path.last() {
                map.insert(name.clone(), path.clone());
            }
        }
    }
    map
}

/// Why `from` may not use `to`, or `None` when it may.
fn violation(from: &[String], to: &[String]) -> Option<String> {
    let (Some(from_top), Some(to_top)) = (from.first(), to.first()) else {
        return None; // the root, or `crate::{}`
    };
    let Some(from_layer) = layer_of(from_top) else {
        return Some(format!(
            "module `{from_top}` has no layer: place it in layer_of"
        ));
    };
    let Some(to_layer) = layer_of(to_top) else {
        // Items of the root itself (`crate::Error` came through the re-exports); anything
        // else is a module without a layer.
        return (to_top.chars().next().is_some_and(char::is_lowercase) && to.len() > 1)
            .then(|| format!("`{}` is in no layer", to.join("::")));
    };
    if to_layer > from_layer {
        return Some(format!(
            "{from_layer:?} (`{}`) uses {to_layer:?} (`{}`)",
            from.join("::"),
            to.join("::")
        ));
    }
    if from_layer == Layer::Engine && to_layer == Layer::Engine {
        let (user, used) = (from.get(1), to.get(1));
        if user.is_some() && used.is_some() && user != used {
            let (from_s, to_s) = (from.join("::"), to.join("::"));
            let shared = SHARED_ACROSS_ENGINES
                .iter()
                .any(|(u, p)| from_s.starts_with(u) && to_s.starts_with(p));
            if !shared {
                return Some(format!("engine `{from_s}` uses another engine: `{to_s}`"));
            }
        }
    }
    None
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("a readable source folder") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// Every violation in the core's sources, as `file: reason`.
fn violations_in(src: &Path) -> Vec<String> {
    let lib = std::fs::read_to_string(src.join("lib.rs")).expect("lib.rs");
    let reexports = root_reexports(&lib);
    let mut files = Vec::new();
    rust_files(src, &mut files);
    files.sort();
    let mut found = Vec::new();
    for file in files {
        let module = module_of(src, &file);
        let text = std::fs::read_to_string(&file).expect("a readable source file");
        for to in paths_used(&module, &text, &reexports) {
            if let Some(why) = violation(&module, &to) {
                let line = format!("{}: {why}", file.strip_prefix(src).unwrap().display());
                if !found.contains(&line) {
                    found.push(line);
                }
            }
        }
    }
    found
}

#[test]
fn no_core_module_uses_a_higher_layer() {
    let found = violations_in(&core_src());
    assert!(found.is_empty(), "layer violations:\n{}", found.join("\n"));
}

fn module(path: &str) -> Vec<String> {
    path.split("::").map(String::from).collect()
}

fn reexports() -> HashMap<String, Vec<String>> {
    root_reexports("pub use render::Renderer;\npub use data::volume::{Volume, VoxelData};\n")
}

#[test]
fn a_lower_layer_naming_a_higher_one_is_flagged() {
    let planted = "use crate::data::pyramid::Pyramid;\nuse crate::engine::shearwarp::CHUNK;\n";
    let from = module("data::prepare");
    let bad: Vec<_> = paths_used(&from, planted, &reexports())
        .into_iter()
        .filter_map(|to| violation(&from, &to))
        .collect();
    assert_eq!(bad.len(), 1, "{bad:?}");
    assert!(bad[0].contains("engine::shearwarp::CHUNK"), "{bad:?}");
}

#[test]
fn grouped_paths_macro_paths_and_root_reexports_are_resolved() {
    let planted = "use crate::{data::volume::Volume, geometry::{camera::Camera, shear}};\n\
                   fn f() { $crate::datapath::arith::Arith::F32; let _ = crate::Renderer::new; }\n";
    let from = module("geometry::warp");
    let mut bad: Vec<_> = paths_used(&from, planted, &reexports())
        .into_iter()
        .filter_map(|to| violation(&from, &to))
        .collect();
    bad.sort();
    assert_eq!(bad.len(), 2, "{bad:?}");
    assert!(bad[0].contains("datapath::arith"), "{bad:?}");
    assert!(bad[1].contains("render::Renderer"), "{bad:?}");
}

#[test]
fn comments_and_same_layer_paths_are_not_violations() {
    let text = "/// See [`crate::engine::raycast`].\nuse crate::datapath::kernel::Kernel; // crate::engine\n\
                use crate::data::volume::Volume;\n";
    let from = module("datapath::transfer");
    let bad: Vec<_> = paths_used(&from, text, &reexports())
        .into_iter()
        .filter_map(|to| violation(&from, &to))
        .collect();
    assert!(bad.is_empty(), "{bad:?}");
}

#[test]
fn one_engine_using_another_is_flagged_unless_shared() {
    let from = module("engine::raycast");
    assert!(violation(&from, &module("engine::shearwarp::lanes::avx2")).is_some());
    assert!(violation(&from, &module("engine::raycast::Ray")).is_none());
    let emulator = module("engine::emulator");
    assert!(violation(&emulator, &module("engine::shearwarp::ShearWarpSettings")).is_none());
    assert!(violation(&emulator, &module("engine::shearwarp::CHUNK")).is_some());
}

#[test]
fn a_super_chain_out_of_the_layer_folder_is_checked() {
    let from = module("data::volume");
    let bad: Vec<_> = paths_used(&from, "use super::super::engine::raycast;\n", &reexports())
        .into_iter()
        .filter_map(|to| violation(&from, &to))
        .collect();
    assert_eq!(bad.len(), 1, "{bad:?}");
}
