//! `larc run` and `larc report` from Python: the runner and the report over run folders.

use std::path::PathBuf;

use pyo3::prelude::*;

use crate::work;

/// `run_pipeline(pipeline, out, sets)`: `larc run PIPELINE --out OUT --set …` with the local
/// engine; relative paths (the pipeline's, `out`) from the working directory, as the command
/// resolves them. Returns the run's report (nodes and metrics) as JSON, the `larc run --json`
/// summary.
#[pyfunction]
pub fn run_pipeline(
    py: Python<'_>,
    pipeline: PathBuf,
    out: PathBuf,
    sets: Vec<String>,
) -> PyResult<String> {
    work::run(py, &[], || {
        let base = std::env::current_dir()?;
        let request = larc_runner::RunRequest {
            pipeline: Some(pipeline),
            out,
            sets,
            from: Vec::new(),
            force_stage: None,
        };
        let report = larc_runner::run(&request, &base, &work::progress())?;
        Ok(serde_json::to_string(&report)?)
    })
}

/// `report(run, query, start)`: `larc report RUN [--query Q] [--start S]`; what was written
/// (the page, figures, what was skipped and why) as JSON.
#[pyfunction]
#[pyo3(signature = (run, query, start))]
pub fn report(
    py: Python<'_>,
    run: PathBuf,
    query: Option<String>,
    start: Option<u32>,
) -> PyResult<String> {
    work::run(py, &[], || {
        let report = larc_report::report(&run, &larc_report::ReportOptions { query, start })?;
        Ok(serde_json::to_string(&report)?)
    })
}
