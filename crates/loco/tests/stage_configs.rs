//! The training stages' environment files (`configs/cpu-tune-*.toml`, as `scripts/train-cpu.sh`
//! passes them) layered over their preset give the environments the shipped policy's stages
//! recorded in `training/<stage>/run.toml`.

use quadnav_env::EnvConfig;
use quadnav_loco::train::preset;

/// The `[env]` of a run.toml; runs before the sections nested wrote `[rewards]`, `[domain]`, …
/// at the top level, beside `[env]`'s scalars.
fn recorded_env(run: &toml::Table) -> toml::Table {
    let mut env = run["env"].as_table().expect("an [env] table").clone();
    let sections: toml::Table = toml::from_str(&EnvConfig::default().to_toml()).unwrap();
    for name in sections.iter().filter(|(_, v)| v.is_table()).map(|(name, _)| name) {
        if let (false, Some(top)) = (env.contains_key(name), run.get(name)) {
            env.insert(name.clone(), top.clone());
        }
    }
    env
}

#[test]
fn stage_configs_over_their_preset_reproduce_the_recorded_environments() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    // (stage, its config, the --envs and --seed of scripts/train-cpu.sh)
    for (stage, config, envs, seed) in [
        ("cpu-careful", "cpu-tune-careful", 256, 4),
        ("cpu-careful2", "cpu-tune-careful2", 256, 5),
        ("cpu-joints", "cpu-tune-joints", 256, 6),
    ] {
        let mut layered =
            EnvConfig::load_over(&root.join(format!("configs/{config}.toml")), &preset("cpu-tune").unwrap().env)
                .unwrap();
        layered.num_envs = envs;
        layered.seed = seed;
        let run: toml::Table =
            toml::from_str(&std::fs::read_to_string(root.join(format!("training/{stage}/run.toml"))).unwrap()).unwrap();
        let recorded = EnvConfig::from_toml(&toml::to_string(&recorded_env(&run)).unwrap(), stage).unwrap();
        assert_eq!(layered, recorded, "{stage}");
    }
}
