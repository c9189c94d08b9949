//! `larc score`: the relevance of every location to every query (LA-R, thesis eq. 3.4), a range
//! of queries at a time ([`ScoreJob`]: the same for a whole traversal and for a shard of it), and
//! the reader of scores tables.

use crate::batches::{READ_BATCH, Rebatch};
use crate::index::{WordsInput, read_index, read_words, words_counts};
use crate::stage::{BatchStage, drive};
use std::path::Path;

use larc_schemas::location_index::LocationCatalog;
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table, TraversalCounts, words};
use larc_tfidf::{Queries, ScoreParams, TfidfIndex, Timestamps};

use larc_io::progress::Progress;
use larc_io::tables::{self, Input, TableReader, WrittenTable};

use crate::{Error, Result};

/// Scores every query of a words table against the index (thesis eq. 3.4).
pub fn score(
    index_path: &Input,
    words_path: &Input,
    out: &Path,
    params: &ScoreParams,
    timestamps: Option<&Timestamps>,
    exclude_recent: u32,
    progress: &Progress,
) -> Result<WrittenTable> {
    let job = ScoreJob::open(index_path, words_path, params, timestamps, exclude_recent)?;
    progress.start("score", job.queries.len() as u64);
    let mut writer = tables::TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> Result<()> {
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
        index_path: &Input,
        words_path: &Input,
        params: &ScoreParams,
        timestamps: Option<&Timestamps>,
        exclude_recent: u32,
    ) -> Result<ScoreJob> {
        params.validate()?;
        let (index_provenance, index) = read_index(&index_path.path)?;
        let queries = read_queries(&index, words_path, timestamps, params)?;
        let inputs = [
            (index_path.name.clone(), index_path.hash()?),
            (words_path.name.clone(), words_path.hash()?),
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

    /// Scores the queries of `range` a piece at a time ([`ScoreJob::pieces`], through the
    /// one loop, [`drive`]), handing each piece's rows (in query order, ranked) and its number
    /// of queries to `sink`.
    pub fn score(
        &self,
        range: std::ops::Range<usize>,
        mut sink: impl FnMut(Vec<ScoreRow>, u64) -> Result<()>,
    ) -> Result<()> {
        let mut stage = TfidfScoreStage {
            job: self,
            catalog: self.index.catalog(),
        };
        drive(
            self.pieces(range).map(Ok),
            &mut stage,
            &Progress::hidden(),
            |piece, scored| sink(scored, piece.len() as u64),
        )
    }

    /// The queries of `range` in pieces sized for the worst case, every location scored for
    /// every query (dense scores on a large map), so that the rows in memory never exceed
    /// [`SCORE_ROWS`]. A shard's pieces are the whole traversal's from its start on.
    pub fn pieces(
        &self,
        range: std::ops::Range<usize>,
    ) -> impl Iterator<Item = std::ops::Range<usize>> + use<> {
        let most_rows = match self.params.top_k {
            k if k == 0 || self.exclude_recent > 0 => self.index.catalog().len(),
            k => self.index.catalog().len().min(k as usize),
        };
        let take = (SCORE_ROWS / most_rows.max(1)).clamp(1, SCORE_QUERIES);
        let end = range.end.min(self.queries.len());
        (range.start..end)
            .step_by(take)
            .map(move |start| start..(start + take).min(end))
    }

    /// The provenance of the scores table.
    pub fn provenance(&self) -> Result<Provenance> {
        let [index, words] = &self.inputs;
        scores_provenance(
            &self.params,
            self.exclude_recent,
            (index, &self.index_provenance, &self.index.catalog()),
            (
                words,
                self.queries.counts(),
                self.queries.catalog().as_ref(),
            ),
        )
    }
}

/// The TF-IDF score stage: a piece of the queries (a range of them) scored against the index
/// (thesis eq. 3.4), ranked, with loop closure's recent locations dropped when asked.
struct TfidfScoreStage<'j> {
    job: &'j ScoreJob,
    /// The index's locations, for loop closure.
    catalog: LocationCatalog,
}

impl BatchStage for TfidfScoreStage<'_> {
    type In = std::ops::Range<usize>;
    type Out = Vec<ScoreRow>;
    fn process(&mut self, piece: &Self::In, _: &Progress) -> Result<Vec<ScoreRow>> {
        let job = self.job;
        let (index, params) = (&job.index, &job.params);
        if job.exclude_recent == 0 {
            return index
                .score_range(&job.queries, params, piece.clone())
                .map_err(Error::Scoring);
        }
        // With loop closure every location is scored first, so that dropping recent ones
        // cannot leave fewer than K.
        let all = ScoreParams {
            top_k: 0,
            ..params.clone()
        };
        Ok(larc_tfidf::exclude_recent(
            index
                .score_range(&job.queries, &all, piece.clone())
                .map_err(Error::Scoring)?,
            &self.catalog,
            job.exclude_recent,
            params.top_k,
        ))
    }
}

/// Queries scored together, at most.
const SCORE_QUERIES: usize = 4096;

/// Score rows at most per range of queries scored together (about 50 MB of rows).
const SCORE_ROWS: usize = 1 << 19;

/// The queries of a words table read a batch at a time (the word rows are not held at once).
fn read_queries(
    index: &TfidfIndex,
    words_path: &Input,
    timestamps: Option<&Timestamps>,
    params: &ScoreParams,
) -> Result<Queries> {
    let Some((counts, _)) = words_counts(std::slice::from_ref(words_path))? else {
        let WordsInput { rows, counts, .. } = read_words(std::slice::from_ref(words_path))?;
        return Queries::build(index, &rows, &counts, timestamps, params)
            .map_err(Error::GroupQueries);
    };
    let mut builder = larc_tfidf::QueriesBuilder::new(index, &counts, timestamps, params)
        .map_err(Error::GroupQueries)?;
    let mut reader = TableReader::open_with_batch_size(&words_path.path, Table::Words, READ_BATCH)?;
    let origin = reader.origin();
    let shape = words::VocabularyShape::from_provenance(&reader.provenance_or_default(), &origin)?;
    for batch in reader.by_ref() {
        let rows = words::from_batch(&batch?, &origin)?;
        if let Some(shape) = &shape {
            shape.check(&rows, &origin)?;
        }
        builder.add(&rows).map_err(Error::GroupQueries)?;
    }
    builder.finish().map_err(Error::GroupQueries)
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
pub fn read_scores(path: &Path) -> Result<ScoresTable> {
    let (mut table, mut reader) = open_scores(path)?;
    table.rows = reader.read_rows(scores::from_batch)?;
    Ok(table)
}

/// Opens a scores table: its catalogues (with no rows yet) and the reader of its rows.
pub(crate) fn open_scores(path: &Path) -> Result<(ScoresTable, TableReader)> {
    let origin = path.display().to_string();
    let reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
    let provenance = reader.provenance_or_default();
    let locations = match provenance.extra.get("locations") {
        Some(text) => LocationCatalog::from_json(text, &origin)?,
        None => return Err(Error::ScoresWithoutLocations { origin }),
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

/// The provenance of a scores table: the parameters, the index it scored against (name,
/// content hash, provenance, catalogue) and the words it scored (name, hash, the query frame
/// counts and, for group queries, their catalogue). Every writer of scores (the local stage, a
/// merge of shards, a Zenoh node) uses it, so their tables are the same bytes.
pub fn scores_provenance(
    params: &ScoreParams,
    exclude_recent: u32,
    (index, index_provenance, catalog): (&(String, String), &Provenance, &LocationCatalog),
    (words, queries, query_groups): (
        &(String, String),
        &TraversalCounts,
        Option<&LocationCatalog>,
    ),
) -> Result<Provenance> {
    let mut prov = Provenance::new(Table::Scores, "score", serde_json::to_value(params)?)
        .with_input(index.0.clone(), index.1.clone())
        .with_traversals(queries.clone())
        .with_extra("locations", catalog.to_json())
        .with_extra("norm", params.norm.name())
        .with_extra("exclude_recent", exclude_recent.to_string())
        .with_extra(
            "reference",
            serde_json::to_string(&index_provenance.traversals.keys().collect::<Vec<_>>())?,
        );
    if let Some(q) = query_groups {
        prov = prov.with_extra("queries", q.to_json());
    }
    Ok(prov.with_input(words.0.clone(), words.1.clone()))
}

/// Image queries of words that come grouped by frame (a Zenoh node's message), scored against
/// the index as the score stage scores them: the words mapped onto terms by
/// [`larc_tfidf::TermMap`], each frame's rows best first, and loop-closure exclusion as
/// [`ScoreJob::score`] applies it.
pub fn score_frames(
    index: &TfidfIndex,
    words: &[words::WordRow],
    params: &ScoreParams,
    exclude_recent: u32,
) -> Result<Vec<ScoreRow>> {
    params.validate()?;
    let top_k = if exclude_recent > 0 { 0 } else { params.top_k };
    let mut scorer = larc_tfidf::Scorer::new(index, params.norm, top_k);
    let map = larc_tfidf::TermMap::new(index);
    let catalog = index.catalog();
    let mut out = Vec::new();
    for frame in words.chunk_by(|a, b| a.traversal == b.traversal && a.frame_index == b.frame_index)
    {
        let (t, f) = (&frame[0].traversal, frame[0].frame_index);
        out.extend(larc_tfidf::score_rows(
            &catalog,
            t,
            f,
            scorer.score_words(frame, &map),
        ));
    }
    if exclude_recent > 0 {
        out = larc_tfidf::exclude_recent(out, &catalog, exclude_recent, params.top_k);
    }
    Ok(out)
}
