//! The run directory: a content-addressed artifact store plus action manifests.
//!
//! Layout of `DIR/`:
//! - `store/ab/<digest>`: artifact bytes, named by their blake3 digest;
//! - `actions/ab/<action key>.json`: the manifest of one finished task (outcome, part
//!   digests, metrics); a task is done exactly when its manifest exists;
//! - `tmp/`: files being written (never read);
//! - `index/`, `audit/`, `status*.json`, `memo/`: summaries rewritten by every run.
//!
//! Every write goes to `tmp/` under a name no other writer uses (host, process id, a random
//! part and a counter: several nodes may write one run directory on a shared file system),
//! is fsynced, renamed into place, and the destination folder is fsynced, so a killed process
//! or a lost node never leaves a half-written file where a reader can see it. Writers of the
//! same artifact or manifest write the same bytes (content addressing, deterministic stages),
//! so whichever rename lands last is equally right.

use std::collections::BTreeMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};

use crate::hash::{digest_bytes, Digest, KeyHasher};
use crate::stage::MetricValue;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("artifact {digest} is corrupt ({path}): its content hashes to {found}")]
    Corrupt { digest: Digest, path: PathBuf, found: Digest },
    #[error("artifact {digest} is missing from the store ({path})")]
    Missing { digest: Digest, path: PathBuf },
}

impl StoreError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        StoreError::Io { path: path.to_path_buf(), source }
    }
}

/// One output part of a task, by content.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PartRef {
    pub digest: Digest,
    pub size: u64,
}

/// The record of one finished task.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub stage: String,
    pub kind: String,
    pub item: String,
    /// `ok` or `rejected`.
    pub outcome: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub parts: BTreeMap<String, PartRef>,
    pub metrics: BTreeMap<String, MetricValue>,
    /// Digest of (outcome, reason, parts, metrics): what downstream keys hash, so that a rerun
    /// yielding the same bytes leaves downstream cached.
    pub result: Digest,
    /// Wall time of the execution that produced it (not part of `result`).
    pub wall_ms: f64,
}

pub const MANIFEST_FORMAT: u32 = 1;

/// The digest downstream action keys use for an item's result.
pub fn result_digest(
    outcome: &str,
    reason: Option<&str>,
    parts: &BTreeMap<String, PartRef>,
    metrics: &BTreeMap<String, MetricValue>,
) -> Digest {
    let mut h = KeyHasher::new("mogras-result-v1");
    h.str(outcome).str(reason.unwrap_or(""));
    for (name, p) in parts {
        h.str(name).str(&p.digest);
    }
    let m = serde_json::to_string(metrics).expect("metrics serialise");
    h.str(&m);
    h.finish()
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// This process's prefix for temporary names: host, pid and a random part (pids repeat across
/// the nodes of a cluster and after a reboot; the random part tells apart two processes that
/// got the same pid on hosts of the same name).
fn tmp_prefix() -> &'static str {
    static PREFIX: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PREFIX.get_or_init(|| {
        let host: String = host_name().chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
        format!("{host}-{}-{:016x}", std::process::id(), rand::random::<u64>())
    })
}

/// The host's name (`gethostname`), or `unknown-host`.
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname writes at most that many bytes.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match std::str::from_utf8(&buf[..end]) {
        Ok(h) if rc == 0 && !h.is_empty() => h.to_string(),
        _ => "unknown-host".to_string(),
    }
}

/// Fsyncs a folder, so that a rename into it survives a crash of the node.
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    fs::File::open(dir)?.sync_all()
}

/// Handle on a run directory.
#[derive(Clone, Debug)]
pub struct Store {
    root: PathBuf,
}

impl Store {
    /// Opens (creating if needed) the run directory `root`.
    pub fn open(root: &Path) -> Result<Store, StoreError> {
        for sub in ["store", "actions", "tmp", "index", "audit", "memo"] {
            let p = root.join(sub);
            fs::create_dir_all(&p).map_err(|e| StoreError::io(&p, e))?;
        }
        Ok(Store { root: root.to_path_buf() })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn blob_path(&self, digest: &str) -> PathBuf {
        self.root.join("store").join(&digest[..2]).join(digest)
    }

    fn manifest_path(&self, action: &str) -> PathBuf {
        self.root.join("actions").join(&action[..2]).join(format!("{action}.json"))
    }

    /// Writes `bytes` to `path` through a temporary file: write, fsync the file, rename, fsync
    /// the destination folder (a new folder is fsynced into its parent too).
    pub fn write_atomic(&self, path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
        let parent = path.parent().unwrap_or(Path::new("."));
        if !parent.is_dir() {
            fs::create_dir_all(parent).map_err(|e| StoreError::io(parent, e))?;
            if let Some(grand) = parent.parent() {
                sync_dir(grand).map_err(|e| StoreError::io(grand, e))?;
            }
        }
        let n = TMP_COUNTER.fetch_add(1, Ordering::Relaxed);
        let tmp = self.root.join("tmp").join(format!("{}-{n}.tmp", tmp_prefix()));
        {
            let mut f = fs::File::create(&tmp).map_err(|e| StoreError::io(&tmp, e))?;
            f.write_all(bytes).map_err(|e| StoreError::io(&tmp, e))?;
            f.sync_all().map_err(|e| StoreError::io(&tmp, e))?;
        }
        fs::rename(&tmp, path).map_err(|e| {
            let _ = fs::remove_file(&tmp);
            StoreError::io(path, e)
        })?;
        sync_dir(parent).map_err(|e| StoreError::io(parent, e))
    }

    /// [`Store::write_atomic`], skipped when the file already holds exactly these bytes (a
    /// no-op re-run then rewrites no summary file).
    pub fn write_if_changed(&self, path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
        if let Ok(m) = fs::metadata(path) {
            if m.len() == bytes.len() as u64 && fs::read(path).map(|b| b == bytes).unwrap_or(false) {
                return Ok(());
            }
        }
        self.write_atomic(path, bytes)
    }

    /// Stores an artifact; returns its reference. Writing an artifact that is already stored
    /// (same digest, same size) is skipped, so concurrent writers are harmless.
    pub fn put_blob(&self, bytes: &[u8]) -> Result<PartRef, StoreError> {
        let digest = digest_bytes(bytes);
        let path = self.blob_path(&digest);
        let size = bytes.len() as u64;
        match fs::metadata(&path) {
            Ok(m) if m.len() == size => {}
            _ => self.write_atomic(&path, bytes)?,
        }
        Ok(PartRef { digest, size })
    }

    /// Reads an artifact and checks its digest; a mismatch is [`StoreError::Corrupt`].
    pub fn read_blob(&self, part: &PartRef) -> Result<Vec<u8>, StoreError> {
        let path = self.blob_path(&part.digest);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(StoreError::Missing { digest: part.digest.clone(), path })
            }
            Err(e) => return Err(StoreError::io(&path, e)),
        };
        let found = digest_bytes(&bytes);
        if found != part.digest {
            return Err(StoreError::Corrupt { digest: part.digest.clone(), path, found });
        }
        Ok(bytes)
    }

    /// A cheap check (no hashing) that a part is present with the right size.
    pub fn blob_present(&self, part: &PartRef) -> bool {
        fs::metadata(self.blob_path(&part.digest)).map(|m| m.len() == part.size).unwrap_or(false)
    }

    /// Checks a part's digest, removing it from the store if it does not match.
    pub fn verify_blob(&self, part: &PartRef) -> Result<(), StoreError> {
        match self.read_blob(part) {
            Err(e @ StoreError::Corrupt { .. }) => {
                self.remove_blob(&part.digest);
                Err(e)
            }
            other => other.map(|_| ()),
        }
    }

    pub fn remove_blob(&self, digest: &str) {
        let _ = fs::remove_file(self.blob_path(digest));
    }

    /// The manifest of an action, if the action is done. An unreadable manifest is removed
    /// and reported as absent (the task reruns).
    pub fn get_manifest(&self, action: &str) -> Result<Option<Manifest>, StoreError> {
        let path = self.manifest_path(action);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(StoreError::io(&path, e)),
        };
        match serde_json::from_slice::<Manifest>(&bytes) {
            Ok(m) if m.format == MANIFEST_FORMAT => Ok(Some(m)),
            _ => {
                tracing::warn!("discarding unreadable manifest {}", path.display());
                let _ = fs::remove_file(&path);
                Ok(None)
            }
        }
    }

    pub fn put_manifest(&self, action: &str, m: &Manifest) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(m).expect("manifest serialises");
        self.write_atomic(&self.manifest_path(action), &bytes)
    }

    pub fn remove_manifest(&self, action: &str) {
        let _ = fs::remove_file(self.manifest_path(action));
    }

    /// Removes temporary files older than `max_age` (left by killed processes). Younger ones
    /// may belong to a process still writing (another shard), so they stay.
    pub fn clean_tmp(&self, max_age: std::time::Duration) {
        let dir = self.root.join("tmp");
        let Ok(entries) = fs::read_dir(&dir) else { return };
        let now = std::time::SystemTime::now();
        for e in entries.flatten() {
            let old = e
                .metadata()
                .and_then(|m| m.modified())
                .map(|t| now.duration_since(t).unwrap_or_default() > max_age)
                .unwrap_or(false);
            if old {
                let _ = fs::remove_file(e.path());
            }
        }
    }

    /// Every artifact in the store: (digest from the file name, path).
    pub fn list_blobs(&self) -> Vec<(String, PathBuf)> {
        let mut out = Vec::new();
        let Ok(dirs) = fs::read_dir(self.root.join("store")) else { return out };
        for d in dirs.flatten() {
            let Ok(files) = fs::read_dir(d.path()) else { continue };
            for f in files.flatten() {
                out.push((f.file_name().to_string_lossy().to_string(), f.path()));
            }
        }
        out.sort();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mogras-store-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn blobs_round_trip_and_corruption_is_detected() {
        let d = tmpdir("blob");
        let s = Store::open(&d).unwrap();
        let p = s.put_blob(b"hello").unwrap();
        assert_eq!(s.read_blob(&p).unwrap(), b"hello");
        assert!(s.blob_present(&p));
        // Flip a byte.
        let path = s.blob_path(&p.digest);
        let mut b = fs::read(&path).unwrap();
        b[0] ^= 1;
        fs::write(&path, b).unwrap();
        assert!(matches!(s.read_blob(&p), Err(StoreError::Corrupt { .. })));
        assert!(s.verify_blob(&p).is_err());
        assert!(!path.exists(), "a corrupt artifact is removed");
        let _ = fs::remove_dir_all(&d);
    }

    /// Metrics pass through manifests as JSON: a cached task's metrics must be exactly those of
    /// the execution (serde_json's `float_roundtrip`), or a resumed run's downstream items and
    /// audit tables differ in the last bits from an uninterrupted run's.
    #[test]
    fn manifest_metrics_round_trip_exactly() {
        use rand::{Rng, SeedableRng};
        let d = tmpdir("floats");
        let s = Store::open(&d).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut values: Vec<f64> = vec![0.1, 1.0 / 3.0, -0.0, 5e-324, f64::MAX, f64::MIN_POSITIVE, 1e21, 3.0];
        values.extend((0..2000).map(|_| f64::from_bits(rng.random::<u64>())).filter(|x| x.is_finite()));
        values.extend((0..2000).map(|_| rng.random::<f32>() as f64 * 7.3));
        values.extend((0..2000).map(|_| f32::from_bits(rng.random::<u32>() >> 2) as f64));
        for (i, chunk) in values.chunks(64).enumerate() {
            let metrics: BTreeMap<String, MetricValue> =
                chunk.iter().enumerate().map(|(j, &x)| (format!("m{j:02}"), MetricValue::F64(x))).collect();
            let m = Manifest {
                format: MANIFEST_FORMAT,
                stage: "s".into(),
                kind: "k".into(),
                item: format!("i{i}"),
                outcome: "ok".into(),
                reason: None,
                parts: BTreeMap::new(),
                result: result_digest("ok", None, &BTreeMap::new(), &metrics),
                metrics,
                wall_ms: 0.1 + i as f64 / 7.0,
            };
            let key = format!("{:064x}", i + 1);
            s.put_manifest(&key, &m).unwrap();
            let back = s.get_manifest(&key).unwrap().unwrap();
            for (name, v) in &m.metrics {
                let (MetricValue::F64(a), Some(MetricValue::F64(b))) = (v, back.metrics.get(name)) else {
                    panic!("metric {name}: {v:?} came back as {:?}", back.metrics.get(name));
                };
                assert_eq!(a.to_bits(), b.to_bits(), "metric {name}: {a:e} came back as {b:e}");
            }
            assert_eq!(back.wall_ms.to_bits(), m.wall_ms.to_bits());
            assert_eq!(result_digest("ok", None, &BTreeMap::new(), &back.metrics), m.result);
        }
        let _ = fs::remove_dir_all(&d);
    }

    #[test]
    fn temporary_names_are_unique_per_process_and_host() {
        let p = tmp_prefix();
        assert!(p.contains(&format!("-{}-", std::process::id())), "{p}");
        assert!(p.starts_with(
            &host_name().chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect::<String>()
        ));
        assert_eq!(p.rsplit('-').next().unwrap().len(), 16, "{p}");
    }

    #[test]
    fn unreadable_manifest_counts_as_absent() {
        let d = tmpdir("manifest");
        let s = Store::open(&d).unwrap();
        let key = "ab".repeat(32);
        let path = s.manifest_path(&key);
        fs::create_dir_all(path.parent().unwrap()).unwrap();
        fs::write(&path, b"{ not json").unwrap();
        assert!(s.get_manifest(&key).unwrap().is_none());
        assert!(!path.exists());
        let _ = fs::remove_dir_all(&d);
    }
}
