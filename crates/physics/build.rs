//! Links MuJoCo from the runtime `scripts/setup.sh` installs (the directory `.cargo/config.toml`
//! names in MUJOCO_DYNAMIC_LINK_DIR), and where it is not installed yet stops the build with one
//! line that says so. The binding's own build script (mujoco-rs) would link it too, but it runs
//! before this one and panics, with a backtrace about environment variables, when the directory
//! is missing; `.cargo/config.toml` sets DOCS_RS, which makes it leave the linking to us.

use std::path::PathBuf;

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Some(dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR").map(PathBuf::from) else {
        println!(
            "cargo::error=MUJOCO_DYNAMIC_LINK_DIR is not set: build inside the repository (.cargo/config.toml sets it)"
        );
        return;
    };
    let library = dir.join("libmujoco.so");
    // A missing file counts as changed: the check runs again on every build until setup.
    println!("cargo::rerun-if-changed={}", library.display());
    if !library.is_file() {
        println!(
            "cargo::error=the MuJoCo runtime is not installed ({} is missing): run scripts/setup.sh first",
            library.display()
        );
        return;
    }
    println!("cargo::rustc-link-search={}", dir.display());
    println!("cargo::rustc-link-lib=dylib=mujoco");
}
