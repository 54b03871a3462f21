//! ARCHITECTURE.md's claims on the modules of a crate, checked from the source (`crate::a::…`
//! and `super::a::…` paths, grouped `use` lists included, outside comments and unit tests): in
//! every crate the references between sibling modules form no circle, and in `geomag` no
//! reference goes from a module to one of a higher floor.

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

/// `geomag`'s floors, lowest first (ARCHITECTURE.md, "Floors of `geomag`", holds the same
/// table): each top-level module stands on one, and a module refers only to modules of its own
/// floor or a lower one. `""` is the crate root (`lib.rs`, `main.rs`).
const GEOMAG_FLOORS: [(&str, &[&str]); 8] = [
    ("foundation", &["flag", "progress", "recording", "embedded"]),
    ("inputs", &["inputs"]),
    ("outputs", &["outputs"]),
    ("plot", &["plot"]),
    ("node", &["node"]),
    ("jobs", &["jobs"]),
    ("commands", &["commands"]),
    ("command line", &["cli", "settings", ""]),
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

/// A reference from one module of a crate to another.
#[derive(Debug)]
struct Reference {
    /// The file it is written in.
    file: PathBuf,
    /// The module it is written in (`outputs::corrected`; the root is empty).
    from: String,
    /// The path it names, from the crate root (`super::` resolved): `node::record::FLUSH_EVERY`.
    path: String,
    /// The module it refers to: the longest prefix of the path that is a module.
    to: String,
}

/// Every reference of the crate's modules to its modules.
fn references_between(modules: &BTreeMap<String, PathBuf>) -> Vec<Reference> {
    let mut out = Vec::new();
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
            out.push(Reference {
                file: path.clone(),
                from: name.clone(),
                path: segments.join("::"),
                to: target,
            });
        }
    }
    out
}

/// The edges between siblings: a reference from module `a` to module `b` is an edge between
/// the children of their common ancestor that contain them.
fn sibling_edges(modules: &BTreeMap<String, PathBuf>) -> BTreeSet<(String, String)> {
    let mut edges = BTreeSet::new();
    for reference in references_between(modules) {
        let a: Vec<&str> = if reference.from.is_empty() {
            Vec::new()
        } else {
            reference.from.split("::").collect()
        };
        let b: Vec<&str> = reference.to.split("::").collect();
        let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
        if common == a.len() || common == b.len() {
            continue; // an ancestor or a descendant
        }
        edges.insert((a[..=common].join("::"), b[..=common].join("::")));
    }
    edges
}

/// A module's floor in `floors`, 1-based, and its name: its top-level module's.
fn floor_of<'a>(module: &str, floors: &[(&'a str, &[&str])]) -> Option<(usize, &'a str)> {
    let top = module.split("::").next().unwrap_or_default();
    floors
        .iter()
        .position(|(_, members)| members.contains(&top))
        .map(|k| (k + 1, floors[k].0))
}

/// A module as the floor messages name it.
fn shown(module: &str) -> &str {
    if module.is_empty() {
        "the crate root"
    } else {
        module
    }
}

/// The references that go from a module to one of a higher floor, each naming its file (from
/// `root`), the reference and both floors.
fn upward(references: &[Reference], floors: &[(&str, &[&str])], root: &Path) -> Vec<String> {
    references
        .iter()
        .filter_map(|r| {
            let (from, from_name) = floor_of(&r.from, floors)?;
            let (to, to_name) = floor_of(&r.to, floors)?;
            (to > from).then(|| {
                format!(
                    "{}: `crate::{}` goes from {} (floor {from}, {from_name}) up to {} (floor {to}, {to_name})",
                    r.file.strip_prefix(root).unwrap_or(&r.file).display(),
                    r.path,
                    shown(&r.from),
                    shown(&r.to),
                )
            })
        })
        .collect()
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

#[test]
fn no_arrow_goes_from_a_lower_floor_to_a_higher_one() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let modules = modules(&root.join("nodes/geomag/src"));
    // Every top-level module stands on a floor, and the table names no module that is gone.
    let top: BTreeSet<&str> = modules
        .keys()
        .map(|m| m.split("::").next().unwrap_or_default())
        .collect();
    let placed: BTreeSet<&str> = GEOMAG_FLOORS
        .iter()
        .flat_map(|(_, members)| members.iter().copied())
        .collect();
    let unplaced: Vec<&&str> = top.difference(&placed).collect();
    assert!(
        unplaced.is_empty(),
        "modules of geomag on no floor (place each in GEOMAG_FLOORS and ARCHITECTURE.md's table): {unplaced:?}"
    );
    let gone: Vec<&&str> = placed.difference(&top).collect();
    assert!(
        gone.is_empty(),
        "GEOMAG_FLOORS names modules geomag does not have: {gone:?}"
    );
    // ARCHITECTURE.md shows the same table.
    let doc = std::fs::read_to_string(root.join("ARCHITECTURE.md")).unwrap();
    for (k, (name, members)) in GEOMAG_FLOORS.iter().enumerate() {
        let listed: Vec<String> = members
            .iter()
            .map(|m| match *m {
                "" => "the crate root".to_string(),
                m => format!("`{m}`"),
            })
            .collect();
        let row = format!("| {} | {name} | {} |", k + 1, listed.join(", "));
        assert!(
            doc.contains(&row),
            "ARCHITECTURE.md's floors of geomag lack the row {row}"
        );
    }
    let references = references_between(&modules);
    let across = references
        .iter()
        .filter(|r| floor_of(&r.from, &GEOMAG_FLOORS) != floor_of(&r.to, &GEOMAG_FLOORS))
        .count();
    assert!(
        across > 30,
        "only {across} references between floors of geomag found"
    );
    let upward = upward(&references, &GEOMAG_FLOORS, &root);
    assert!(
        upward.is_empty(),
        "references up a floor in geomag:\n{}",
        upward.join("\n")
    );
}

#[test]
fn an_upward_reference_is_found() {
    let floors: [(&str, &[&str]); 2] = [("low", &["a"]), ("high", &["b", ""])];
    let reference = |file: &str, from: &str, path: &str, to: &str| Reference {
        file: PathBuf::from(file),
        from: from.to_string(),
        path: path.to_string(),
        to: to.to_string(),
    };
    let references = [
        reference("src/a/x.rs", "a::x", "b::Thing", "b"),
        reference("src/b.rs", "b", "a::x::f", "a::x"),
        reference("src/a.rs", "a", "a::x", "a::x"),
    ];
    assert_eq!(
        upward(&references, &floors, Path::new("")),
        ["src/a/x.rs: `crate::b::Thing` goes from a::x (floor 1, low) up to b (floor 2, high)"]
    );
}
