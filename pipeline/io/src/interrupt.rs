//! Interrupts: `SIGINT`, `SIGTERM` and `SIGHUP` end `larc` without leaving the hidden temporary
//! file of an output behind.
//!
//! Outputs are written to a hidden temporary file next to them and renamed into place when
//! complete ([`crate::tables`]), and an error or a panic removes the temporary file as it
//! unwinds. A signal does not unwind: by default it ends the process where it stands, leaving
//! `.NAME.XXXX.tmp` next to the output. Every such file is therefore registered here while it
//! exists, and [`install`] starts a thread that, on the first of those signals, removes every
//! registered file and exits with 128 + the signal's number (as a shell reports a process ended
//! by it). `SIGKILL` cannot be caught; what it leaves is removed by the next command writing
//! the same output (its stale temporaries) or the same run folder.
//!
//! A live command whose result is what it received so far (`larc record`, `larc localize`)
//! holds a [`Graceful`] guard instead: while one is held, the first signal only sets
//! [`stop_requested`], the command finishes its output (a complete recording, a summary) and
//! exits normally; a second signal ends the process at once, as above.
//!
//! A library caller that handles signals itself (the Python package, whose Ctrl-C is Python's)
//! asks the work in progress to stop with [`cancel`]: from then on every table write fails
//! with [`crate::tables::TableError::Interrupted`], so a stage ends at its next batch, its
//! error unwinds as any error does (temporary files removed, run folder lock released) and the
//! caller reports the interrupt; [`clear_cancel`] lets the next piece of work run.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

static LIVE: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());
/// Live [`Graceful`] guards.
static GRACEFUL: AtomicUsize = AtomicUsize::new(0);
/// A signal arrived while a [`Graceful`] guard was held.
static STOP: AtomicBool = AtomicBool::new(false);
/// A library caller asked the work in progress to stop ([`cancel`]).
static CANCEL: AtomicBool = AtomicBool::new(false);

/// Asks the work in progress in this process to stop at its next table write (see the module
/// docs); for callers that handle signals themselves.
pub fn cancel() {
    CANCEL.store(true, Ordering::SeqCst);
}

/// Whether [`cancel`] was called since the last [`clear_cancel`].
pub fn cancelled() -> bool {
    CANCEL.load(Ordering::SeqCst)
}

/// Lets work run again after [`cancel`].
pub fn clear_cancel() {
    CANCEL.store(false, Ordering::SeqCst);
}

/// While held, the first `SIGINT`/`SIGTERM`/`SIGHUP` asks the holder to stop
/// ([`stop_requested`]) instead of ending the process.
#[must_use = "the guard only has an effect while it is held"]
pub struct Graceful(());

impl Graceful {
    /// Takes the guard.
    pub fn hold() -> Graceful {
        GRACEFUL.fetch_add(1, Ordering::SeqCst);
        Graceful(())
    }
}

impl Drop for Graceful {
    fn drop(&mut self) {
        GRACEFUL.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Whether a signal asked the holder of a [`Graceful`] guard to finish.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// What the signal thread does with a signal: `true` when a graceful stop was requested
/// (the process goes on), `false` when it must end now.
fn request_stop(signal: i32) -> bool {
    if GRACEFUL.load(Ordering::SeqCst) == 0 || STOP.swap(true, Ordering::SeqCst) {
        return false;
    }
    eprintln!(
        "larc: interrupted by signal {signal}; finishing with what was received (again to stop at once)"
    );
    true
}

fn live() -> std::sync::MutexGuard<'static, BTreeSet<PathBuf>> {
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

/// Registers a file to remove if the process is interrupted.
pub fn remove_on_interrupt(path: &Path) {
    live().insert(path.to_path_buf());
}

/// Forgets a registered file (renamed into place, or removed).
pub fn forget(path: &Path) {
    live().remove(path);
}

/// A file registered for removal on interrupt ([`remove_on_interrupt`]) while the guard
/// lives, and forgotten ([`forget`]) when it is dropped.
#[must_use = "the file is forgotten as soon as the guard is dropped"]
pub struct Registered(PathBuf);

impl Registered {
    /// Registers `path`.
    pub fn new(path: &Path) -> Registered {
        remove_on_interrupt(path);
        Registered(path.to_path_buf())
    }
}

impl Drop for Registered {
    fn drop(&mut self) {
        forget(&self.0);
    }
}

/// Removes every registered file now (what the signal handler does before exiting).
pub fn remove_registered() {
    for p in live().iter() {
        let _ = std::fs::remove_file(p);
    }
}

/// Starts the thread that handles `SIGINT`, `SIGTERM` and `SIGHUP`. Called once by the `larc`
/// command; a library user who handles signals itself can call [`remove_registered`] instead.
pub fn install() {
    #[cfg(unix)]
    {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP]) else {
            return;
        };
        let _ = std::thread::Builder::new()
            .name("larc-signals".into())
            .spawn(move || {
                for signal in signals.forever() {
                    if request_stop(signal) {
                        continue;
                    }
                    remove_registered();
                    eprintln!(
                        "larc: interrupted by signal {signal}; unfinished outputs were removed"
                    );
                    std::process::exit(128 + signal);
                }
            });
    }
}
