//! The rules a task file must satisfy beyond its TOML shape. Which stage names exist is the simulator's
//! business (it owns the predicates); here a stage list only has to be a non-empty list of distinct names.

use std::collections::BTreeSet;

use falcon_common::msg::MAX_PHASES;

use crate::def::Task;
use crate::error::TaskError;

pub(crate) fn validate(task: &Task) -> Result<(), TaskError> {
    let bad = |field: &str, problem: String| TaskError::invalid(&task.origin, field, problem);
    let text = |field: &str, value: &str| {
        if value.trim().is_empty() {
            Err(bad(field, "is empty".into()))
        } else if value.chars().any(char::is_control) {
            Err(bad(field, "contains control characters".into()))
        } else {
            Ok(())
        }
    };
    let range = |field: &str, r: [f32; 2]| {
        if !(r[0].is_finite() && r[1].is_finite()) {
            Err(bad(field, format!("{r:?} is not finite")))
        } else if r[0] > r[1] {
            Err(bad(field, format!("{r:?} is not [min, max]")))
        } else {
            Ok(())
        }
    };

    text("id", &task.id)?;
    if !task.id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(bad("id", format!("`{}` may hold only letters, digits, `-` and `_`", task.id)));
    }
    text("name", &task.name)?;
    text("instruction", &task.instruction)?;
    if !(task.time_limit_s.is_finite() && task.time_limit_s > 0.0) {
        return Err(bad("time_limit_s", format!("must be a positive number of seconds, not {}", task.time_limit_s)));
    }

    if task.stages.is_empty() {
        return Err(bad("stages", "is empty: a task scores at least one stage".into()));
    }
    distinct_names(task, task.stages.iter().map(String::as_str), |i| format!("stages[{i}]"))?;
    if let Some(success) = &task.success {
        if success.is_empty() {
            return Err(bad("success", "is empty: leave it out to need every stage".into()));
        }
        distinct_names(task, success.iter().map(String::as_str), |i| format!("success[{i}]"))?;
        if let Some((i, s)) = success.iter().enumerate().find(|(_, s)| !task.stages.contains(s)) {
            return Err(bad(&format!("success[{i}]"), format!("`{s}` is not one of `stages`")));
        }
    }

    let start = &task.start;
    range("start.drawer_opening", start.drawer_opening)?;
    if start.drawer_opening[0] < 0.0 {
        return Err(bad("start.drawer_opening", format!("{:?} is negative", start.drawer_opening)));
    }
    range("start.toy_x", start.toy_x)?;
    range("start.toy_y", start.toy_y)?;

    if task.phases.is_empty() {
        return Err(bad("phases", "is empty: the coordinator needs at least one phase".into()));
    }
    if task.phases.len() > MAX_PHASES {
        return Err(bad("phases", format!("has {} phases, at most {MAX_PHASES}", task.phases.len())));
    }
    distinct_names(task, task.phases.iter().map(|p| p.name.as_str()), |i| format!("phases[{i}].name"))?;
    for (i, p) in task.phases.iter().enumerate() {
        text(&format!("phases[{i}].ongoing"), &p.ongoing)?;
        text(&format!("phases[{i}].done"), &p.done)?;
        // Progress within a phase is the similarity difference of the two prompts: equal prompts carry none.
        if p.ongoing.trim() == p.done.trim() {
            return Err(bad(&format!("phases[{i}].done"), "is the same as its `ongoing` prompt".into()));
        }
    }

    if !task.regions.contains_key("center") {
        return Err(bad("regions", "needs a `center` region (the training distribution)".into()));
    }
    for (name, r) in &task.regions {
        range(&format!("regions.{name}.x"), r.x)?;
        range(&format!("regions.{name}.y"), r.y)?;
        range(&format!("regions.{name}.yaw_deg"), r.yaw_deg)?;
        if r.yaw_deg[0] < -180.0 || r.yaw_deg[1] > 180.0 {
            return Err(bad(&format!("regions.{name}.yaw_deg"), format!("{:?} is outside [-180, 180]", r.yaw_deg)));
        }
    }
    Ok(())
}

/// Each name non-empty and none twice; `field(i)` names the i-th name's field.
fn distinct_names<'a>(
    task: &Task,
    names: impl Iterator<Item = &'a str>,
    field: impl Fn(usize) -> String,
) -> Result<(), TaskError> {
    let mut seen = BTreeSet::new();
    for (i, name) in names.enumerate() {
        let field = field(i);
        if name.trim().is_empty() {
            return Err(TaskError::invalid(&task.origin, field, "is empty"));
        }
        if !seen.insert(name) {
            return Err(TaskError::invalid(&task.origin, field, format!("`{name}` appears twice")));
        }
    }
    Ok(())
}
