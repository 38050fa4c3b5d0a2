//! Sequence keys: every item from `walk_align` on is keyed `scene/object/placement/clip`.

/// The parts of a sequence key `scene/object/placement/clip` (the clip key may hold `/`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SequenceKey {
    pub scene: String,
    pub object: String,
    /// The placement item's key, `scene/object/placement`.
    pub placement: String,
    pub clip: String,
}

impl SequenceKey {
    pub fn parse(key: &str) -> anyhow::Result<SequenceKey> {
        let parts: Vec<&str> = key.split('/').collect();
        anyhow::ensure!(parts.len() >= 4, "sequence key `{key}` is not scene/object/placement/clip");
        Ok(SequenceKey {
            scene: parts[0].into(),
            object: parts[1].into(),
            placement: parts[..3].join("/"),
            clip: parts[3..].join("/"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_keys_whose_clip_holds_slashes() {
        let k = SequenceKey::parse("scene0001_00/cup/p1/walk_a/b").unwrap();
        assert_eq!((k.scene.as_str(), k.object.as_str()), ("scene0001_00", "cup"));
        assert_eq!((k.placement.as_str(), k.clip.as_str()), ("scene0001_00/cup/p1", "walk_a/b"));
        assert!(SequenceKey::parse("scene/cup/p1").unwrap_err().to_string().contains("not scene/object"));
    }
}
