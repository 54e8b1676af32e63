//! Where task definitions come from: the files shipped in this crate, or any TOML file by path.

use std::path::Path;

use crate::def::Task;
use crate::error::TaskError;
use crate::validate::validate;

/// The shipped tasks: id, file name (for messages), text.
pub const EMBEDDED: [(&str, &str, &str); 2] =
    [("t1", "tasks/t1.toml", include_str!("../t1.toml")), ("t2", "tasks/t2.toml", include_str!("../t2.toml"))];

impl Task {
    /// A shipped task (`t1`, `t2`) by id, or else a task file by path.
    pub fn load(id_or_path: &str) -> Result<Task, TaskError> {
        if let Some((_, file, text)) = EMBEDDED.iter().find(|(id, _, _)| *id == id_or_path) {
            return Task::parse(text, file);
        }
        let path = Path::new(id_or_path);
        if !path.exists() {
            return Err(TaskError::Unknown(id_or_path.to_string()));
        }
        Task::from_file(path)
    }

    /// A task file by path.
    pub fn from_file(path: &Path) -> Result<Task, TaskError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| TaskError::Read { file: file.clone(), source })?;
        Task::parse(&text, &file)
    }

    /// Parses and validates a task file's text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Task, TaskError> {
        let mut task: Task =
            toml::from_str(text).map_err(|e| TaskError::Syntax { file: file.to_string(), message: e.to_string() })?;
        task.origin = file.to_string();
        validate(&task)?;
        Ok(task)
    }
}
