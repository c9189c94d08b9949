//! `larc score`: the relevance of every location to every query (LA-R, thesis eq. 3.4), a range
//! of queries at a time ([`ScoreJob`]: the same for a whole traversal and for a shard of it), and
//! the reader of scores tables.

use crate::batches::{READ_BATCH, Rebatch};
use crate::index::{WordsInput, read_index, read_words, words_counts};
use std::path::Path;

use anyhow::{Context, bail};
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table, words};
use larc_tfidf::{Queries, ScoreParams, TfidfIndex, Timestamps};

use larc_io::progress::Progress;
use larc_io::tables::{self, TableReader, WrittenTable};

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
pub(crate) fn open_scores(path: &Path) -> anyhow::Result<(ScoresTable, TableReader)> {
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
