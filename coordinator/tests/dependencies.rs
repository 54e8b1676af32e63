//! The coordinator reads tasks from `falcon-tasks` and must not pull in the simulator, directly or through any
//! workspace crate it depends on (a robot-side coordinator build carries no simulator).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn manifest(dir: &Path) -> toml::Table {
    let path = dir.join("Cargo.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse().unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Workspace crates (name -> directory) a manifest depends on, through `workspace = true` or `path`.
fn workspace_deps(dir: &Path, root: &Path, sections: &[&str]) -> Vec<(String, PathBuf)> {
    let workspace = manifest(root);
    let shared = workspace["workspace"]["dependencies"].as_table().expect("[workspace.dependencies]").clone();
    let own = manifest(dir);
    let mut out = Vec::new();
    for section in sections {
        let Some(deps) = own.get(*section).and_then(|d| d.as_table()) else { continue };
        for (name, spec) in deps {
            let path = if spec.get("workspace").and_then(|w| w.as_bool()) == Some(true) {
                shared.get(name).and_then(|s| s.get("path")).and_then(|p| p.as_str()).map(|p| root.join(p))
            } else {
                spec.get("path").and_then(|p| p.as_str()).map(|p| dir.join(p))
            };
            if let Some(path) = path {
                out.push((name.clone(), path));
            }
        }
    }
    out
}

#[test]
fn the_coordinator_does_not_depend_on_the_simulator() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let root = dir.parent().unwrap().to_path_buf();
    // The coordinator's own tests count too; its dependencies count with what they link.
    let mut todo = workspace_deps(&dir, &root, &["dependencies", "dev-dependencies", "build-dependencies"]);
    let mut seen = BTreeSet::new();
    while let Some((name, path)) = todo.pop() {
        assert_ne!(name, "falcon-sim", "falcon-coordinator reaches falcon-sim (seen: {seen:?})");
        if seen.insert(name) {
            todo.extend(workspace_deps(&path, &root, &["dependencies", "build-dependencies"]));
        }
    }
    assert!(seen.contains("falcon-tasks"), "the coordinator reads tasks from falcon-tasks: {seen:?}");
}
