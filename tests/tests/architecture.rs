//! The architecture's rooms, checked from `cargo metadata` rather than promised in docs: programs are leaves
//! (no program crate reaches another through its dependencies), the simulator knows the robot from `robot/`
//! only, and the coordinator does not link the agents' runtime.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// The deployable programs: each may run on its own host.
const PROGRAMS: [&str; 4] = ["falcon-coordinator", "falcon-agent-arm", "falcon-agent-base", "falcon-sim"];

/// Workspace packages and their normal (non-dev, non-build) dependencies on other workspace packages.
fn workspace_graph() -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml");
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline", "--manifest-path", manifest])
        .output()
        .expect("running cargo metadata");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let names: BTreeSet<String> = packages.iter().map(|p| p["name"].as_str().unwrap().to_string()).collect();
    packages
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| d["kind"].is_null()) // normal dependencies only
                .map(|d| d["name"].as_str().unwrap().to_string())
                .filter(|n| names.contains(n))
                .collect();
            (p["name"].as_str().unwrap().to_string(), deps)
        })
        .collect()
}

/// Every workspace package `root` links, directly or through others.
fn reachable(graph: &BTreeMap<String, BTreeSet<String>>, root: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut stack: Vec<&str> = graph[root].iter().map(String::as_str).collect();
    while let Some(p) = stack.pop() {
        if seen.insert(p.to_string()) {
            stack.extend(graph.get(p).into_iter().flatten().map(String::as_str));
        }
    }
    seen
}

#[test]
fn no_program_crate_depends_on_another() {
    let graph = workspace_graph();
    for program in PROGRAMS {
        assert!(graph.contains_key(program), "{program} is not a workspace package any more: update PROGRAMS");
        let linked = reachable(&graph, program);
        let others: Vec<&str> = PROGRAMS.iter().copied().filter(|p| *p != program && linked.contains(*p)).collect();
        assert!(others.is_empty(), "{program} links the program crate(s) {others:?}; share code through a room below");
    }
}

#[test]
fn the_simulator_and_the_arm_agent_share_the_robot_model_not_each_other() {
    let graph = workspace_graph();
    for crate_name in ["falcon-sim", "falcon-agent-arm", "falcon-llc"] {
        assert!(graph[crate_name].contains("falcon-robot"), "{crate_name} should read the robot from falcon-robot");
    }
    let robot = reachable(&graph, "falcon-robot");
    assert!(robot.iter().all(|p| p == "falcon-common"), "falcon-robot must stay below the programs: links {robot:?}");
}

#[test]
fn the_coordinator_does_not_link_the_agent_runtime_or_the_simulator() {
    let graph = workspace_graph();
    let linked = reachable(&graph, "falcon-coordinator");
    for forbidden in ["falcon-agent", "falcon-sim", "falcon-agent-arm", "falcon-agent-base"] {
        assert!(!linked.contains(forbidden), "the coordinator links {forbidden}");
    }
}

#[test]
fn no_shipped_crate_depends_on_the_test_crate() {
    // Test doubles live in falcon-tests only; nothing a user builds may pull it in.
    let graph = workspace_graph();
    for (name, deps) in &graph {
        assert!(!deps.contains("falcon-tests"), "{name} depends on falcon-tests (test doubles would ship)");
    }
}
