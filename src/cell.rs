//! Who acts and where: the one vocabulary of `--method` ([`Driver`]: a scripted
//! controller or a trained method) and the one cell type ([`Cell`]) that `bench
//! train`, `eval`, `viz` and the grid share. Names are parsed once, at the command
//! line or from a file; past that, nothing is looked up by string again.

use policy::config::{Method, RunConfig, Size};
use results::cell::CellKey;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use tasks::{Controller, Still, TaskName};

/// A controller that needs no training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Scripted {
    /// The task's scripted expert: the tables' upper bound (it plans from the true state).
    Expert,
    /// Holds every arm where it started: the lower bound.
    Still,
}

impl Scripted {
    pub const ALL: [Scripted; 2] = [Scripted::Expert, Scripted::Still];

    pub fn as_str(self) -> &'static str {
        match self {
            Scripted::Expert => "expert",
            Scripted::Still => "still",
        }
    }

    /// A fresh controller for one episode of `task`.
    pub fn controller(self, task: TaskName) -> Box<dyn Controller> {
        match self {
            Scripted::Expert => scripted_demos::expert_for(task),
            Scripted::Still => Box::new(Still::default()),
        }
    }
}

/// Who acts in an episode: `--method` of `bench eval`, `viz` and `run`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Driver {
    Scripted(Scripted),
    Trained(Method),
}

impl Driver {
    pub const EXPERT: Driver = Driver::Scripted(Scripted::Expert);

    /// Every driver: the scripted ones, then every method (`Method::every`).
    pub fn every() -> impl Iterator<Item = Driver> {
        Scripted::ALL.into_iter().map(Driver::Scripted).chain(Method::every().map(Driver::Trained))
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Driver::Scripted(s) => s.as_str(),
            Driver::Trained(m) => m.as_str(),
        }
    }

    /// The names `--method` takes, comma-separated (for help and errors).
    pub fn names() -> String {
        Driver::every().map(Driver::as_str).collect::<Vec<_>>().join(", ")
    }
}

impl fmt::Display for Driver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.as_str())
    }
}

impl FromStr for Driver {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Driver::every()
            .find(|d| d.as_str() == s)
            .ok_or_else(|| format!("unknown method '{s}' (known: {})", Driver::names()))
    }
}

/// One cell of the study: a driver on a task, with its demo count and seed. `D` is
/// [`Driver`] in the grid and [`Method`] where only a trained method makes sense
/// (training, checkpoints). A scripted driver trains on nothing: its `demos` is 0.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cell<D = Driver> {
    pub task: TaskName,
    pub driver: D,
    /// The networks' and schedule's preset (read by trained methods only).
    pub size: Size,
    pub demos: usize,
    /// Seeds the training (initialisation, minibatches) and the evaluation episodes.
    pub seed: u64,
}

impl<D: Copy + Into<Driver>> Cell<D> {
    /// The cell's identity in result files (`results::cell`).
    pub fn key(&self) -> CellKey {
        let driver: Driver = self.driver.into();
        CellKey { task: self.task.to_string(), method: driver.to_string(), demos: self.demos, seed: self.seed }
    }
}

impl From<Method> for Driver {
    fn from(m: Method) -> Self {
        Driver::Trained(m)
    }
}

impl<D> Cell<D> {
    /// The same cell with `driver` acting (a grid cell's trained method, say).
    pub fn with_driver<E>(&self, driver: E) -> Cell<E> {
        Cell { task: self.task, driver, size: self.size, demos: self.demos, seed: self.seed }
    }
}

/// How many times its `small` schedule a method trains on `task`, at `small` and at
/// `medium`, which shares that schedule (at `paper`, the official schedules hold everywhere). The fold takes twice: at 6000 steps its fit
/// stops short (the loss flat at 0.0025 through the last 1000 steps of the cosine
/// schedule; `dp3`, `dev` seed 0: 16% T at 6000 steps, 40% at 12000, with the same
/// demos, points and threshold; results/REPORT.md, "The fold: the schedule, not the task").
/// Calligraphy takes four: on demos that trace the whole character its fit reaches the
/// criterion's 2 mm at 24000 steps, not before (`dp3`, `dev` seed 0: teacher-forced 11.1,
/// 4.8 and 1.9 mm at 6000, 12000 and 24000; 0, 0 and 8% T; 0, 10 and 90% in its own
/// demos' scenes; results/REPORT.md, "Calligraphy: demos cut short").
pub fn small_schedule_factor(task: TaskName) -> usize {
    match task.base() {
        tasks::fold_garment::NAME => 2,
        tasks::calligraphy::NAME => 4,
        _ => 1,
    }
}

impl Cell<Method> {
    /// What the cell trains unless told otherwise: its method's preset at its size,
    /// the `small` schedule lengthened where the task needs it ([`small_schedule_factor`]).
    pub fn run_config(&self) -> RunConfig {
        let mut run = RunConfig::preset(self.driver, self.size);
        if self.size != Size::Paper {
            run.train.steps *= small_schedule_factor(self.task);
        }
        run
    }

    /// `<runs>/<task>/<method>_<size>/n<demos>_s<seed>`.
    pub fn run_dir(&self, runs: &Path) -> PathBuf {
        runs.join(self.task.as_str())
            .join(format!("{}_{}", self.driver, self.size))
            .join(format!("n{}_s{}", self.demos, self.seed))
    }
}

impl<D: Copy + Into<Driver>> fmt::Display for Cell<D> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.key().fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_driver_parses_from_its_name_and_unknown_names_list_them_all() {
        for d in Driver::every() {
            assert_eq!(d.as_str().parse::<Driver>(), Ok(d));
        }
        let e = "dp9".parse::<Driver>().unwrap_err();
        assert!(e.starts_with("unknown method 'dp9' (known: expert, still, dp3, dp3_aug"), "{e}");
    }

    /// What a new method or task must come with besides its own file: a row in
    /// the tables (order and title), presets at every size that build a network
    /// for the data, for a task its expert and its column, and a row in the
    /// README's table of methods or tasks (ARCHITECTURE.md's guides).
    #[test]
    fn every_registered_method_and_task_has_what_the_tables_and_presets_need() {
        use results::table::{METHOD_ORDER, TASK_ORDER, method_title};
        let readme = include_str!("../README.md");
        let row = |name: &str| readme.lines().any(|l| l.starts_with(&format!("| `{name}` |")));
        for d in Driver::every() {
            assert!(METHOD_ORDER.contains(&d.as_str()), "{d}: add it to results::table::METHOD_ORDER");
            assert_ne!(method_title(d.as_str()), d.as_str(), "{d}: give it a title in results::table::method_title");
        }
        for m in Method::every() {
            for size in Size::ALL {
                let run = policy::config::RunConfig::preset(m, size);
                assert_eq!((run.method, run.size), (m, size), "{m} {size}: its preset is another method's");
            }
            // The guides' example (`tests/example/`) is in no document of the product.
            let example = Method::EXAMPLES.contains(&m);
            assert!(example || row(m.as_str()), "{m}: give it a row in the README's \"Methods\" table");
        }
        for t in TaskName::all() {
            assert!(TASK_ORDER.contains(&t.base()), "{t}: add it to results::table::TASK_ORDER");
            let example = tasks::registry::EXAMPLES.contains(&t.base());
            assert!(example || row(t.base()), "{t}: give it a row in the README's \"Tasks\" table");
            let mut episode = tasks::Episode::new(t.make(), tasks::Setting::T, 0);
            let commands = Scripted::Expert.controller(t).act(&episode, None);
            assert_eq!(commands.len(), episode.spec().arms, "{t}: its expert commands every arm");
            episode.step(&commands);
        }
    }

    #[test]
    fn a_cell_names_its_file_and_its_run_folder() {
        let task: TaskName = "open_door".parse().unwrap();
        let cell = Cell { task, driver: Driver::Trained(Method::Dp3Aug), size: Size::Small, demos: 25, seed: 1 };
        assert_eq!(cell.key(), CellKey { task: "open_door".into(), method: "dp3_aug".into(), demos: 25, seed: 1 });
        let trained = cell.with_driver(Method::Dp3Aug);
        assert_eq!(trained.key(), cell.key());
        assert_eq!(trained.run_dir(Path::new("runs")), Path::new("runs/open_door/dp3_aug_small/n25_s1"));
    }
}
