//! The batched rollout engine: a trained policy over many episodes at once, one
//! network call per planning step for every episode whose action queue ran dry.

use policy::data::ObsBatch;
use policy::policy::Policy;
use policy::random::Noise;
use rayon::prelude::*;
use scripted_demos::dataset;
use sim::arm_row;
use sim::se3::Pose;
use sim::world::ArmCommand;
use std::collections::VecDeque;
use tasks::{Episode, Observation, Rollout, Setting, TaskName};

/// One frame of an episode's observation history.
struct Frame {
    cloud: Vec<f32>,
    state: Vec<f32>,
}

fn frame(obs: &Observation) -> Frame {
    Frame { cloud: obs.cloud.iter().flatten().copied().collect(), state: dataset::state_vector(obs) }
}

/// Sees batched rollouts step by step (the recordings of `bench viz`).
pub trait RolloutObserver {
    /// Episode `i` before its control step `episode.steps`, with the observation
    /// captured for that step (only steps a coming plan reads have one).
    fn before_step(&mut self, i: usize, episode: &Episode, observation: Option<&Observation>);
    /// Episode `i` planned at this step: its whole chunk `[Tp][D]` and the chunks
    /// the sampler passed through `[S][Tp][D]` (see [`policy::policy::Plan`]).
    fn planned(&mut self, i: usize, episode: &Episode, chunk: &[Vec<f32>], path: &[Vec<Vec<f32>>]);
    /// Episode `i` has ended.
    fn finished(&mut self, i: usize, episode: &Episode);
}

/// What a diagnostic reads off one episode's states: called before every control
/// step and once at the end.
pub trait EpisodeLog {
    fn observe(&mut self, episode: &Episode);
}

/// A [`RolloutObserver`] keeping one [`EpisodeLog`] per episode of a batch.
#[derive(Debug, Default)]
pub struct EpisodeLogs<L>(pub Vec<L>);

impl<L: EpisodeLog + Default + Clone> EpisodeLogs<L> {
    pub fn new(episodes: usize) -> Self {
        Self(vec![L::default(); episodes])
    }
}

impl<L: EpisodeLog> RolloutObserver for EpisodeLogs<L> {
    fn before_step(&mut self, i: usize, episode: &Episode, _: Option<&Observation>) {
        self.0[i].observe(episode);
    }
    fn planned(&mut self, _: usize, _: &Episode, _: &[Vec<f32>], _: &[Vec<Vec<f32>>]) {}
    fn finished(&mut self, i: usize, episode: &Episode) {
        self.0[i].observe(episode);
    }
}

/// Rows `[B, T, D]` → per batch element, T rows of D.
fn rows_per_episode(t: &tch::Tensor) -> Vec<Vec<Vec<f32>>> {
    let s = t.size();
    let flat = Vec::<f32>::try_from(t.reshape([-1])).expect("f32 rows");
    flat.chunks((s[1] * s[2]) as usize).map(|e| e.chunks(s[2] as usize).map(<[f32]>::to_vec).collect()).collect()
}

/// Runs one episode per seed of `task` in `setting` under `policy`, all in
/// lockstep: episodes whose action queue is empty are planned for together.
/// Observations are captured only on the steps that a coming plan reads. Plan `k`
/// of the episode seeded `s` samples from [`sim::seeds::plan_stream`]`(s, k)`, so
/// an episode's noise does not depend on which others run beside it (its floats do, by
/// libtorch's rounding at each batch size, which a long contact-rich episode can amplify).
pub fn policy_rollouts(policy: &mut dyn Policy, task: TaskName, setting: Setting, seeds: &[u64]) -> Vec<Rollout> {
    rollouts_observed(policy, task, setting, seeds, None)
}

/// [`policy_rollouts`] shown to `observer`, which then also gets each plan's
/// chunk and denoising path ([`Policy::plan`]); without one nothing is copied.
pub fn rollouts_observed(
    policy: &mut dyn Policy,
    task: TaskName,
    setting: Setting,
    seeds: &[u64],
    mut observer: Option<&mut dyn RolloutObserver>,
) -> Vec<Rollout> {
    let h = policy.horizons();
    let mut episodes: Vec<Episode> = seeds.par_iter().map(|&s| Episode::new(task.make(), setting, s)).collect();
    let n = episodes.len();
    let mut history: Vec<VecDeque<Frame>> = (0..n).map(|_| VecDeque::new()).collect();
    let mut queue: Vec<VecDeque<Vec<f32>>> = (0..n).map(|_| VecDeque::new()).collect();
    let mut plans_made = vec![0usize; n];
    let mut trajectories: Vec<Vec<Vec<Pose>>> =
        episodes.iter().map(|e| vec![e.world().arms.iter().map(|a| a.pose).collect()]).collect();
    let mut reached: Vec<Option<usize>> = episodes.iter().map(|e| e.at_laid_out_start().then_some(0)).collect();
    let mut degenerate = vec![0usize; n];
    loop {
        let active: Vec<usize> = (0..n).filter(|&i| episodes[i].outcome().is_none()).collect();
        if active.is_empty() {
            break;
        }
        // Observe where the next plan (when the queue runs dry) will read this frame.
        let observations: Vec<(usize, Observation)> = episodes
            .par_iter_mut()
            .enumerate()
            .filter(|(i, e)| e.outcome().is_none() && queue[*i].len() < h.obs())
            .map(|(i, e)| (i, e.observe()))
            .collect();
        if let Some(o) = observer.as_deref_mut() {
            for &i in &active {
                o.before_step(i, &episodes[i], observations.iter().find(|(j, _)| *j == i).map(|(_, obs)| obs));
            }
        }
        for (i, obs) in observations {
            let f = frame(&obs);
            let hist = &mut history[i];
            // The first frame stands in for the frames before the episode began, as in Diffusion Policy.
            if hist.is_empty() {
                for _ in 1..h.obs() {
                    hist.push_back(Frame { cloud: f.cloud.clone(), state: f.state.clone() });
                }
            }
            hist.push_back(f);
            while hist.len() > h.obs() {
                hist.pop_front();
            }
        }
        let plan: Vec<usize> = active.iter().copied().filter(|&i| queue[i].is_empty()).collect();
        if !plan.is_empty() {
            let (points, dim) = (history[plan[0]][0].cloud.len() / 6, history[plan[0]][0].state.len());
            let cloud: Vec<f32> =
                plan.iter().flat_map(|&i| history[i].iter().flat_map(|f| f.cloud.iter().copied())).collect();
            let state: Vec<f32> =
                plan.iter().flat_map(|&i| history[i].iter().flat_map(|f| f.state.iter().copied())).collect();
            let (b, to) = (plan.len() as i64, h.obs() as i64);
            let obs = ObsBatch {
                cloud: tch::Tensor::from_slice(&cloud).reshape([b, to, points as i64, 6]),
                state: tch::Tensor::from_slice(&state).reshape([b, to, dim as i64]),
            };
            let mut noise =
                Noise::new(plan.iter().map(|&i| sim::seeds::plan_stream(seeds[i], plans_made[i])).collect());
            for &i in &plan {
                plans_made[i] += 1;
            }
            let actions = match observer.as_deref_mut() {
                None => policy.act(&obs, &mut noise),
                Some(o) => {
                    let p = policy.plan(&obs, &mut noise);
                    let chunks = rows_per_episode(&p.chunk);
                    let steps: Vec<_> = p.path.iter().map(rows_per_episode).collect();
                    for (k, &i) in plan.iter().enumerate() {
                        let path: Vec<Vec<Vec<f32>>> = steps.iter().map(|s| s[k].clone()).collect();
                        o.planned(i, &episodes[i], &chunks[k], &path);
                    }
                    p.actions
                }
            }; // [B, Ta, D]
            let rows = Vec::<f32>::try_from(actions.reshape([-1])).expect("f32 actions");
            let per_plan = h.exec() * dim;
            for (k, &i) in plan.iter().enumerate() {
                queue[i].extend(rows[k * per_plan..(k + 1) * per_plan].chunks(dim).map(|r| r.to_vec()));
            }
        }
        let actions: Vec<Option<Vec<f32>>> =
            (0..n).map(|i| if episodes[i].outcome().is_none() { queue[i].pop_front() } else { None }).collect();
        episodes.par_iter_mut().zip(actions).zip(&mut degenerate).for_each(|((e, a), degenerate)| {
            if let Some(a) = a {
                let arms = &e.world().arms;
                let (commands, kept): (Vec<ArmCommand>, Vec<bool>) =
                    arm_row::arms(&a).zip(arms).map(|(row, arm)| arm_row::decode_checked(row, &arm.pose)).unzip();
                *degenerate += kept.iter().filter(|&&k| k).count();
                e.step(&commands);
            }
        });
        for &i in &active {
            trajectories[i].push(episodes[i].world().arms.iter().map(|a| a.pose).collect());
            reached[i] = reached[i].or(episodes[i].at_laid_out_start().then_some(episodes[i].steps));
            if let Some(o) = observer.as_deref_mut()
                && episodes[i].outcome().is_some()
            {
                o.finished(i, &episodes[i]);
            }
        }
    }
    episodes
        .into_iter()
        .zip(trajectories)
        .zip(reached)
        .zip(degenerate)
        .map(|(((e, ee_trajectory), reached_start), degenerate_rotations)| Rollout {
            outcome: e.outcome().expect("ended"),
            steps: e.steps,
            progress: e.task.progress(),
            ee_trajectory,
            slips: e.slips,
            degenerate_rotations,
            reached_start,
        })
        .collect()
}
