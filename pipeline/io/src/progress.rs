//! Progress reporting: a bar with counts and rate on a terminal, a few plain log lines
//! otherwise, nothing with `--quiet`; or every line to a [`LineSink`] (a library's log, such as
//! Python's `logging`).

use std::io::IsTerminal;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// How much to say.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verbosity {
    Quiet,
    Normal,
    Verbose,
}

/// What a line of progress is, for a [`LineSink`] that files lines by importance.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineKind {
    /// A line for the user ([`Progress::note`]): a node computed or reused, a warning.
    Note,
    /// A stage started or finished, with its count and rate.
    Stage,
    /// A stage's count so far (verbose only).
    Count,
}

/// Where a [`Progress`] made by [`Progress::to_sink`] sends its lines instead of stderr.
pub type LineSink = Arc<dyn Fn(LineKind, &str) + Send + Sync>;

/// Progress of one stage at a time. Cheap to call from many threads.
pub struct Progress {
    verbosity: Verbosity,
    terminal: bool,
    state: Mutex<Option<Stage>>,
    sink: Option<LineSink>,
}

struct Stage {
    name: String,
    bar: Option<ProgressBar>,
    total: u64,
    done: u64,
    started: Instant,
    next_log: u64,
}

impl Progress {
    /// Progress on stderr, drawn as a bar when stderr is a terminal.
    pub fn new(verbosity: Verbosity) -> Progress {
        Progress {
            verbosity,
            terminal: std::io::stderr().is_terminal(),
            state: Mutex::new(None),
            sink: None,
        }
    }

    /// Progress whose every line goes to `sink` (never a bar, nothing on stderr): for library
    /// callers with a log of their own. `verbosity` chooses the lines as for stderr.
    pub fn to_sink(verbosity: Verbosity, sink: LineSink) -> Progress {
        Progress {
            verbosity,
            terminal: false,
            state: Mutex::new(None),
            sink: Some(sink),
        }
    }

    /// Writes one line to the sink, or to stderr.
    fn line(&self, kind: LineKind, text: &str) {
        match &self.sink {
            Some(sink) => sink(kind, text),
            None => eprintln!("{text}"),
        }
    }

    /// No output at all (tests, library use).
    pub fn hidden() -> Progress {
        Progress::new(Verbosity::Quiet)
    }

    /// Whether messages for the user are printed.
    pub fn verbosity(&self) -> Verbosity {
        self.verbosity
    }

    /// A line for the user (not in quiet mode), above the bar if there is one.
    pub fn note(&self, text: &str) {
        if self.verbosity == Verbosity::Quiet {
            return;
        }
        let state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        match state.as_ref().and_then(|s| s.bar.as_ref()) {
            Some(bar) => bar.println(text),
            None => self.line(LineKind::Note, text),
        }
    }

    /// Starts a stage of `total` items (0 if unknown).
    pub fn start(&self, name: &str, total: u64) {
        let bar = (self.terminal && self.verbosity != Verbosity::Quiet).then(|| {
            let bar = ProgressBar::with_draw_target(
                Some(total).filter(|&t| t > 0),
                ProgressDrawTarget::stderr(),
            );
            let style = ProgressStyle::with_template(
                "{prefix:>12} [{bar:30}] {pos}/{len} {per_sec} eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            bar.set_style(style);
            bar.set_prefix(name.to_owned());
            bar
        });
        if bar.is_none() && self.verbosity != Verbosity::Quiet {
            self.line(LineKind::Stage, &format!("{name}: started ({total} items)"));
        }
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        *state = Some(Stage {
            name: name.to_owned(),
            bar,
            total,
            done: 0,
            started: Instant::now(),
            next_log: total / 4,
        });
    }

    /// Marks `n` more items done.
    pub fn inc(&self, n: u64) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = state.as_mut() {
            s.done += n;
            if let Some(bar) = &s.bar {
                bar.inc(n);
            } else if self.verbosity == Verbosity::Verbose
                && s.total > 0
                && s.done >= s.next_log.max(1)
            {
                self.line(
                    LineKind::Count,
                    &format!("{}: {}/{}", s.name, s.done, s.total),
                );
                s.next_log = s.done + s.total / 4;
            }
        }
    }

    /// Sets the position to `done` of `total` if that is further than it is (callbacks from
    /// worker threads may arrive out of order).
    pub fn advance_to(&self, done: u64, total: u64) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = state.as_mut() {
            if total != s.total {
                s.total = total;
                if let Some(bar) = &s.bar {
                    bar.set_length(total);
                }
            }
            if done > s.done {
                if let Some(bar) = &s.bar {
                    bar.set_position(done);
                }
                s.done = done;
            }
        }
    }

    /// Ends the current stage.
    pub fn finish(&self) {
        let mut state = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = state.take() {
            if let Some(bar) = s.bar {
                bar.finish_and_clear();
            }
            if self.verbosity != Verbosity::Quiet {
                let secs = s.started.elapsed().as_secs_f64();
                let rate = if secs > 0.0 {
                    s.done as f64 / secs
                } else {
                    0.0
                };
                self.line(
                    LineKind::Stage,
                    &format!("{}: {} items in {secs:.1} s ({rate:.1}/s)", s.name, s.done),
                );
            }
        }
    }
}

/// An error and its sources, `: `-separated, as the binary prints it (anyhow's `{:#}`): for
/// the notes that report a bad input and go on, and for messages that carry an error as text.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
