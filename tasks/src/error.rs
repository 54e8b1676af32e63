//! Why a task could not be loaded: every message names the file, and a bad value names its field.

use crate::load::EMBEDDED;

#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    #[error("unknown task `{0}`: use {ids} or a task file path", ids = embedded_ids())]
    Unknown(String),
    #[error("task file {file}: cannot read it: {source}")]
    Read {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// Not TOML, an unknown or missing field, or a value of the wrong type (the message names the field).
    #[error("task file {file}: {message}")]
    Syntax { file: String, message: String },
    #[error("task file {file}: field `{field}` {problem}")]
    Invalid { file: String, field: String, problem: String },
    #[error("task {task} has no region `{region}` (has: {known})")]
    NoRegion { task: String, region: String, known: String },
}

impl TaskError {
    pub fn invalid(file: &str, field: impl Into<String>, problem: impl Into<String>) -> Self {
        TaskError::Invalid { file: file.to_string(), field: field.into(), problem: problem.into() }
    }

    /// The offending field of an [`TaskError::Invalid`] error.
    pub fn field(&self) -> Option<&str> {
        match self {
            TaskError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }
}

fn embedded_ids() -> String {
    EMBEDDED.iter().map(|(id, _, _)| *id).collect::<Vec<_>>().join(", ")
}
