//! The demo datasets (`scripted_demos`' zarr layout) as the policy crate's tensors.

use anyhow::{Result, bail};
use policy::data::Demos;
use scripted_demos::dataset;
use scripted_demos::zarr::Data;
use std::path::Path;
use tasks::TaskName;

/// The demonstrations of a dataset as the policy crate's tensors, checked to be of `task`.
pub fn load_demos(dir: &Path, task: TaskName) -> Result<Demos> {
    demos_of(dataset::read(dir)?, task)
}

/// The demonstrations of dataset `ds`, read from `ds.path`, checked to be of `task`.
pub fn demos_of(ds: dataset::Dataset, task: TaskName) -> Result<Demos> {
    let dir = ds.path.as_path();
    if ds.task != task {
        bail!("{}: a dataset of {}, not of {task}", dir.display(), ds.task);
    }
    let f32s = |name: &str, d: Data| match d {
        Data::F32(v) => Ok(v),
        _ => bail!("{}: {name} is not float32", dir.display()),
    };
    let points = ds.point_cloud.shape[1];
    let dim = ds.state.shape[1];
    Ok(Demos::new(
        dir,
        f32s("data/point_cloud", ds.point_cloud.data)?,
        points,
        f32s("data/state", ds.state.data)?,
        f32s("data/action", ds.action.data)?,
        dim,
        ds.episode_ends,
    )?)
}
