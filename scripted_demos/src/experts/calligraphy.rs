//! The calligraphy expert: for each stroke in order, travel above its start with
//! the brush up, descend to the press depth, trace its polyline through points at
//! most [`TRACE_SPACING`] apart, lift.
//!
//! Why the spacing: a demo's actions are the expert's targets, and one aimed at
//! the stroke's next corner lay up to 17 cm ahead of the tip (median 39 mm). Traced
//! through close points, every target is a short move along the stroke, as in a
//! person's demonstration, and the demos' expert is the calibration's path with no
//! error. Measured on `dp3` (`small`, dev seed 0, 50 T episodes): it did not make
//! the task learned (0% with either expert; the pressed tips 11.2 mm RMS off the
//! strokes with corner targets, 10.3 mm with these, which lift the brush less:
//! pressed on 60% of the steps, not 36%). tasks/README.md's "Why `calligraphy` is not
//! learned at `small`" says why.
//!
//! With a [`PathError`] it traces every stroke displaced by a smooth random error
//! of known size: the paths that calibrate the task's success criterion
//! (`bench calibrate`, see `tasks::calligraphy`).

use super::{Expert, Typed};
use nalgebra::{Vector2, Vector3};
use rand::Rng;
use sim::seeds::{Purpose, stream};
use sim::world::ArmCommand;
use tasks::calligraphy::{Calligraphy, PAPER_TOP, strokes};
use tasks::common::{frame_from_zx, pose};
use tasks::{Controller, Episode};

/// Brush tip height while travelling (m above the paper).
const PEN_UP: f64 = 0.02;
/// Press depth while tracing (m below the surface): 3 mm gives 3 mm of ink radius.
const PRESS: f64 = 0.003;
/// A waypoint counts as reached within this distance (m).
const REACHED: f64 = 5e-4;
/// The strokes are traced through points at most this far apart (m): each target
/// is a short move ahead (see the module's doc), and a path error bends the
/// strokes between their corners.
pub const TRACE_SPACING: f64 = 0.01;
/// Wavelengths of the error's cosines along the path (m): from a fifth of the
/// character's box (bends within a stroke) to its size (a stroke moved whole).
const ERROR_WAVELENGTHS: std::ops::Range<f64> = 0.04..0.2;
/// Cosines per axis of the error.
const ERROR_WAVES: usize = 6;

#[derive(Debug, Default)]
pub struct CalligraphyExpert {
    /// `None`: the exact strokes (the demos' expert).
    error: Option<PathError>,
    stroke: usize,
    /// Index into the current stroke's plan: 0 above the start, then the pressed
    /// polyline, then the lift.
    waypoint: usize,
}

/// The expert whose brush path carries a smooth error of `rms` metres on each of
/// `axes`, drawn for each episode from its seed ([`Purpose::Expert`]).
pub fn with_path_error(rms: f64, axes: ErrorAxes) -> Box<dyn Controller> {
    Typed::boxed(CalligraphyExpert { error: Some(PathError { rms, axes, waves: None }), ..Default::default() })
}

/// Which axes of the brush path an error displaces: the paper's plane (where the
/// ink lies) and the press depth (whether it lies) fail a character differently.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ErrorAxes {
    /// x, y on the paper and z, the press depth.
    #[default]
    All,
    /// x and y only.
    Lateral,
    /// z only.
    Depth,
}

impl ErrorAxes {
    pub const ALL: [ErrorAxes; 3] = [ErrorAxes::All, ErrorAxes::Lateral, ErrorAxes::Depth];

    fn displaces(self, axis: usize) -> bool {
        match self {
            ErrorAxes::All => true,
            ErrorAxes::Lateral => axis < 2,
            ErrorAxes::Depth => axis == 2,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ErrorAxes::All => "xyz",
            ErrorAxes::Lateral => "xy",
            ErrorAxes::Depth => "z",
        }
    }
}

impl std::str::FromStr for ErrorAxes {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|a| a.as_str() == s)
            .ok_or_else(|| format!("unknown error axes '{s}' (xyz, xy or z)"))
    }
}

/// A smooth random displacement of the brush path as a function of the arc length
/// `s` along the whole character (strokes in order): on each axis
/// `rms · √(2/K) · Σₖ cos(2π s / λₖ + φₖ)` with K = [`ERROR_WAVES`] wavelengths λₖ
/// uniform in [`ERROR_WAVELENGTHS`] and phases φₖ uniform, so that over draws its
/// mean square is `rms²` on each axis at every `s`.
#[derive(Debug, Clone)]
pub struct PathError {
    rms: f64,
    axes: ErrorAxes,
    /// `[axis][wave]` = (λ, φ); drawn at the episode's first step.
    waves: Option<[[(f64, f64); ERROR_WAVES]; 3]>,
}

impl PathError {
    /// The error of `rms` metres on each of `axes` with its waves drawn from `rng`
    /// (all three axes' waves are drawn whichever move, so that the lateral error of
    /// an episode is the same with and without its depth error).
    pub fn draw(rms: f64, axes: ErrorAxes, rng: &mut impl Rng) -> Self {
        let waves = std::array::from_fn(|_| {
            std::array::from_fn(|_| (rng.gen_range(ERROR_WAVELENGTHS), rng.gen_range(0.0..std::f64::consts::TAU)))
        });
        Self { rms, axes, waves: Some(waves) }
    }

    /// The displacement (m) at arc length `s` (m).
    pub fn at(&self, s: f64) -> Vector3<f64> {
        let Some(waves) = &self.waves else { return Vector3::zeros() };
        let scale = self.rms * (2.0 / ERROR_WAVES as f64).sqrt();
        Vector3::from_fn(|axis, _| {
            if !self.axes.displaces(axis) {
                return 0.0;
            }
            scale * waves[axis].iter().map(|(l, p)| (std::f64::consts::TAU * s / l + p).cos()).sum::<f64>()
        })
    }
}

/// The pressed points of stroke `points`, starting at arc length `s0` along the
/// character: its corners and points between them at most [`TRACE_SPACING`] apart,
/// each displaced by the error (if any) at its arc length.
fn pressed(points: &[Vector2<f64>], s0: f64, error: Option<&PathError>) -> Vec<Vector3<f64>> {
    let down = |p: Vector2<f64>, s: f64| {
        Vector3::new(p.x, p.y, PAPER_TOP - PRESS) + error.map_or_else(Vector3::zeros, |e| e.at(s))
    };
    let mut out = vec![down(points[0], s0)];
    let mut s = s0;
    for seg in points.windows(2) {
        let length = (seg[1] - seg[0]).norm();
        let n = (length / TRACE_SPACING).ceil().max(1.0) as usize;
        for i in 1..=n {
            let f = i as f64 / n as f64;
            out.push(down(seg[0] + (seg[1] - seg[0]) * f, s + f * length));
        }
        s += length;
    }
    out
}

/// The arc length of a polyline (m).
fn length(points: &[Vector2<f64>]) -> f64 {
    points.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

/// The waypoints (task frame) of stroke `s`: above its start, its points pressed, above its end.
fn plan(pressed: Vec<Vector3<f64>>) -> Vec<Vector3<f64>> {
    let above = |p: &Vector3<f64>| Vector3::new(p.x, p.y, PAPER_TOP + PEN_UP);
    let mut out = vec![above(&pressed[0])];
    let last = above(pressed.last().expect("a stroke has two points"));
    out.extend(pressed);
    out.push(last);
    out
}

impl Expert for CalligraphyExpert {
    type Task = Calligraphy;

    fn act(&mut self, _task: &Calligraphy, episode: &Episode) -> Vec<ArmCommand> {
        if let Some(e) = &mut self.error
            && e.waves.is_none()
        {
            *e = PathError::draw(e.rms, e.axes, &mut stream(episode.seed, Purpose::Expert));
        }
        let world = episode.world();
        let tip = world.arms[0].local.translation.vector;
        let all = strokes();
        let brush = frame_from_zx(&-Vector3::z(), &Vector3::x());
        let mut target = None;
        while self.stroke < all.len() {
            let s0 = all[..self.stroke].iter().map(|s| length(s)).sum();
            let wps = plan(pressed(&all[self.stroke], s0, self.error.as_ref()));
            if self.waypoint >= wps.len() {
                self.stroke += 1;
                self.waypoint = 0;
                continue;
            }
            let wp = wps[self.waypoint];
            if (tip - wp).norm() <= REACHED {
                self.waypoint += 1;
                continue;
            }
            target = Some(wp);
            break;
        }
        // Done: hold above the last point.
        let at = target.unwrap_or(Vector3::new(tip.x, tip.y, PAPER_TOP + PEN_UP));
        vec![ArmCommand { target: world.to_world(&pose(at, brush)), gripper: 0.0 }]
    }

    /// Until the last stroke's lift is reached: the criterion passes with part of the
    /// last stroke still bare (coverage 0.85), and a demo cut there would never show
    /// a policy how the character ends.
    fn script_left(&self) -> bool {
        self.stroke < strokes().len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_error_has_the_stated_rms_per_axis_and_is_smooth() {
        let rms = 0.002;
        let mut sq = Vector3::zeros();
        let draws = 4000;
        for seed in 0..draws {
            let e = PathError::draw(rms, ErrorAxes::All, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
            sq += e.at(0.137).component_mul(&e.at(0.137));
            // Smooth: 1 mm along the path moves it by at most 2π·1 mm/4 cm of its amplitude.
            let bound = rms * (2.0 * ERROR_WAVES as f64).sqrt() * std::f64::consts::TAU * 0.001 / 0.04;
            assert!((e.at(0.201) - e.at(0.200)).amax() <= bound + 1e-12);
        }
        let measured = (sq / draws as f64).map(f64::sqrt);
        // The sample RMS of 4000 draws is within 5% of the stated one (its own spread is ~1.1%).
        assert!(measured.iter().all(|m| (m / rms - 1.0).abs() < 0.05), "{measured:?}");
    }

    #[test]
    fn an_error_moves_only_its_axes_and_the_same_waves_on_them() {
        let draw = |axes| PathError::draw(0.002, axes, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
        let (all, lateral, depth) = (draw(ErrorAxes::All), draw(ErrorAxes::Lateral), draw(ErrorAxes::Depth));
        for s in [0.0, 0.05, 0.31] {
            let (a, l, d) = (all.at(s), lateral.at(s), depth.at(s));
            assert!(a.x != 0.0 && a.z != 0.0);
            assert_eq!((l.x, l.y, l.z), (a.x, a.y, 0.0));
            assert_eq!((d.x, d.y, d.z), (0.0, 0.0, a.z));
        }
        assert_eq!("xy".parse::<ErrorAxes>(), Ok(ErrorAxes::Lateral));
        assert!("yz".parse::<ErrorAxes>().unwrap_err().contains("'yz'"));
    }

    #[test]
    fn the_plan_runs_along_the_strokes_in_short_moves_and_a_zero_error_changes_nothing() {
        let stroke = &strokes()[1];
        let exact = pressed(stroke, 0.0, None);
        assert!(exact.windows(2).all(|w| (w[1] - w[0]).norm() <= TRACE_SPACING + 1e-12));
        // Every corner is a point of the plan, and every point lies on the stroke.
        for c in stroke {
            assert!(exact.iter().any(|p| (Vector2::new(p.x, p.y) - c).norm() < 1e-12));
        }
        for p in &exact {
            assert!(tasks::calligraphy::stroke_distance(Vector2::new(p.x, p.y)) < 1e-12);
            assert_eq!(p.z, PAPER_TOP - PRESS);
        }
        let zero = PathError::draw(0.0, ErrorAxes::All, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        assert_eq!(pressed(stroke, 0.0, Some(&zero)), exact);
    }

    /// The criterion passes with part of the character bare; a demo goes on to the
    /// last stroke's lift and inks it, and then the expert has no script left.
    #[test]
    fn a_demo_traces_the_whole_character_past_the_criterions_pass() {
        use tasks::{Outcome, Setting, rollout, rollout_through_script};
        let task: tasks::TaskName = tasks::calligraphy::NAME.parse().unwrap();
        let run = |through: bool| {
            let mut episode = Episode::new(task.make(), Setting::T, tasks::demo_seed(0, 0));
            let mut expert = super::super::expert_for(task);
            let r = if through {
                rollout_through_script(&mut episode, &mut *expert, false, |_, _, _| {})
            } else {
                rollout(&mut episode, &mut *expert, false, |_, _, _| {})
            };
            let c = episode.task.as_any().downcast_ref::<Calligraphy>().unwrap();
            (r.outcome, r.steps, c.coverage(), expert.script_left())
        };
        let (stopped, whole) = (run(false), run(true));
        assert_eq!((&stopped.0, &whole.0), (&Outcome::Success, &Outcome::Success));
        assert!(stopped.3 && !whole.3, "script left: at the pass {}, at the end {}", stopped.3, whole.3);
        assert!(whole.1 > stopped.1 && whole.2 > stopped.2 + 0.02, "{stopped:?} against {whole:?}");
    }
}
