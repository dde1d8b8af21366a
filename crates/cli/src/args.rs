//! What every command checks before it works: numbers within bounds (clap value parsers, so
//! that the message names the flag), output paths it will be able to write, and usage errors
//! as one line like every other error.

use std::path::Path;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::builder::RangedU64ValueParser;

/// The longest simulated duration a command takes, s: long enough for any run worth watching,
/// short enough that a typo (`1e30`) cannot hang the process.
pub const MAX_SECONDS: f64 = 3600.0;

/// The largest velocity command component, m/s or rad/s: well beyond what any body of the
/// paper's ranges walks (the training commands stay within 1).
pub const MAX_COMMAND: f64 = 5.0;

/// The most waypoint samples one plan draws: each is a full denoising chain, so a larger
/// number only makes the planner minutes slow.
pub const MAX_SAMPLES: u64 = 1024;

/// The help of every `--json [PATH|-]`: one meaning in every command. Declared as
/// `#[arg(long, value_name = "PATH|-", num_args = 0..=1, default_missing_value = "-", help = JSON)]`.
pub const JSON: &str = "Write the result as JSON to PATH, or to standard output for `-` (then it carries the JSON \
                        alone; a bare --json means `-`)";

/// A finite number in `[min, max]` (`max` infinite: no upper bound).
pub fn within(min: f64, max: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    real(min, max, false)
}

/// A finite number above zero, at most `max` (infinite: no upper bound).
pub fn positive(max: f64) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    real(0.0, max, true)
}

fn real(min: f64, max: f64, above_min: bool) -> impl Fn(&str) -> Result<f64, String> + Clone + Send + Sync + 'static {
    move |text: &str| {
        let value: f64 = text.trim().parse().map_err(|_| "not a number".to_string())?;
        let low = if above_min { value > min } else { value >= min };
        if value.is_finite() && low && value <= max {
            return Ok(value);
        }
        let upper = if max.is_infinite() { "∞)".to_string() } else { format!("{max}]") };
        Err(format!("{value} is not a finite number in {}{min}, {upper}", if above_min { '(' } else { '[' }))
    }
}

/// A whole number in `min..=max`.
pub fn count(min: u64, max: u64) -> RangedU64ValueParser<usize> {
    RangedU64ValueParser::new().range(min..=max)
}

/// The command line, or the exit code after a usage error printed as one line (`error: …`,
/// clap's tips joined to it, the usage left to `--help`); help and version print as clap
/// prints them.
pub fn parse<P: clap::Parser>() -> Result<P, ExitCode> {
    use clap::error::ErrorKind;
    P::try_parse().map_err(|e| {
        if matches!(
            e.kind(),
            ErrorKind::DisplayHelp | ErrorKind::DisplayVersion | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
        ) {
            e.exit();
        }
        let text = e.render().to_string();
        let line = text
            .split("\n\n")
            .take_while(|paragraph| {
                let start = paragraph.trim_start();
                !start.starts_with("Usage:") && !start.starts_with("For more information")
            })
            .map(|paragraph| paragraph.split_whitespace().collect::<Vec<_>>().join(" "))
            .filter(|paragraph| !paragraph.is_empty())
            .collect::<Vec<_>>()
            .join("; ");
        eprintln!("{line}");
        ExitCode::from(2)
    })
}

/// Refuses, before any work, an output file that could not be written: a folder in its place,
/// its folder missing or read-only. A file that is not there yet is created to find out and
/// removed again; an existing one is opened for writing without being changed. Special files
/// (`/dev/null`, a terminal) are left to the write itself, since opening a FIFO would block.
pub fn check_file(path: &Path) -> Result<()> {
    let existing = std::fs::metadata(path).ok();
    if existing.as_ref().is_some_and(|m| m.is_dir()) {
        bail!("cannot write {}: it is a directory", path.display());
    }
    if existing.as_ref().is_some_and(|m| !m.is_file()) {
        return Ok(());
    }
    std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    if existing.is_none() {
        std::fs::remove_file(path).with_context(|| format!("cannot remove the probe {}", path.display()))?;
    }
    Ok(())
}

/// [`check_file`] for a destination that may be `-` (standard output).
pub fn check_dest(dest: &str) -> Result<()> {
    if dest == "-" { Ok(()) } else { check_file(Path::new(dest)) }
}

/// Refuses, before any work, an output folder that could not be made or written in: the
/// nearest part of it that exists must be a folder that takes a new file (tried with a probe,
/// removed again). Nothing is created, so a command that fails later leaves no empty folder.
pub fn check_dir(path: &Path) -> Result<()> {
    let mut existing = path;
    while std::fs::metadata(existing).is_err() {
        existing = match existing.parent() {
            Some(parent) if !parent.as_os_str().is_empty() => parent,
            _ => Path::new("."),
        };
    }
    if !existing.is_dir() {
        bail!("cannot create {}: {} is not a directory", path.display(), existing.display());
    }
    let probe = existing.join(format!(".quadnav-probe-{}", std::process::id()));
    std::fs::File::create(&probe).with_context(|| format!("cannot create {}", path.display()))?;
    std::fs::remove_file(&probe).with_context(|| format!("cannot remove the probe {}", probe.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_refuse_what_is_outside_and_what_is_not_finite() {
        let seconds = positive(MAX_SECONDS);
        assert_eq!(seconds("2.5"), Ok(2.5));
        assert_eq!(seconds("3600"), Ok(3600.0));
        for bad in ["0", "-1", "nan", "inf", "1e30", "3600.5", "two"] {
            assert!(seconds(bad).is_err(), "{bad}");
        }
        assert_eq!(seconds("0").unwrap_err(), "0 is not a finite number in (0, 3600]");
        let margin = within(0.0, f64::INFINITY);
        assert_eq!(margin("0"), Ok(0.0));
        assert_eq!(margin("-0.1").unwrap_err(), "-0.1 is not a finite number in [0, ∞)");
        assert!(margin("inf").is_err());
    }

    #[test]
    fn output_checks_leave_nothing_behind() {
        let dir = std::env::temp_dir().join(format!("quadnav-args-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("out.json");
        check_file(&file).unwrap();
        assert!(!file.exists(), "the probe is removed");
        std::fs::write(&file, "kept").unwrap();
        check_file(&file).unwrap();
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "kept", "an existing file is not changed");
        assert!(check_file(&dir).unwrap_err().to_string().contains("is a directory"));
        assert!(check_file(&dir.join("no/such/out.json")).is_err());
        check_dir(&dir.join("new/deeper")).unwrap();
        assert!(!dir.join("new").exists(), "nothing is created");
        assert!(check_dir(&file.join("below")).unwrap_err().to_string().contains("is not a directory"));
        assert!(check_dir(Path::new("/proc/quadnav")).is_err());
        assert!(check_file(Path::new("/proc/quadnav.json")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
