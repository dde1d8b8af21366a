//! `quadnav world …`: the building the navigation stack runs in.

use std::path::PathBuf;

use anyhow::Result;
use clap::Subcommand;
use quadnav_robots::external::resolve;
use quadnav_world::layout::Family;
use quadnav_world::{Building, BuildingConfig};

#[derive(Subcommand)]
pub enum WorldCommand {
    /// Write the building's map.png, the camera image at each goal (goal_0.png … goal_5.png) and
    /// goals.json with the goals' names and poses.
    Render {
        /// The building's seed (evaluations use 1000 and up)
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The layout family (`quadnav world families` lists them)
        #[arg(long, default_value_t = Family::Corridor)]
        family: Family,
        /// The robot whose camera takes the goal images (its height sets the camera's)
        #[arg(long, default_value = "go2")]
        robot: String,
        /// The folder the pictures and goals.json go into
        #[arg(long, default_value = "out/world")]
        out: PathBuf,
    },
    /// List the layout families `--family` chooses from.
    Families,
}

pub fn run(command: WorldCommand) -> Result<()> {
    match command {
        WorldCommand::Render { seed, family, robot, out } => {
            crate::args::check_dir(&out)?;
            let building = Building::generate(seed, BuildingConfig::new(family));
            quadnav_world::scene::render_goals(&building, &resolve(&robot)?, &out)?;
            println!(
                "wrote map.png, goal_0.png … goal_{}.png and goals.json to {} ({family}, {} × {} m, {} rooms)",
                building.goals.len() - 1,
                out.display(),
                building.config.width,
                building.config.depth,
                building.rooms()
            );
            Ok(())
        }
        WorldCommand::Families => {
            for family in Family::ALL {
                println!("{:<10} {}", family.name(), family.description());
            }
            Ok(())
        }
    }
}
