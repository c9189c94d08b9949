//! Long calls off the interpreter: the GIL is released while larc works, Ctrl-C is honoured,
//! and progress goes to Python's `logging` (logger `larc`).
//!
//! Python runs its signal handlers only on its main thread and only between bytecodes, so a
//! call that works for minutes on that thread would hold Ctrl-C until it returned. [`run`]
//! therefore does the work on a thread of its own, while the calling thread, detached from the
//! interpreter, waits for it and checks for signals every [`POLL`]. On a signal (Python's
//! `KeyboardInterrupt`, or whatever a handler of the caller's raises) it asks larc to stop
//! ([`larc_io::interrupt::cancel`]: the next table write of the stage in progress fails, and
//! the work unwinds as on any error, removing its temporary files and the run folder's lock),
//! waits for the worker to return, and raises the signal's exception.

use std::sync::Arc;
use std::sync::mpsc::{RecvTimeoutError, channel};
use std::time::Duration;

use larc_io::progress::{LineKind, Progress, Verbosity};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

use crate::error::larc_error;

/// How often a waiting call checks for signals.
const POLL: Duration = Duration::from_millis(50);

/// The worker's stack: larc's stages run on the main thread of the `larc` command, whose
/// stack is 8 MiB on Linux; the worker gets as much.
const WORKER_STACK: usize = 8 << 20;

/// Runs `work` off the interpreter (see the module docs): its value, its error as
/// `LarcError` (temporary paths named by `renames`), a signal's exception, or a
/// `RuntimeError` if it panicked.
pub fn run<T: Send>(
    py: Python<'_>,
    renames: &[(String, String)],
    work: impl FnOnce() -> anyhow::Result<T> + Send,
) -> PyResult<T> {
    larc_io::interrupt::clear_cancel();
    let (outcome, signal) = py.detach(|| {
        std::thread::scope(|scope| {
            let (done, finished) = channel::<()>();
            let worker = std::thread::Builder::new()
                .name("larc-work".into())
                .stack_size(WORKER_STACK)
                .spawn_scoped(scope, move || {
                    let result = work();
                    // The waiting thread may have stopped listening; nothing to tell then.
                    let _ = done.send(());
                    result
                });
            let worker = match worker {
                Ok(w) => w,
                Err(e) => return (Err(format!("cannot start a thread for larc: {e}")), None),
            };
            let mut signal: Option<PyErr> = None;
            loop {
                match finished.recv_timeout(POLL) {
                    Ok(()) | Err(RecvTimeoutError::Disconnected) => break,
                    Err(RecvTimeoutError::Timeout) if signal.is_none() => {
                        if let Err(e) = Python::attach(|py| py.check_signals()) {
                            larc_io::interrupt::cancel();
                            signal = Some(e);
                        }
                    }
                    Err(RecvTimeoutError::Timeout) => {}
                }
            }
            let outcome = worker.join().map_err(message);
            (outcome, signal)
        })
    });
    larc_io::interrupt::clear_cancel();
    // The interrupt, not the error it caused in the stage, is what the caller asked about.
    if let Some(e) = signal {
        return Err(e);
    }
    match outcome {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => Err(larc_error(&e, renames)),
        Err(panic) => Err(bug(&panic)),
    }
}

/// [`run`] for work of `batches` batches: one batch (an image, a few dozen) is done on this
/// thread, detached from the interpreter, without the worker thread (its start costs as much
/// as describing a small image); a signal is then seen when the call returns, as between
/// batches.
pub fn run_sized<T: Send>(
    py: Python<'_>,
    batches: usize,
    renames: &[(String, String)],
    work: impl FnOnce() -> anyhow::Result<T> + Send,
) -> PyResult<T> {
    if batches > 1 {
        return run(py, renames, work);
    }
    let outcome =
        py.detach(|| std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)).map_err(message));
    match outcome {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => Err(larc_error(&e, renames)),
        Err(panic) => Err(bug(&panic)),
    }
}

/// A panic's message.
fn message(panic: Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".to_owned())
}

fn bug(panic: &str) -> PyErr {
    PyRuntimeError::new_err(format!(
        "larc failed unexpectedly (a bug in larc, please report it): {panic}"
    ))
}

/// Progress lines to the Python logger `larc`: notes (a node computed or reused, `warning:`
/// lines) at INFO (WARNING), stages starting and finishing at INFO, counts at DEBUG.
pub fn progress() -> Progress {
    Progress::to_sink(
        Verbosity::Verbose,
        Arc::new(|kind: LineKind, text: &str| {
            let level = match kind {
                LineKind::Note if text.starts_with("warning") => 30,
                LineKind::Note | LineKind::Stage => 20,
                LineKind::Count => 10,
            };
            Python::attach(|py| {
                let logged = py
                    .import("logging")
                    .and_then(|logging| logging.call_method1("getLogger", ("larc",)))
                    .and_then(|logger| logger.call_method1("log", (level, text)));
                // A logging handler that fails must not fail larc's work: Python's own
                // `logging` reports its handlers' errors itself, and anything else is shown
                // as unraisable rather than lost.
                if let Err(e) = logged {
                    e.write_unraisable(py, None);
                }
            });
        }),
    )
}
