use quadnav_physics::math::*;
use quadnav_robots::external::sampled;
use quadnav_robots::{FLAT_GROUND, RobotSim};
fn main() {
    let n: u64 = std::env::args().nth(1).unwrap().parse().unwrap();
    let drop: f64 = std::env::args().nth(2).unwrap().parse().unwrap();
    let mut fails = 0; let mut worst = 0.0f64; let mut worst_h = 0.0f64;
    for seed in 1000..1000 + n {
        let robot = sampled(seed).unwrap();
        let model = robot.compile(FLAT_GROUND).unwrap();
        let mut sim = RobotSim::new(&robot, &model).unwrap();
        sim.reset_standing([0.0, 0.0], 0.3, drop);
        let t = *sim.default_pose();
        let mut wt = 0.0f64; let mut wh = 0.0f64;
        for step in 0..600 { sim.step(&t).unwrap(); wt = wt.max(tilt(sim.base_quat()).to_degrees()); if step >= 100 { wh = wh.max((sim.base_pos()[2] / robot.standing_height - 1.0).abs()); } }
        worst = worst.max(wt); worst_h = worst_h.max(wh);
        if wt > 10.0 || wh > 0.15 { fails += 1; println!("seed {seed} tilt {wt:.1} h {wh:.3}"); }
    }
    println!("fails {fails} worst tilt {worst:.1} worst height dev {worst_h:.3}");
}
