//! Pieces the tasks share: the gripper every arm carries, and geometry helpers.

use nalgebra::{UnitQuaternion, Vector3};
use sim::se3::{Pose, gram_schmidt};
use sim::world::{GraspRegion, SpeedLimits};

/// Speed limits of every arm: 0.25 m/s and 1.5 rad/s (2.5 cm and 8.6° per control step).
pub const ARM_LIMITS: SpeedLimits = SpeedLimits { linear: 0.25, angular: 1.5 };

/// The grasp region of every gripper: a 4 cm cube around the gripper origin, and
/// an approach within 20° of the graspable's axis.
pub fn gripper_region() -> GraspRegion {
    GraspRegion { half_extents: Vector3::new(0.02, 0.02, 0.02), max_axis_angle: 20f64.to_radians() }
}

/// The rotation whose z axis is `z` and whose x axis is as close as possible to `x`.
pub fn frame_from_zx(z: &Vector3<f64>, x: &Vector3<f64>) -> UnitQuaternion<f64> {
    let r = gram_schmidt(z, x).expect("non-parallel axes").into_inner();
    // gram_schmidt gives columns (z, x⊥, z × x⊥); reorder to (x⊥, z × x⊥ … ) as (x, y, z).
    let (c0, c1, c2) = (r.column(0).into_owned(), r.column(1).into_owned(), r.column(2).into_owned());
    let m = nalgebra::Matrix3::from_columns(&[c1, c2, c0]);
    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m))
}

/// A pose from a position and a rotation.
pub fn pose(t: Vector3<f64>, r: UnitQuaternion<f64>) -> Pose {
    Pose::from_parts(t.into(), r)
}

/// The signed angle of the rotation `r` about the unit axis `axis` (its twist).
pub fn twist_angle(r: &UnitQuaternion<f64>, axis: &Vector3<f64>) -> f64 {
    let q = r.quaternion();
    let along = q.imag().dot(axis);
    2.0 * along.atan2(q.w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_from_zx_puts_z_and_x_where_asked() {
        let r = frame_from_zx(&Vector3::y(), &Vector3::new(0.2, 0.0, 1.0));
        assert!((r * Vector3::z() - Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::x() - Vector3::new(0.2, 0.0, 1.0).normalize()).norm() < 1e-12);
    }

    #[test]
    fn twist_angle_is_signed() {
        let r = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.7);
        assert!((twist_angle(&r, &Vector3::z()) - 0.7).abs() < 1e-12);
        assert!((twist_angle(&r, &-Vector3::z()) + 0.7).abs() < 1e-12);
    }
}
