//! Bookkeeping of training runs: metrics CSV files and provenance.

use std::path::Path;

/// Drops the rows after `step` (first column) from a metrics CSV: an interrupted run logged
/// them after its last checkpoint, and the resumed run logs them again. A missing file is fine.
pub fn drop_rows_after(metrics: &Path, step: usize) -> std::io::Result<()> {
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
