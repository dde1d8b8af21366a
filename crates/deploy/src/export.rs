//! `quadnav loco export --format onnx`: a policy as `policy.onnx` and `deploy.json` for one robot.

use std::path::Path;

use quadnav_env::ObservationLayout;
use quadnav_rl::Policy;

use crate::DeployError;
use crate::description::DeployDescription;

/// The files an export writes into its folder.
pub const ONNX: &str = "policy.onnx";
pub const DEPLOY: &str = "deploy.json";

/// Exports `policy` (the shipped policy file or a training checkpoint) for `robot` (anything
/// `quadnav` takes as a robot) into `dir`, and returns the description it wrote.
pub fn write(policy: &Path, robot: &str, dir: &Path) -> Result<DeployDescription, DeployError> {
    let loaded = Policy::load(policy, None)?;
    let env = quadnav_loco::eval::policy_env_config(policy)?;
    let layout: ObservationLayout = serde_json::from_value(loaded.layout.clone())
        .map_err(|e| DeployError::Invalid(format!("{}: unreadable observation layout: {e}", policy.display())))?;
    let canonical: Vec<String> = (0..12).map(quadnav_robots::canonical_joint).collect();
    if layout.joint_order != canonical || layout.action_size != 12 {
        return Err(DeployError::Invalid(format!(
            "{}: the policy drives {} joints in the order {:?}, not quadnav's 12",
            policy.display(),
            layout.action_size,
            layout.joint_order
        )));
    }
    let robot = quadnav_robots::external::resolve(robot)?;
    let description = DeployDescription::new(&robot, &env, &layout);
    let onnx = crate::onnx::export(&loaded)?;
    std::fs::create_dir_all(dir).map_err(|e| DeployError::Io(dir.display().to_string(), e.to_string()))?;
    for (name, bytes) in [(ONNX, onnx), (DEPLOY, description.to_json().into_bytes())] {
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| DeployError::Io(path.display().to_string(), e.to_string()))?;
    }
    Ok(description)
}
