//! The subcommands of `bench`, one module each (its arguments, its handler and its
//! printing), over what they share: the checked value parsers, the cell and results
//! arguments, the settings list and the help texts that name the registries.

pub(crate) mod appendix;
pub(crate) mod calibrate;
pub(crate) mod chain;
pub(crate) mod check;
pub(crate) mod demos;
pub(crate) mod env;
pub(crate) mod eval;
pub(crate) mod perf;
pub(crate) mod report;
pub(crate) mod run;
pub(crate) mod table;
pub(crate) mod train;
pub(crate) mod viz;

use anyhow::{Result, bail};
use equibench::cell::{Cell, Driver};
use equibench::grid::{self, Grid, Preset, RunOptions, Shard};
use equibench::training::{self, DEFAULT_RUNS_DIR, TrainOptions};
use policy::config::{Method, Size};
use policy::device::{self, DeviceChoice};
use results::protocol::Protocol;
use results::table::Format;
use scripted_demos::experts::ErrorAxes;
use std::ffi::OsStr;
use std::path::PathBuf;
use std::time::Instant;
use tasks::{Setting, TaskName};

/// A count of at least 1; anything else is refused with "--<flag> must be at least 1".
#[derive(Clone)]
pub(crate) struct AtLeastOne;

impl clap::builder::TypedValueParser for AtLeastOne {
    type Value = usize;
    fn parse_ref(&self, cmd: &clap::Command, arg: Option<&clap::Arg>, value: &OsStr) -> Result<usize, clap::Error> {
        let text = value.to_string_lossy();
        match text.parse::<usize>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(invalid(cmd, arg, format!("must be at least 1, not '{text}'"))),
        }
    }
}

/// A base seed below [`tasks::SEED_LIMIT`], where demo and evaluation seeds stay disjoint.
#[derive(Clone)]
pub(crate) struct BaseSeed;

impl clap::builder::TypedValueParser for BaseSeed {
    type Value = u64;
    fn parse_ref(&self, cmd: &clap::Command, arg: Option<&clap::Arg>, value: &OsStr) -> Result<u64, clap::Error> {
        let text = value.to_string_lossy();
        match text.parse::<u64>() {
            Ok(n) if n < tasks::SEED_LIMIT => Ok(n),
            Ok(_) => Err(invalid(
                cmd,
                arg,
                format!(
                    "must be below 2^31 = {}, not {text} (episode seeds shift it by 32 bits, and from 2^31 on demo and evaluation seeds would meet)",
                    tasks::SEED_LIMIT
                ),
            )),
            Err(_) => Err(invalid(cmd, arg, format!("must be a whole number, not '{text}'"))),
        }
    }
}

/// The one-line error of a refused value, naming its flag.
pub(crate) fn invalid(cmd: &clap::Command, arg: Option<&clap::Arg>, why: String) -> clap::Error {
    let flag = arg.and_then(|a| a.get_long()).map_or_else(|| "a value".to_owned(), |l| format!("--{l}"));
    clap::Error::raw(clap::error::ErrorKind::ValueValidation, format!("{flag} {why}\n")).with_cmd(cmd)
}

/// The help of a `--method` that takes only trained methods.
pub(crate) fn trained_methods_help() -> String {
    format!("Trained method: {}", Method::names())
}

/// The help of a `--method` that takes any driver.
pub(crate) fn drivers_help() -> String {
    format!("expert (the scripted upper bound), still (holds its pose), or a trained method: {}", Method::names())
}

/// The help of a `--task`.
pub(crate) fn tasks_help(what: &str) -> String {
    format!(
        "{what} ({}; from the paper's start at the object: {})",
        tasks::TASKS.join(", "),
        tasks::registry::OBJECT_STARTS.join(", ")
    )
}

/// The arguments that name a cell besides its task and method; `bench train`
/// and `bench eval` given the same ones meet in the same run folder.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct CellArgs {
    /// Network and schedule preset: small (minutes on a CPU), medium (small's schedule, networks between small's and the official) or paper.
    #[arg(long, default_value = "small")]
    size: Size,
    /// Number of T demonstrations trained on.
    #[arg(long, default_value_t = 25, value_parser = AtLeastOne)]
    demos: usize,
    /// Seed of the cell: training, and the evaluation episodes (which are disjoint from every demo seed; below 2^31)
    /// (default: the protocol's first, 0 or 100).
    #[arg(long, value_parser = BaseSeed)]
    seed: Option<u64>,
    /// dev (seeds 0–99, for development) or report (100 and up, for reported figures):
    /// --seed must be one of its seeds (default: the protocol of --seed; dev).
    #[arg(long)]
    protocol: Option<Protocol>,
    /// Folder of the run folders.
    #[arg(long, default_value = DEFAULT_RUNS_DIR)]
    runs: PathBuf,
    /// This run folder instead of the cell's under --runs.
    #[arg(long)]
    run: Option<PathBuf>,
}

impl CellArgs {
    /// `--seed`, checked against `--protocol`, or the protocol's first seed.
    fn seed(&self) -> Result<u64> {
        match (self.seed, self.protocol) {
            (Some(seed), Some(p)) => p.check(seed).map(|()| seed).map_err(|e| anyhow::anyhow!("--seed: {e}")),
            (Some(seed), None) => Ok(seed),
            (None, p) => Ok(p.unwrap_or(Protocol::Dev).first_seed()),
        }
    }

    fn cell<D>(&self, task: TaskName, driver: D) -> Result<Cell<D>> {
        Ok(Cell { task, driver, size: self.size, demos: self.demos, seed: self.seed()? })
    }

    fn run_dir(&self, cell: &Cell<Method>) -> PathBuf {
        self.run.clone().unwrap_or_else(|| cell.run_dir(&self.runs))
    }
}

/// Which results folder `table` and `check` read: `--out`, else the preset's default.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ResultsArgs {
    /// The preset whose default folder (results/out/<preset>) is read when --out is not given.
    #[arg(long, default_value = "default")]
    preset: Preset,
    /// With --preset, the folder of a run under this protocol (results/out/<preset>_<protocol>
    /// when it is not the preset's own).
    #[arg(long)]
    protocol: Option<Protocol>,
    /// The results folder (default: results/out/<preset>).
    #[arg(long)]
    out: Option<PathBuf>,
}

impl ResultsArgs {
    fn dir(&self) -> PathBuf {
        let protocol = self.protocol.unwrap_or(self.preset.protocol());
        self.out.clone().unwrap_or_else(|| grid::default_out(self.preset, protocol))
    }
}

/// `--setting(s)`: settings in table order, each once: a comma-separated list of
/// T, NP and NPO, `both` (T and NP) or `all`.
#[derive(Debug, Clone)]
pub(crate) struct SettingChoice(Vec<Setting>);

impl std::str::FromStr for SettingChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let named = match s {
            "both" => vec![Setting::T, Setting::NP],
            "all" => Setting::ALL.to_vec(),
            list => list
                .split(',')
                .map(|x| x.trim().parse().map_err(|e: String| format!("{e}, a list of them, both or all")))
                .collect::<Result<_, _>>()?,
        };
        Ok(Self(Setting::ALL.into_iter().filter(|s| named.contains(s)).collect()))
    }
}

impl SettingChoice {
    fn settings(&self) -> Vec<Setting> {
        self.0.clone()
    }
}

pub(crate) const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (git ", env!("EQUIBENCH_GIT_REVISION"), ")");
