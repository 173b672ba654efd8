//! One cell's result file: what a grid cell (task, method, demos, seed) measured,
//! with everything needed to trust and reproduce it. Written whole to a temporary
//! file and renamed into place, so a killed run leaves either the old file or none.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Bumped when the layout changes, or when the simulator changes what an episode
/// does; older files are recomputed, never misread. 2: rollouts count their slips,
/// and grips slip, arms stop at fixed geometry, cloth overstretch is no failure.
/// 3: each episode samples its policy's noise from a stream of its own.
pub const FORMAT_VERSION: u32 = 3;

/// How a rollout's outcome begins when the simulator's watchdog ended it.
pub const SIM_FAILURE: &str = "sim_failure";

/// The settings a cell may hold, in table order. A grid names the ones it
/// evaluates (`bench run --settings`); every file holds at least one.
pub const SETTINGS: [&str; 3] = ["T", "NP", "NPO"];

/// Which cell: the grid's coordinates. `demos` is 0 for the scripted expert, which
/// trains on nothing (the tables show its row under every demo count).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct CellKey {
    pub task: String,
    pub method: String,
    pub demos: usize,
    pub seed: u64,
}

impl CellKey {
    /// `<out>/cells/<task>/<method>/n<demos>_s<seed>.json`.
    pub fn path(&self, out: &Path) -> PathBuf {
        out.join("cells").join(&self.task).join(&self.method).join(format!("n{}_s{}.json", self.demos, self.seed))
    }
}

impl std::fmt::Display for CellKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} n{} s{}", self.task, self.method, self.demos, self.seed)
    }
}

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RolloutRecord {
    pub episode_seed: u64,
    pub success: bool,
    /// `success`, `timeout`, or [`SIM_FAILURE`]`: <why>`.
    pub outcome: String,
    pub steps: usize,
    pub progress: f64,
    /// Geodesic distance to the expert's trajectory of the same episode (none when a trajectory is empty).
    pub geodesic: Option<f64>,
    /// Grips that let go without a command (a cloth grip that would have overstretched it).
    /// Defaults to 0 only so that a version-1 file parses and is refused by its version.
    #[serde(default)]
    pub slips: usize,
    /// Actions whose rotation columns were degenerate (parallel or zero), which kept
    /// the arm's orientation; not written when none (files before it had none counted).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub degenerate_rotations: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl RolloutRecord {
    /// Whether the simulator's watchdog ended the episode.
    pub fn is_sim_failure(&self) -> bool {
        self.outcome.starts_with(SIM_FAILURE)
    }
}

/// The rollouts of one setting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingResult {
    pub setting: String,
    pub seconds: f64,
    pub rollouts: Vec<RolloutRecord>,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellResult {
    pub format_version: u32,
    pub key: CellKey,
    /// What produced the numbers besides the key: the preset, the resolved training
    /// configuration, the rollout count. A rerun whose configuration differs recomputes the cell.
    pub config: serde_json::Value,
    /// The build that evaluated the cell (and wrote this file).
    pub git_revision: String,
    /// The builds that trained its policy: the one that began the run, then any that
    /// resumed it, in order. Empty for the expert and in files from before it was recorded.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trained_by: Vec<String>,
    /// Wall-clock seconds per stage (`demos`, `train`, `eval`, `total`).
    pub timings: serde_json::Map<String, serde_json::Value>,
    pub settings: Vec<SettingResult>,
}

#[derive(Debug, thiserror::Error)]
pub enum CellError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: not a cell result ({source})")]
    Parse { path: PathBuf, source: serde_json::Error },
    #[error("{path}: {why}")]
    Invalid { path: PathBuf, why: String },
}

impl SettingResult {
    /// Successes as a percentage of the rollouts.
    pub fn success_percent(&self) -> f64 {
        100.0 * self.rollouts.iter().filter(|r| r.success).count() as f64 / self.rollouts.len() as f64
    }

    /// Each rollout's success as 100 or 0 (percentage points), and each geodesic
    /// distance it has: what a bootstrap over episodes draws from.
    pub fn episode_values(&self) -> (Vec<f64>, Vec<f64>) {
        let success = self.rollouts.iter().map(|r| if r.success { 100.0 } else { 0.0 }).collect();
        (success, self.rollouts.iter().filter_map(|r| r.geodesic).collect())
    }

    /// Rollouts the simulator's watchdog ended.
    pub fn sim_failures(&self) -> usize {
        self.rollouts.iter().filter(|r| r.is_sim_failure()).count()
    }
}

impl CellResult {
    /// The rollouts of `setting`, if the file has them.
    pub fn setting(&self, setting: &str) -> Option<&SettingResult> {
        self.settings.iter().find(|s| s.setting == setting)
    }

    /// Whether this file answers `key` under `config` with `rollouts` in each of
    /// `settings`: a finished cell a rerun can skip.
    pub fn answers(&self, key: &CellKey, config: &serde_json::Value, settings: &[&str], rollouts: usize) -> bool {
        &self.key == key
            && &self.config == config
            && settings.iter().all(|s| self.setting(s).is_some_and(|r| r.rollouts.len() == rollouts))
    }

    /// Reads and checks one file: its version, that it lies where its key says, and
    /// that it holds at least one setting, each known, once, with at least one rollout.
    pub fn read(path: &Path, out: &Path) -> Result<Self, CellError> {
        let text = std::fs::read_to_string(path).map_err(|source| CellError::Io { path: path.into(), source })?;
        let cell: Self =
            serde_json::from_str(&text).map_err(|source| CellError::Parse { path: path.into(), source })?;
        let invalid = |why: String| Err(CellError::Invalid { path: path.into(), why });
        if cell.format_version != FORMAT_VERSION {
            return invalid(format!("format_version is {}, this build reads {FORMAT_VERSION}", cell.format_version));
        }
        if cell.key.path(out) != path {
            return invalid(format!("holds the cell {}, which belongs in {}", cell.key, cell.key.path(out).display()));
        }
        if cell.settings.is_empty() {
            return invalid("no settings".into());
        }
        for (i, r) in cell.settings.iter().enumerate() {
            let s = &r.setting;
            if !SETTINGS.contains(&s.as_str()) {
                return invalid(format!("unknown setting '{s}' (expected one of {})", SETTINGS.join(", ")));
            }
            if cell.settings[..i].iter().any(|o| &o.setting == s) {
                return invalid(format!("setting {s} appears twice"));
            }
            if r.rollouts.is_empty() {
                return invalid(format!("setting {s} has no rollouts"));
            }
        }
        Ok(cell)
    }

    /// Writes the file atomically under `out` (a temporary file in the same folder, then a rename).
    pub fn write(&self, out: &Path) -> Result<PathBuf, CellError> {
        let path = self.key.path(out);
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| CellError::Io { path: p, source }
        };
        let dir = path.parent().expect("a cell path has a folder");
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let text = serde_json::to_string_pretty(self).expect("a cell result serialises");
        crate::write_atomic(&path, text.as_bytes()).map_err(io(&path))?;
        Ok(path)
    }
}

/// Every cell file under `out`, read and checked, with the ones that failed
/// (named, for the caller to report). A folder with no `cells/` holds no cells;
/// a folder that cannot be read at all is an error.
pub fn read_all(out: &Path) -> Result<(Vec<CellResult>, Vec<CellError>), CellError> {
    let meta = std::fs::metadata(out).map_err(|source| CellError::Io { path: out.into(), source })?;
    if !meta.is_dir() {
        return Err(CellError::Invalid { path: out.into(), why: "not a folder".into() });
    }
    let mut files = Vec::new();
    collect_json(&out.join("cells"), &mut files)?;
    files.sort();
    let (mut cells, mut bad) = (Vec::new(), Vec::new());
    for f in files {
        match CellResult::read(&f, out) {
            Ok(c) => cells.push(c),
            Err(e) => bad.push(e),
        }
    }
    Ok((cells, bad))
}

fn collect_json(dir: &Path, files: &mut Vec<PathBuf>) -> Result<(), CellError> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(source) => return Err(CellError::Io { path: dir.into(), source }),
    };
    for entry in entries {
        let path = entry.map_err(|source| CellError::Io { path: dir.into(), source })?.path();
        if path.is_dir() {
            collect_json(&path, files)?;
        } else if path.extension().is_some_and(|e| e == "json") {
            files.push(path);
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A cell whose `k`-th seed succeeds in the first `successes[setting]` of `n` rollouts.
    pub fn cell(task: &str, method: &str, demos: usize, seed: u64, successes: [usize; 2], n: usize) -> CellResult {
        let settings = SETTINGS
            .iter()
            .zip(successes)
            .map(|(s, k)| SettingResult {
                setting: s.to_string(),
                seconds: 1.0,
                rollouts: (0..n)
                    .map(|i| RolloutRecord {
                        episode_seed: i as u64,
                        success: i < k,
                        outcome: if i < k { "success".into() } else { "timeout".into() },
                        steps: 10,
                        progress: 0.5,
                        geodesic: Some(0.1 * (seed + 1) as f64),
                        slips: 0,
                        degenerate_rotations: 0,
                    })
                    .collect(),
            })
            .collect();
        CellResult {
            format_version: FORMAT_VERSION,
            key: CellKey { task: task.into(), method: method.into(), demos, seed },
            config: serde_json::json!({"preset": "test"}),
            git_revision: "test".into(),
            trained_by: Vec::new(),
            timings: Default::default(),
            settings,
        }
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("results-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_written_cell_reads_back_equal_and_answers_its_own_key() {
        let out = scratch("roundtrip");
        let c = cell("open_door", "dp3", 25, 3, [4, 1], 5);
        let path = c.write(&out).unwrap();
        assert_eq!(path, out.join("cells/open_door/dp3/n25_s3.json"));
        let back = CellResult::read(&path, &out).unwrap();
        assert_eq!(back, c);
        let both = ["T", "NP"];
        assert!(back.answers(&c.key, &c.config, &both, 5));
        assert!(back.answers(&c.key, &c.config, &["NP"], 5), "a grid of fewer settings skips it");
        assert!(!back.answers(&c.key, &c.config, &SETTINGS, 5), "a grid that asks for NPO too reruns it");
        assert!(!back.answers(&c.key, &c.config, &both, 6), "another rollout count is another cell");
        assert!(!back.answers(&c.key, &serde_json::json!({"preset": "other"}), &both, 5));
        let (cells, bad) = read_all(&out).unwrap();
        assert_eq!((cells.len(), bad.len()), (1, 0));
        assert!(!path.with_extension("json.partial").exists());
    }

    #[test]
    fn corrupt_and_misplaced_files_are_named_not_counted() {
        let out = scratch("corrupt");
        cell("open_door", "dp3", 25, 0, [1, 1], 2).write(&out).unwrap();
        let truncated = out.join("cells/open_door/dp3/n25_s1.json");
        std::fs::write(&truncated, "{\"format_version\": 1, \"key\"").unwrap();
        let moved = out.join("cells/open_door/dp3/n25_s2.json");
        let mut c = cell("open_door", "dp3", 25, 0, [1, 1], 2);
        c.key.seed = 9;
        std::fs::write(&moved, serde_json::to_string(&c).unwrap()).unwrap();
        let (cells, bad) = read_all(&out).unwrap();
        assert_eq!(cells.len(), 1);
        let msgs: Vec<String> = bad.iter().map(|e| e.to_string()).collect();
        assert_eq!(msgs.len(), 2);
        assert!(msgs[0].contains("n25_s1.json") && msgs[0].contains("not a cell result"), "{}", msgs[0]);
        assert!(msgs[1].contains("n25_s2.json") && msgs[1].contains("belongs in"), "{}", msgs[1]);
    }

    #[test]
    fn unknown_repeated_or_absent_settings_are_refused_by_name() {
        let out = scratch("settings");
        let mut c = cell("open_door", "dp3", 25, 0, [1, 1], 2);
        let path = c.key.path(&out);
        let refused = |c: &CellResult| {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, serde_json::to_string(c).unwrap()).unwrap();
            CellResult::read(&path, &out).unwrap_err().to_string()
        };
        c.settings[1].setting = "XP".into();
        assert!(refused(&c).contains("unknown setting 'XP'"), "{}", refused(&c));
        c.settings[1].setting = "T".into();
        assert!(refused(&c).contains("setting T appears twice"), "{}", refused(&c));
        c.settings.clear();
        assert!(refused(&c).contains("no settings"), "{}", refused(&c));
        let mut one = cell("open_door", "dp3", 25, 0, [1, 1], 2);
        one.settings.remove(0);
        one.settings[0].setting = "NPO".into();
        std::fs::write(&path, serde_json::to_string(&one).unwrap()).unwrap();
        assert_eq!(CellResult::read(&path, &out).unwrap(), one, "a cell of NPO alone is a cell");
    }

    #[test]
    fn an_unreadable_results_folder_is_an_error_and_an_empty_one_is_not() {
        let out = scratch("missing");
        let e = read_all(&out).unwrap_err().to_string();
        assert!(e.contains(&out.display().to_string()), "{e}");
        std::fs::create_dir_all(&out).unwrap();
        let (cells, bad) = read_all(&out).unwrap();
        assert!(cells.is_empty() && bad.is_empty());
    }
}
