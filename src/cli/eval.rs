//! `bench eval`: rollouts of a scripted controller or a trained cell, per setting.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct EvalArgs {
    #[arg(long, value_delimiter = ',', required = true, help = tasks_help("Task names, comma-separated"))]
    task: Vec<TaskName>,
    #[arg(long, help = drivers_help())]
    method: Driver,
    /// T, NP, NPO, a comma-separated list of them, both (T and NP) or all.
    #[arg(long, default_value = "both")]
    setting: SettingChoice,
    /// Episodes per setting.
    #[arg(long, default_value_t = 100, value_parser = AtLeastOne)]
    episodes: usize,
    /// One JSON object per line per (task, method, setting).
    #[arg(long)]
    json: bool,
    /// Actions executed from each predicted chunk before planning again (trained methods;
    /// default: the run's own). Shortens the open loop without retraining; eval.json's
    /// run records the horizons used.
    #[arg(long, value_parser = AtLeastOne)]
    exec: Option<usize>,
    #[command(flatten)]
    cell: CellArgs,
    /// cpu, or cuda (trained methods).
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

pub(crate) fn eval_command(args: &EvalArgs) -> Result<()> {
    let scripted = match args.method {
        Driver::Trained(method) => return eval_trained(args, method),
        Driver::Scripted(scripted) => scripted,
    };
    if args.exec.is_some() {
        bail!("--exec: {} plans no chunks; it applies to a trained method", args.method);
    }
    print_header(args.json);
    for &task in &args.task {
        for s in args.setting.settings() {
            print_row(&equibench::eval::evaluate(task, scripted, s, args.episodes, args.cell.seed()?), args.json);
        }
    }
    Ok(())
}

pub(crate) fn print_header(json: bool) {
    if !json {
        println!(
            "{:<18} {:<8} {:<3} {:>8} {:>8} {:>9} {:>9} {:>8} {:>6}",
            "task", "method", "set", "episodes", "success", "progress", "geodesic", "simfail", "slips"
        );
    }
}

pub(crate) fn print_row(row: &equibench::eval::EvalRow, json: bool) {
    if json {
        println!("{}", row.to_json());
        return;
    }
    println!(
        "{:<18} {:<8} {:<3} {:>8} {:>7.1}% {:>9.3} {:>9.4} {:>8} {:>6}",
        row.task,
        row.method,
        row.setting,
        row.rollouts.len(),
        100.0 * row.success_rate(),
        row.progress_mean(),
        row.geodesic_mean(),
        row.sim_failures().len(),
        row.slips().iter().map(|(_, n)| n).sum::<usize>()
    );
    for (i, e) in row.sim_failures() {
        eprintln!("  simulator failure in episode {i}: {e}");
    }
    if row.setting == Setting::NPO {
        let (reached, succeeded) = row.reached_start();
        println!(
            "  reached the cell's start with the gripper open in {reached} of {}; of those, {succeeded} succeeded",
            row.rollouts.len()
        );
    }
}

/// `bench eval` of a trained method: rows per setting, and the cell's result
/// file `<run>/eval.json` (written whole, then renamed into place).
pub(crate) fn eval_trained(args: &EvalArgs, method: Method) -> Result<()> {
    let device = args.device.resolve()?;
    let mut loaded = Vec::new();
    for &task in &args.task {
        let cell = args.cell.cell(task, method)?;
        let dir = args.cell.run_dir(&cell);
        let mut policy = training::load_policy(&cell, &dir, device)?;
        if let Some(exec) = args.exec {
            policy = policy.with_exec(exec).map_err(|e| anyhow::anyhow!("--exec {exec}: {e}"))?;
        }
        loaded.push((cell, dir, policy));
    }
    print_header(args.json);
    for (cell, dir, mut policy) in loaded {
        let mut rows = Vec::new();
        for s in args.setting.settings() {
            let start = Instant::now();
            let row = equibench::eval::evaluate_policy(&mut policy, &cell, s, args.episodes);
            print_row(&row, args.json);
            rows.push((row, start.elapsed().as_secs_f64()));
        }
        let result = serde_json::json!({
            "cell": {"task": cell.task.as_str(), "method": cell.driver.as_str(), "size": cell.size.as_str(), "demos": cell.demos, "seed": cell.seed, "protocol": Protocol::of_seed(cell.seed).as_str()},
            "git_revision": env!("EQUIBENCH_GIT_REVISION"),
            "checkpoint_step": policy.meta.step,
            "run": policy.meta.run,
            "settings": rows.iter().map(|(r, secs)| {
                let mut v = r.to_json();
                v["seconds"] = (*secs).into();
                v["rollouts"] = serde_json::to_value(r.records()).expect("records serialise");
                v
            }).collect::<Vec<_>>(),
        });
        let path = dir.join("eval.json");
        results::write_atomic(&path, serde_json::to_string_pretty(&result)?.as_bytes())
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}
