//! `quadnav`: the command-line entry point of the navigation stack.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod args;
mod bench;
mod demo;
mod loco;
mod nav;
mod planner;
mod recorded;
mod robot;
mod world;

#[derive(Parser)]
#[command(
    name = "quadnav",
    version,
    about = "Visual navigation for quadrupeds of any shape: one locomotion policy for many bodies, \
             a NoMaD planner, and the loop that joins them (MuJoCo, Rust).",
    long_about = None,
    after_help = "Start with `quadnav demo`. Robots are named `go2`, `a1`, `seed:N` (a body drawn from the \
                  paper's morphology ranges) or a path to an MJCF or URDF file."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the main end-to-end job on embedded defaults and write a report into OUT.
    Demo {
        /// The folder the report (report.md) and its pictures go into
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
    },
    /// Build, inspect and check quadrupeds.
    Robot {
        #[command(subcommand)]
        command: robot::RobotCommand,
    },
    /// Train and evaluate the cross-embodiment locomotion policy.
    Loco {
        #[command(subcommand)]
        command: loco::LocoCommand,
    },
    /// Navigate the building: the navigation protocol of paper Table 4.
    Nav {
        #[command(subcommand)]
        command: nav::NavCommand,
    },
    /// Plan waypoints with NoMaD; verify and convert its weights.
    Planner {
        #[command(subcommand)]
        command: planner::PlannerCommand,
    },
    /// The indoor building: maps, goal images.
    World {
        #[command(subcommand)]
        command: world::WorldCommand,
    },
    /// Measure speed; prints JSON.
    Bench {
        #[command(subcommand)]
        command: bench::BenchCommand,
    },
}

/// A file of the repository, looked up from the working directory and from the binary's place
/// in `target/<profile>/`, so that shipped assets are found wherever the binary is run from.
pub fn repo_file(relative: &str) -> Option<PathBuf> {
    let from_exe =
        std::env::current_exe().ok().and_then(|exe| exe.parent()?.parent()?.parent().map(|root| root.join(relative)));
    [Some(PathBuf::from(relative)), from_exe].into_iter().flatten().find(|p| p.exists())
}

/// `path` as given if it exists or is absolute, else the repository's file of that name where
/// there is one (a default such as `assets/policies/loco.safetensors`, run outside the checkout).
pub fn shipped(path: PathBuf) -> PathBuf {
    if path.exists() || path.is_absolute() {
        return path;
    }
    path.to_str().and_then(repo_file).unwrap_or(path)
}

/// Writes pretty JSON to a file, or to standard output for `-`.
pub fn write_json(dest: &str, value: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    if dest == "-" {
        println!("{text}");
        Ok(())
    } else {
        std::fs::write(dest, text).map_err(|e| anyhow::anyhow!("cannot write {dest}: {e}"))
    }
}

/// candle looks its thread count up on every matrix product and, unless RAYON_NUM_THREADS is
/// set, reads it from /proc each time: about a third of a NoMaD encoder pass on 2 cores
/// (docs/design.md). Setting the variable from inside needs `unsafe` (other threads may read
/// the environment), so a process without it replaces itself (exec, the same PID: signals sent
/// to the process a user sees reach the work) with the same command, the variable set and
/// candle's own pool left out (CANDLE_NUM_THREADS=1) and Mesa's software renderer drawing on
/// the calling thread (LP_NUM_THREADS=0); any of these a user set is kept.
/// Returns only if that fails, with the reason.
fn exec_with_thread_count() -> Option<std::io::Error> {
    use std::os::unix::process::CommandExt;
    let set = |name: &str| std::env::var_os(name).is_some();
    let (rayon_set, candle_set, llvmpipe_set) =
        (set("RAYON_NUM_THREADS"), set("CANDLE_NUM_THREADS"), set("LP_NUM_THREADS"));
    if rayon_set && candle_set && llvmpipe_set {
        return None;
    }
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let exe = match std::env::current_exe() {
        Ok(exe) => exe,
        Err(e) => return Some(e),
    };
    let mut args = std::env::args_os();
    let mut command = std::process::Command::new(exe);
    // The name it was called by, so that recorded command lines read as typed.
    if let Some(name) = args.next() {
        command.arg0(name);
    }
    let args: Vec<std::ffi::OsString> = args.collect();
    // candle's own worker pool spins waiting for its threads while rayon's run the planner's
    // parallel jobs, on the cores those jobs need: with the parallelism left to rayon alone a
    // plan's encoders take 29 ms instead of 37–44, and training runs 1.2 times faster
    // (docs/planner.md).
    if !candle_set {
        command.env("CANDLE_NUM_THREADS", "1");
    }
    if !rayon_set {
        command.env("RAYON_NUM_THREADS", threads.to_string());
    }
    // llvmpipe starts a rasterizer thread per core for every GL context, and the navigation loop
    // makes contexts per episode; a fisheye face of 32 × 32 pixels is drawn faster on the
    // calling thread: 2.3 ms per rich frame against 2.6 (docs/world.md). A GPU driver ignores it.
    if !llvmpipe_set {
        command.env("LP_NUM_THREADS", "0");
    }
    Some(command.args(args).exec())
}

/// Rust ignores SIGPIPE, so `println!` into a pipe whose reader has gone (`quadnav … | head -1`)
/// panics. Resetting the signal would take `unsafe`; instead that one panic ends the process
/// quietly with the status a shell gives a process killed by SIGPIPE, and every other panic
/// is reported as usual.
fn exit_quietly_on_a_closed_pipe() {
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if message.starts_with("failed printing to stdout") && message.contains("Broken pipe") {
            std::process::exit(141);
        }
        report(info);
    }));
}

fn main() -> ExitCode {
    exit_quietly_on_a_closed_pipe();
    if let Some(e) = exec_with_thread_count() {
        eprintln!("warning: running without a fixed thread count (cannot re-execute: {e})");
    }
    let cli = match args::parse::<Cli>() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    let result = match cli.command {
        Command::Demo { out } => demo::run(&out),
        Command::Robot { command } => robot::run(command),
        Command::Loco { command } => loco::run(command),
        Command::Nav { command } => nav::run(command),
        Command::Planner { command } => planner::run(command),
        Command::World { command } => world::run(command),
        Command::Bench { command } => bench::run(command),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::Cli;

    /// Every argument of every subcommand, named by its command line (`quadnav loco eval json`).
    fn arguments(command: &clap::Command, path: &str, out: &mut Vec<(String, clap::Arg)>) {
        for arg in command.get_arguments().filter(|a| !matches!(a.get_id().as_str(), "help" | "version")) {
            out.push((format!("{path} {}", arg.get_id()), arg.clone()));
        }
        for sub in command.get_subcommands() {
            arguments(sub, &format!("{path} {}", sub.get_name()), out);
        }
    }

    #[test]
    fn every_flag_has_help_without_figures_and_every_json_means_the_same() {
        let mut all = Vec::new();
        arguments(&Cli::command(), "quadnav", &mut all);
        assert!(all.len() > 100, "{} arguments", all.len());
        let help = |arg: &clap::Arg| arg.get_help().map(|h| h.to_string()).unwrap_or_default();
        let without: Vec<&str> = all.iter().filter(|(_, a)| help(a).is_empty()).map(|(n, _)| n.as_str()).collect();
        assert!(without.is_empty(), "without help: {without:?}");
        // Measured figures go stale: help texts carry none (percentages, durations, rates).
        let figures = ["%", " min", "hour", "per second", "samples/s", " ms"];
        let stale: Vec<&str> =
            all.iter().filter(|(_, a)| figures.iter().any(|f| help(a).contains(f))).map(|(n, _)| n.as_str()).collect();
        assert!(stale.is_empty(), "figures in help: {stale:?}");
        let json: Vec<&(String, clap::Arg)> = all.iter().filter(|(_, a)| a.get_id() == "json").collect();
        assert!(json.len() >= 10, "{} --json flags", json.len());
        for (name, arg) in json {
            assert_eq!(help(arg), crate::args::JSON, "{name}");
            let names: Vec<&str> = arg.get_value_names().unwrap_or_default().iter().map(|n| n.as_str()).collect();
            assert_eq!(names, ["PATH|-"], "{name}");
            let alone = clap::Command::new("quadnav").arg(arg.clone().required(false));
            let bare = alone.try_get_matches_from(["quadnav", "--json"]).unwrap();
            assert_eq!(bare.get_one::<String>("json").map(String::as_str), Some("-"), "{name}: a bare --json");
        }
    }
}
