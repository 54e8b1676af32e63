//! Task definitions: data files (`sim/tasks/*.toml`) with the instruction, the phases with their ongoing and
//! done prompts (the coordinator's language-defined phases), the start regions and the time limit.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::stages::Stage;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskDef {
    pub id: String,
    pub name: String,
    pub instruction: String,
    pub time_limit_s: f32,
    pub start: StartDef,
    pub phases: Vec<PhaseDef>,
    pub regions: BTreeMap<String, RegionDef>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartDef {
    pub drawer_opening: [f32; 2],
    pub holding_toy: bool,
    pub toy_x: [f32; 2],
    pub toy_y: [f32; 2],
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhaseDef {
    /// A stage with a success predicate (sim/src/stages.rs): Navigation, Open Drawer, Pick up Toy, Place Toy,
    /// Close Drawer.
    pub name: String,
    pub ongoing: String,
    pub done: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegionDef {
    pub x: [f32; 2],
    pub y: [f32; 2],
    pub yaw_deg: [f32; 2],
}

const EMBEDDED: [(&str, &str); 2] =
    [("t1", include_str!("../tasks/t1.toml")), ("t2", include_str!("../tasks/t2.toml"))];

impl TaskDef {
    /// A task shipped with the simulator (`t1`, `t2`), or a TOML file path.
    pub fn load(id_or_path: &str) -> anyhow::Result<TaskDef> {
        if let Some((_, text)) = EMBEDDED.iter().find(|(id, _)| *id == id_or_path) {
            return Self::parse(text, id_or_path);
        }
        let path = Path::new(id_or_path);
        if !path.exists() {
            anyhow::bail!("unknown task `{id_or_path}`: use t1, t2 or a task file path");
        }
        Self::parse(&std::fs::read_to_string(path)?, id_or_path)
    }

    pub fn parse(text: &str, origin: &str) -> anyhow::Result<TaskDef> {
        let task: TaskDef = toml::from_str(text).map_err(|e| anyhow::anyhow!("task {origin}: {e}"))?;
        task.validate().map_err(|e| anyhow::anyhow!("task {origin}: {e}"))?;
        Ok(task)
    }

    fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.time_limit_s > 0.0, "field `time_limit_s` must be positive");
        anyhow::ensure!(!self.phases.is_empty(), "field `phases` is empty");
        anyhow::ensure!(self.phases.len() <= falcon_common::msg::MAX_PHASES, "field `phases`: too many");
        for p in &self.phases {
            Stage::parse(&p.name).ok_or_else(|| anyhow::anyhow!("field `phases.name`: unknown stage `{}`", p.name))?;
        }
        anyhow::ensure!(self.regions.contains_key("center"), "field `regions` needs a `center` region");
        for (name, r) in &self.regions {
            for (f, v) in [("x", r.x), ("y", r.y), ("yaw_deg", r.yaw_deg)] {
                anyhow::ensure!(v[0] <= v[1], "field `regions.{name}.{f}` is not [min, max]");
            }
        }
        Ok(())
    }

    pub fn stages(&self) -> Vec<Stage> {
        self.phases.iter().map(|p| Stage::parse(&p.name).expect("validated")).collect()
    }

    pub fn region(&self, name: &str) -> anyhow::Result<&RegionDef> {
        self.regions.get(name).ok_or_else(|| {
            anyhow::anyhow!(
                "task {} has no region `{name}` (has: {:?})",
                self.id,
                self.regions.keys().collect::<Vec<_>>()
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_tasks_load_with_the_paper_stages() {
        let t1 = TaskDef::load("t1").unwrap();
        assert_eq!(t1.stages(), vec![Stage::Navigation, Stage::OpenDrawer, Stage::PickToy, Stage::PlaceToy]);
        let t2 = TaskDef::load("t2").unwrap();
        assert_eq!(t2.stages(), vec![Stage::Navigation, Stage::PlaceToy, Stage::CloseDrawer]);
        for t in [&t1, &t2] {
            for r in ["center", "left", "right"] {
                t.region(r).unwrap();
            }
        }
    }

    #[test]
    fn bad_task_files_name_the_field() {
        let text = include_str!("../tasks/t1.toml").replace("name = \"Place Toy\"", "name = \"Dance\"");
        assert!(TaskDef::parse(&text, "x").unwrap_err().to_string().contains("Dance"));
        let text = include_str!("../tasks/t1.toml").replace("time_limit_s", "time_limit");
        assert!(TaskDef::parse(&text, "x").unwrap_err().to_string().contains("time_limit"));
    }
}
