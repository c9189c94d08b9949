//! `larc report RUN`: the thesis' figures and a one-page summary from a run folder's tables.
//!
//! The report is written to `RUN/report/`: one PNG per figure, `report.md` and `index.html`
//! (the same page in both forms, the plots inline), each file atomically. Figures follow
//! Kazeka (2010): LA-R (chapter 3) — one query's TF-IDF scores over every location (Fig. 3.4),
//! ROC curves (3.6), the score matrix (3.7), for the image queries and for the kidnapping
//! partitions; LA-RC (chapter 4) — the posterior over the first four steps of one run with the
//! query and matched images (4.3–4.5), the positional entropy of that run (4.6) and under the
//! thesis' three transition matrices (4.7), the maxima maps (4.8), entropy box plots (4.9) and
//! misses per step (4.12).
//!
//! Every figure is drawn only from inputs that exist; the page lists what was skipped and
//! why. The numbers come from the run: `metrics.json` (summary table, AUCs, per-step
//! statistics), `metrics.parquet` and `kidnap/metrics.parquet` (ROC curves), the `scores` and
//! `posteriors` tables. Full posteriors are not stored (the posteriors keep the top K), so the
//! single-run figures re-run the forward filter ([`larc_hmm::ForwardFilter`]) over the scores
//! with the parameters recorded in the posteriors table, and the report checks the recomputed
//! entropies against the table. True matches are marked with the ground truth the metrics
//! counted against, read from the run's `truth/<q>.parquet` (the truth stage writes them) and
//! `kidnap/truth_A.parquet`, `truth_B.parquet` (the kidnap stage's). Without them the marks are
//! left out and the caption says why.
//!
//! Output is deterministic (no timestamps; fixed fonts, sizes and colours), so the same run
//! gives the same bytes.

mod data;
mod error;
mod kidnap;
mod lar;
mod larc;
mod page;
mod plot;
mod retrieval;
mod route;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use larc_schemas::location_index::LocationCatalog;
use serde::Serialize;

use data::Run;
pub use data::RunMetrics;
pub use error::{Error, Result};

use larc_io::run_folder::write_atomic;
use larc_kernels::score::{ScoresTable, read_scores};

/// Which query traversal and start the single-query and single-run figures use.
#[derive(Clone, Debug, Default)]
pub struct ReportOptions {
    /// Default: the first query traversal (by name) with posteriors, else with scores.
    pub query: Option<String>,
    /// Query frame the single run starts at (and the query of Fig. 3.4). Default: the middle of
    /// the traversal, early enough for ten steps.
    pub start: Option<u32>,
}

/// One figure written.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Figure {
    /// The thesis figure it reproduces, e.g. `3.4` or `4.3–4.5`.
    pub thesis: String,
    /// File name inside `report/`.
    pub file: String,
    pub title: String,
    /// What the figure shows, with its numbers.
    pub caption: String,
    pub width: u32,
    pub height: u32,
}

/// A figure not drawn, and why.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Skipped {
    pub thesis: String,
    pub what: String,
    pub reason: String,
}

/// What `larc report` wrote.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub dir: PathBuf,
    pub index_html: PathBuf,
    pub markdown: PathBuf,
    /// The query traversal and start of the single-query figures.
    pub query: Option<String>,
    pub start: Option<u32>,
    pub figures: Vec<Figure>,
    pub skipped: Vec<Skipped>,
    /// Checks and remarks (e.g. recomputed entropies match the posteriors table).
    pub notes: Vec<String>,
}

/// Figures, skips and notes as they are produced; PNGs are written at once.
struct Builder {
    dir: PathBuf,
    figures: Vec<Figure>,
    skipped: Vec<Skipped>,
    notes: Vec<String>,
}

impl Builder {
    fn add(
        &mut self,
        thesis: &str,
        file: String,
        title: &str,
        caption: String,
        png: plot::Png,
    ) -> Result<()> {
        write_atomic(&self.dir.join(&file), &png.bytes).map_err(Error::Write)?;
        self.figures.push(Figure {
            thesis: thesis.to_owned(),
            file,
            title: title.to_owned(),
            caption,
            width: png.width,
            height: png.height,
        });
        Ok(())
    }

    fn skip(&mut self, thesis: &str, what: &str, reason: impl Into<String>) {
        self.skipped.push(Skipped {
            thesis: thesis.to_owned(),
            what: what.to_owned(),
            reason: reason.into(),
        });
    }
}

/// Writes `run/report/` and returns what it holds.
pub fn report(run_dir: &Path, opts: &ReportOptions) -> Result<Report> {
    let run = Run::open(run_dir)?;
    let dir = run_dir.join("report");
    std::fs::create_dir_all(&dir).map_err(|source| Error::Create {
        path: dir.clone(),
        source,
    })?;
    let mut b = Builder {
        dir: dir.clone(),
        figures: Vec::new(),
        skipped: Vec::new(),
        notes: Vec::new(),
    };
    if !run.unverified.is_empty() {
        b.notes.push(format!(
            "not checked against the manifest (it does not record them): {}",
            run.unverified.join(", ")
        ));
    }
    let mut scores: BTreeMap<String, ScoresTable> = BTreeMap::new();
    for (name, path) in &run.scores {
        scores.insert(name.clone(), read_scores(path)?);
    }
    let query = select_query(&run, opts)?;
    let start = match &query {
        Some(q) => Some(select_start(q, scores.get(q), opts.start)?),
        None => None,
    };

    lar::figures(&run, &scores, query.as_deref(), start, &mut b)?;
    kidnap::figures(&run, start, &mut b)?;
    larc::figures(&run, &scores, query.as_deref(), start, &mut b)?;
    remove_stale_figures(&dir, &b.figures)?;

    let report = Report {
        index_html: dir.join("index.html"),
        markdown: dir.join("report.md"),
        dir,
        query,
        start,
        figures: b.figures,
        skipped: b.skipped,
        notes: b.notes,
    };
    let page = page::Page::new(&run, &report);
    write_atomic(&report.markdown, page.markdown().as_bytes()).map_err(Error::Write)?;
    write_atomic(&report.index_html, page.html().as_bytes()).map_err(Error::Write)?;
    Ok(report)
}

/// The query traversal asked for (it must exist), else the first with posteriors, else with
/// scores.
fn select_query(run: &Run, opts: &ReportOptions) -> Result<Option<String>> {
    if let Some(q) = &opts.query {
        if run.scores.contains_key(q) || run.posteriors.contains_key(q) {
            return Ok(Some(q.clone()));
        }
        let known: Vec<&str> = run
            .scores
            .keys()
            .chain(run.posteriors.keys())
            .map(String::as_str)
            .collect();
        return Err(Error::UnknownQuery {
            query: q.clone(),
            known: if known.is_empty() {
                "none".to_owned()
            } else {
                known.join(", ")
            },
        });
    }
    Ok(run
        .posteriors
        .keys()
        .next()
        .or_else(|| run.scores.keys().next())
        .cloned())
}

/// The start asked for (it must be a frame of the query traversal), else the middle of the
/// traversal, early enough for ten steps where the traversal is long enough.
fn select_start(query: &str, scores: Option<&ScoresTable>, asked: Option<u32>) -> Result<u32> {
    let frames = scores.and_then(|s| s.provenance.traversals.get(query).copied());
    match (asked, frames) {
        (Some(s), Some(n)) if s >= n => Err(Error::StartOutOfRange {
            start: s,
            query: query.to_owned(),
            frames: n,
        }),
        (Some(s), _) => Ok(s),
        (None, Some(n)) => Ok((n / 2).min(n.saturating_sub(10))),
        (None, None) => Ok(0),
    }
}

/// Labels and axis descriptions of a catalogue's locations.
struct Labels {
    single_frames: bool,
    traversals: Vec<String>,
    spans: Vec<(u32, u32)>,
}

impl Labels {
    fn of(catalog: &LocationCatalog) -> Labels {
        let mut traversals: Vec<String> = catalog
            .spans()
            .iter()
            .map(|s| s.traversal.clone())
            .collect();
        traversals.dedup();
        Labels {
            single_frames: catalog
                .spans()
                .iter()
                .all(|s| s.first_frame == s.last_frame),
            traversals,
            spans: catalog
                .spans()
                .iter()
                .map(|s| (s.first_frame, s.last_frame))
                .collect(),
        }
    }

    /// A tick label: the frame (single-frame locations of one traversal), the frame range
    /// (groups), or the location id (several traversals).
    fn label(&self, j: u32) -> String {
        if self.traversals.len() > 1 {
            return j.to_string();
        }
        match self.spans.get(j as usize) {
            Some(&(a, b)) if self.single_frames || a == b => a.to_string(),
            Some(&(a, b)) => format!("{a}-{b}"),
            None => j.to_string(),
        }
    }

    fn desc(&self, what: &str) -> String {
        match self.traversals.as_slice() {
            [one] if self.single_frames => format!("{what} ({one} frame)"),
            [one] => format!("{what} ({one} frames)"),
            _ => format!("{what} id ({})", self.traversals.join(", ")),
        }
    }
}

/// (id, first frame, last frame) of every query of `traversal` in a scores table.
fn query_list(t: &ScoresTable, traversal: &str) -> Vec<(u32, u32, u32)> {
    match &t.queries {
        Some(cat) => cat
            .spans()
            .iter()
            .enumerate()
            .filter(|(_, s)| s.traversal == traversal)
            .map(|(i, s)| (i as u32, s.first_frame, s.last_frame))
            .collect(),
        None => (0..t.provenance.traversals.get(traversal).copied().unwrap_or(0))
            .map(|f| (f, f, f))
            .collect(),
    }
}

/// A traversal name as part of a file name: readable, and distinct for distinct names (`n 1`
/// and `n_1`, `夜` and `昼` get figures of their own; [`larc_io::names::file_part`]).
fn file_part(name: &str) -> String {
    larc_io::names::file_part(name)
}

/// Figures of an earlier report that this one did not draw (their inputs are gone).
fn remove_stale_figures(dir: &Path, figures: &[Figure]) -> Result<()> {
    let list = |source| Error::List {
        path: dir.to_path_buf(),
        source,
    };
    for entry in std::fs::read_dir(dir).map_err(list)? {
        let path = entry.map_err(list)?.path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if name.starts_with("fig")
            && name.ends_with(".png")
            && !figures.iter().any(|f| f.file == name)
        {
            std::fs::remove_file(&path).map_err(|source| Error::RemoveStale {
                path: path.clone(),
                source,
            })?;
        }
    }
    Ok(())
}

/// Three decimals, or a dash for an undefined value.
fn fmt3(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.3}"),
        _ => "–".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error and its sources, as the binary prints them.
    fn chain(e: Error) -> String {
        format!("{:#}", anyhow::Error::from(e))
    }

    #[test]
    fn a_folder_without_a_manifest_is_refused_with_the_whole_chain() {
        let missing = Path::new(env!("CARGO_MANIFEST_DIR")).join("no-such-run");
        let err = report(&missing, &ReportOptions::default()).unwrap_err();
        assert!(matches!(err, Error::NoSuchFolder { .. }), "{err:?}");
        assert!(chain(err).ends_with(
            "not a run folder (no such folder); give the folder `larc run --out` wrote"
        ));
        // The crate's own folder is a folder, but no run folder: nothing is written into it.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        let err = chain(report(&dir, &ReportOptions::default()).unwrap_err());
        assert!(
            err.starts_with(&format!(
                "{}: `larc report` needs a run folder written by `larc run`: {}: not a run folder (no manifest.json)",
                dir.display(),
                dir.display()
            )),
            "{err}"
        );
        assert!(!dir.join("report").exists());
    }
}
