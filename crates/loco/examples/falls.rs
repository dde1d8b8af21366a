use quadnav_env::{Ending, VecEnv};
use quadnav_loco::eval::{eval_config, policy_env_config};
use quadnav_loco::task::layout;
use quadnav_rl::Policy;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = std::path::Path::new(&args[1]);
    let terrain = &args[2];
    let base = policy_env_config(path).unwrap();
    let mut env = VecEnv::new(eval_config(&base, "random", terrain, 12345, 64)).unwrap();
    let policy = Policy::load(path, Some(&layout(&env))).unwrap();
    let mut done = 0;
    while done < 100 {
        let actions = policy.act(&env.actor_obs).unwrap();
        env.step(&actions).unwrap();
        for info in &env.finished {
            done += 1;
            println!("{} {:?} {} {:.3}", info.robot, info.ending, info.steps, info.tracking_error[0]);
        }
    }
}
