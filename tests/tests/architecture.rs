//! ARCHITECTURE.md's claim that no two modules of a crate import each other, checked from the
//! source: in every crate, the references between sibling modules (`crate::a::…` and
//! `super::a::…` paths, grouped `use` lists included, outside comments and unit tests) form
//! no circle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The workspace's crates, by their source folders.
const CRATES: [&str; 6] = [
    "messages/src",
    "nodes/bus/src",
    "nodes/formats/src",
    "nodes/calibration/src",
    "nodes/geomag/src",
    "nodes/bench/src",
];

/// The crate's modules: path (`outputs::corrected`; the root is empty) → file.
fn modules(src: &Path) -> BTreeMap<String, PathBuf> {
    let mut out = BTreeMap::new();
    let mut dirs = vec![src.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let relative = path.strip_prefix(src).unwrap().with_extension("");
            let mut parts: Vec<String> = relative
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if matches!(
                parts.last().map(String::as_str),
                Some("mod" | "lib" | "main")
            ) {
                parts.pop();
            }
            out.insert(parts.join("::"), path);
        }
    }
    out
}

/// The source without its unit tests (a trailing `#[cfg(test)] mod tests`) and comments.
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(at) => &text[..at],
        None => text,
    };
    text.lines()
        .map(|line| match line.find("//") {
            Some(at) => &line[..at],
            None => line,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// Every module path a source refers to from `prefix` (`crate::` or `super::`), as segments
/// relative to the crate root (`super::` resolved against `parent`).
fn references(code: &str, prefix: &str, base: &[String]) -> Vec<Vec<String>> {
    let ident = |c: char| c.is_ascii_alphanumeric() || c == '_';
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(at) = rest.find(prefix) {
        let before = rest[..at].chars().last();
        rest = &rest[at + prefix.len()..];
        if before.is_some_and(ident) {
            continue;
        }
        let mut paths = Vec::new();
        if let Some(group) = rest.strip_prefix('{') {
            // A grouped list: the first segment path of each item at the top level.
            let mut depth = 0;
            let end = group
                .char_indices()
                .find(|(_, c)| {
                    match c {
                        '{' => depth += 1,
                        '}' if depth == 0 => return true,
                        '}' => depth -= 1,
                        _ => {}
                    }
                    false
                })
                .map_or(group.len(), |(i, _)| i);
            let mut depth = 0;
            let mut item = String::new();
            for c in group[..end].chars().chain([',']) {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        paths.push(std::mem::take(&mut item));
                        continue;
                    }
                    _ => {}
                }
                if depth == 0 {
                    item.push(c);
                }
            }
        } else {
            let len = rest
                .char_indices()
                .find(|(_, c)| !(ident(*c) || *c == ':'))
                .map_or(rest.len(), |(i, _)| i);
            paths.push(rest[..len].to_string());
        }
        for path in paths {
            let segments: Vec<String> = path
                .split("::")
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty() && s.chars().all(ident))
                .collect();
            if !segments.is_empty() {
                out.push(base.iter().cloned().chain(segments).collect());
            }
        }
    }
    out
}

/// The edges between siblings: a reference from module `a` to module `b` is an edge between
/// the children of their common ancestor that contain them.
fn sibling_edges(modules: &BTreeMap<String, PathBuf>) -> BTreeSet<(String, String)> {
    let mut edges = BTreeSet::new();
    for (name, path) in modules {
        let code = code(&std::fs::read_to_string(path).unwrap());
        let own: Vec<String> = if name.is_empty() {
            Vec::new()
        } else {
            name.split("::").map(String::from).collect()
        };
        // `super::` from a module file is its parent.
        let parent: Vec<String> = own[..own.len().saturating_sub(1)].to_vec();
        let mut refs = references(&code, "crate::", &[]);
        refs.extend(references(&code, "super::", &parent));
        for segments in refs {
            // The longest prefix that is a module.
            let Some(target) = (1..=segments.len())
                .rev()
                .map(|k| segments[..k].join("::"))
                .find(|m| modules.contains_key(m))
            else {
                continue;
            };
            let (a, b): (Vec<&str>, Vec<&str>) = (
                own.iter().map(String::as_str).collect(),
                target.split("::").collect(),
            );
            let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
            if common == a.len() || common == b.len() {
                continue; // an ancestor or a descendant
            }
            edges.insert((a[..=common].join("::"), b[..=common].join("::")));
        }
    }
    edges
}

/// A circle in `edges`, if any, as the modules along it.
fn circle(edges: &BTreeSet<(String, String)>) -> Option<Vec<String>> {
    let mut graph: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (a, b) in edges {
        graph.entry(a).or_default().push(b);
    }
    // Depth-first search with the path on the stack.
    fn visit<'a>(
        node: &'a str,
        graph: &BTreeMap<&'a str, Vec<&'a str>>,
        path: &mut Vec<&'a str>,
        done: &mut BTreeSet<&'a str>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|n| *n == node) {
            return Some(
                path[at..]
                    .iter()
                    .chain([&node])
                    .map(|s| s.to_string())
                    .collect(),
            );
        }
        if !done.insert(node) {
            return None;
        }
        path.push(node);
        for next in graph.get(node).into_iter().flatten() {
            if let Some(found) = visit(next, graph, path, done) {
                return Some(found);
            }
        }
        path.pop();
        None
    }
    let mut done = BTreeSet::new();
    for node in graph.keys() {
        let mut path = Vec::new();
        if let Some(found) = visit(node, &graph, &mut path, &mut done) {
            return Some(found);
        }
    }
    None
}

#[test]
fn no_two_modules_of_a_crate_import_each_other() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut circles = Vec::new();
    let mut edges_seen = 0;
    for krate in CRATES {
        let modules = modules(&root.join(krate));
        assert!(modules.len() > 1, "{krate}: no modules found");
        let edges = sibling_edges(&modules);
        edges_seen += edges.len();
        if let Some(found) = circle(&edges) {
            circles.push(format!("{krate}: {}", found.join(" → ")));
        }
    }
    assert!(
        edges_seen > 50,
        "only {edges_seen} references between modules found"
    );
    assert!(circles.is_empty(), "import circles: {circles:#?}");
}

#[test]
fn a_circle_is_found() {
    let edges: BTreeSet<(String, String)> = [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")]
        .iter()
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect();
    assert_eq!(
        circle(&edges),
        Some(["a", "b", "c", "a"].map(String::from).to_vec())
    );
    let code =
        "use crate::{outputs::corrected, node::{calibrate, record}};\nlet x = super::level::Level;";
    let refs = references(code, "crate::", &[]);
    assert_eq!(refs, [vec!["outputs", "corrected"], vec!["node"]]);
    let refs = references(code, "super::", &["outputs".to_string()]);
    assert_eq!(refs, [vec!["outputs", "level", "Level"]]);
}
