//! Digests, action keys and seeds. Nothing here looks at paths, mtimes, thread counts or
//! host names: keys are functions of content and declared versions only.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

/// A blake3 digest as 64 lowercase hex characters.
pub type Digest = String;

pub fn digest_bytes(bytes: &[u8]) -> Digest {
    blake3::hash(bytes).to_hex().to_string()
}

/// JSON with object keys sorted at every level, so equal values give equal bytes whatever
/// the map type or feature flags of serde_json.
pub fn canonical_json<T: Serialize>(value: &T) -> Result<serde_json::Value, serde_json::Error> {
    Ok(sort_keys(serde_json::to_value(value)?))
}

fn sort_keys(v: serde_json::Value) -> serde_json::Value {
    match v {
        serde_json::Value::Object(map) => {
            let sorted: BTreeMap<String, serde_json::Value> = map.into_iter().map(|(k, v)| (k, sort_keys(v))).collect();
            serde_json::Value::Object(sorted.into_iter().collect())
        }
        serde_json::Value::Array(a) => serde_json::Value::Array(a.into_iter().map(sort_keys).collect()),
        other => other,
    }
}

/// Length-prefixed fields, so that no two different field lists hash alike.
pub struct KeyHasher(blake3::Hasher);

impl KeyHasher {
    pub fn new(domain: &str) -> Self {
        let mut h = blake3::Hasher::new();
        h.update(domain.as_bytes());
        h.update(&[0]);
        KeyHasher(h)
    }
    pub fn field(&mut self, bytes: &[u8]) -> &mut Self {
        self.0.update(&(bytes.len() as u64).to_le_bytes());
        self.0.update(bytes);
        self
    }
    pub fn str(&mut self, s: &str) -> &mut Self {
        self.field(s.as_bytes())
    }
    pub fn finish(&self) -> Digest {
        self.0.finalize().to_hex().to_string()
    }
}

/// The random generator of one task: seeded by (run seed, stage name, item key) alone.
pub fn task_rng(run_seed: u64, stage: &str, key: &str) -> ChaCha8Rng {
    let mut h = blake3::Hasher::new();
    h.update(b"mogras-seed-v1\0");
    h.update(&run_seed.to_le_bytes());
    h.update(&(stage.len() as u64).to_le_bytes());
    h.update(stage.as_bytes());
    h.update(&(key.len() as u64).to_le_bytes());
    h.update(key.as_bytes());
    ChaCha8Rng::from_seed(*h.finalize().as_bytes())
}

/// A stable 64-bit hash of a key (for sharding): the same on every machine and run.
pub fn stable_hash64(key: &str) -> u64 {
    let d = blake3::hash(key.as_bytes());
    u64::from_le_bytes(d.as_bytes()[..8].try_into().expect("8 bytes"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn canonical_json_sorts_keys() {
        let a: serde_json::Value = serde_json::from_str(r#"{"b":1,"a":{"z":2,"y":[{"q":1,"p":2}]}}"#).unwrap();
        let s = serde_json::to_string(&canonical_json(&a).unwrap()).unwrap();
        assert_eq!(s, r#"{"a":{"y":[{"p":2,"q":1}],"z":2},"b":1}"#);
    }

    #[test]
    fn key_fields_are_length_prefixed() {
        let a = KeyHasher::new("t").str("ab").str("c").finish();
        let b = KeyHasher::new("t").str("a").str("bc").finish();
        assert_ne!(a, b);
    }

    #[test]
    fn rng_depends_on_seed_stage_and_key() {
        let x = |s, st, k| task_rng(s, st, k).random::<u64>();
        assert_eq!(x(1, "a", "k"), x(1, "a", "k"));
        assert_ne!(x(1, "a", "k"), x(2, "a", "k"));
        assert_ne!(x(1, "a", "k"), x(1, "b", "k"));
        assert_ne!(x(1, "a", "k"), x(1, "a", "k2"));
    }
}
