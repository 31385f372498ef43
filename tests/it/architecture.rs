//! The invariants of ARCHITECTURE.md that the compiler does not hold, checked on the sources:
//! the root crate's modules import one another in one direction only (no two import each other,
//! no cycle; grouped imports read too), only the GPU modules name wgpu, the docs' links resolve and
//! the wheel shares the build's crates.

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

/// Top-level module of the root crate → the top-level modules its files name as `crate::X`.
fn module_graph() -> BTreeMap<String, BTreeSet<String>> {
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (rel, text) in sources() {
        let top = rel.split('/').next().unwrap().trim_end_matches(".rs").to_string();
        if top == "main" || top == "lib" || top == "cli" {
            continue;
        }
        let deps = graph.entry(top.clone()).or_default();
        for name in crate_names(&text) {
            if name != top && name.chars().next().is_some_and(|c| c.is_lowercase()) {
                deps.insert(name);
            }
        }
    }
    graph
}

/// The first path segment after every `crate::` in `text`, grouped imports included:
/// `use crate::{a, b::c, d::{e, f}}` names a, b and d.
fn crate_names(text: &str) -> Vec<String> {
    let ident =
        |s: &str| -> String { s.trim_start().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect() };
    let mut names = Vec::new();
    for (i, _) in text.match_indices("crate::") {
        let rest = &text[i + 7..];
        if !rest.starts_with('{') {
            names.push(ident(rest));
            continue;
        }
        // The group's items at depth 1, each's first segment.
        let (mut depth, mut start) = (0usize, 1usize);
        for (k, c) in rest.char_indices() {
            match c {
                '{' => depth += 1,
                '}' | ',' if depth == 1 => {
                    names.push(ident(&rest[start..k]));
                    start = k + 1;
                    if c == '}' {
                        break;
                    }
                }
                '}' => depth -= 1,
                _ => {}
            }
        }
    }
    names.retain(|n| !n.is_empty());
    names
}

#[test]
fn grouped_imports_are_read() {
    let got = crate_names("use crate::{a, b::c, d::{e, f}};\nuse crate::g::H;\nlet x = crate::h(1);");
    assert_eq!(got, ["a", "b", "d", "g", "h"]);
}

#[test]
fn root_modules_import_each_other_in_one_direction_only() {
    let graph = module_graph();
    let local: BTreeSet<&String> = graph.keys().collect();
    assert!(local.len() >= 10, "found modules {local:?}");
    // Depth-first search for a cycle among the crate's own modules (re-exports of the core and
    // the crate root's items are not modules of this crate).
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

#[test]
fn only_the_gpu_modules_name_wgpu() {
    // The modules `gpu`, `render` (every file of it) and `tracker::gpu`.
    let allowed = |rel: &str| rel == "gpu.rs" || rel.starts_with("render/") || rel == "tracker/gpu.rs";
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

/// The layers of ARCHITECTURE.md, bottom first: a module may import only modules of its own
/// layer's lower layers (and none of its own layer but those listed before it in it).
const LAYERS: &[&[&str]] = &[
    &["error", "rect", "scene"],
    &["gpu"],
    &["render", "tracker"],
    &["faults", "scenario"],
    &["sensor", "output", "plot"],
    &["lockstep", "runner"],
    &["commands", "sweep"],
    &["bench"],
];

#[test]
fn modules_import_only_lower_layers() {
    let graph = module_graph();
    let pos = |m: &str| -> Option<(usize, usize)> {
        LAYERS.iter().enumerate().find_map(|(l, ms)| ms.iter().position(|x| *x == m).map(|i| (l, i)))
    };
    for m in graph.keys() {
        assert!(pos(m).is_some(), "module {m} is in no layer of ARCHITECTURE.md (add it to LAYERS)");
    }
    for (m, deps) in &graph {
        let Some((lm, im)) = pos(m) else { continue };
        for d in deps.iter().filter(|d| graph.contains_key(*d)) {
            let Some((ld, id)) = pos(d) else { continue };
            assert!(
                ld < lm || (ld == lm && id < im),
                "{m} (layer {lm}) imports {d} (layer {ld}): against the layer order"
            );
        }
    }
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
fn resolved_features(dir: &Path, args: &[&str]) -> Option<BTreeMap<String, BTreeSet<String>>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .current_dir(dir)
        .args(["tree", "--offline", "--locked", "--target", "all", "--prefix", "none", "-f", "{p}|{f}"])
        .args(args)
        .output()
        .ok()?;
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
