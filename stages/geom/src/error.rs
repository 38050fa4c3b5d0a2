//! One error type for every reader and writer of the crate, so that callers get the file
//! name and the problem in every message whichever format failed.

use std::path::Path;

/// An error from a reader, a writer or a query, always naming the file (or the in-memory
/// name the caller gave for the bytes) and what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The bytes do not follow the format.
    #[error("{file}: {problem}")]
    Format { file: String, problem: String },
    /// A key of an npz archive or JSON document is missing or has the wrong shape or type.
    #[error("{file}: key `{key}`: expected {expected}, found {found}")]
    Key { file: String, key: String, expected: String, found: String },
    /// The file parsed but its content is not a valid mesh.
    #[error("{file}: invalid mesh: {error}")]
    InvalidMesh { file: String, error: crate::mesh::MeshError },
    /// The file's kind of data is known but deliberately not read.
    #[error("{file}: unsupported: {problem}")]
    Unsupported { file: String, problem: String },
    /// Reading or writing the file itself failed. (The I/O error is part of the message
    /// rather than a `source`, so that chained reports do not print it twice.)
    #[error("{file}: {error}")]
    Io { file: String, error: std::io::Error },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn format(file: &str, problem: impl Into<String>) -> Self {
        Error::Format { file: file.to_string(), problem: problem.into() }
    }
    pub(crate) fn unsupported(file: &str, problem: impl Into<String>) -> Self {
        Error::Unsupported { file: file.to_string(), problem: problem.into() }
    }
    pub(crate) fn key(file: &str, key: &str, expected: impl Into<String>, found: impl Into<String>) -> Self {
        Error::Key { file: file.to_string(), key: key.to_string(), expected: expected.into(), found: found.into() }
    }
    pub(crate) fn invalid_mesh(file: &str, error: crate::mesh::MeshError) -> Self {
        Error::InvalidMesh { file: file.to_string(), error }
    }
}

/// Reads a whole file, naming it in the error.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|error| Error::Io { file: path.display().to_string(), error })
}

/// Writes a whole file through a temporary sibling and a rename, so that a crash never
/// leaves a half-written mesh under the final name.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |error| Error::Io { file: path.display().to_string(), error };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}
