//! The invariants of ARCHITECTURE.md that the compiler does not hold, checked on the sources:
//! the root crate's layers (the folders under `src/`) and the modules inside each import one
//! another in one direction only, downward (no cycle; grouped imports read too), only the GPU
//! modules name wgpu, the docs' links resolve and the wheel shares the build's crates.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Every source file of the root crate: its path below `src/` (with `/`) and its text.
fn sources() -> Vec<(String, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let (mut files, mut stack) = (Vec::new(), vec![src.clone()]);
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(&src).unwrap().to_string_lossy().replace('\\', "/");
                files.push((rel, std::fs::read_to_string(&path).unwrap()));
            }
        }
    }
    files
}

/// The root crate's import graph at `depth` 1 (its layers: the folders and files under `src/`)
/// or 2 (the modules inside a layer's folder, `vision::render`): unit → the units of the same
/// depth its files name as `crate::…`.
fn module_graph(depth: usize) -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (rel, text) in sources() {
        let parts: Vec<&str> = rel.trim_end_matches(".rs").split('/').collect();
        if matches!(parts[0], "main" | "lib" | "cli") || parts.len() < depth || (depth == 2 && parts[1] == "mod") {
            continue;
        }
        let unit = parts[..depth].join("::");
        let deps = graph.entry(unit.clone()).or_default();
        for path in crate_paths(&text) {
            let segs: Vec<&str> = path.split("::").collect();
            if segs.len() < depth || !segs[0].chars().next().is_some_and(|c| c.is_lowercase()) {
                continue;
            }
            let name = segs[..depth].join("::");
            if name != unit && (depth == 1 || segs[0] == parts[0]) {
                deps.insert(name);
            }
        }
    }
    graph
}

/// Every path after `crate::` in `text`, grouped imports included, as far as it names modules
/// (lower-case segments): `use crate::{a, b::c, d::{e, f}}` names a, b::c, d::e and d::f.
fn crate_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, _) in text.match_indices("crate::") {
        expand(&text[i + 7..], String::new(), &mut out);
    }
    out.retain(|n| !n.is_empty());
    out
}

/// The module paths of the use-tree at the start of `rest`, each after `prefix`.
fn expand(rest: &str, prefix: String, out: &mut Vec<String>) {
    let mut path = prefix;
    let mut rest = rest.trim_start();
    loop {
        let seg: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
        if seg.is_empty() {
            if let Some(group) = rest.strip_prefix('{') {
                // The group's items at depth 1, each expanded after the path so far.
                let (mut depth, mut start) = (1usize, 0usize);
                for (k, c) in group.char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' if depth == 1 => {
                            expand(&group[start..k], path.clone(), out);
                            return;
                        }
                        ',' if depth == 1 => {
                            expand(&group[start..k], path.clone(), out);
                            start = k + 1;
                        }
                        '}' => depth -= 1,
                        _ => {}
                    }
                }
            }
            out.push(path);
            return;
        }
        if !seg.chars().next().is_some_and(|c| c.is_lowercase()) || seg == "self" {
            out.push(path);
            return;
        }
        path = if path.is_empty() { seg.clone() } else { format!("{path}::{seg}") };
        rest = &rest[seg.len()..];
        match rest.strip_prefix("::") {
            Some(r) => rest = r.trim_start(),
            None => {
                out.push(path);
                return;
            }
        }
    }
}

#[test]
fn grouped_imports_are_read() {
    let got = crate_paths("use crate::{a, b::c, d::{e, f::G}};\nuse crate::g::H;\nlet x = crate::h(1);");
    assert_eq!(got, ["a", "b::c", "d::e", "d::f", "g", "h"]);
    let got = crate_paths("use crate::vision::{gpu::Gpu, render};\nuse crate::{Error, run::{sensor, lockstep::Lane}};");
    assert_eq!(got, ["vision::gpu", "vision::render", "run::sensor", "run::lockstep"]);
}

#[test]
fn root_modules_import_each_other_in_one_direction_only() {
    for depth in [1, 2] {
        let graph = module_graph(depth);
        assert!(graph.len() >= 5 * depth, "found units {:?}", graph.keys());
        // Depth-first search for a cycle among the crate's own units (re-exports of the core
        // and the crate root's items are not units of this crate).
        fn visit<'a>(
            m: &'a str,
            graph: &'a BTreeMap<String, BTreeSet<String>>,
            path: &mut Vec<&'a str>,
            done: &mut BTreeSet<&'a str>,
        ) {
            if done.contains(m) {
                return;
            }
            if let Some(at) = path.iter().position(|p| *p == m) {
                panic!("import cycle: {} → {m}", path[at..].join(" → "));
            }
            path.push(m);
            for d in graph.get(m).into_iter().flatten() {
                if graph.contains_key(d) {
                    visit(d, graph, path, done);
                }
            }
            path.pop();
            done.insert(m);
        }
        let mut done = BTreeSet::new();
        for m in graph.keys() {
            visit(m, &graph, &mut Vec::new(), &mut done);
        }
    }
}

#[test]
fn only_the_gpu_modules_name_wgpu() {
    // The modules `vision::gpu`, `vision::render` (every file of it) and `vision::tracker::gpu`.
    let allowed =
        |rel: &str| rel == "vision/gpu.rs" || rel.starts_with("vision/render/") || rel == "vision/tracker/gpu.rs";
    for (rel, text) in sources() {
        assert!(allowed(&rel) || !text.contains("wgpu::"), "{rel} names wgpu");
    }
    // The core crate cannot: wgpu is not among its dependencies.
    let manifest =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("crates/smc-control/Cargo.toml")).unwrap();
    let deps = manifest.split("[dependencies]").nth(1).unwrap().split("\n[").next().unwrap();
    for forbidden in ["wgpu", "image", "clap", "plotters", "indicatif", "ctrlc"] {
        assert!(!deps.lines().any(|l| l.trim_start().starts_with(forbidden)), "smc-control depends on {forbidden}");
    }
}

/// The layers of ARCHITECTURE.md, bottom first: each a folder (or file) under `src/` that may
/// import only the layers before it; and inside a folder its modules' floors, bottom first: a
/// module may import only the modules of its folder on lower floors.
const LAYERS: &[(&str, &[&[&str]])] = &[
    ("error", &[]),
    ("vision", &[&["rect"], &["scene", "gpu"], &["render", "tracker"]]),
    // (The scenario's private modules name each other through `super::`.)
    ("scenario", &[&["faults"], &["builtins", "load", "model", "overrides", "schema", "sections", "validate"]]),
    ("run", &[&["sensor"], &["lockstep"]]),
    ("report", &[&["output"], &["plot"]]),
    ("app", &[&["runner"], &["commands", "sweep"], &["bench"]]),
];

/// What goes against [`LAYERS`] in the graphs of the layers (`units`, depth 1) and of the
/// modules inside them (`modules`, depth 2).
fn layer_violations(
    units: &BTreeMap<String, BTreeSet<String>>,
    modules: &BTreeMap<String, BTreeSet<String>>,
) -> Vec<String> {
    let mut bad = Vec::new();
    let layer = |m: &str| LAYERS.iter().position(|(name, _)| *name == m);
    for (m, deps) in units {
        let Some(lm) = layer(m) else {
            bad.push(format!("{m} is in no layer of ARCHITECTURE.md (add it to LAYERS)"));
            continue;
        };
        for d in deps.iter().filter(|d| units.contains_key(*d)) {
            match layer(d) {
                Some(ld) if ld < lm => {}
                ld => bad.push(format!("{m} (layer {lm}) imports {d} (layer {ld:?}): against the layer order")),
            }
        }
    }
    let floor = |m: &str| -> Option<usize> {
        let (unit, module) = m.split_once("::")?;
        let (_, floors) = LAYERS.iter().find(|(name, _)| *name == unit)?;
        floors.iter().position(|f| f.contains(&module))
    };
    for (m, deps) in modules {
        let Some(fm) = floor(m) else {
            bad.push(format!("{m} is on no floor of its layer in LAYERS"));
            continue;
        };
        for d in deps.iter().filter(|d| modules.contains_key(*d)) {
            match floor(d) {
                Some(fd) if fd < fm => {}
                fd => bad.push(format!("{m} (floor {fm}) imports {d} (floor {fd:?}): against its layer's floors")),
            }
        }
    }
    bad
}

#[test]
fn modules_import_only_lower_layers() {
    let bad = layer_violations(&module_graph(1), &module_graph(2));
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// The check fails on an import against the order, grouped or not: the crate's graphs with a
/// lower layer naming a higher one (`use crate::{Error, app::runner::RunOptions}` in `vision`) and
/// a module naming one of its own floor.
#[test]
fn an_upward_import_is_caught() {
    let (mut units, mut modules) = (module_graph(1), module_graph(2));
    for path in crate_paths("use crate::{Error, app::runner::RunOptions};") {
        units.entry("vision".into()).or_default().insert(path.split("::").next().unwrap().to_string());
    }
    modules.entry("vision::render".into()).or_default().insert("vision::tracker".into());
    let bad = layer_violations(&units, &modules);
    assert_eq!(bad.len(), 2, "{bad:?}");
    assert!(bad[0].starts_with("vision (layer 1) imports app"), "{bad:?}");
    assert!(bad[1].starts_with("vision::render (floor 2) imports vision::tracker"), "{bad:?}");
}

/// Every relative link of the docs (README, ARCHITECTURE, the guide) points at a file that
/// exists and, with a `#fragment`, at a heading of it (GitHub's slugs).
#[test]
fn the_docs_links_resolve() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = vec![root.join("README.md"), root.join("ARCHITECTURE.md")];
    for entry in std::fs::read_dir(root.join("docs/guide")).unwrap() {
        let p = entry.unwrap().path();
        if p.extension().is_some_and(|e| e == "md") {
            files.push(p);
        }
    }
    assert!(files.len() >= 10, "{files:?}");
    let slug = |h: &str| -> String {
        h.trim()
            .chars()
            .filter_map(|c| match c {
                ' ' => Some('-'),
                c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c.to_lowercase().next().unwrap_or(c)),
                _ => None,
            })
            .collect()
    };
    let anchors = |p: &Path| -> BTreeSet<String> {
        let text = std::fs::read_to_string(p).unwrap_or_default();
        let mut in_code = false;
        let mut out = BTreeSet::new();
        for line in text.lines() {
            if line.starts_with("```") {
                in_code = !in_code;
            }
            if !in_code && line.starts_with('#') {
                out.insert(slug(line.trim_start_matches('#')));
            }
        }
        out
    };
    let mut bad = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let mut rest = text.as_str();
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            let Some(end) = rest.find(')') else { break };
            let target = &rest[..end];
            if target.starts_with("http://") || target.starts_with("https://") || target.starts_with("mailto:") {
                continue;
            }
            let (path, frag) = target.split_once('#').unwrap_or((target, ""));
            let file = if path.is_empty() { f.clone() } else { f.parent().unwrap().join(path) };
            if !file.exists() {
                bad.push(format!("{}: {target}: no such file", f.display()));
            } else if !frag.is_empty() && !anchors(&file).contains(frag) {
                bad.push(format!("{}: {target}: no heading #{frag}", f.display()));
            }
        }
    }
    assert!(bad.is_empty(), "dead links:\n{}", bad.join("\n"));
}

/// Each crate's features as `cargo tree` resolves them for `args` run in `dir` (name and
/// version → the sorted feature list), or None when cargo cannot say (no cargo on PATH).
/// Offline first; `--target all` needs every platform's crates (Android's, Windows'), which a
/// machine that only built for Linux has not downloaded, so then again from the registry.
fn resolved_features(dir: &Path, args: &[&str]) -> Option<BTreeMap<String, BTreeSet<String>>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let tree = |offline: bool| {
        std::process::Command::new(&cargo)
            .current_dir(dir)
            .args(offline.then_some("--offline"))
            .args(["tree", "--locked", "--target", "all", "--prefix", "none", "-f", "{p}|{f}"])
            .args(args)
            .output()
    };
    let mut out = tree(true).ok()?;
    if !out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--offline") {
        out = tree(false).ok()?;
    }
    assert!(out.status.success(), "cargo tree in {}: {}", dir.display(), String::from_utf8_lossy(&out.stderr));
    let mut map: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Some((name, features)) = line.trim_end_matches(" (*)").split_once('|') else { continue };
        // (Crates of the package itself differ by their path; Windows' are never built here.)
        let name = name.split(" (").next().unwrap_or(name).trim().to_string();
        if !name.starts_with("windows") {
            map.entry(name).or_default().insert(features.trim().to_string());
        }
    }
    Some(map)
}

/// The Python package's build (its own workspace) turns on the same features of every crate it
/// shares with the root's build and the root's test build, so that with one `target/` the
/// wheel compiles none of them again (the root Cargo.toml lists the crates that keep it so).
#[test]
fn the_wheel_and_the_tests_share_every_dependency_build() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let base = ["-p", "smc-servo", "-p", "smc-control", "-e"];
    let (Some(normal), Some(test), Some(python)) = (
        resolved_features(root, &[&base[..], &["normal,build"]].concat()),
        resolved_features(root, &[&base[..], &["normal,build,dev"]].concat()),
        resolved_features(&root.join("python"), &["-e", "normal,build"]),
    ) else {
        eprintln!("skipped: cargo is not on PATH");
        return;
    };
    for (what, other) in [("the root's build", &normal), ("the root's test build", &test)] {
        let differ: Vec<String> = python
            .iter()
            .filter_map(|(k, f)| other.get(k).filter(|g| *g != f).map(|g| format!("{k}: python {f:?}, {what} {g:?}")))
            .collect();
        assert!(differ.is_empty(), "features differ, so the wheel would compile these again:\n{}", differ.join("\n"));
    }
}
