//! The shared recordings the tests read (`../shared` beside the repository: public datasets
//! and MCAP recordings of them; the README says how to get them), and what a test says when
//! they are not there.
//!
//! A clone on its own has no `../shared`. Every test that reads it starts with
//! [`require!`]: without the recordings the test returns at once after saying, once, on the
//! terminal (not in the captured output), that it did not run and why. With
//! `LARC_REQUIRE_SHARED=1` (CI sets it) a missing folder is a failure instead, so that CI
//! never passes by skipping.

use std::io::Write;
use std::path::PathBuf;

/// The environment variable that makes the shared recordings required.
pub const REQUIRE: &str = "LARC_REQUIRE_SHARED";

/// `../shared` beside the repository (this crate is `<repository>/tests/shared-data`).
pub fn root() -> PathBuf {
    let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    match here.ancestors().nth(3) {
        Some(beside) => beside.join("shared"),
        None => here.join("../../../shared"),
    }
}

/// Whether the shared recordings are there (their two folders).
pub fn present() -> bool {
    let r = root();
    r.join("fixtures/mcap").is_dir() && r.join("datasets").is_dir()
}

/// Whether the calling test (of module `module`) can run: the shared recordings are there. If
/// not, says so once (naming the test and the folder) and returns `false`; with
/// `LARC_REQUIRE_SHARED` set, panics instead.
pub fn available_or_skip(module: &str) -> bool {
    if present() {
        return true;
    }
    // The test harness names a test's thread after the test (one thread runs them all, `main`,
    // with --test-threads=1).
    let test = std::thread::current()
        .name()
        .filter(|n| *n != "main")
        .map_or_else(|| module.to_owned(), str::to_owned);
    part_available_or_skip(&test)
}

/// Whether `part` of a test that otherwise runs without them (a comparison with a shared
/// recording) can run; says once that it did not, and why, when it cannot.
pub fn part_available_or_skip(part: &str) -> bool {
    if present() {
        return true;
    }
    let why = format!(
        "the shared recordings are not at {} (README, \"Getting the recordings\")",
        root().display()
    );
    assert!(
        std::env::var_os(REQUIRE).is_none(),
        "{part}: {REQUIRE} is set but {why}"
    );
    // Straight to the terminal: the test harness captures what a passing test prints.
    let _ = writeln!(std::io::stderr(), "{part}: SKIPPED, did not run: {why}");
    false
}

/// Returns from the calling test, after saying why, when the shared recordings are not there.
#[macro_export]
macro_rules! require {
    () => {
        if !$crate::available_or_skip(module_path!()) {
            return;
        }
    };
}
