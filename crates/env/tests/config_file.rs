//! `configs/env.toml` documents every setting with its default; it must stay in step with the code.

use quadnav_env::EnvConfig;

#[test]
fn the_shipped_config_file_holds_the_defaults() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/env.toml");
    let shipped = EnvConfig::load(&path).unwrap();
    assert_eq!(shipped, EnvConfig::default(), "regenerate configs/env.toml from EnvConfig::default().to_toml()");
}
