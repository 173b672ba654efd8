//! The arm row: one arm's pose and gripper as the numbers that the datasets'
//! `state` and `action` hold per arm, and that every policy reads and predicts:
//! position xyz (m, world), the 6-D rotation (the first two columns of R:
//! R00 R10 R20 R01 R11 R21), gripper (state: 1 closed, 0 open; action: the
//! command in [0, 1]). A row of several arms is their rows one after the other.

use crate::se3::{Pose, from_rot6d, to_rot6d};
use crate::world::ArmCommand;
use std::ops::Range;

/// Numbers per arm.
pub const WIDTH: usize = 10;
/// Where the position lies in a row.
pub const POSITION: Range<usize> = 0..3;
/// Where the 6-D rotation lies in a row.
pub const ROTATION: Range<usize> = 3..9;
/// Where the gripper lies in a row.
pub const GRIPPER: usize = 9;

/// One arm's pose and gripper as a row (the datasets' f32).
pub fn encode(pose: &Pose, gripper: f64) -> [f32; WIDTH] {
    encode_f64(pose, gripper).map(|x| x as f32)
}

/// [`encode`] at full precision: what the Python environments' expert hands out, so
/// that stepping with it replays the expert's own commands.
pub fn encode_f64(pose: &Pose, gripper: f64) -> [f64; WIDTH] {
    let t = pose.translation.vector;
    let r = to_rot6d(&pose.rotation);
    [t.x, t.y, t.z, r[0], r[1], r[2], r[3], r[4], r[5], gripper]
}

/// An action row (f32 from a network, f64 from Python) back to a command:
/// Gram–Schmidt on the two columns, the gripper clamped to [0, 1]. Degenerate
/// columns keep `current`'s rotation. Panics unless `row` has [`WIDTH`] numbers.
pub fn decode<T: Copy + Into<f64>>(row: &[T], current: &Pose) -> ArmCommand {
    decode_checked(row, current).0
}

/// [`decode`], and whether the rotation columns were degenerate (parallel or zero),
/// so that `current`'s rotation was kept: rollouts count such actions.
pub fn decode_checked<T: Copy + Into<f64>>(row: &[T], current: &Pose) -> (ArmCommand, bool) {
    assert_eq!(row.len(), WIDTH, "an arm row holds {WIDTH} numbers");
    let f = |i: usize| row[i].into();
    let translation = nalgebra::Translation3::new(f(0), f(1), f(2));
    let rotation = from_rot6d(rotation_columns(row));
    let command = ArmCommand {
        target: Pose::from_parts(translation, *rotation.as_ref().unwrap_or(&current.rotation)),
        gripper: f(GRIPPER).clamp(0.0, 1.0),
    };
    (command, rotation.is_err())
}

/// The two rotation columns of an arm row.
pub fn rotation_columns<T: Copy + Into<f64>>(row: &[T]) -> [f64; 6] {
    std::array::from_fn(|k| row[ROTATION.start + k].into())
}

/// The arms' rows of a row of several arms. Panics unless its length is a whole
/// number of rows.
pub fn arms<T>(row: &[T]) -> std::slice::ChunksExact<'_, T> {
    assert!(row.len().is_multiple_of(WIDTH), "{} numbers are not whole arm rows of {WIDTH}", row.len());
    row.chunks_exact(WIDTH)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::geodesic_distance;
    use nalgebra::Vector3;

    #[test]
    fn degenerate_columns_keep_the_rotation_and_say_so() {
        let current = Pose::new(Vector3::zeros(), Vector3::new(0.3, 0.2, -0.1));
        for columns in [[0.0; 6], [1.0, 0.0, 0.0, 2.0, 0.0, 0.0]] {
            let mut row = [0.5f64; WIDTH];
            row[ROTATION].copy_from_slice(&columns);
            let (command, degenerate) = decode_checked(&row, &current);
            assert!(degenerate && command.target.rotation == current.rotation, "{columns:?}");
        }
        let (_, degenerate) = decode_checked(&encode_f64(&current, 1.0), &Pose::identity());
        assert!(!degenerate);
    }

    #[test]
    fn a_row_decodes_to_the_pose_it_encodes() {
        let pose = Pose::new(Vector3::new(0.3, -0.2, 0.5), Vector3::new(0.4, -1.1, 2.0));
        let row = encode(&pose, 0.7);
        assert_eq!(row[POSITION], [0.3f32, -0.2, 0.5]);
        assert_eq!(row[GRIPPER], 0.7);
        let back = decode(&row, &Pose::identity());
        assert!(geodesic_distance(&back.target, &pose) < 1e-6);
        assert!((back.gripper - 0.7).abs() < 1e-6);
    }

    #[test]
    fn degenerate_columns_keep_the_current_rotation_and_grippers_are_clamped() {
        let current = Pose::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0));
        let mut row = [0.0f32; WIDTH];
        row[GRIPPER] = 3.0;
        let c = decode(&row, &current);
        assert!(c.target.rotation.angle_to(&current.rotation) < 1e-12 && c.gripper == 1.0);
        let two = [encode(&current, 0.0), encode(&Pose::identity(), 1.0)].concat();
        assert_eq!(arms(&two).count(), 2);
    }
}
