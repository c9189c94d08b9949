//! LA-R and LA-RC over tables: `larc index`, `larc score`, `larc filter` and `larc metrics`.
//!
//! The location catalogue (which frames each location covers) travels from the index to the
//! scores and on to the posteriors as `larc.locations`, and the query frame counts as
//! `larc.traversals`, so metrics and filters know every location and every query, including
//! those that no score row mentions.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use larc_schemas::location_index::{self, LocationCatalog};
use larc_schemas::metrics::MetricRow;
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table, TraversalCounts, frames, posteriors, words};
use larc_tfidf::{IndexParams, Queries, ScoreParams, TfidfIndex, Timestamps};

use larc_io::progress::Progress;
use larc_io::tables::{self, TableReader, WrittenTable};

/// Words read from one or more tables.
pub struct WordsInput {
    pub rows: Vec<words::WordRow>,
    /// Frame slots per traversal, merged over the tables.
    pub counts: TraversalCounts,
    /// (path, content identity) of each table.
    pub inputs: Vec<(String, String)>,
}

/// Reads one or more words tables (several: several reference routes) with their merged frame
/// counts and input identities.
pub fn read_words(paths: &[PathBuf]) -> anyhow::Result<WordsInput> {
    let mut rows = Vec::new();
    let mut counts = TraversalCounts::new();
    let mut inputs = Vec::new();
    for p in paths {
        let (prov, mut r) = tables::read_rows(p, Table::Words, words::from_batch)?;
        if let Some(shape) =
            words::VocabularyShape::from_provenance(&prov, &p.display().to_string())?
        {
            shape.check(&r, &p.display().to_string())?;
        }
        for (t, n) in &prov.traversals {
            if counts.insert(t.clone(), *n).is_some() {
                bail!(
                    "{}: traversal `{t}` is also in another words table given",
                    p.display()
                );
            }
        }
        if prov.traversals.is_empty() {
            // A table from another tool: frame counts from the rows themselves.
            for w in &r {
                let e = counts.entry(w.traversal.clone()).or_insert(0);
                *e = (*e).max(w.frame_index + 1);
            }
        }
        rows.append(&mut r);
        inputs.push((p.display().to_string(), tables::hash_file(p)?));
    }
    Ok(WordsInput {
        rows,
        counts,
        inputs,
    })
}

/// Frame timestamps from frames tables, for time-window groupings. Reads only the columns it
/// needs would be nicer; frames tables are read whole here, batch by batch.
pub fn read_timestamps(frames_paths: &[PathBuf]) -> anyhow::Result<Timestamps> {
    let mut out = Timestamps::new();
    for p in frames_paths {
        let mut reader = TableReader::open_with_batch_size(p, Table::Frames, 64)?;
        let origin = reader.origin();
        for batch in reader.by_ref() {
            for f in frames::from_batch(&batch?, &origin)? {
                out.insert((f.traversal, f.frame_index), f.timestamp_ns);
            }
        }
    }
    Ok(out)
}

/// Builds the TF-IDF location index (thesis eq. 3.1–3.3) from reference words.
pub fn index(
    words_paths: &[PathBuf],
    out: &Path,
    params: &IndexParams,
    timestamps: Option<&Timestamps>,
    progress: &Progress,
) -> anyhow::Result<WrittenTable> {
    params.validate()?;
    let (index, counts, inputs) = build_index_streaming(words_paths, timestamps, params, progress)?;
    progress.finish();
    let mut prov = Provenance::new(Table::LocationIndex, "index", serde_json::to_value(params)?)
        .with_traversals(counts)
        .with_extra("channels", serde_json::to_string(index.channels())?)
        .with_extra("levels", serde_json::to_string(index.levels())?)
        .with_extra("locations", index.catalog().to_json());
    let under = index.under_represented(larc_tfidf::Norm::Thesis, params.under_fraction);
    prov = prov.with_extra(
        "under_represented",
        serde_json::to_string(&under.iter().map(|u| u.location).collect::<Vec<_>>())?,
    );
    for (name, hash) in inputs {
        prov = prov.with_input(name, hash);
    }
    let rows = index.to_rows();
    drop(index);
    let mut writer = tables::TableWriter::create(out, Table::LocationIndex)?;
    for chunk in rows.chunks(WRITE_BATCH) {
        writer.write(&location_index::to_batch(chunk)?)?;
    }
    Ok(writer.finish(&prov)?)
}

/// Rows per record batch written by the streaming stages. A multiple of parquet's 1024-row
/// write batches, so that a table written in pieces of this size has the bytes of the same rows
/// written at once (pages are cut on those 1024-row boundaries either way).
const WRITE_BATCH: usize = 1 << 16;

/// Rows per record batch read by the streaming stages.
const READ_BATCH: usize = 8192;

/// Collects rows and writes them as batches of exactly [`WRITE_BATCH`] rows (the last one
/// shorter), however they arrive.
pub struct Rebatch<T> {
    rows: Vec<T>,
}

impl<T> Default for Rebatch<T> {
    fn default() -> Self {
        Rebatch::new()
    }
}

impl<T> Rebatch<T> {
    pub fn new() -> Self {
        Rebatch { rows: Vec::new() }
    }

    pub fn push(
        &mut self,
        rows: Vec<T>,
        write: &mut impl FnMut(&[T]) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        if self.rows.is_empty() && rows.len() < WRITE_BATCH {
            self.rows = rows;
        } else {
            self.rows.extend(rows);
        }
        if self.rows.len() >= WRITE_BATCH {
            let full = self.rows.len() / WRITE_BATCH * WRITE_BATCH;
            for chunk in self.rows[..full].chunks(WRITE_BATCH) {
                write(chunk)?;
            }
            self.rows.drain(..full);
        }
        Ok(())
    }

    pub fn finish(self, write: &mut impl FnMut(&[T]) -> anyhow::Result<()>) -> anyhow::Result<()> {
        if !self.rows.is_empty() {
            write(&self.rows)?;
        }
        Ok(())
    }
}

/// (path, content identity) of input tables, for provenance.
type Inputs = Vec<(String, String)>;

/// The frame counts and identities of words tables, from their provenance, checked as
/// [`read_words`] checks them; `None` when some table has no frame counts (written by another
/// tool), whose counts then come from its rows.
fn words_counts(paths: &[PathBuf]) -> anyhow::Result<Option<(TraversalCounts, Inputs)>> {
    let mut counts = TraversalCounts::new();
    let mut inputs = Vec::new();
    for p in paths {
        let reader = TableReader::open(p, Table::Words)?;
        let prov = reader.provenance_or_default();
        if prov.traversals.is_empty() {
            return Ok(None);
        }
        for (t, n) in &prov.traversals {
            if counts.insert(t.clone(), *n).is_some() {
                bail!(
                    "{}: traversal `{t}` is also in another words table given",
                    p.display()
                );
            }
        }
        inputs.push((p.display().to_string(), tables::hash_file(p)?));
    }
    Ok(Some((counts, inputs)))
}

/// The index of words tables read a batch at a time: memory holds the index's term counts,
/// not the word rows (100,000 frames of 60 words are about 1 GB of rows).
fn build_index_streaming(
    words_paths: &[PathBuf],
    timestamps: Option<&Timestamps>,
    params: &IndexParams,
    progress: &Progress,
) -> anyhow::Result<(TfidfIndex, TraversalCounts, Inputs)> {
    let Some((counts, inputs)) = words_counts(words_paths)? else {
        let WordsInput {
            rows,
            counts,
            inputs,
        } = read_words(words_paths)?;
        progress.start("index", counts.values().map(|&n| u64::from(n)).sum());
        let index = TfidfIndex::build(&rows, &counts, timestamps, params)
            .context("building the location index")?;
        return Ok((index, counts, inputs));
    };
    let mut builder = larc_tfidf::IndexBuilder::new(&counts, timestamps, params)
        .context("building the location index")?;
    let total: u64 = words_paths
        .iter()
        .map(|p| tables::peek(p).map(|(_, rows, _)| rows).unwrap_or(0))
        .sum();
    progress.start("index", total);
    for p in words_paths {
        let mut reader = TableReader::open_with_batch_size(p, Table::Words, READ_BATCH)?;
        let origin = reader.origin();
        let shape =
            words::VocabularyShape::from_provenance(&reader.provenance_or_default(), &origin)?;
        for batch in reader.by_ref() {
            let rows = words::from_batch(&batch?, &origin)?;
            if let Some(shape) = &shape {
                shape.check(&rows, &origin)?;
            }
            builder.add(&rows).context("building the location index")?;
            progress.inc(rows.len() as u64);
        }
    }
    let index = builder.finish().context("building the location index")?;
    Ok((index, counts, inputs))
}

/// Reads a location index table back.
pub fn read_index(path: &Path) -> anyhow::Result<(Provenance, TfidfIndex)> {
    let origin = path.display().to_string();
    let (prov, rows) = tables::read_rows(path, Table::LocationIndex, location_index::from_batch)?;
    let channels: Vec<String> = prov.extra_json("channels", &origin)?.with_context(|| {
        format!("{origin}: no larc.channels metadata: the term encoding is unknown")
    })?;
    let levels: Vec<u8> = prov.extra_json("levels", &origin)?.unwrap_or_default();
    let index = TfidfIndex::from_rows(&rows, &channels, &levels)
        .with_context(|| format!("{origin}: not a valid location index"))?;
    Ok((prov, index))
}

/// Scores every query of a words table against the index (thesis eq. 3.4).
pub fn score(
    index_path: &Path,
    words_path: &Path,
    out: &Path,
    params: &ScoreParams,
    timestamps: Option<&Timestamps>,
    exclude_recent: u32,
    progress: &Progress,
) -> anyhow::Result<WrittenTable> {
    let job = ScoreJob::open(index_path, words_path, params, timestamps, exclude_recent)?;
    progress.start("score", job.queries.len() as u64);
    let mut writer = tables::TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> anyhow::Result<()> {
        writer.write(&scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    job.score(0..job.queries.len(), |rows, n| {
        progress.inc(n);
        pending.push(rows, &mut write)
    })?;
    pending.finish(&mut write)?;
    progress.finish();
    Ok(writer.finish(&job.provenance()?)?)
}

/// The score stage's inputs, read: the index, the query traversal's queries, and what the
/// scores table's provenance says of them. [`ScoreJob::score`] scores any range of the queries,
/// so that a whole traversal (the local stage) and a shard of it (a distributed task) are
/// scored, and described, the same way.
pub struct ScoreJob {
    index: TfidfIndex,
    index_provenance: Provenance,
    pub queries: Queries,
    params: ScoreParams,
    exclude_recent: u32,
    inputs: [(String, String); 2],
}

impl ScoreJob {
    /// Reads the index and the queries of a words table.
    pub fn open(
        index_path: &Path,
        words_path: &Path,
        params: &ScoreParams,
        timestamps: Option<&Timestamps>,
        exclude_recent: u32,
    ) -> anyhow::Result<ScoreJob> {
        params.validate()?;
        let (index_provenance, index) = read_index(index_path)?;
        let queries = read_queries(&index, words_path, timestamps, params)?;
        let inputs = [
            (
                index_path.display().to_string(),
                tables::hash_file(index_path)?,
            ),
            (
                words_path.display().to_string(),
                tables::hash_file(words_path)?,
            ),
        ];
        Ok(ScoreJob {
            index,
            index_provenance,
            queries,
            params: params.clone(),
            exclude_recent,
            inputs,
        })
    }

    /// Scores the queries of `range` a piece at a time, handing each piece's rows (in query
    /// order, ranked) and its number of queries to `sink`. Pieces are sized for the worst case,
    /// every location scored for every query (dense scores on a large map), so that the rows in
    /// memory never exceed [`SCORE_ROWS`].
    pub fn score(
        &self,
        range: std::ops::Range<usize>,
        mut sink: impl FnMut(Vec<ScoreRow>, u64) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let (index, params) = (&self.index, &self.params);
        let catalog = index.catalog();
        // With loop closure every score first, so that dropping recent locations cannot leave
        // fewer than K.
        let all = ScoreParams {
            top_k: 0,
            ..params.clone()
        };
        let most_rows = match params.top_k {
            k if k == 0 || self.exclude_recent > 0 => catalog.len(),
            k => catalog.len().min(k as usize),
        };
        let take = (SCORE_ROWS / most_rows.max(1)).clamp(1, SCORE_QUERIES);
        let end = range.end.min(self.queries.len());
        let mut start = range.start;
        while start < end {
            let piece = start..(start + take).min(end);
            start = piece.end;
            let n = piece.len() as u64;
            let scored = if self.exclude_recent > 0 {
                exclude_recent_locations(
                    index
                        .score_range(&self.queries, &all, piece)
                        .context("scoring")?,
                    &catalog,
                    self.exclude_recent,
                    params.top_k,
                )
            } else {
                index
                    .score_range(&self.queries, params, piece)
                    .context("scoring")?
            };
            sink(scored, n)?;
        }
        Ok(())
    }

    /// The provenance of the scores table (every writer of scores uses it).
    pub fn provenance(&self) -> anyhow::Result<Provenance> {
        let [(index_name, index_hash), (words_name, words_hash)] = &self.inputs;
        let params = &self.params;
        let mut prov = Provenance::new(Table::Scores, "score", serde_json::to_value(params)?)
            .with_input(index_name.clone(), index_hash.clone())
            .with_traversals(self.queries.counts().clone())
            .with_extra("locations", self.index.catalog().to_json())
            .with_extra("norm", params.norm.name())
            .with_extra("exclude_recent", self.exclude_recent.to_string())
            .with_extra(
                "reference",
                serde_json::to_string(
                    &self.index_provenance.traversals.keys().collect::<Vec<_>>(),
                )?,
            );
        if let Some(q) = self.queries.catalog() {
            prov = prov.with_extra("queries", q.to_json());
        }
        Ok(prov.with_input(words_name.clone(), words_hash.clone()))
    }
}

/// Queries scored together, at most.
const SCORE_QUERIES: usize = 4096;
/// Score rows at most per range of queries scored together (about 50 MB of rows).
const SCORE_ROWS: usize = 1 << 19;

/// The queries of a words table read a batch at a time (the word rows are not held at once).
fn read_queries(
    index: &TfidfIndex,
    words_path: &Path,
    timestamps: Option<&Timestamps>,
    params: &ScoreParams,
) -> anyhow::Result<Queries> {
    let Some((counts, _)) = words_counts(&[words_path.to_path_buf()])? else {
        let WordsInput { rows, counts, .. } = read_words(&[words_path.to_path_buf()])?;
        return Queries::build(index, &rows, &counts, timestamps, params)
            .context("grouping the queries");
    };
    let mut builder = larc_tfidf::QueriesBuilder::new(index, &counts, timestamps, params)
        .context("grouping the queries")?;
    let mut reader = TableReader::open_with_batch_size(words_path, Table::Words, READ_BATCH)?;
    let origin = reader.origin();
    let shape = words::VocabularyShape::from_provenance(&reader.provenance_or_default(), &origin)?;
    for batch in reader.by_ref() {
        let rows = words::from_batch(&batch?, &origin)?;
        if let Some(shape) = &shape {
            shape.check(&rows, &origin)?;
        }
        builder.add(&rows).context("grouping the queries")?;
    }
    builder.finish().context("grouping the queries")
}

/// Loop closure: a query frame may only match locations of its own traversal that end at least
/// `window` frames before it (otherwise a sequence scored against itself finds itself). Ranks are
/// recomputed (score descending, location id ascending) and the best `top_k` kept (0: all).
pub fn exclude_recent_locations(
    rows: Vec<ScoreRow>,
    catalog: &LocationCatalog,
    window: u32,
    top_k: u32,
) -> Vec<ScoreRow> {
    let mut kept: Vec<ScoreRow> = rows
        .into_iter()
        .filter(|r| match catalog.get(r.location) {
            Some(span) if span.traversal == r.query_traversal => {
                u64::from(span.last_frame) + u64::from(window) <= u64::from(r.query)
            }
            _ => true,
        })
        .collect();
    let mut out = Vec::with_capacity(kept.len());
    let mut start = 0;
    while start < kept.len() {
        let end = start
            + kept[start..]
                .iter()
                .take_while(|r| {
                    r.query_traversal == kept[start].query_traversal && r.query == kept[start].query
                })
                .count();
        let group = &mut kept[start..end];
        group.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.location.cmp(&b.location))
        });
        for (rank, r) in group.iter_mut().enumerate() {
            r.rank = rank as u32 + 1;
        }
        let n = if top_k == 0 {
            group.len()
        } else {
            group.len().min(top_k as usize)
        };
        out.extend(group[..n].iter().cloned());
        start = end;
    }
    out
}

/// A scores table with what travels with it.
pub struct ScoresTable {
    pub provenance: Provenance,
    pub rows: Vec<ScoreRow>,
    pub locations: LocationCatalog,
    /// Query groups, for group queries.
    pub queries: Option<LocationCatalog>,
}

/// Reads a scores table and its catalogues.
pub fn read_scores(path: &Path) -> anyhow::Result<ScoresTable> {
    let (mut table, mut reader) = open_scores(path)?;
    table.rows = reader.read_rows(scores::from_batch)?;
    Ok(table)
}

/// Opens a scores table: its catalogues (with no rows yet) and the reader of its rows.
fn open_scores(path: &Path) -> anyhow::Result<(ScoresTable, TableReader)> {
    let origin = path.display().to_string();
    let reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
    let provenance = reader.provenance_or_default();
    let locations = match provenance.extra.get("locations") {
        Some(text) => LocationCatalog::from_json(text, &origin)?,
        None => bail!(
            "{origin}: no larc.locations metadata: the scores do not say which locations exist"
        ),
    };
    let queries = provenance
        .extra
        .get("queries")
        .map(|t| LocationCatalog::from_json(t, &origin))
        .transpose()?;
    let table = ScoresTable {
        provenance,
        rows: Vec::new(),
        locations,
        queries,
    };
    Ok((table, reader))
}

/// How query traversals are aligned with reference traversals, for frame-aligned ground truth:
/// explicit `query=reference` pairs, else every query traversal against the only reference
/// traversal.
pub fn settings(
    explicit: &[(String, String)],
    queries: &TraversalCounts,
    catalog: &LocationCatalog,
) -> anyhow::Result<BTreeMap<String, String>> {
    if !explicit.is_empty() {
        return Ok(explicit.iter().cloned().collect());
    }
    let refs: std::collections::BTreeSet<&str> = catalog
        .spans()
        .iter()
        .map(|s| s.traversal.as_str())
        .collect();
    match refs.len() {
        1 => {
            let r = refs
                .iter()
                .next()
                .map(|s| (*s).to_owned())
                .unwrap_or_default();
            Ok(queries.keys().map(|q| (q.clone(), r.clone())).collect())
        }
        _ => bail!(
            "the map has several reference traversals ({}); say which one each query traversal follows with --setting QUERY=REFERENCE",
            refs.into_iter().collect::<Vec<_>>().join(", ")
        ),
    }
}

/// Parses `query=reference`.
pub fn parse_setting(text: &str) -> anyhow::Result<(String, String)> {
    let (q, r) = text
        .split_once('=')
        .with_context(|| format!("`{text}` is not QUERY=REFERENCE"))?;
    Ok((q.trim().to_owned(), r.trim().to_owned()))
}

/// The ground truth of a metrics run.
#[derive(Clone, Debug)]
pub enum TruthSpec {
    /// Same route again, ±tolerance frames.
    FrameAligned {
        tolerance: u32,
        settings: Vec<(String, String)>,
    },
    /// A match matrix image such as RTAB-Map's `samples_GT.bmp` (row = query, column = reference).
    MatchBmp(PathBuf),
    /// A CSV of matches: query_traversal, query, reference_traversal, reference_frame.
    MatchCsv(PathBuf),
    /// Equal location and query labels match.
    Labels,
}

fn truth_for(
    spec: &TruthSpec,
    t: &ScoresTable,
) -> anyhow::Result<larc_metrics::retrieval::GroundTruth> {
    use larc_metrics::retrieval::GroundTruth;
    Ok(match spec {
        TruthSpec::FrameAligned {
            tolerance,
            settings: s,
        } => GroundTruth::FrameAligned {
            tolerance: *tolerance,
            reference: settings(s, &t.provenance.traversals, &t.locations)?,
        },
        TruthSpec::MatchBmp(path) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
            let q = single(
                &t.provenance.traversals.keys().cloned().collect::<Vec<_>>(),
                "query",
            )?;
            let r = single(
                &t.locations
                    .spans()
                    .iter()
                    .map(|s| s.traversal.clone())
                    .collect::<Vec<_>>(),
                "reference",
            )?;
            GroundTruth::from_match_bmp(&bytes, &q, &r)
                .with_context(|| format!("{}: not a match matrix", path.display()))?
        }
        TruthSpec::MatchCsv(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read", path.display()))?;
            GroundTruth::from_csv(&text).with_context(|| path.display().to_string())?
        }
        TruthSpec::Labels => GroundTruth::Labels {
            queries: match &t.queries {
                Some(q) => q
                    .spans()
                    .iter()
                    .enumerate()
                    .filter_map(|(i, s)| {
                        s.label
                            .clone()
                            .map(|l| ((s.traversal.clone(), i as u32), l))
                    })
                    .collect(),
                None => bail!("label ground truth needs group queries (score with --query group)"),
            },
            locations: t
                .locations
                .spans()
                .iter()
                .map(|s| s.label.clone())
                .collect(),
        },
    })
}

fn single(names: &[String], role: &str) -> anyhow::Result<String> {
    let mut uniq: Vec<&String> = names.iter().collect();
    uniq.sort();
    uniq.dedup();
    match uniq.as_slice() {
        [one] => Ok((*one).clone()),
        _ => bail!(
            "a match matrix needs exactly one {role} traversal, found {}",
            uniq.len()
        ),
    }
}

/// LA-R metrics of a scores table.
pub fn retrieval_metrics(
    scores_path: &Path,
    spec: &TruthSpec,
    params: &larc_metrics::retrieval::Params,
) -> anyhow::Result<(larc_metrics::retrieval::RetrievalReport, Vec<MetricRow>)> {
    let (t, mut reader) = open_scores(scores_path)?;
    let truth = truth_for(spec, &t)?;
    let universe = match &t.queries {
        Some(q) => larc_metrics::retrieval::QueryUniverse::Groups(q.clone()),
        None => larc_metrics::retrieval::QueryUniverse::Frames(t.provenance.traversals.clone()),
    };
    // Rows a batch at a time, one query's rows in memory; the scored pairs of the ROC are
    // sorted on disk, so that memory follows the map, not the scores table.
    let origin = reader.origin();
    let mut acc =
        larc_metrics::retrieval::RetrievalAccumulator::new(&t.locations, &universe, &truth, params)
            .with_context(|| origin.clone())?;
    let mut pairs = larc_io::spill::PairSort::new();
    let mut push = |p| pairs.push(p);
    for batch in reader.by_ref() {
        for row in scores::from_batch(&batch?, &origin)? {
            acc.add(&row, &mut push).with_context(|| origin.clone())?;
        }
    }
    let tally = acc.finish(&mut push).with_context(|| origin.clone())?;
    let mut groups = larc_io::spill::GroupFile::new()?;
    let count = tally.group_pairs(pairs.sorted()?, &mut |g| groups.push(g))?;
    let eval = tally
        .evaluate(count, groups.read()?, None)
        .with_context(|| scores_path.display().to_string())?;
    let mut rows = eval.rows;
    for r in &mut rows {
        r.note.get_or_insert_with(|| {
            format!(
                "norm {}",
                t.provenance.extra.get("norm").cloned().unwrap_or_default()
            )
        });
    }
    Ok((eval.report, rows))
}

/// What the filter stage wrote, and the model it learned when its parameters ask for learning.
pub struct Filtered {
    pub written: WrittenTable,
    pub learned: Option<larc_hmm::LearnedModel>,
}

/// The scores table the filter reads: its catalogue and query frame counts, refused when its
/// scores are of query groups (the filter runs over frames in time order).
struct FilterInput {
    path: PathBuf,
    origin: String,
    locations: LocationCatalog,
    queries: TraversalCounts,
}

impl FilterInput {
    fn open(path: &Path) -> anyhow::Result<FilterInput> {
        let origin = path.display().to_string();
        let (table, _) = open_scores(path)?;
        if table.queries.is_some() {
            bail!(
                "{origin}: the scores are of query groups; the filter runs over query frames in time order (score with --query image)"
            );
        }
        Ok(FilterInput {
            path: path.to_path_buf(),
            origin,
            locations: table.locations,
            queries: table.provenance.traversals,
        })
    }

    /// One pass over the scores: every query frame's observation in order, to `emit`, until it
    /// returns `false`.
    fn frames(
        &self,
        mut emit: impl FnMut(&str, u32, &[(u32, f64)]) -> anyhow::Result<bool>,
    ) -> anyhow::Result<()> {
        let mut reader = TableReader::open_with_batch_size(&self.path, Table::Scores, READ_BATCH)?;
        let mut frames = larc_hmm::FrameObservations::new(&self.locations, &self.queries);
        let more = std::cell::Cell::new(true);
        let mut sink = |t: &str, q: u32, o: &[(u32, f64)]| -> anyhow::Result<()> {
            if more.get() {
                more.set(emit(t, q, o)?);
            }
            Ok(())
        };
        for batch in reader.by_ref() {
            let rows = scores::from_batch(&batch?, &self.origin)?;
            frames
                .add(&rows, &mut sink)
                .with_context(|| self.origin.clone())?;
            if !more.get() {
                return Ok(());
            }
        }
        frames
            .finish(&mut sink)
            .with_context(|| self.origin.clone())
    }

    /// The first frames of each query traversal, `budget` in all (in traversal order), as
    /// observation sequences for learning.
    fn sequences(&self, budget: usize) -> anyhow::Result<Vec<larc_hmm::QuerySequence>> {
        let mut frames: BTreeMap<String, Vec<Vec<(u32, f64)>>> = BTreeMap::new();
        let mut taken = 0usize;
        self.frames(|t, _, o| {
            if taken >= budget {
                return Ok(false);
            }
            frames.entry(t.to_owned()).or_default().push(o.to_vec());
            taken += 1;
            Ok(true)
        })?;
        Ok(frames
            .into_iter()
            .map(|(t, f)| larc_hmm::QuerySequence::new(t, &f))
            .collect())
    }
}

/// Runs the HMM filter (thesis eq. 4.1) over a scores table and writes the posteriors. With
/// `params.learn`, the model is learned from the query frames first (Baum–Welch, at most
/// `learn.max_frames` of them) and the filter runs with the learned model; the table's
/// `larc.params` are `params` as given and `larc.learned` the learned model.
///
/// Memory holds the map's beliefs and a window of observations, not the scores: each query
/// traversal's route run and multistart runs are separate passes over the table.
pub fn filter(
    scores_path: &Path,
    out: &Path,
    params: &larc_hmm::Params,
    progress: &Progress,
) -> anyhow::Result<Filtered> {
    params.validate()?;
    let input = FilterInput::open(scores_path)?;
    let origin = input.origin.clone();
    let learned = match &params.learn {
        Some(lp) => {
            progress.start("learn", 1);
            let seqs = input.sequences(lp.max_frames as usize)?;
            let locations = &input.locations;
            let model =
                larc_hmm::learn_sequences(&seqs, &locations.routes(), locations.len(), params)
                    .with_context(|| format!("{origin}: learning the HMM"))?;
            progress.inc(1);
            progress.finish();
            Some(model)
        }
        None => None,
    };
    let model = learned.as_ref().map_or(params, |m| &m.params);
    let proto = larc_hmm::ForwardFilter::new(&input.locations, model)?;
    if model.full_posterior {
        let lens: Vec<usize> = input.queries.values().map(|&n| n as usize).collect();
        larc_hmm::check_full_posterior(&lens, input.locations.len(), model)?;
    }

    let frames: u64 = input.queries.values().map(|&n| u64::from(n)).sum();
    progress.start("filter", frames);
    let mut prov = Provenance::new(Table::Posteriors, "filter", serde_json::to_value(params)?)
        .with_input(origin.clone(), tables::hash_file(scores_path)?)
        .with_traversals(input.queries.clone())
        .with_extra("locations", input.locations.to_json());
    if let Some(m) = &learned {
        prov = prov.with_extra("learned", serde_json::to_string(m)?);
    }
    let mut writer = tables::TableWriter::create(out, Table::Posteriors)?;
    let mut write = |rows: &[posteriors::PosteriorRow]| -> anyhow::Result<()> {
        writer.write(&posteriors::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    let catalog = &input.locations;
    for (traversal, &len) in &input.queries {
        // Per traversal: the route run, then the multistart runs, as the table lists them.
        if model.route {
            let mut run = larc_hmm::RouteRun::new(&proto, traversal, catalog, model);
            input.frames(|t, _, o| {
                if t == traversal {
                    pending.push(vec![run.step(o)?], &mut write)?;
                    progress.inc(1);
                }
                Ok(true)
            })?;
        }
        if model.multistart {
            let mut runs =
                larc_hmm::MultistartRuns::new(&proto, traversal, len as usize, catalog, model);
            input.frames(|t, _, o| {
                if t == traversal {
                    pending.push(runs.push(o.to_vec())?, &mut write)?;
                }
                Ok(true)
            })?;
            pending.push(runs.finish()?, &mut write)?;
        }
    }
    pending.finish(&mut write)?;
    progress.finish();
    Ok(Filtered {
        written: writer.finish(&prov)?,
        learned,
    })
}

/// The learned model of a posteriors table in a few numbers (no EM history): the band, jump,
/// calibration, log-likelihood before and after, iterations and convergence. `None` when the
/// table did not learn (or its `larc.learned` does not parse).
pub fn learned_summary(prov: &Provenance, origin: &str) -> Option<serde_json::Value> {
    let m: larc_hmm::LearnedModel = prov.extra_json("learned", origin).ok().flatten()?;
    Some(learned_json(&m))
}

/// [`learned_summary`] of a model.
pub fn learned_json(m: &larc_hmm::LearnedModel) -> serde_json::Value {
    serde_json::json!({
        "transition": m.params.transition,
        "transition_start": m.params.transition_start,
        "jump": m.params.jump,
        "beta": m.params.beta,
        "floor": m.params.floor,
        "initial_log_likelihood": m.initial_log_likelihood,
        "log_likelihood": m.log_likelihood,
        "iterations": m.iterations,
        "converged": m.converged,
        "sequences": m.sequences,
        "steps": m.steps,
    })
}

/// The model a posteriors table was filtered with: its learned model (`larc.learned`) when it
/// learned one, else its `larc.params`.
pub fn filter_model(
    prov: &Provenance,
    origin: &str,
) -> anyhow::Result<(larc_hmm::Params, Option<larc_hmm::LearnedModel>)> {
    let learned: Option<larc_hmm::LearnedModel> = prov.extra_json("learned", origin)?;
    if let Some(m) = learned {
        return Ok((m.params.clone(), Some(m)));
    }
    let params: larc_hmm::Params = serde_json::from_value(prov.params.clone())
        .with_context(|| format!("{origin}: the recorded parameters are not HMM parameters"))?;
    Ok((params, None))
}

/// LA-RC metrics of a posteriors table, with the LA-R Recall@1 of its scores when given.
pub fn route_metrics(
    posteriors_path: &Path,
    scores_path: Option<&Path>,
    spec: &TruthSpec,
) -> anyhow::Result<(larc_metrics::route::RouteReport, Vec<MetricRow>)> {
    let origin = posteriors_path.display().to_string();
    let mut posteriors =
        TableReader::open_with_batch_size(posteriors_path, Table::Posteriors, READ_BATCH)?;
    let prov = posteriors.provenance_or_default();
    let catalog = match prov.extra.get("locations") {
        Some(text) => LocationCatalog::from_json(text, &origin)?,
        None => bail!("{origin}: no larc.locations metadata"),
    };
    let truth = match spec {
        TruthSpec::FrameAligned {
            tolerance,
            settings: explicit,
        } => larc_metrics::route::RouteTruth::frame_aligned(
            *tolerance,
            settings(explicit, &prov.traversals, &catalog)?,
        ),
        TruthSpec::MatchCsv(path) | TruthSpec::MatchBmp(path) => {
            let table = match spec {
                TruthSpec::MatchCsv(_) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("{}: cannot read", path.display()))?;
                    larc_metrics::retrieval::GroundTruth::from_csv(&text)
                        .with_context(|| path.display().to_string())?
                }
                _ => {
                    let bytes = std::fs::read(path)
                        .with_context(|| format!("{}: cannot read", path.display()))?;
                    let q = single(
                        &prov.traversals.keys().cloned().collect::<Vec<_>>(),
                        "query",
                    )?;
                    let r = single(
                        &catalog
                            .spans()
                            .iter()
                            .map(|s| s.traversal.clone())
                            .collect::<Vec<_>>(),
                        "reference",
                    )?;
                    larc_metrics::retrieval::GroundTruth::from_match_bmp(&bytes, &q, &r)
                        .with_context(|| path.display().to_string())?
                }
            };
            let larc_metrics::retrieval::GroundTruth::Table { matches } = table else {
                bail!("{}: not a table of matches", path.display());
            };
            // Each query traversal's setting: the reference traversal its matches are on.
            let mut own: BTreeMap<String, String> = BTreeMap::new();
            for ((qt, _), refs) in &matches {
                if let Some((rt, _)) = refs.first() {
                    own.entry(qt.clone()).or_insert_with(|| rt.clone());
                }
            }
            larc_metrics::route::RouteTruth::table(own, matches)
        }
        TruthSpec::Labels => {
            bail!("route metrics need frame-aligned ground truth or a table of matches, not labels")
        }
    };
    // Both tables a batch at a time: the metrics keep counts and the multistart entropies,
    // not the rows.
    let mut acc = larc_metrics::route::RouteAccumulator::new(
        &catalog,
        &prov.traversals,
        &truth,
        scores_path.is_some(),
    );
    for batch in posteriors.by_ref() {
        for row in posteriors::from_batch(&batch?, &origin)? {
            acc.add_posterior(&row).with_context(|| origin.clone())?;
        }
    }
    if let Some(path) = scores_path {
        let mut reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
        let sorigin = reader.origin();
        for batch in reader.by_ref() {
            for row in scores::from_batch(&batch?, &sorigin)? {
                acc.add_score(&row).with_context(|| sorigin.clone())?;
            }
        }
    }
    let report = acc.finish().with_context(|| origin.clone())?;
    let metric_rows = larc_metrics::route::to_metric_rows(&report);
    Ok((report, metric_rows))
}
