//! The training stages' environment files (`configs/cpu-tune-*.toml`, with the `--envs` and
//! `--seed` that `scripts/train-cpu.sh` passes) layered over their preset give the environments the shipped policy's stages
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

/// `scripts/train-cpu.sh`'s stages that pass an environment file: (name, file, --envs, --seed).
fn scripted_stages(script: &str) -> Vec<(String, String, usize, u64)> {
    let joined = script.replace("\\\n", " ");
    joined
        .lines()
        .filter_map(|line| line.strip_prefix("stage "))
        .filter_map(|args| {
            let words: Vec<&str> = args.split_whitespace().collect();
            let value = |flag: &str| words.iter().position(|w| *w == flag).map(|i| words[i + 1]);
            Some((
                words[0].to_string(),
                value("--env-config")?.to_string(),
                value("--envs")?.parse().unwrap(),
                value("--seed")?.parse().unwrap(),
            ))
        })
        .collect()
}

#[test]
fn stage_configs_over_their_preset_reproduce_the_recorded_environments() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let stages = scripted_stages(&std::fs::read_to_string(root.join("scripts/train-cpu.sh")).unwrap());
    let names: Vec<&str> = stages.iter().map(|s| s.0.as_str()).collect();
    assert_eq!(names, ["cpu-careful", "cpu-careful2", "cpu-joints"]);
    for (stage, config, envs, seed) in stages {
        let mut layered = EnvConfig::load_over(&root.join(config), &preset("cpu-tune").unwrap().env).unwrap();
        layered.num_envs = envs;
        layered.seed = seed;
        let run: toml::Table =
            toml::from_str(&std::fs::read_to_string(root.join(format!("training/{stage}/run.toml"))).unwrap()).unwrap();
        let recorded = EnvConfig::from_toml(&toml::to_string(&recorded_env(&run)).unwrap(), &stage).unwrap();
        assert_eq!(layered, recorded, "{stage}");
    }
}
