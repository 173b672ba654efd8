//! The one place where the project's f64 nalgebra geometry meets Rapier's and
//! parry's f32 glam types. Physics state is f32; poses the project plans with,
//! measures and records are f64.

use crate::se3::Pose;
use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::glamx::Pose3;
use rapier3d::math::{Rotation, Vector};

pub fn vec_to_glam(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

pub fn vec_from_glam(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

pub fn pose_to_glam(p: &Pose) -> Pose3 {
    let q = p.rotation.quaternion();
    let rot = Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize();
    Pose3::from_parts(vec_to_glam(&p.translation.vector), rot)
}

pub fn pose_from_glam(p: &Pose3) -> Pose {
    let r = p.rotation;
    let q = UnitQuaternion::from_quaternion(Quaternion::new(r.w as f64, r.x as f64, r.y as f64, r.z as f64));
    Pose::from_parts(Translation3::from(vec_from_glam(p.translation)), q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_to_f32_precision() {
        let p = Pose::new(Vector3::new(0.3, -1.2, 0.05), Vector3::new(0.4, -2.0, 0.9));
        let back = pose_from_glam(&pose_to_glam(&p));
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-6);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-6);
    }
}
