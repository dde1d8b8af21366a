//! Stopping the process a user sees stops the work: the binary replaces itself to set its thread
//! count (the same PID), so a SIGTERM or SIGINT sent to it reaches the training loop.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Rows in the run's metrics.csv, the header included.
fn metrics_rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("metrics.csv")).map(|t| t.lines().count()).unwrap_or(0)
}

/// Whether this process ignores signal `number`, which a child then inherits: a shell without job
/// control starts background commands with SIGINT ignored, and a `kill -INT` cannot stop them.
fn ignored_here(number: u32) -> bool {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let mask = status.lines().find_map(|l| l.strip_prefix("SigIgn:")).map(str::trim).unwrap_or("0");
    u64::from_str_radix(mask, 16).is_ok_and(|m| m & (1 << (number - 1)) != 0)
}

#[test]
fn a_signal_to_the_visible_process_stops_training() {
    for (signal, number) in [("TERM", 15), ("INT", 2)] {
        if ignored_here(number) {
            eprintln!("SIG{signal} is ignored by the test process and so by its children: not checked");
            continue;
        }
        let dir = std::env::temp_dir().join(format!("quadnav-signal-{signal}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let config = dir.join("env.toml");
        std::fs::write(&config, "body_pool = 8\n").unwrap();
        let out = dir.join("run");
        let mut child = Command::new(env!("CARGO_BIN_EXE_quadnav"))
            .args(["loco", "train", "--preset", "cpu", "--envs", "4", "--iterations", "100000", "--seed", "1"])
            .arg("--env-config")
            .arg(&config)
            .arg("--out")
            .arg(&out)
            .env_remove("RAYON_NUM_THREADS")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Training is under way once the first iterations are logged.
        wait_for("training to log", Duration::from_secs(120), || metrics_rows(&out) >= 3);
        let status = Command::new("kill").arg(format!("-{signal}")).arg(child.id().to_string()).status().unwrap();
        assert!(status.success());
        let sent = Instant::now();
        wait_for("the process to end", Duration::from_secs(2), || child.try_wait().unwrap().is_some());
        assert!(sent.elapsed() < Duration::from_secs(2));
        // Nothing goes on writing behind it.
        let logged = metrics_rows(&out);
        std::thread::sleep(Duration::from_secs(2));
        assert_eq!(metrics_rows(&out), logged, "{signal}: training went on after the visible process ended");
        std::fs::remove_dir_all(&dir).ok();
    }
}

#[test]
fn output_into_a_closed_pipe_ends_quietly() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_quadnav"))
        .args(["robot", "info", "go2"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before the robot is described.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(matches!(out.status.code(), Some(0) | Some(141)), "{:?}: {stderr}", out.status);
}
