//! Small rigid-body helpers on MuJoCo's conventions: quaternions are (w, x, y, z), frames are
//! right-handed with z up.

pub type Vec3 = [f64; 3];
pub type Quat = [f64; 4];

/// Rotates `v` from the body frame of `q` into the world frame.
pub fn rotate(q: Quat, v: Vec3) -> Vec3 {
    let [w, x, y, z] = q;
    let u = [x, y, z];
    let t = scale(cross(u, v), 2.0);
    add(add(v, scale(t, w)), cross(u, t))
}

/// The rotation `b` followed by `a`'s (Hamilton product `a b`): a child frame's orientation
/// in the world from its parent's (`a`) and its own relative to the parent (`b`).
pub fn quat_mul(a: Quat, b: Quat) -> Quat {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// Rotates `v` from the world frame into the body frame of `q`.
pub fn rotate_inverse(q: Quat, v: Vec3) -> Vec3 {
    rotate([q[0], -q[1], -q[2], -q[3]], v)
}

/// Gravity's direction seen from the body (docs/design.md §3's projected gravity): (0, 0, -1) when level.
pub fn projected_gravity(q: Quat) -> Vec3 {
    rotate_inverse(q, [0.0, 0.0, -1.0])
}

/// Angle between the body's z axis and the world's z axis, in radians.
pub fn tilt(q: Quat) -> f64 {
    let g = projected_gravity(q);
    (-g[2]).clamp(-1.0, 1.0).acos()
}

/// The heading (rotation about the world's z axis, radians) of a (w, x, y, z) quaternion.
pub fn heading(q: Quat) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

pub fn cross(a: Vec3, b: Vec3) -> Vec3 {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

pub fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

pub fn norm(a: Vec3) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec3, b: Vec3) -> bool {
        norm(sub(a, b)) < 1e-12
    }

    #[test]
    fn a_quarter_turn_about_z_maps_x_to_y() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let q = [h, 0.0, 0.0, h];
        assert!(close(rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        assert!(close(rotate_inverse(q, [0.0, 1.0, 0.0]), [1.0, 0.0, 0.0]));
        assert!(tilt(q).abs() < 1e-7);
    }

    #[test]
    fn a_robot_on_its_side_is_tilted_ninety_degrees() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let rolled = [h, h, 0.0, 0.0];
        assert!((tilt(rolled) - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        assert!(close(projected_gravity(rolled), [0.0, -1.0, 0.0]));
    }
}
