//! Episode metadata, stored as the MCAP Metadata record [`METADATA_NAME`].

use std::collections::BTreeMap;

/// Name of the MCAP Metadata record that describes the episode.
pub const METADATA_NAME: &str = "falcon.episode";
const EXTRA_PREFIX: &str = "extra.";

/// What an episode is: the `Reset` that opened it plus free-form extras (robot, recorder, ...).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct EpisodeMeta {
    pub episode_id: u64,
    pub task_id: String,
    pub seed: u64,
    pub region: String,
    pub extra: BTreeMap<String, String>,
}

impl EpisodeMeta {
    /// The flat string map of the Metadata record; extras are stored under `extra.{key}`.
    pub(crate) fn to_map(&self) -> BTreeMap<String, String> {
        let mut map = BTreeMap::new();
        map.insert("episode_id".to_string(), self.episode_id.to_string());
        map.insert("task_id".to_string(), self.task_id.clone());
        map.insert("seed".to_string(), self.seed.to_string());
        map.insert("region".to_string(), self.region.clone());
        for (k, v) in &self.extra {
            map.insert(format!("{EXTRA_PREFIX}{k}"), v.clone());
        }
        map
    }

    pub(crate) fn from_map(map: &BTreeMap<String, String>) -> Result<Self, String> {
        let get = |key: &str| map.get(key).ok_or_else(|| format!("missing `{key}`"));
        let number = |key: &str| -> Result<u64, String> {
            get(key)?.parse().map_err(|e| format!("`{key}` is not a number: {e}"))
        };
        let extra =
            map.iter().filter_map(|(k, v)| k.strip_prefix(EXTRA_PREFIX).map(|k| (k.to_string(), v.clone()))).collect();
        Ok(Self {
            episode_id: number("episode_id")?,
            task_id: get("task_id")?.clone(),
            seed: number("seed")?,
            region: get("region")?.clone(),
            extra,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_map_round_trips() {
        let meta = EpisodeMeta {
            episode_id: 7,
            task_id: "t1".into(),
            seed: 42,
            region: "kitchen".into(),
            extra: [("robot".to_string(), "go2".to_string())].into(),
        };
        assert_eq!(EpisodeMeta::from_map(&meta.to_map()).unwrap(), meta);
        let mut broken = meta.to_map();
        broken.insert("seed".into(), "x".into());
        assert!(EpisodeMeta::from_map(&broken).unwrap_err().contains("seed"));
    }
}
