//! Bookkeeping of training runs: the metrics CSV (one row per step or iteration) and provenance.

use std::fs::File;
use std::io::Write;
use std::path::Path;

/// A run's metrics CSV, open for appending rows. A resumed run first drops the rows an
/// interrupted run logged after its last checkpoint, since it logs them again.
pub struct MetricsCsv {
    file: File,
}

impl MetricsCsv {
    /// Opens `path` for a run: a new run (`resumed_at` None) starts the file over with
    /// `header`; a run resumed at `step` keeps the rows up to it and appends (the header
    /// written only where the file has none yet).
    pub fn open(path: &Path, header: &str, resumed_at: Option<usize>) -> std::io::Result<Self> {
        if let Some(step) = resumed_at {
            drop_rows_after(path, step)?;
        }
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .write(true)
            .append(resumed_at.is_some())
            .truncate(resumed_at.is_none())
            .open(path)?;
        if file.metadata()?.len() == 0 {
            writeln!(file, "{header}")?;
        }
        Ok(Self { file })
    }

    /// Appends one row (the fields already joined by commas).
    pub fn row(&mut self, row: &str) -> std::io::Result<()> {
        writeln!(self.file, "{row}")
    }

    /// Pushes the rows to the file: at each checkpoint, so that the log and the checkpoint agree.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

/// Drops the rows after `step` (first column) from a metrics CSV. A missing file is fine.
fn drop_rows_after(metrics: &Path, step: usize) -> std::io::Result<()> {
    let Ok(text) = std::fs::read_to_string(metrics) else { return Ok(()) };
    let kept: Vec<&str> = text
        .lines()
        .enumerate()
        .filter(|(i, line)| {
            *i == 0 || line.split(',').next().and_then(|v| v.parse::<usize>().ok()).is_some_and(|s| s <= step)
        })
        .map(|(_, line)| line)
        .collect();
    std::fs::write(metrics, kept.join("\n") + "\n")
}

/// The checkout's commit (for provenance), or "unknown" outside a git checkout.
pub fn git_commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_run_keeps_the_rows_up_to_its_checkpoint_and_a_new_run_starts_over() {
        let dir = std::env::temp_dir().join(format!("quadnav-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("metrics.csv");
        let mut csv = MetricsCsv::open(&path, "step,loss", None).unwrap();
        for step in 1..=5 {
            csv.row(&format!("{step},0.{step}")).unwrap();
        }
        drop(csv);
        let mut resumed = MetricsCsv::open(&path, "step,loss", Some(3)).unwrap();
        resumed.row("4,0.9").unwrap();
        drop(resumed);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "step,loss\n1,0.1\n2,0.2\n3,0.3\n4,0.9\n");
        drop(MetricsCsv::open(&path, "step,loss", None).unwrap());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "step,loss\n");
        std::fs::remove_file(&path).unwrap();
        drop(MetricsCsv::open(&path, "step,loss", Some(7)).unwrap());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "step,loss\n", "a resumed run without a log starts one");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
