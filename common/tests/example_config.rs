//! The example config in the repository documents the real defaults.

#[test]
fn the_documented_example_config_is_the_default_config() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/falcon.example.toml");
    let config = falcon_common::FalconConfig::load(&path).unwrap();
    assert_eq!(config, falcon_common::FalconConfig::default(), "config/falcon.example.toml drifted from the defaults");
}
