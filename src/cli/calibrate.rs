//! `bench calibrate`: a task's success threshold from its scripted controllers.

use super::*;

#[derive(clap::Args, Debug, Clone)]
pub(crate) struct CalibrateArgs {
    /// calligraphy (its chamfer and ink thresholds, from the expert's paths with errors of known size),
    /// fling_garment (its coverage threshold, from the expert's and `still`'s episodes, and where the grips take the shirt) or
    /// fold_garment (its IoU threshold, the same way, and the expert's folds with its grasp and drop points off by --errors).
    #[arg(long, default_value = "calligraphy")]
    task: TaskName,
    /// Calligraphy: path errors to trace, RMS per axis in mm, comma-separated [default: 0,1,2,3,4,6].
    /// fold_garment: how far (mm) every grasp and drop point lies off in the table's plane [default: 0,5,10,20,30].
    #[arg(long, value_delimiter = ',', value_parser = millimetres)]
    errors: Option<Vec<f64>>,
    /// Calligraphy: which axes each error displaces, comma-separated: xyz (the calibration's), xy (the paper's plane), z (the press depth) [default: xyz].
    #[arg(long, value_delimiter = ',')]
    axes: Option<Vec<ErrorAxes>>,
    /// Calligraphy: the error the criterion must tolerate (mm, RMS per axis; one of --errors): see `tasks::calligraphy` [default: 2].
    #[arg(long, value_parser = millimetres)]
    tolerance: Option<f64>,
    /// The share of the tolerated paths (calligraphy) or of the expert's episodes (fling_garment) that the threshold passes.
    #[arg(long, default_value_t = 0.9, value_parser = share)]
    share: f64,
    /// Episodes per error or controller (and of the policy, with --method).
    #[arg(long, default_value_t = 100, value_parser = AtLeastOne)]
    episodes: usize,
    /// Also trace this trained method's T episodes (the cell's run, see --runs and --run) on the same measures
    /// (calligraphy: its paths; fold_garment: its grasps and drops; fling_garment: its grips).
    #[arg(long)]
    method: Option<Method>,
    /// With --method: roll the policy out in the scenes of the demos it was trained on
    /// (the first --episodes of them) instead of new T scenes, which tells failing to
    /// reproduce a demo from failing to carry it to another scene.
    #[arg(long, requires = "method")]
    demo_scenes: bool,
    /// --seed is the base seed of the episodes (scenes and errors) and, with --method, the cell's.
    #[command(flatten)]
    cell: CellArgs,
    /// One JSON object per line per error.
    #[arg(long)]
    json: bool,
}

/// A length in mm, finite and not negative.
pub(crate) fn millimetres(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("must be a length in mm, 0 or more, not '{text}'")),
    }
}

/// A share strictly between 0 and 1.
pub(crate) fn share(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && v < 1.0 => Ok(v),
        _ => Err(format!("must be a share between 0 and 1 (exclusive), not '{text}'")),
    }
}

/// `bench calibrate`: a task's success threshold from its expert (calligraphy: the
/// ink per path error; the garments: the expert's and `still`'s metric).
pub(crate) fn calibrate_command(args: &CalibrateArgs) -> Result<()> {
    match args.task.base() {
        tasks::calligraphy::NAME => calibrate_calligraphy(args),
        tasks::fling_garment::NAME | tasks::fold_garment::NAME => calibrate_garment(args),
        other => anyhow::bail!(
            "--task {other}: bench calibrate sets the thresholds of {}, {} and {}, not of {other}",
            tasks::calligraphy::NAME,
            tasks::fling_garment::NAME,
            tasks::fold_garment::NAME
        ),
    }
}

/// The fold's default `--errors` (mm): up to one and a half pick radii.
pub(crate) const FOLD_ERRORS_MM: [f64; 5] = [0.0, 5.0, 10.0, 20.0, 30.0];

/// `bench calibrate --task fling_garment|fold_garment`: `still`'s and the expert's
/// metric (and on the fold, the expert's with its points off by `--errors`).
pub(crate) fn calibrate_garment(args: &CalibrateArgs) -> Result<()> {
    use equibench::diagnostics::garment_threshold::{CONTROLLERS, Runner, metric_runs, threshold};
    let task = args.task;
    let fold = task.base() == tasks::fold_garment::NAME;
    let not_here = [
        ("--errors", args.errors.is_some() && !fold),
        ("--axes", args.axes.is_some()),
        ("--tolerance", args.tolerance.is_some()),
    ];
    if let Some((flag, _)) = not_here.iter().find(|(_, given)| *given) {
        let owners = if *flag == "--errors" { "calligraphy's and fold_garment's" } else { "calligraphy's" };
        anyhow::bail!("{flag} is {owners}; --task {task} calibrates on the scripted controllers alone");
    }
    let seed = args.cell.seed()?;
    // Loaded first, so that a missing run fails before the minutes of rolling out.
    let policy = match args.method {
        Some(method) => {
            let cell = args.cell.cell(task, method)?;
            let dir = args.cell.run_dir(&cell);
            Some((training::load_policy(&cell, &dir, tch::Device::Cpu)?, cell, dir))
        }
        None => None,
    };
    let (present, metric) = if fold {
        (tasks::fold_garment::SUCCESS_IOU, "silhouette IoU with the ideal fold")
    } else {
        (tasks::fling_garment::SUCCESS_COVERAGE, "normalised coverage")
    };
    let [still, expert] = CONTROLLERS.map(|c| metric_runs(task, c, args.episodes, seed));
    let off: Vec<_> = if fold {
        let errors = args.errors.clone().unwrap_or(FOLD_ERRORS_MM.to_vec());
        errors
            .iter()
            .filter(|&&mm| mm > 0.0)
            .map(|&mm| metric_runs(task, Runner::PlaceError(mm / 1e3), args.episodes, seed))
            .collect()
    } else {
        Vec::new()
    };
    let calibrated = threshold(&expert, &still, args.share);
    let rows: Vec<_> = [&still, &expert].into_iter().chain(&off).collect();
    use equibench::diagnostics::{fling_grips, fold_placement, policy_logs};
    let (mut traced, mut traced_grips) = (None, None);
    if let Some((mut p, cell, dir)) = policy {
        let named = |e: anyhow::Error| anyhow::anyhow!("{}: {e:#}", dir.display());
        let (scenes, episodes) = (args.demo_scenes, args.episodes);
        if fold {
            traced =
                Some((policy_logs::<fold_placement::GraspLog>(&mut p, &cell, scenes, episodes).map_err(named)?, dir));
        } else {
            traced_grips =
                Some((policy_logs::<fling_grips::GripLog>(&mut p, &cell, scenes, episodes).map_err(named)?, dir));
        }
    }
    let not_still = |r: &&&equibench::diagnostics::garment_threshold::MetricRuns| {
        r.runner != Runner::Scripted(equibench::cell::Scripted::Still)
    };
    let grasp_rows: Vec<(String, &[fold_placement::GraspLog])> = rows
        .iter()
        .filter(not_still)
        .map(|r| (r.runner.label(), &r.grasps[..]))
        .chain(traced.iter().map(|(p, _)| (p.method.as_str().to_owned(), &p.logs[..])))
        .filter(|(_, logs)| !logs.is_empty())
        .collect();
    let grip_rows: Vec<(String, fling_grips::GripSummary)> = rows
        .iter()
        .filter(not_still)
        .filter(|r| !r.grips.is_empty())
        .map(|r| (r.runner.label(), fling_grips::summarise(&r.grips)))
        .chain(traced_grips.iter().map(|(p, _)| (p.method.as_str().to_owned(), fling_grips::summarise(&p.logs))))
        .collect();
    if args.json {
        for r in &rows {
            let mut j = r.to_json(present);
            if fold {
                j["folds"] = fold_placement::folds_json(&r.grasps);
            } else {
                j["grips"] = fling_grips::summarise(&r.grips).to_json();
            }
            println!("{j}");
        }
        if let Some((p, dir)) = &traced {
            println!("{}", p.to_json(dir, "folds", fold_placement::folds_json(&p.logs)));
        }
        if let Some((p, dir)) = &traced_grips {
            println!("{}", p.to_json(dir, "grips", fling_grips::summarise(&p.logs).to_json()));
        }
        println!("{}", serde_json::json!({ "share": args.share, "threshold": calibrated, "present": present }));
        return Ok(());
    }
    println!(
        "{task}: {metric} of {} T episodes per controller, base seed {seed}, each run its {} steps past any success",
        args.episodes,
        task.make().spec().step_limit
    );
    println!(
        "{:<18} {:>10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8}",
        "", "reset p50", "last p50", "best p05", "best p10", "best p50", "best p95", "best max", "pass now", "slipped"
    );
    for r in &rows {
        let s = r.summary();
        let [p05, p10, p50, p95, max] = s.best;
        println!(
            "{:<18} {:>10.3} {:>9.3} {p05:>9.3} {p10:>9.3} {p50:>9.3} {p95:>9.3} {max:>9.3} {:>8.0}% {:>7.0}%",
            r.runner.label(),
            s.reset_median,
            s.last_median,
            100.0 * r.pass_rate(present),
            100.0 * r.slipped()
        );
    }
    match calibrated {
        Some(t) => println!(
            "threshold passing {:.0}% of the expert's episodes: {t:.2} (expert {:.0}%, still {:.0}%; present: {present:.2})",
            100.0 * args.share,
            100.0 * expert.pass_rate(t),
            100.0 * still.pass_rate(t)
        ),
        None => println!(
            "no threshold passes {:.0}% of the expert's episodes and none of still's: still reaches {:.3}",
            100.0 * args.share,
            still.best_quantile(1.0)
        ),
    }
    let policy_line = traced
        .as_ref()
        .map(|(p, dir)| (p.method, dir, p.success, p.logs.len(), &p.at))
        .or(traced_grips.as_ref().map(|(p, dir)| (p.method, dir, p.success, p.logs.len(), &p.at)));
    if let Some((method, dir, success, episodes, at)) = policy_line {
        println!(
            "{method} ({}): {:.0}% of {episodes} episodes in {} succeed; on its own demos, teacher-forced, arm 0's targets lie {:.1} mm off in the plane and {:.1} mm in height (RMS over {} windows)",
            dir.display(),
            100.0 * success,
            at.scenes,
            1e3 * at.forced.lateral_rms,
            1e3 * at.forced.height_rms,
            at.forced.windows
        );
    }
    if !grasp_rows.is_empty() {
        println!(
            "each arm's first grasp of each fold (a closing, off the fold's grasp point as the cloth lies then) and its first drop after it (a commanded release, off where the ideal fold lays that point), mm; closings: all of them per arm"
        );
        println!(
            "{:<18} {:>4} {:>11} {:>9} {:>9} {:>9} {:>10} {:>7} {:>8} {:>8}",
            "",
            "fold",
            "both close",
            "closings",
            "grasp p50",
            "grasp p90",
            "height p50",
            "picked",
            "drop p50",
            "drop p90"
        );
        for (label, logs) in &grasp_rows {
            for f in equibench::diagnostics::fold_placement::summarise(logs) {
                println!(
                    "{label:<18} {:>4} {:>10.0}% {:>9.2} {:>9.1} {:>9.1} {:>10.1} {:>6.0}% {:>8.1} {:>8.1}",
                    f.fold,
                    100.0 * f.reached,
                    f.closings,
                    1e3 * f.grasp_off[0],
                    1e3 * f.grasp_off[1],
                    1e3 * f.grasp_height,
                    100.0 * f.held,
                    1e3 * f.drop_off[0],
                    1e3 * f.drop_off[1]
                );
            }
        }
    }
    if !grip_rows.is_empty() {
        println!(
            "each arm's first closing (off the top of its shoulder seam as the cloth lies then; picked: anything, seam: its own shoulder's seam) and the grips' stretch (their distance over the cloth's rest length between them; above 1 taut) while both hold: its most per episode, and at the look before the first slip"
        );
        println!(
            "{:<18} {:>11} {:>9} {:>9} {:>9} {:>7} {:>6} {:>10} {:>10} {:>8} {:>12}",
            "",
            "both close",
            "closings",
            "grasp p50",
            "grasp p90",
            "picked",
            "seam",
            "peak p50",
            "peak p90",
            "slipped",
            "at slip p50"
        );
        for (label, g) in &grip_rows {
            println!(
                "{label:<18} {:>10.0}% {:>9.2} {:>9.1} {:>9.1} {:>6.0}% {:>5.0}% {:>10.2} {:>10.2} {:>7.0}% {:>12.2}",
                100.0 * g.both_closed,
                g.closings,
                1e3 * g.off[0],
                1e3 * g.off[1],
                100.0 * g.held,
                100.0 * g.on_seam,
                g.peak_stretch[0],
                g.peak_stretch[1],
                100.0 * g.slipped,
                g.stretch_at_slip
            );
        }
    }
    Ok(())
}

/// `bench calibrate` (calligraphy): thresholds from the expert's paths with errors.
pub(crate) fn calibrate_calligraphy(args: &CalibrateArgs) -> Result<()> {
    use equibench::diagnostics::calligraphy_criterion::{
        InkSummary, Thresholds, Trace, ink_summary, level, median_trace,
    };
    let errors = args.errors.clone().unwrap_or_else(|| vec![0.0, 1.0, 2.0, 3.0, 4.0, 6.0]);
    let axes = args.axes.clone().unwrap_or_else(|| vec![ErrorAxes::All]);
    let tolerance = args.tolerance.unwrap_or(2.0);
    anyhow::ensure!(
        errors.contains(&tolerance),
        "--tolerance {} mm is not one of --errors ({:?} mm): the thresholds are read off its paths",
        tolerance,
        errors
    );
    anyhow::ensure!(
        axes.contains(&ErrorAxes::All),
        "--axes must include xyz: the thresholds are read off paths with an error on every axis"
    );
    let seed = args.cell.seed()?;
    // Loaded first, so that a missing run fails before the minutes of tracing.
    let policy = match args.method {
        Some(method) => {
            let cell = args.cell.cell(tasks::calligraphy::NAME.parse()?, method)?;
            let dir = args.cell.run_dir(&cell);
            Some((training::load_policy(&cell, &dir, tch::Device::Cpu)?, cell, dir))
        }
        None => None,
    };
    let levels: Vec<_> = axes
        .iter()
        .flat_map(|&axes| errors.iter().map(move |&e| (axes, e)))
        .map(|(axes, e)| level(1e-3 * e, axes, args.episodes, seed))
        .collect();
    let at = levels.iter().find(|l| l.axes == ErrorAxes::All && l.rms == 1e-3 * tolerance).expect("checked above");
    let calibrated = at.thresholds(args.share);
    let criteria = [("present", Thresholds::present()), ("calibrated", calibrated)];
    let traced = match policy {
        Some((mut p, cell, dir)) => Some((
            equibench::diagnostics::calligraphy_criterion::policy_paths(&mut p, &cell, args.demo_scenes, args.episodes)
                .map_err(|e| anyhow::anyhow!("{}: {e:#}", dir.display()))?,
            dir,
        )),
        None => None,
    };
    if args.json {
        for l in &levels {
            println!("{}", l.to_json(&criteria));
        }
        if let Some((paths, dir)) = &traced {
            println!("{}", paths.to_json(dir));
        }
        return Ok(());
    }
    let t = Thresholds::present();
    println!(
        "calligraphy, expert with a smooth path error (RMS per axis), {} episodes per error, base seed {seed}",
        args.episodes
    );
    println!(
        "thresholds read off the {} mm xyz paths ({:.0}% of them pass each): coverage >= {:.2}, chamfer <= {:.1} mm (present: {:.2}, {:.1} mm)",
        tolerance,
        100.0 * args.share,
        calibrated.coverage,
        1e3 * calibrated.chamfer,
        t.coverage,
        1e3 * t.chamfer
    );
    println!(
        "{:>4} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>11}",
        "axes", "error mm", "cov p10", "cov p50", "chamf p50", "chamf p90", "pass now", "pass calib"
    );
    for l in &levels {
        println!(
            "{:>4} {:>9.1} {:>9.3} {:>9.3} {:>10.2} {:>10.2} {:>9.0}% {:>10.0}%",
            l.axes.as_str(),
            1e3 * l.rms,
            l.coverage_quantile(0.1),
            l.coverage_quantile(0.5),
            1e3 * l.chamfer_quantile(0.5),
            1e3 * l.chamfer_quantile(0.9),
            100.0 * l.pass_rate(t),
            100.0 * l.pass_rate(calibrated)
        );
    }
    println!(
        "\nwhere the paths ran (medians over episodes): steps; the share of steps ending pressed; the pressed tips' lateral RMS distance to the strokes, the same after the rigid motion that fits them best, and that motion (shift, turn); their mean depth; shares of the target's samples reached pressed (within {:.0} mm), passed over lifted, strayed from (within {:.0} mm), missed",
        1e3 * equibench::diagnostics::calligraphy_criterion::REACH,
        1e3 * equibench::diagnostics::calligraphy_criterion::NEAR
    );
    println!(
        "{:<22} {:>5} {:>7} {:>10} {:>8} {:>8} {:>7} {:>8} {:>7} {:>6} {:>7} {:>6}",
        "path",
        "steps",
        "pressed",
        "lateral mm",
        "fitted mm",
        "shift mm",
        "turn deg",
        "depth mm",
        "reached",
        "lifted",
        "strayed",
        "missed"
    );
    let print_trace = |name: &str, m: Trace| {
        println!(
            "{name:<22} {:>5} {:>7.2} {:>10.2} {:>8.2} {:>8.2} {:>7.2} {:>8.2} {:>7.2} {:>6.2} {:>7.2} {:>6.2}",
            m.steps,
            m.pressed,
            1e3 * m.lateral_rms,
            1e3 * m.lateral_rigid_rms,
            1e3 * m.misplaced_by,
            m.misturned_by.to_degrees(),
            1e3 * m.depth,
            m.reached,
            m.lifted,
            m.strayed,
            m.missed
        )
    };
    for l in &levels {
        print_trace(&format!("expert {} {:.1} mm", l.axes.as_str(), 1e3 * l.rms), median_trace(&l.traces));
    }
    if let Some((paths, _)) = &traced {
        print_trace(paths.method.as_str(), median_trace(&paths.traces));
    }
    println!(
        "\nthe ink as the episodes went (the chamfer is the mean of its two parts: the ink's mean distance to the strokes, stray, and the strokes' to the ink, missing): the share of episodes whose coverage reached {:.2}, the median step it first did and the parts then (over those episodes); the share a stop at its best step at that coverage would pass (chamfer <= {:.1} mm); the parts at the end",
        t.coverage,
        1e3 * t.chamfer
    );
    println!(
        "{:<22} {:>7} {:>7} {:>9} {:>10} {:>9} {:>9} {:>11}",
        "path", "covered", "at step", "stray mm", "missing mm", "best stop", "end stray", "end missing"
    );
    let print_ink = |name: &str, m: InkSummary| {
        println!(
            "{name:<22} {:>6.0}% {:>7.0} {:>9.2} {:>10.2} {:>8.0}% {:>9.2} {:>11.2}",
            100.0 * m.covered,
            m.covered_at,
            1e3 * m.stray_then,
            1e3 * m.missing_then,
            100.0 * m.best_stop_passes,
            1e3 * m.stray_end,
            1e3 * m.missing_end
        )
    };
    for l in &levels {
        print_ink(&format!("expert {} {:.1} mm", l.axes.as_str(), 1e3 * l.rms), ink_summary(&l.timelines));
    }
    if let Some((paths, dir)) = &traced {
        let method = paths.method;
        print_ink(method.as_str(), ink_summary(&paths.timelines));
        println!(
            "{method} ({}) in {}: success {:.0}% of {} episodes, coverage p10 {:.3}, p50 {:.3}",
            dir.display(),
            paths.scenes,
            100.0 * paths.success(),
            paths.rollouts.len(),
            paths.coverage_quantile(0.1),
            paths.coverage_quantile(0.5)
        );
        println!(
            "{method} on its demos' own observations (teacher-forced, {} windows): executed targets off the demo's by {:.2} mm RMS in the paper's plane, {:.2} mm in height",
            paths.forced.windows,
            1e3 * paths.forced.lateral_rms,
            1e3 * paths.forced.height_rms
        );
    }
    Ok(())
}
