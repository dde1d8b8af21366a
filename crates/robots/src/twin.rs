//! Twins of a robot file: the same robot, physically identical, written the way other makers
//! write theirs. A twin with some joints' axes negated (ranges, reference angles, keyframes and
//! actuator gears negated to match) or with every body rotated so that its joint turns about
//! local z must walk exactly like the original, because a file's conventions never reach the
//! policy ([`crate::canonical`]); the tests hold the loader to that, and a user can make a twin
//! to see the same.

use std::path::Path;

use mujoco_rs::prelude::{MjSpec, MjtJoint, MjtObjBase, MjtTrn, SpecElement};
use mujoco_rs::wrappers::mj_editing::{MjsBody, MjtOrientation};
use quadnav_physics::math::{Quat, Vec3, rotate_inverse};

use crate::robot::RobotError;

/// MJCF documents of real robots are a few hundred kilobytes at most once meshes are assets.
const XML_BUFFER: usize = 1 << 22;

fn edit_error(e: impl std::fmt::Display) -> RobotError {
    RobotError::Physics(quadnav_physics::PhysicsError::Load(quadnav_physics::one_line(&e.to_string())))
}

/// The file at `path` with the hinges of the given roles (0 abduction, 1 thigh, 2 knee) turning
/// the other way on every leg: axis, range, reference and spring reference negated, keyframe
/// angles and velocities negated, and the gear of each actuator on them negated (so a motor's
/// torque and a position servo's target mean what they meant). The file must load as a
/// quadruped (the roles come from its reading). Returns the MJCF text.
pub fn negated(path: &Path, roles: &[usize]) -> Result<String, RobotError> {
    let robot = crate::external::load(path)?;
    let joints: Vec<String> = (0..12).filter(|i| roles.contains(&(i % 3))).map(|i| robot.joints[i].clone()).collect();
    let mut spec = MjSpec::from_xml(path).map_err(edit_error)?;
    let model = spec.compile().map_err(edit_error)?;
    let mut qpos = Vec::new();
    let mut dofs = Vec::new();
    for name in &joints {
        let j = model
            .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
            .ok_or_else(|| RobotError::NotAQuadruped(format!("no joint '{name}' in {}", path.display())))?;
        if model.jnt_type()[j] != MjtJoint::mjJNT_HINGE {
            return Err(RobotError::NotAQuadruped(format!("joint '{name}' is not a hinge")));
        }
        qpos.push(model.jnt_qposadr()[j] as usize);
        dofs.push(model.jnt_dofadr()[j] as usize);
    }
    for joint in spec.joint_iter_mut() {
        if !joints.iter().any(|n| n == joint.name()) {
            continue;
        }
        let axis = *joint.axis();
        *joint.axis_mut() = axis.map(|a| -a);
        let range = *joint.range();
        *joint.range_mut() = [-range[1], -range[0]];
        *joint.ref_mut() = -*joint.ref_();
        joint.set_springref(-joint.springref());
    }
    for actuator in spec.actuator_iter_mut() {
        if actuator.trntype() == MjtTrn::mjTRN_JOINT && joints.iter().any(|n| n == actuator.target()) {
            actuator.gear_mut()[0] *= -1.0;
        }
    }
    for key in spec.key_iter_mut() {
        let mut q = key.qpos().to_vec();
        let mut v = key.qvel().to_vec();
        for &a in &qpos {
            if let Some(x) = q.get_mut(a) {
                *x = -*x;
            }
        }
        for &d in &dofs {
            if let Some(x) = v.get_mut(d) {
                *x = -*x;
            }
        }
        key.set_qpos(&q);
        key.set_qvel(&v);
    }
    spec.compile().map_err(edit_error)?;
    spec.save_xml_string(XML_BUFFER).map_err(edit_error)
}

/// The file at `path` with every body that holds a hinge rotated so that the hinge turns about
/// the body's local z, and everything inside it (joints, geoms, sites, cameras, lights, the
/// inertial frame, child bodies) rotated back, so that the world sees the same robot. Files
/// with frames, full inertia matrices or orientations given other than as quaternions are
/// refused: the twin would need more than a rotation. The file must load as a quadruped.
pub fn axes_along_z(path: &Path) -> Result<String, RobotError> {
    crate::external::load(path)?;
    let mut spec = MjSpec::from_xml(path).map_err(edit_error)?;
    spec.compile().map_err(edit_error)?;
    for body in spec.world_body_mut().body_iter_mut() {
        rotate_body(body, IDENTITY).map_err(|e| RobotError::NotAQuadruped(format!("{}: {e}", path.display())))?;
    }
    spec.compile().map_err(edit_error)?;
    spec.save_xml_string(XML_BUFFER).map_err(edit_error)
}

const IDENTITY: Quat = [1.0, 0.0, 0.0, 0.0];

/// Rotates `body`'s frame so its hinge lies along local z; `parent` is the rotation its parent
/// got, which its own position and orientation must undo.
fn rotate_body(body: &mut MjsBody, parent: Quat) -> Result<(), String> {
    if body.alt().type_ != MjtOrientation::mjORIENTATION_QUAT || body.ialt().type_ != MjtOrientation::mjORIENTATION_QUAT
    {
        return Err(format!("body '{}' gives an orientation other than as a quaternion", body.name()));
    }
    if body.frame_iter(false).next().is_some() {
        return Err(format!("body '{}' has frames", body.name()));
    }
    let hinge = body.joint_iter(false).find(|j| j.type_() == MjtJoint::mjJNT_HINGE).map(|j| *j.axis());
    let r = hinge.map(z_to).unwrap_or(IDENTITY);
    // Vectors turn with the unit rotation; quaternions are multiplied as written.
    let unit = normalized(r);
    if r != IDENTITY && !body.fullinertia()[0].is_nan() {
        return Err(format!("body '{}' gives a full inertia matrix", body.name()));
    }
    let (pos, quat) = (*body.pos(), *body.quat());
    *body.pos_mut() = rotate_inverse(normalized(parent), pos);
    *body.quat_mut() = mul(mul(conj(parent), quat), r);
    let ipos = *body.ipos();
    if ipos.iter().all(|x| x.is_finite()) {
        *body.ipos_mut() = rotate_inverse(unit, ipos);
        let iquat = *body.iquat();
        *body.iquat_mut() = mul(conj(r), iquat);
    }
    for joint in body.joint_iter_mut(false) {
        let (p, a) = (*joint.pos(), *joint.axis());
        *joint.pos_mut() = rotate_inverse(unit, p);
        *joint.axis_mut() = rotate_inverse(unit, a);
    }
    for geom in body.geom_iter_mut(false) {
        if geom.alt().type_ != MjtOrientation::mjORIENTATION_QUAT {
            return Err(format!("a geom in '{}' gives an orientation other than as a quaternion", geom.name()));
        }
        let (p, q) = (*geom.pos(), *geom.quat());
        *geom.pos_mut() = rotate_inverse(unit, p);
        *geom.quat_mut() = mul(conj(r), q);
        let f = *geom.fromto();
        if !f[0].is_nan() {
            let (a, b) = (rotate_inverse(unit, [f[0], f[1], f[2]]), rotate_inverse(unit, [f[3], f[4], f[5]]));
            *geom.fromto_mut() = [a[0], a[1], a[2], b[0], b[1], b[2]];
        }
    }
    for site in body.site_iter_mut(false) {
        if site.alt().type_ != MjtOrientation::mjORIENTATION_QUAT {
            return Err(format!("site '{}' gives an orientation other than as a quaternion", site.name()));
        }
        let (p, q) = (*site.pos(), *site.quat());
        *site.pos_mut() = rotate_inverse(unit, p);
        *site.quat_mut() = mul(conj(r), q);
    }
    for camera in body.camera_iter_mut(false) {
        if camera.alt().type_ != MjtOrientation::mjORIENTATION_QUAT {
            return Err(format!("camera '{}' gives an orientation other than as a quaternion", camera.name()));
        }
        let (p, q) = (*camera.pos(), *camera.quat());
        *camera.pos_mut() = rotate_inverse(unit, p);
        *camera.quat_mut() = mul(conj(r), q);
    }
    for light in body.light_iter_mut(false) {
        let (p, d) = (*light.pos(), *light.dir());
        *light.pos_mut() = rotate_inverse(unit, p);
        *light.dir_mut() = rotate_inverse(unit, d);
    }
    for child in body.body_iter_mut() {
        rotate_body(child, r)?;
    }
    Ok(())
}

/// The shortest rotation taking local z to `axis`. Along a coordinate axis it is given with
/// whole numbers (MuJoCo normalizes quaternions when it compiles): the file is written with six
/// significant digits, and 0.707107 for cos 45° would make the twin differ from the original
/// by more than rounding elsewhere does.
fn z_to(axis: Vec3) -> Quat {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let a = [axis[0] / n, axis[1] / n, axis[2] / n];
    if a[2] > 1.0 - 1e-12 {
        return IDENTITY;
    }
    if a[2] < -1.0 + 1e-12 {
        return [0.0, 1.0, 0.0, 0.0];
    }
    if a[2].abs() < 1e-12 && (a[0].abs() > 1.0 - 1e-12 || a[1].abs() > 1.0 - 1e-12) {
        return [1.0, -a[1].round(), a[0].round(), 0.0];
    }
    // z × a, normalized, and half the angle between them.
    let (cx, cy) = (-a[1], a[0]);
    let s = cx.hypot(cy);
    let half = 0.5 * a[2].clamp(-1.0, 1.0).acos();
    [half.cos(), half.sin() * cx / s, half.sin() * cy / s, 0.0]
}

fn normalized(q: Quat) -> Quat {
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    q.map(|x| x / n)
}

fn conj(q: Quat) -> Quat {
    [q[0], -q[1], -q[2], -q[3]]
}

fn mul(a: Quat, b: Quat) -> Quat {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn z_turns_onto_the_axis() {
        for axis in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [0.3, -0.4, 0.5]] {
            let q = z_to(axis);
            let z = quadnav_physics::math::rotate(normalized(q), [0.0, 0.0, 1.0]);
            let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
            for k in 0..3 {
                assert!((z[k] - axis[k] / n).abs() < 1e-12, "{axis:?} -> {z:?}");
            }
        }
    }
}
