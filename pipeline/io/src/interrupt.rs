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

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

static LIVE: Mutex<BTreeSet<PathBuf>> = Mutex::new(BTreeSet::new());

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
                if let Some(signal) = signals.forever().next() {
                    remove_registered();
                    eprintln!(
                        "larc: interrupted by signal {signal}; unfinished outputs were removed"
                    );
                    std::process::exit(128 + signal);
                }
            });
    }
}
