//! `bench run --plan`: a grid's cells, what its results folder already holds of each,
//! and an estimate of the time of the rest from speeds measured by `bench perf`
//! (`results/speeds.json`, with its machine and date): training, its steps at the
//! method's steps per second; evaluation, the control steps its episodes take (as the
//! committed reference cell of that task and method recorded them, else as many as the
//! step limits allow) at the cost of a step: the physics, a capture for each frame a
//! plan reads, and a share of a plan made for many episodes at once.

use crate::cell::{Cell, Driver};
use crate::grid::Grid;
use anyhow::{Context, Result};
use policy::config::Size;
use results::cell::CellResult;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;
use tasks::{Setting, TaskName};

/// Where the measured training speeds are committed.
pub const SPEEDS: &str = "results/speeds.json";

/// Speeds measured on one machine (`results/speeds.json`).
#[derive(Debug, Clone)]
pub struct Speeds {
    /// Training steps per second by method name, at `small`.
    pub train_steps_per_s: BTreeMap<String, f64>,
    /// One plan for 20 episodes at once (ms) by method name, at `small`.
    pub plan20_ms: BTreeMap<String, f64>,
    /// Per task: control steps per second (physics), one capture (ms).
    pub tasks: BTreeMap<String, (f64, f64)>,
    pub machine: String,
    pub date: String,
    pub command: String,
}

impl Speeds {
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display();
        let text = std::fs::read_to_string(path).with_context(|| format!("{name}: cannot read the speeds"))?;
        let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("{name}: not JSON"))?;
        let field = |f: &str| {
            v.get(f).and_then(|x| x.as_str()).map(str::to_owned).with_context(|| format!("{name}: no text field {f}"))
        };
        let positive = |at: String, x: &serde_json::Value| match x.as_f64() {
            Some(s) if s.is_finite() && s > 0.0 => Ok(s),
            _ => Err(anyhow::anyhow!("{name}: {at} is {x}, not a positive number")),
        };
        let table = |f: &str| -> Result<BTreeMap<String, f64>> {
            let object = v.get(f).and_then(|x| x.as_object()).with_context(|| format!("{name}: no object {f}"))?;
            object.iter().map(|(k, x)| Ok((k.clone(), positive(format!("{f}.{k}"), x)?))).collect()
        };
        let tasks = v.get("tasks").and_then(|x| x.as_object()).with_context(|| format!("{name}: no object tasks"))?;
        let tasks = tasks
            .iter()
            .map(|(t, x)| {
                let at = |f: &str| positive(format!("tasks.{t}.{f}"), x.get(f).unwrap_or(&serde_json::Value::Null));
                Ok((t.clone(), (at("control_steps_per_s")?, at("capture_ms")?)))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            train_steps_per_s: table("train_steps_per_s")?,
            plan20_ms: table("plan20_ms")?,
            tasks,
            machine: field("machine")?,
            date: field("date")?,
            command: field("command")?,
        })
    }

    /// Seconds of one evaluation step of `task` under `driver`: the physics; for a
    /// policy also the captures of the frames each plan reads and its share of a plan
    /// made for 20 episodes at once, both spread over the steps the plan executes.
    fn step_seconds(&self, task: TaskName, driver: Driver) -> Option<f64> {
        let &(control_steps_per_s, capture_ms) = self.tasks.get(task.base())?;
        let physics = 1.0 / control_steps_per_s;
        match driver {
            Driver::Scripted(_) => Some(physics),
            Driver::Trained(m) => {
                let h = policy::config::RunConfig::preset(m, Size::Small).horizons;
                let plan_ms = self.plan20_ms.get(m.as_str())? / 20.0;
                Some(physics + (h.obs() as f64 * capture_ms + plan_ms) / 1e3 / h.exec() as f64)
            }
        }
    }
}

/// One cell of the plan.
#[derive(Debug, Clone)]
pub struct Planned {
    pub cell: Cell,
    /// Training steps (none for a scripted driver).
    pub steps: Option<usize>,
    /// Evaluation episodes: settings × rollouts.
    pub episodes: usize,
    /// The results folder holds it as the grid would compute it.
    pub done: bool,
    /// Estimated seconds, where there is a measurement to estimate from.
    pub train_s: Option<f64>,
    pub eval_s: Option<f64>,
    /// `eval_s` assumes every episode runs to its step limit: no committed cell of the
    /// task and method recorded its episodes' lengths.
    pub eval_at_limit: bool,
}

/// Control steps per evaluation episode: what `cells` recorded (the cell's own where it
/// is there, else the mean of its task and method's), else the settings' step limits
/// ([`EpisodeSteps::Limit`]: every episode timing out, an upper bound).
fn steps_per_episode(cells: &[CellResult], cell: &Cell, settings: &[Setting]) -> EpisodeSteps {
    match recorded_steps_per_episode(cells, cell) {
        Some(steps) => EpisodeSteps::Recorded(steps),
        None => {
            let task = cell.task.make();
            let spec = task.spec();
            let limits: usize = settings.iter().map(|&s| spec.step_limit_in(s)).sum();
            EpisodeSteps::Limit(limits as f64 / settings.len().max(1) as f64)
        }
    }
}

/// Control steps per evaluation episode, and where the figure comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum EpisodeSteps {
    /// The mean that committed cells recorded.
    Recorded(f64),
    /// The mean step limit of the settings: no cell of the task and method recorded any.
    Limit(f64),
}

/// The mean control steps per episode that `cells` recorded: the cell's own where it is
/// there, else the mean of its task and method's.
fn recorded_steps_per_episode(cells: &[CellResult], cell: &Cell) -> Option<f64> {
    let key = cell.key();
    let mean = |c: &CellResult| {
        let steps: Vec<usize> = c.settings.iter().flat_map(|s| s.rollouts.iter().map(|r| r.steps)).collect();
        (!steps.is_empty()).then(|| steps.iter().sum::<usize>() as f64 / steps.len() as f64)
    };
    if let Some(own) = cells.iter().find(|c| c.key == key).and_then(mean) {
        return Some(own);
    }
    let alike: Vec<f64> =
        cells.iter().filter(|c| c.key.task == key.task && c.key.method == key.method).filter_map(mean).collect();
    (!alike.is_empty()).then(|| alike.iter().sum::<f64>() / alike.len() as f64)
}

/// This shard's cells of `grid` with their state in `out` and their estimates.
pub fn plan(grid: &Grid, out: &Path, speeds: &Speeds, recorded: &[CellResult]) -> Vec<Planned> {
    grid.shard_cells()
        .into_iter()
        .map(|cell| {
            let episodes = grid.settings.len() * grid.rollouts(&cell);
            // The speeds are `small`'s: a cell of another size has no training estimate.
            let (steps, train_s) = match cell.driver {
                Driver::Trained(m) => {
                    let steps = grid.steps(&cell.with_driver(m));
                    let speed = speeds.train_steps_per_s.get(m.as_str()).filter(|_| cell.size == Size::Small);
                    (Some(steps), speed.map(|v| steps as f64 / v))
                }
                Driver::Scripted(_) => (None, Some(0.0)),
            };
            let (per_episode, eval_at_limit) = match steps_per_episode(recorded, &cell, &grid.settings) {
                EpisodeSteps::Recorded(n) => (n, false),
                EpisodeSteps::Limit(n) => (n, true),
            };
            let eval_s = speeds.step_seconds(cell.task, cell.driver).map(|s| per_episode * s * episodes as f64);
            let done = CellResult::read(&cell.key().path(out), out).is_ok_and(|c| grid.answered_by(&cell, &c));
            Planned { cell, steps, episodes, done, train_s, eval_s, eval_at_limit }
        })
        .collect()
}

/// The plan as a table, then the totals of the cells still to run and the wall time
/// on `workers` workers that they come to (at best: the sum shared evenly).
pub fn render(planned: &[Planned], workers: usize, speeds: &Speeds, reference: &Path) -> String {
    let minutes = |s: Option<f64>| s.map_or("?".to_owned(), |s| format!("{:.1}", s / 60.0));
    let mut text = String::new();
    let _ = writeln!(text, "| cell | steps | episodes | state | train (min) | eval (min) |");
    let _ = writeln!(text, "|---|---:|---:|---|---:|---:|");
    for p in planned {
        let steps = p.steps.map_or("–".to_owned(), |s| s.to_string());
        let state = if p.done { "done" } else { "to run" };
        let bound = if p.eval_at_limit { "≤ " } else { "" };
        let (train, eval) = if p.done {
            ("–".into(), "–".into())
        } else {
            (minutes(p.train_s), format!("{bound}{}", minutes(p.eval_s)))
        };
        let _ = writeln!(text, "| {} | {steps} | {} | {state} | {train} | {eval} |", p.cell, p.episodes);
    }
    let todo: Vec<&Planned> = planned.iter().filter(|p| !p.done).collect();
    let sum = |f: fn(&Planned) -> Option<f64>| todo.iter().filter_map(|p| f(p)).fold(0.0, |a, b| a + b);
    let (train, eval) = (sum(|p| p.train_s), sum(|p| p.eval_s));
    let unknown = todo.iter().filter(|p| p.train_s.is_none() || p.eval_s.is_none()).count();
    let _ = writeln!(
        text,
        "\n{} cells, {} done, {} to run: training {:.1} h, evaluation {:.1} h of cell time; on {workers} worker(s) about {:.1} h",
        planned.len(),
        planned.len() - todo.len(),
        todo.len(),
        train / 3600.0,
        eval / 3600.0,
        (train + eval) / 3600.0 / workers.max(1) as f64
    );
    let _ = writeln!(
        text,
        "speeds measured on {} ({}; {}; {SPEEDS}); evaluation: the control steps per episode the cells of {} recorded (each cell's own, else its task and method's)",
        speeds.machine,
        speeds.date,
        speeds.command,
        reference.display()
    );
    let at_limit = todo.iter().filter(|p| p.eval_at_limit).count();
    if at_limit > 0 {
        let _ = writeln!(
            text,
            "{at_limit} cell(s) to run have no recorded episodes of their task and method: their evaluation (`≤`) assumes every episode runs to its step limit"
        );
    }
    if unknown > 0 {
        let _ = writeln!(
            text,
            "{unknown} cell(s) to run have no measurement to estimate from (`?`), left out of the totals"
        );
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episodes_are_the_recorded_ones_else_every_one_at_its_step_limit() {
        let reference = Path::new("results/reference/small");
        let door: TaskName = "open_door".parse().unwrap();
        let file =
            Cell { task: door, driver: Driver::EXPERT, size: Size::Small, demos: 0, seed: 100 }.key().path(reference);
        let recorded = vec![CellResult::read(&file, reference).unwrap()];
        let steps: Vec<usize> = recorded[0].settings.iter().flat_map(|s| s.rollouts.iter().map(|r| r.steps)).collect();
        let mean = steps.iter().sum::<usize>() as f64 / steps.len() as f64;
        let settings = Setting::ALL;
        let at = |task: TaskName, seed: u64| Cell { task, driver: Driver::EXPERT, size: Size::Small, demos: 0, seed };
        // Its own record, and the same figure for another seed of its task and method.
        assert_eq!(steps_per_episode(&recorded, &at(door, 100), &settings), EpisodeSteps::Recorded(mean));
        assert_eq!(steps_per_episode(&recorded, &at(door, 7), &settings), EpisodeSteps::Recorded(mean));
        // No record of the task: the mean of the settings' limits (NPO's includes the transit).
        let callig: TaskName = "calligraphy".parse().unwrap();
        let limit = callig.make().spec().step_limit;
        let expected = (3 * limit + tasks::transit::TRANSIT_STEPS) as f64 / 3.0;
        assert_eq!(steps_per_episode(&recorded, &at(callig, 100), &settings), EpisodeSteps::Limit(expected));
        assert_eq!(steps_per_episode(&recorded, &at(callig, 100), &[Setting::T]), EpisodeSteps::Limit(limit as f64));
    }

    #[test]
    fn the_committed_speeds_load_and_a_bad_file_is_named() {
        let speeds = Speeds::load(Path::new(SPEEDS)).unwrap();
        for m in policy::config::Method::ALL {
            assert!(speeds.train_steps_per_s.contains_key(m.as_str()), "{m} has no measured speed");
        }
        // The guides' example task (`tests/example/`) is in no committed measurement.
        for t in TaskName::all().filter(|t| !tasks::registry::EXAMPLES.contains(&t.as_str())) {
            assert!(speeds.tasks.contains_key(t.as_str()), "{t} has no measured speed");
        }
        // A door step of `dp3`: the physics, two captures and a twentieth of a plan per 8 steps.
        let (rate, capture) = speeds.tasks["open_door"];
        let plan = speeds.plan20_ms["dp3"] / 20.0;
        let door = "open_door".parse().unwrap();
        let dp3 = speeds.step_seconds(door, Driver::Trained(policy::config::Method::Dp3)).unwrap();
        assert!((dp3 - (1.0 / rate + (2.0 * capture + plan) / 8e3)).abs() < 1e-12, "{dp3}");
        assert_eq!(speeds.step_seconds(door, Driver::EXPERT), Some(1.0 / rate));
        let dir = std::env::temp_dir().join(format!("equibench-speeds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("speeds.json");
        let write = |text: &str| std::fs::write(&bad, text).unwrap();
        let tasks = r#""tasks": {"open_door": {"control_steps_per_s": 100, "capture_ms": 5}}"#;
        write(&format!(
            r#"{{"machine": "m", "date": "d", "command": "c", "train_steps_per_s": {{"dp3": -1}}, "plan20_ms": {{}}, {tasks}}}"#
        ));
        let e = format!("{:#}", Speeds::load(&bad).unwrap_err());
        assert!(e.contains("speeds.json") && e.contains("train_steps_per_s.dp3 is -1"), "{e}");
        write(
            r#"{"machine": "m", "date": "d", "command": "c", "train_steps_per_s": {}, "plan20_ms": {}, "tasks": {"open_door": {"capture_ms": 5}}}"#,
        );
        let e = format!("{:#}", Speeds::load(&bad).unwrap_err());
        assert!(e.contains("tasks.open_door.control_steps_per_s is null"), "{e}");
        write(&format!(r#"{{"date": "d", "command": "c", "train_steps_per_s": {{}}, "plan20_ms": {{}}, {tasks}}}"#));
        let e = format!("{:#}", Speeds::load(&bad).unwrap_err());
        assert!(e.contains("no text field machine"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
