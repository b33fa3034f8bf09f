//! The module tree reads in pipeline order: each module of `src/` imports only the modules
//! listed before it in `LAYERS` (the table in `lib.rs` and the README), so there is no import
//! cycle and no stage reaches back up the pipeline.
//!
//! The check reads the source: every `crate::<module>` path outside a comment, in every file
//! under `src/<module>/` (or `src/<module>.rs`), must name a module of a lower layer or its
//! own. It also checks that `lib.rs` declares exactly the modules listed here, so a new module
//! cannot escape the check.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

/// The layers, lowest first; modules in one layer may use each other.
const LAYERS: &[&[&str]] = &[
    // `wgsl_consts` (test-only) reads constants out of the shaders for the stages' tests.
    &["hash", "limits", "rng", "svd", "wgsl_consts"],
    &["splat"],
    &["scene"],
    &["mesh"],
    &["demo"],
    &["sim"],
    &["effects"],
    &["render"],
    &["extract"],
    &["dynamics"],
    &["bake"],
    &["plugin"],
];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|layer| layer.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in fs::read_dir(dir).expect("read src dir") {
        let path = entry.expect("dir entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The code of a line, without its `//` comment (doc comments included). String literals
/// holding `//` are rare enough in this crate that the crude cut is exact for it.
fn code(line: &str) -> &str {
    line.find("//").map_or(line, |i| &line[..i])
}

/// The modules a line of code names as `crate::<module>`.
fn crate_paths(code: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + "crate::".len()..];
        // `$crate::` in macros and identifiers ending in `crate` are not paths of this crate.
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        found.push(name);
    }
    found
}

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

#[test]
fn no_module_imports_a_module_above_it() {
    let src = src();
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut violations = Vec::new();
    let mut checked = 0;
    for file in &files {
        let rel = file.strip_prefix(&src).expect("under src");
        let top = rel.components().next().expect("a component").as_os_str().to_string_lossy();
        let module = top.trim_end_matches(".rs");
        if module == "lib" || module == "bin" {
            continue;
        }
        let own = layer_of(module).unwrap_or_else(|| panic!("src/{top} is not in LAYERS"));
        let text = fs::read_to_string(file).expect("read source");
        for (n, line) in text.lines().enumerate() {
            for target in crate_paths(code(line)) {
                checked += 1;
                match layer_of(&target) {
                    Some(layer) if layer <= own => {}
                    Some(_) => violations.push(format!("{}:{}: {module} uses {target}", rel.display(), n + 1)),
                    // Items re-exported at the root (e.g. `crate::glam`) are not modules.
                    None => {}
                }
            }
        }
    }
    assert!(checked > 100, "the scan found only {checked} crate paths: is it reading the tree?");
    assert!(violations.is_empty(), "imports reaching up the pipeline:\n{}", violations.join("\n"));
}

#[test]
fn lib_declares_exactly_the_layered_modules() {
    let lib = fs::read_to_string(src().join("lib.rs")).expect("read lib.rs");
    let declared: BTreeSet<String> = lib
        .lines()
        .map(code)
        .filter_map(|l| l.trim().strip_prefix("pub mod ").or_else(|| l.trim().strip_prefix("pub(crate) mod ")))
        .map(|l| l.trim_end_matches(';').trim().to_owned())
        .collect();
    let listed: BTreeSet<String> = LAYERS.iter().flat_map(|l| l.iter().map(|m| (*m).to_owned())).collect();
    assert_eq!(declared, listed, "lib.rs's modules and LAYERS differ");
}

#[test]
fn the_scanner_sees_paths_and_skips_comments() {
    assert_eq!(crate_paths(code("use crate::mesh::TriangleMesh; // crate::plugin")), ["mesh"]);
    assert!(crate_paths(code("/// [`crate::render::render`]")).is_empty());
    assert!(crate_paths("$crate::x").is_empty());
    assert_eq!(crate_paths("let m = crate::svd::svd3(f) + crate::rng::x;"), ["svd", "rng"]);
}
