//! A task as the simulator runs it: the definition from `falcon-tasks` (instruction, phases, start regions,
//! limits) with its stage names resolved to this simulator's success predicates ([`Stage`]).

use std::ops::{Deref, DerefMut};

use falcon_tasks::{Task, TaskError};

use crate::stages::Stage;
use crate::world::cabinet;

#[derive(Debug, Clone, PartialEq)]
pub struct TaskDef {
    def: Task,
    stages: Vec<Stage>,
    success: Vec<Stage>,
}

impl TaskDef {
    /// A shipped task (`t1`, `t2`) or a task file path.
    pub fn load(id_or_path: &str) -> anyhow::Result<TaskDef> {
        Ok(Self::from_def(Task::load(id_or_path)?)?)
    }

    /// A task file's text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> anyhow::Result<TaskDef> {
        Ok(Self::from_def(Task::parse(text, origin)?)?)
    }

    /// Checks what only the simulator knows: that every stage has a predicate and the start fits the cabinet.
    pub fn from_def(def: Task) -> Result<TaskDef, TaskError> {
        let resolve = |list: &str, names: &[String]| {
            names
                .iter()
                .enumerate()
                .map(|(i, name)| {
                    Stage::parse(name).ok_or_else(|| {
                        TaskError::invalid(
                            &def.origin,
                            format!("{list}[{i}]"),
                            format!("`{name}` is not a stage the simulator scores ({})", Stage::known_names()),
                        )
                    })
                })
                .collect::<Result<Vec<_>, _>>()
        };
        let stages = resolve("stages", &def.stages)?;
        let success = resolve("success", def.success_stages())?;
        let opening = def.start.drawer_opening;
        if opening[1] > cabinet::MAX_OPENING {
            return Err(TaskError::invalid(
                &def.origin,
                "start.drawer_opening",
                format!("{opening:?}: the top drawer opens at most {} m", cabinet::MAX_OPENING),
            ));
        }
        Ok(TaskDef { def, stages, success })
    }

    /// The scored stages, in task order.
    pub fn stages(&self) -> &[Stage] {
        &self.stages
    }

    /// The stages whose success is task success.
    pub fn success_stages(&self) -> &[Stage] {
        &self.success
    }

    /// The definition as read, without the simulator's view of it.
    pub fn definition(&self) -> &Task {
        &self.def
    }
}

/// The definition's fields (`id`, `instruction`, `time_limit_s`, `start`, `phases`, `regions`, ...) read and
/// written through the simulator's task. The resolved stages are fixed at load: edit the time limit, the start
/// or the regions here, not `stages`.
impl Deref for TaskDef {
    type Target = Task;
    fn deref(&self) -> &Task {
        &self.def
    }
}

impl DerefMut for TaskDef {
    fn deref_mut(&mut self) -> &mut Task {
        &mut self.def
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T1: &str = include_str!("../../tasks/t1.toml");

    #[test]
    fn shipped_tasks_resolve_to_the_paper_stages() {
        let t1 = TaskDef::load("t1").unwrap();
        assert_eq!(t1.stages(), [Stage::Navigation, Stage::OpenDrawer, Stage::PickToy, Stage::PlaceToy]);
        assert_eq!(t1.success_stages(), t1.stages());
        let t2 = TaskDef::load("t2").unwrap();
        assert_eq!(t2.stages(), [Stage::Navigation, Stage::PlaceToy, Stage::CloseDrawer]);
        assert_eq!(t2.success_stages(), [Stage::PlaceToy, Stage::CloseDrawer]);
        assert_eq!(t2.phases.len(), 4, "phases are not stages");
    }

    #[test]
    fn a_stage_without_a_predicate_is_refused_naming_the_field_and_the_file() {
        let text = T1.replace("\"Pick up Toy\", \"Place Toy\"]", "\"Pick up Toy\", \"Dance\"]");
        let e = TaskDef::parse(&text, "bad.toml").unwrap_err().to_string();
        assert!(e.contains("bad.toml") && e.contains("stages[3]") && e.contains("Dance"), "{e}");
        let text = T1.replace("drawer_opening = [0.0, 0.0]", "drawer_opening = [0.0, 0.5]");
        let e = TaskDef::parse(&text, "bad.toml").unwrap_err().to_string();
        assert!(e.contains("start.drawer_opening"), "{e}");
    }

    #[test]
    fn the_definition_stays_editable_through_the_simulators_task() {
        let mut t2 = TaskDef::load("t2").unwrap();
        t2.time_limit_s = 3.0;
        assert_eq!(t2.definition().time_limit_s, 3.0);
    }
}
