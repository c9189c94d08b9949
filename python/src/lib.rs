//! `larc._larc`: the extension module of the Python package `larc` (`python/larc/`), a thin
//! layer over larc's kernels. Nothing here computes: each function converts its Python
//! arguments (numpy arrays, paths, dicts as JSON), calls the kernel every other path calls
//! (the local run, the single-stage commands, the Zenoh nodes, live localisation) and converts
//! the result back. The public API, its documentation and the pure-Python parts (the `Run` and
//! `Posteriors` objects, reading tables with pyarrow) are in `larc/__init__.py`.
//!
//! - [`work`]: long calls run off the interpreter, with Ctrl-C honoured between batches, and
//!   progress lines sent to Python's `logging`.
//! - [`images`]: numpy arrays and encoded images into the kernels' frames.
//! - [`channels`]: `describe` and `similarity` on the descriptor channels.
//! - [`scores`]: score matrices as scores tables, the filter and the metrics.
//! - [`runs`]: `larc run` and `larc report`.
//! - [`live`]: the live `Localizer`.
//!
//! Errors from larc carry the message the `larc` command prints (`{error:#}`) as
//! `larc.LarcError`; errors of the arguments themselves (a wrong dtype, a wrong shape) are
//! `TypeError` and `ValueError`. No panic crosses into Python: work runs on a thread whose
//! panic becomes a `RuntimeError`, and PyO3 turns any other into `PanicException`.

mod channels;
mod error;
mod images;
mod live;
mod runs;
mod scores;
mod work;

use pyo3::prelude::*;

#[pymodule]
fn _larc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", larc_schemas::LARC_VERSION)?;
    m.add("LarcError", m.py().get_type::<error::LarcError>())?;
    m.add("CHANNELS", channels::names())?;
    m.add_function(wrap_pyfunction!(images::read_image, m)?)?;
    m.add_function(wrap_pyfunction!(channels::describe, m)?)?;
    m.add_function(wrap_pyfunction!(channels::similarity, m)?)?;
    m.add_function(wrap_pyfunction!(scores::write_matrix_scores, m)?)?;
    m.add_function(wrap_pyfunction!(scores::filter_table, m)?)?;
    m.add_function(wrap_pyfunction!(scores::metrics_tables, m)?)?;
    m.add_function(wrap_pyfunction!(runs::run_pipeline, m)?)?;
    m.add_function(wrap_pyfunction!(runs::report, m)?)?;
    m.add_class::<live::PyLocalizer>()?;
    m.add_class::<live::Estimate>()?;
    Ok(())
}
