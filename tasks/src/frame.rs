//! The three evaluation settings and their samplers of the task frame.
//!
//! - `T`: the training distribution, a planar offset of up to 5 cm and a yaw of
//!   up to 15° on the table.
//! - `NP`: a T frame moved by a random SE(3) element `g`: a uniform rotation on
//!   SO(3) and a translation uniform in a 20 cm box. Gravity turns with the frame,
//!   and the arms move with the cell.
//!   This is the official code's NP (its end effector starts at the moved object),
//!   except gravity, which the official code keeps fixed.
//! - `NPO`: the object only, a stricter setting of this project's own: the cell moves
//!   by `g` as in NP but the arms start where they would in T, in world coordinates,
//!   a start relative to the object that no demo showed.
//!
//! `task::Episode::new` composes them: `t` first, then `g`, from one stream.

use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;
use sim::se3::Pose;
use std::fmt;
use std::str::FromStr;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Setting {
    /// Training poses.
    T,
    /// New SE(3) poses of the whole cell, arms included.
    NP,
    /// New SE(3) poses of the cell, the arms where T starts them.
    NPO,
}

impl Setting {
    pub const ALL: [Setting; 3] = [Setting::T, Setting::NP, Setting::NPO];

    pub fn as_str(self) -> &'static str {
        match self {
            Setting::T => "T",
            Setting::NP => "NP",
            Setting::NPO => "NPO",
        }
    }
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.as_str())
    }
}

impl FromStr for Setting {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "T" | "t" => Ok(Setting::T),
            "NP" | "np" => Ok(Setting::NP),
            "NPO" | "npo" => Ok(Setting::NPO),
            other => Err(format!("unknown setting '{other}' (expected T, NP or NPO)")),
        }
    }
}

/// Half-width of T's planar offset (m).
pub const T_OFFSET: f64 = 0.05;
/// Largest yaw of T (rad): 15°.
pub const T_YAW: f64 = 15.0 * std::f64::consts::PI / 180.0;
/// Half-width of NP's translation box (m).
pub const NP_OFFSET: f64 = 0.10;

/// A frame from T's distribution.
pub fn sample_t<R: Rng + ?Sized>(rng: &mut R) -> Pose {
    let x = rng.gen_range(-T_OFFSET..=T_OFFSET);
    let y = rng.gen_range(-T_OFFSET..=T_OFFSET);
    let yaw = rng.gen_range(-T_YAW..=T_YAW);
    Pose::new(Vector3::new(x, y, 0.0), Vector3::z() * yaw)
}

/// A rotation uniform on SO(3) (a normalised 4-D Gaussian is uniform on the quaternion sphere).
pub fn uniform_rotation<R: Rng + ?Sized>(rng: &mut R) -> UnitQuaternion<f64> {
    loop {
        let q = Quaternion::new(
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
            rng.sample(StandardNormal),
        );
        if q.norm() > 1e-6 {
            return UnitQuaternion::from_quaternion(q);
        }
    }
}

/// The random SE(3) element that NP applies on the left of a T frame.
pub fn sample_np_transform<R: Rng + ?Sized>(rng: &mut R) -> Pose {
    let r = uniform_rotation(rng);
    let t = Vector3::from_fn(|_, _| rng.gen_range(-NP_OFFSET..=NP_OFFSET));
    Pose::from_parts(Translation3::from(t), r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn t_frames_stay_on_the_table_and_np_frames_turn_gravity() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut tilted = 0;
        for _ in 0..200 {
            let t = sample_t(&mut rng);
            assert!(t.translation.z == 0.0 && (t.rotation * Vector3::z() - Vector3::z()).norm() < 1e-12);
            assert!(t.rotation.angle() <= T_YAW + 1e-12);
            let np = sample_np_transform(&mut rng) * t;
            if (np.rotation * Vector3::z()).z < 0.5 {
                tilted += 1;
            }
        }
        // Uniform rotations leave the up axis more than 60° from vertical 75% of the time.
        assert!((120..=180).contains(&tilted), "{tilted} of 200");
    }
}
