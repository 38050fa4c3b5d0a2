use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    #[error("body model array `{key}`: {problem}")]
    BadArray { key: &'static str, problem: String },
    #[error("body model file {path}: key `{key}`: {problem}")]
    File { path: PathBuf, key: String, problem: String },
    #[error("body model file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("pose parameters: {0}")]
    Params(String),
}
