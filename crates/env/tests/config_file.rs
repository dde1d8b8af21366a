//! `configs/env.toml` documents every setting with its default; it must stay in step with the code.

use quadnav_env::EnvConfig;

#[test]
fn the_shipped_config_file_holds_the_defaults() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/env.toml");
    let shipped = EnvConfig::load(&path).unwrap();
    assert_eq!(shipped, EnvConfig::default(), "regenerate configs/env.toml from EnvConfig::default().to_toml()");
    // Every setting is written out, not left to its default.
    let file: toml::Table = std::fs::read_to_string(&path).unwrap().parse().unwrap();
    let defaults = toml::Table::try_from(EnvConfig::default()).unwrap();
    let mut missing = Vec::new();
    for (key, value) in &defaults {
        match (value, file.get(key)) {
            (_, None) => missing.push(key.clone()),
            (toml::Value::Table(inner), Some(toml::Value::Table(written))) => {
                missing.extend(inner.keys().filter(|k| !written.contains_key(*k)).map(|k| format!("{key}.{k}")))
            }
            _ => {}
        }
    }
    assert!(missing.is_empty(), "configs/env.toml does not name {missing:?}");
}
