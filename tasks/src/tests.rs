use crate::{Task, TaskError, EMBEDDED};

const T1: &str = include_str!("../t1.toml");
const T2: &str = include_str!("../t2.toml");

#[test]
fn shipped_tasks_parse() {
    let t1 = Task::load("t1").unwrap();
    assert_eq!(t1.id, "t1");
    assert_eq!(t1.origin, "tasks/t1.toml");
    assert_eq!(t1.stages, ["Navigation", "Open Drawer", "Pick up Toy", "Place Toy"]);
    assert_eq!(t1.success_stages(), t1.stages.as_slice(), "without `success` every stage is needed");
    assert_eq!(t1.phases.len(), 4);
    assert!(!t1.start.holding_toy);
    assert_eq!(t1.time_limit_s, 90.0);
    for task in [&t1, &Task::load("t2").unwrap()] {
        for region in ["center", "left", "right"] {
            task.region(region).unwrap();
        }
        for p in &task.phases {
            assert!(!p.ongoing.is_empty() && !p.done.is_empty() && p.ongoing != p.done, "{p:?}");
        }
    }
}

#[test]
fn task2_has_the_papers_four_phases_and_three_stages() {
    let t2 = Task::load("t2").unwrap();
    let phases: Vec<&str> = t2.phases.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(phases, ["move", "align", "place", "close"]);
    assert_eq!(t2.stages, ["Navigation", "Place Toy", "Close Drawer"]);
    assert_eq!(t2.success_stages(), ["Place Toy", "Close Drawer"]);
    assert_eq!(t2.phases[3].done, "the drawer is fully closed", "the paper's example prompt");
    assert!(t2.start.holding_toy);
}

#[test]
fn a_task_file_loads_by_path() {
    let dir = std::env::temp_dir().join(format!("falcon-tasks-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("short.toml");
    std::fs::write(&path, T2.replace("time_limit_s = 60.0", "time_limit_s = 5.0")).unwrap();
    let task = Task::load(path.to_str().unwrap()).unwrap();
    assert_eq!(task.time_limit_s, 5.0);
    assert_eq!(task.origin, path.display().to_string());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_unknown_id_lists_the_shipped_tasks() {
    let e = Task::load("t9").unwrap_err().to_string();
    assert!(e.contains("`t9`") && e.contains("t1, t2"), "{e}");
    assert_eq!(EMBEDDED.len(), 2);
}

/// `text` with the line starting with `prefix` replaced by `line`.
fn with_line(text: &str, prefix: &str, line: &str) -> String {
    let out: Vec<&str> = text.lines().map(|l| if l.starts_with(prefix) { line } else { l }).collect();
    out.join("\n")
}

/// Asserts `text` is refused with a message naming `field` and the file.
fn refused(text: &str, field: &str) -> TaskError {
    let e = Task::parse(text, "bad.toml").expect_err(field);
    let msg = e.to_string();
    assert!(msg.contains("bad.toml") && msg.contains(field), "expected `{field}` named: {msg}");
    e
}

#[test]
fn bad_files_are_refused_naming_the_field_and_the_file() {
    // Shape: unknown and missing fields, wrong types (serde names the field).
    refused(&T1.replace("time_limit_s", "time_limit"), "time_limit");
    refused(&T1.replace("done = \"the top drawer is open\"\n", ""), "done");
    refused(&T1.replace("holding_toy = false", "holding_toy = 3"), "holding_toy");
    refused(&T1.replace("\nstages = [", "\nstage_list = ["), "stage_list");
    // Values.
    let cases: [(String, &str); 11] = [
        (T1.replace("time_limit_s = 90.0", "time_limit_s = -1.0"), "time_limit_s"),
        (with_line(T1, "instruction =", "instruction = \"  \""), "instruction"),
        (T1.replace("\"Open Drawer\", \"Pick up Toy\"", "\"Open Drawer\", \"Open Drawer\""), "stages[2]"),
        (with_line(T1, "stages =", "stages = []"), "stages"),
        (T2.replace("success = [\"Place Toy\"", "success = [\"Open Drawer\""), "success[0]"),
        (T2.replace("success = [\"Place Toy\", \"Close Drawer\"]", "success = []"), "success"),
        (
            T1.replace("done = \"the top drawer is open\"", "done = \"the robot is pulling the top drawer open\""),
            "phases[1].done",
        ),
        (T1.replace("name = \"pick\"", "name = \"open\""), "phases[2].name"),
        (T1.replace("drawer_opening = [0.0, 0.0]", "drawer_opening = [0.2, 0.1]"), "start.drawer_opening"),
        (T1.replace("yaw_deg = [15.0, 45.0]", "yaw_deg = [15.0, 450.0]"), "regions.right.yaw_deg"),
        (T1.replace("[regions.center]", "[regions.middle]"), "regions"),
    ];
    for (text, field) in &cases {
        assert_ne!(text, T1, "the case for `{field}` changed nothing");
        assert_ne!(text, T2, "the case for `{field}` changed nothing");
        assert_eq!(refused(text, field).field(), Some(*field), "{field}");
    }
}

#[test]
fn too_many_phases_are_refused() {
    let phase = "[[phases]]\nname = \"p{i}\"\nongoing = \"doing {i}\"\ndone = \"did {i}\"\n";
    let extra: String = (0..=falcon_common::msg::MAX_PHASES).map(|i| phase.replace("{i}", &i.to_string())).collect();
    let text = T1.replace("[[phases]]\nname = \"move\"", &format!("{extra}[[phases]]\nname = \"move\""));
    assert_eq!(refused(&text, "phases").field(), Some("phases"));
}
