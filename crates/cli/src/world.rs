//! `quadnav world …`: the building the navigation stack runs in.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use quadnav_robots::external::resolve;
use quadnav_world::layout::Family;
use quadnav_world::{Building, BuildingConfig, Views};

/// A scene of the user's own in place of generated buildings (docs/world.md).
#[derive(Args)]
pub struct SceneArgs {
    /// An MJCF file of static geometry (boxes, cylinders, meshes, …) with a floor at z = 0,
    /// in place of generated buildings; needs --goals
    #[arg(long, requires = "goals")]
    pub world: Option<PathBuf>,
    /// The scene's goals: a JSON list of {"name": …, "pos": [x, y], "yaw": rad}
    #[arg(long, requires = "world")]
    pub goals: Option<PathBuf>,
}

impl SceneArgs {
    /// The scene's building, if one was given.
    pub fn building(&self) -> Result<Option<Building>> {
        match (&self.world, &self.goals) {
            (Some(scene), Some(goals)) => Ok(Some(Building::from_scene(scene, goals)?)),
            _ => Ok(None),
        }
    }
}

#[derive(Subcommand)]
pub enum WorldCommand {
    /// Write the building's map.png, the camera image at each goal (goal_0.png, goal_1.png, …)
    /// and goals.json with the goals' names and poses; of a generated building or a scene of
    /// your own (`--world`, `--goals`).
    Render {
        /// The building's seed (evaluations use 1000 and up)
        #[arg(long, default_value_t = 0, conflicts_with = "world")]
        seed: u64,
        /// The layout family (`quadnav world families` lists them)
        #[arg(long, default_value_t = Family::Corridor, conflicts_with = "world")]
        family: Family,
        /// How the building looks: rich (textures, signs, posters, lighting and camera noise
        /// drawn per building) or plain (flat colours)
        #[arg(long, default_value_t = Views::Rich, conflicts_with = "world")]
        views: Views,
        #[command(flatten)]
        scene: SceneArgs,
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
        WorldCommand::Render { seed, family, views, scene, robot, out } => {
            crate::args::check_dir(&out)?;
            let building = match scene.building()? {
                Some(building) => building,
                None => Building::generate(seed, BuildingConfig { views, ..BuildingConfig::new(family) }),
            };
            let robot = resolve(&robot)?;
            quadnav_world::scene::render_goals(&building, &robot, &out)?;
            let (width, depth) = (building.config.width, building.config.depth);
            let what = match building.family() {
                Some(family) => format!("{family}, {width} × {depth} m, {} rooms", building.rooms()),
                None => format!("{}, {width:.1} × {depth:.1} m", building.label()),
            };
            println!(
                "wrote map.png, goal_0.png … goal_{}.png, goals.png and goals.json to {} ({what})",
                building.goals.len() - 1,
                out.display(),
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
