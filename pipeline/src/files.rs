//! Dataset input files: reading and content digests.
//!
//! Keys use content digests. A (path, size, mtime, inode) memo in `DIR/memo/files.json`
//! saves re-hashing big unchanged inputs on a re-run; when any of the four differs, the file
//! is hashed again.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use crate::config::is_safe_relative;
use crate::hash::{digest_bytes, Digest};

#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("dataset input `{0}` is not defined in [inputs]")]
    UnknownInput(String),
    #[error("dataset path `{0}` must be relative to its input root, without `..`")]
    UnsafePath(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
struct MemoEntry {
    size: u64,
    mtime_ns: i128,
    inode: u64,
    digest: Digest,
}

/// Reads dataset files and digests them, with the stat memo.
pub struct DatasetFiles {
    roots: BTreeMap<String, PathBuf>,
    memo: Mutex<HashMap<String, MemoEntry>>,
    memo_path: PathBuf,
    /// Bytes of files read by several tasks (a body model file, a label map), kept while
    /// their stat is unchanged, up to [`BYTE_CACHE_LIMIT`] in all.
    bytes: Mutex<ByteCache>,
}

#[derive(Default)]
struct ByteCache {
    total: usize,
    files: HashMap<PathBuf, ((u64, i128, u64), Arc<Vec<u8>>)>,
    /// Files read once: a file is cached on its second read, so files read by one task
    /// only (most scene files) never fill the cache.
    seen: std::collections::HashSet<PathBuf>,
}

/// Largest total size of the file-bytes cache.
pub const BYTE_CACHE_LIMIT: usize = 1 << 30;

fn stat(path: &Path) -> std::io::Result<(u64, i128, u64)> {
    let m = std::fs::metadata(path)?;
    let mtime = m
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as i128)
        .unwrap_or(0);
    #[cfg(unix)]
    let inode = std::os::unix::fs::MetadataExt::ino(&m);
    #[cfg(not(unix))]
    let inode = 0;
    Ok((m.len(), mtime, inode))
}

impl DatasetFiles {
    pub fn new(roots: BTreeMap<String, PathBuf>, memo_path: PathBuf) -> Self {
        let memo = std::fs::read(&memo_path)
            .ok()
            .and_then(|b| serde_json::from_slice::<HashMap<String, MemoEntry>>(&b).ok())
            .unwrap_or_default();
        DatasetFiles { roots, memo: Mutex::new(memo), memo_path, bytes: Mutex::new(ByteCache::default()) }
    }

    pub fn resolve(&self, input: &str, rel: &str) -> Result<PathBuf, FileError> {
        let root = self.roots.get(input).ok_or_else(|| FileError::UnknownInput(input.to_string()))?;
        if rel.is_empty() {
            return Ok(root.clone());
        }
        if !is_safe_relative(rel) {
            return Err(FileError::UnsafePath(rel.to_string()));
        }
        Ok(root.join(rel))
    }

    pub fn read(&self, input: &str, rel: &str) -> Result<Arc<Vec<u8>>, FileError> {
        let path = self.resolve(input, rel)?;
        let st = stat(&path).map_err(|source| FileError::Io { path: path.clone(), source })?;
        if let Some((s, b)) = self.bytes.lock().expect("cache lock").files.get(&path) {
            if *s == st {
                return Ok(b.clone());
            }
        }
        let bytes = Arc::new(std::fs::read(&path).map_err(|source| FileError::Io { path: path.clone(), source })?);
        let mut cache = self.bytes.lock().expect("cache lock");
        if !cache.seen.insert(path.clone()) && cache.total + bytes.len() <= BYTE_CACHE_LIMIT {
            cache.total += bytes.len();
            if let Some((_, old)) = cache.files.insert(path, (st, bytes.clone())) {
                cache.total -= old.len();
            }
        }
        Ok(bytes)
    }

    pub fn exists(&self, input: &str, rel: &str) -> bool {
        self.resolve(input, rel).map(|p| p.is_file()).unwrap_or(false)
    }

    /// The content digest of a file, from the memo when its stat is unchanged.
    pub fn digest(&self, input: &str, rel: &str) -> Result<Digest, FileError> {
        let path = self.resolve(input, rel)?;
        let (size, mtime_ns, inode) = stat(&path).map_err(|source| FileError::Io { path: path.clone(), source })?;
        let memo_key = std::fs::canonicalize(&path).unwrap_or(path.clone()).display().to_string();
        if let Some(e) = self.memo.lock().expect("memo lock").get(&memo_key) {
            if e.size == size && e.mtime_ns == mtime_ns && e.inode == inode {
                return Ok(e.digest.clone());
            }
        }
        let bytes = std::fs::read(&path).map_err(|source| FileError::Io { path: path.clone(), source })?;
        let digest = digest_bytes(&bytes);
        self.memo
            .lock()
            .expect("memo lock")
            .insert(memo_key, MemoEntry { size, mtime_ns, inode, digest: digest.clone() });
        Ok(digest)
    }

    /// Regular files under `dir` of `input`, recursively, as sorted relative paths.
    pub fn list(&self, input: &str, dir: &str) -> Result<Vec<String>, FileError> {
        let base = self.resolve(input, "")?;
        let start = self.resolve(input, dir)?;
        let mut out = Vec::new();
        let mut stack = vec![start];
        while let Some(d) = stack.pop() {
            let entries = match std::fs::read_dir(&d) {
                Ok(e) => e,
                Err(source) => return Err(FileError::Io { path: d, source }),
            };
            for e in entries.flatten() {
                let p = e.path();
                let ft = match e.file_type() {
                    Ok(t) => t,
                    Err(_) => continue,
                };
                if ft.is_dir() || (ft.is_symlink() && p.is_dir()) {
                    stack.push(p);
                } else if let Ok(rel) = p.strip_prefix(&base) {
                    out.push(rel.to_string_lossy().replace('\\', "/"));
                }
            }
        }
        out.sort();
        Ok(out)
    }

    /// Persists the memo (best effort: it is only a cache).
    pub fn save_memo(&self, write: impl Fn(&Path, &[u8]) -> Result<(), crate::store::StoreError>) {
        let memo = self.memo.lock().expect("memo lock");
        let sorted: BTreeMap<&String, &MemoEntry> = memo.iter().collect();
        if let Ok(bytes) = serde_json::to_vec(&sorted) {
            let _ = write(&self.memo_path, &bytes);
        }
    }
}
