//! `larc index`: the TF-IDF location index of reference words (LA-R, thesis eq. 3.1–3.3), built
//! from words tables read a batch at a time, and the readers of words and frame timestamps the
//! index and the scores need.
//!
//! The location catalogue (which frames each location covers) travels from the index to the
//! scores and on to the posteriors as `larc.locations`, and the query frame counts as
//! `larc.traversals`, so metrics and filters know every location and every query, including
//! those that no score row mentions.

use crate::batches::{READ_BATCH, WRITE_BATCH};
use std::path::{Path, PathBuf};

use larc_schemas::location_index::{self};
use larc_schemas::{Provenance, Table, TraversalCounts, frames, words};
use larc_tfidf::{IndexParams, TfidfIndex, Timestamps};

use larc_io::progress::Progress;
use larc_io::tables::{self, Input, TableReader, WrittenTable};

use crate::{Error, Result};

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
pub fn read_words(tables_given: &[Input]) -> Result<WordsInput> {
    let mut rows = Vec::new();
    let mut counts = TraversalCounts::new();
    let mut inputs = Vec::new();
    for input in tables_given {
        let p = &input.path;
        let (prov, mut r) = tables::read_rows(p, Table::Words, words::from_batch)?;
        if let Some(shape) =
            words::VocabularyShape::from_provenance(&prov, &p.display().to_string())?
        {
            shape.check(&r, &p.display().to_string())?;
        }
        for (t, n) in &prov.traversals {
            if counts.insert(t.clone(), *n).is_some() {
                return Err(Error::TraversalTwice {
                    path: p.clone(),
                    traversal: t.clone(),
                });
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
        inputs.push((input.name.clone(), tables::hash_file(p)?));
    }
    Ok(WordsInput {
        rows,
        counts,
        inputs,
    })
}

/// Frame timestamps from frames tables, for time-window groupings. Reads only the columns it
/// needs would be nicer; frames tables are read whole here, batch by batch.
pub fn read_timestamps(frames_paths: &[PathBuf]) -> Result<Timestamps> {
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
    words_paths: &[Input],
    out: &Path,
    params: &IndexParams,
    timestamps: Option<&Timestamps>,
    progress: &Progress,
) -> Result<WrittenTable> {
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

/// (path, content identity) of input tables, for provenance.
type Inputs = Vec<(String, String)>;

/// The frame counts and identities of words tables, from their provenance, checked as
/// [`read_words`] checks them; `None` when some table has no frame counts (written by another
/// tool), whose counts then come from its rows.
pub(crate) fn words_counts(tables_given: &[Input]) -> Result<Option<(TraversalCounts, Inputs)>> {
    let mut counts = TraversalCounts::new();
    let mut inputs = Vec::new();
    for input in tables_given {
        let p = &input.path;
        let reader = TableReader::open(p, Table::Words)?;
        let prov = reader.provenance_or_default();
        if prov.traversals.is_empty() {
            return Ok(None);
        }
        for (t, n) in &prov.traversals {
            if counts.insert(t.clone(), *n).is_some() {
                return Err(Error::TraversalTwice {
                    path: p.clone(),
                    traversal: t.clone(),
                });
            }
        }
        inputs.push((input.name.clone(), tables::hash_file(p)?));
    }
    Ok(Some((counts, inputs)))
}

/// The index of words tables read a batch at a time: memory holds the index's term counts,
/// not the word rows (100,000 frames of 60 words are about 1 GB of rows).
fn build_index_streaming(
    words_paths: &[Input],
    timestamps: Option<&Timestamps>,
    params: &IndexParams,
    progress: &Progress,
) -> Result<(TfidfIndex, TraversalCounts, Inputs)> {
    let Some((counts, inputs)) = words_counts(words_paths)? else {
        let WordsInput {
            rows,
            counts,
            inputs,
        } = read_words(words_paths)?;
        progress.start("index", counts.values().map(|&n| u64::from(n)).sum());
        let index =
            TfidfIndex::build(&rows, &counts, timestamps, params).map_err(Error::BuildIndex)?;
        return Ok((index, counts, inputs));
    };
    let mut builder =
        larc_tfidf::IndexBuilder::new(&counts, timestamps, params).map_err(Error::BuildIndex)?;
    let total: u64 = words_paths
        .iter()
        .map(|p| tables::peek(&p.path).map(|(_, rows, _)| rows).unwrap_or(0))
        .sum();
    progress.start("index", total);
    for p in words_paths {
        let mut reader = TableReader::open_with_batch_size(&p.path, Table::Words, READ_BATCH)?;
        let origin = reader.origin();
        let shape =
            words::VocabularyShape::from_provenance(&reader.provenance_or_default(), &origin)?;
        for batch in reader.by_ref() {
            let rows = words::from_batch(&batch?, &origin)?;
            if let Some(shape) = &shape {
                shape.check(&rows, &origin)?;
            }
            builder.add(&rows).map_err(Error::BuildIndex)?;
            progress.inc(rows.len() as u64);
        }
    }
    let index = builder.finish().map_err(Error::BuildIndex)?;
    Ok((index, counts, inputs))
}

/// Reads a location index table back.
pub fn read_index(path: &Path) -> Result<(Provenance, TfidfIndex)> {
    let origin = path.display().to_string();
    let (prov, rows) = tables::read_rows(path, Table::LocationIndex, location_index::from_batch)?;
    let Some(channels): Option<Vec<String>> = prov.extra_json("channels", &origin)? else {
        return Err(Error::IndexWithoutChannels { origin });
    };
    let levels: Vec<u8> = prov.extra_json("levels", &origin)?.unwrap_or_default();
    let index = TfidfIndex::from_rows(&rows, &channels, &levels)
        .map_err(|source| Error::NotIndex { origin, source })?;
    Ok((prov, index))
}
