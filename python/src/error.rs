//! `larc.LarcError`: larc's errors in Python, with the `larc` command's messages.

use pyo3::PyErr;

pyo3::create_exception!(
    larc,
    LarcError,
    pyo3::exceptions::PyValueError,
    "An error of larc's own (bad input data, parameters, tables, run folders): its message is \
     the one the `larc` command prints for the same cause."
);

/// A larc error as `LarcError`, its message as the `larc` command prints it (the chain of
/// contexts joined by `: `), with the temporary files the binding wrote named by what they
/// hold (`renames`: path, name), so that a message about a score matrix says `scores`, not
/// `/tmp/.../scores.parquet`.
pub fn larc_error(e: &anyhow::Error, renames: &[(String, String)]) -> PyErr {
    let mut message = format!("{e:#}");
    for (path, name) in renames {
        message = message.replace(path.as_str(), name);
    }
    // Some messages (TOML's) end in a newline the command's `error: …` line has too.
    LarcError::new_err(message.trim_end().to_owned())
}
