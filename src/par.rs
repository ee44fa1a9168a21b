//! Parallel episodes that come back in job order: each worker thread builds its own state
//! once (a renderer, an agent), every job depends on its inputs alone, so results are the
//! same at any thread count.

use indicatif::ProgressBar;
use rayon::prelude::*;

use crate::error::{Error, Result};

/// `f(worker, job)` for every job, in parallel with one `init()` per worker; the results in
/// job order, or the first failure in job order whatever thread hit it first.
pub fn map_ordered<J, W, T, I, F>(jobs: Vec<J>, init: I, f: F, bar: &ProgressBar) -> Result<Vec<T>>
where
    J: Send,
    T: Send,
    I: Fn() -> Result<W> + Sync + Send,
    F: Fn(&mut W, J) -> Result<T> + Sync + Send,
{
    jobs.into_par_iter()
        .map_init(init, |worker, job| {
            let worker = worker.as_mut().map_err(|e| Error::Runtime(format!("worker: {e}")))?;
            let r = f(worker, job);
            bar.inc(1);
            r
        })
        .collect::<Vec<Result<T>>>()
        .into_iter()
        .collect()
}

/// `f(worker, job)` for every job, in parallel with one `init()` per worker, handing each
/// result to `sink` as soon as it is made (in whatever order jobs finish: a sink that needs an
/// order sorts later). Stops at the first failure; results already sunk stay sunk.
pub fn for_each_sunk<J, W, T, I, F, S>(jobs: Vec<J>, init: I, f: F, sink: S) -> Result<()>
where
    J: Send,
    I: Fn() -> Result<W> + Sync + Send,
    F: Fn(&mut W, J) -> Result<T> + Sync + Send,
    S: Fn(T) -> Result<()> + Sync + Send,
{
    jobs.into_par_iter().try_for_each_init(init, |worker, job| {
        let worker = worker.as_mut().map_err(|e| Error::Runtime(format!("worker: {e}")))?;
        sink(f(worker, job)?)
    })
}
