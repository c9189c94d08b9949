//! `larc vocabulary train` and `larc vocabulary assign`: descriptors tables into a vocabulary
//! and into words, streaming where the computation allows.
//!
//! Training needs every descriptor of a channel at once; they are read into one flat `n × dim`
//! matrix per channel (no per-row allocation), so memory is the descriptor data plus the tree.
//! Assignment streams: one record batch of descriptors in, one batch of words out.

use std::collections::BTreeMap;
use std::path::Path;

use larc_clustering::{ChannelVocabulary, Method, Params, Vocabulary};
use larc_schemas::columns::{Columns, list_range};
use larc_schemas::{Provenance, Table, descriptors, vocabulary, words};

use larc_io::progress::Progress;
use larc_io::tables::{self, Input, TableReader, TableWriter, WrittenTable};

use crate::stage::{BatchStage, StageId, drive, row_batches};
use crate::{Error, Result};

/// One channel's descriptors as a flat matrix.
struct Matrix {
    dim: usize,
    data: Vec<f32>,
    rows: usize,
}

/// Reads every descriptor of the tables into one flat matrix per channel.
fn read_matrices(paths: &[Input]) -> Result<BTreeMap<String, Matrix>> {
    let mut out: BTreeMap<String, Matrix> = BTreeMap::new();
    for path in paths {
        read_into(&path.path, &mut out)?;
    }
    Ok(out)
}

fn read_into(path: &Path, out: &mut BTreeMap<String, Matrix>) -> Result<()> {
    let mut reader = TableReader::open(path, Table::Descriptors)?;
    let origin = reader.origin();
    for batch in reader.by_ref() {
        let batch = batch?;
        let c = Columns::new(&batch, Table::Descriptors, &origin);
        let channel = c.utf8("channel")?;
        let (offsets, values) = c.list_f32("values")?;
        for i in 0..c.len() {
            let v = &values[list_range(offsets, i)];
            let name = channel.value(i);
            let m = match out.get_mut(name) {
                Some(m) => m,
                None => out.entry(name.to_owned()).or_insert(Matrix {
                    dim: v.len(),
                    data: Vec::new(),
                    rows: 0,
                }),
            };
            if v.len() != m.dim {
                return Err(Error::DescriptorLength {
                    origin: origin.clone(),
                    row: i,
                    channel: name.to_owned(),
                    found: v.len(),
                    expected: m.dim,
                });
            }
            if let Some(&bad) = v.iter().find(|x| !x.is_finite()) {
                return Err(Error::DescriptorNotFinite {
                    origin: origin.clone(),
                    channel: name.to_owned(),
                    value: bad,
                });
            }
            m.data.extend_from_slice(v);
            m.rows += 1;
        }
    }
    Ok(())
}

/// Trains a vocabulary from a descriptors table and writes it.
pub fn train(
    descriptors: &Input,
    out: &Path,
    params: &Params,
    progress: &Progress,
) -> Result<WrittenTable> {
    train_many(std::slice::from_ref(descriptors), out, params, progress)
}

/// Trains a vocabulary from the descriptors of several tables (several training traversals).
pub fn train_many(
    descriptors: &[Input],
    out: &Path,
    params: &Params,
    progress: &Progress,
) -> Result<WrittenTable> {
    params.validate()?;
    let matrices = read_matrices(descriptors)?;
    let total: u64 =
        matrices.values().map(|m| m.rows as u64).sum::<u64>() * u64::from(params.depth);
    progress.start("vocabulary", total);
    let mut offset = 0u64;
    let mut channels: Vec<ChannelVocabulary> = Vec::new();
    for (name, m) in &matrices {
        let base = offset;
        let callback = |p: larc_clustering::Progress<'_>| progress.advance_to(base + p.done, total);
        let v = larc_clustering::train_channel(name, &m.data, m.dim, params, &callback).map_err(
            |source| Error::TrainChannel {
                channel: name.clone(),
                descriptors: m.rows,
                values: m.dim,
                source,
            },
        )?;
        offset += m.rows as u64 * u64::from(params.depth);
        channels.push(v);
    }
    let vocab = if channels.is_empty() {
        // Blank or tiny frames where the detector found no keypoint: a vocabulary of no words,
        // so that the run goes on and says so (the words score every location alike; fused,
        // they are weighed out; alone, the metrics flag the tie-break) instead of failing.
        progress.note(&format!(
            "{}: no descriptors to train a vocabulary on (the detector found no keypoint in the training frames): the vocabulary has no words, so every location scores alike by its words",
            descriptors
                .iter()
                .map(|d| d.path.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ));
        Vocabulary::empty(params.method, params.k)
    } else {
        Vocabulary::from_channels(channels)?
    };
    progress.finish();
    let mut prov = Provenance::new(
        Table::Vocabulary,
        "vocabulary",
        serde_json::to_value(params)?,
    );
    for d in descriptors {
        prov = prov.with_input(&d.name, d.hash()?);
    }
    let prov = prov
        .with_extra("method", params.method.as_str())
        .with_extra("k", params.k.to_string())
        .with_extra("depth", params.depth.to_string())
        .with_extra("seed", params.seed.to_string());
    Ok(tables::write_table(
        out,
        &prov,
        &[vocabulary::to_batch(&vocab.to_rows())?],
    )?)
}

/// Reads a vocabulary table back into a [`Vocabulary`].
pub fn read_vocabulary(path: &Path) -> Result<(Provenance, Vocabulary)> {
    let origin = path.display().to_string();
    let (prov, rows) = tables::read_rows(path, Table::Vocabulary, vocabulary::from_batch)?;
    let method: Method = prov
        .extra
        .get("method")
        .map(|m| m.parse())
        .transpose()
        .map_err(|problem| Error::VocabularyMethod {
            origin: origin.clone(),
            problem,
        })?
        .unwrap_or(Method::Tree);
    let k: u32 = match prov.extra.get("k") {
        Some(k) => k.parse().map_err(|source| Error::VocabularyK {
            origin: origin.clone(),
            k: k.clone(),
            source,
        })?,
        None => return Err(Error::VocabularyWithoutK { origin }),
    };
    let vocab = Vocabulary::from_rows(&rows, method, k)
        .map_err(|source| Error::NotVocabulary { origin, source })?;
    Ok((prov, vocab))
}

/// Assigns every descriptor of a table to its label path and writes the words table.
pub fn assign(
    vocabulary: &Input,
    descriptors_table: &Input,
    out: &Path,
    progress: &Progress,
) -> Result<WrittenTable> {
    let (vprov, vocab) = read_vocabulary(&vocabulary.path)?;
    let vocab_hash = vocabulary.hash()?;
    let desc_hash = descriptors_table.hash()?;
    let reader = TableReader::open_with_batch_size(
        &descriptors_table.path,
        Table::Descriptors,
        StageId::Words.batch_rows(),
    )?;
    let dprov = reader.provenance_or_default();
    progress.start("words", reader.rows);
    let mut writer = TableWriter::create(out, Table::Words)?;
    let mut stage = WordsStage::new(
        &vocab,
        format!(
            "{}: applying the vocabulary {}",
            reader.origin(),
            vocabulary.path.display()
        ),
    );
    let batches = row_batches(reader, descriptors::from_batch);
    drive(batches, &mut stage, progress, |rows, words| {
        writer.write(&words::to_batch(&words)?)?;
        progress.inc(rows.len() as u64);
        Ok(())
    })?;
    progress.finish();
    let prov = words_provenance(
        &vocab,
        &vprov,
        (&vocabulary.name, &vocab_hash),
        (&descriptors_table.name, &desc_hash),
        dprov.traversals,
    )?;
    Ok(writer.finish(&prov)?)
}

/// The words stage: each descriptor's word ([`words_batch`]).
pub struct WordsStage<'v> {
    vocab: &'v Vocabulary,
    /// What is being assigned, for errors.
    origin: String,
}

impl<'v> WordsStage<'v> {
    pub fn new(vocab: &'v Vocabulary, origin: String) -> WordsStage<'v> {
        WordsStage { vocab, origin }
    }
}

impl BatchStage for WordsStage<'_> {
    type In = Vec<descriptors::DescriptorRow>;
    type Out = Vec<words::WordRow>;
    fn process(
        &mut self,
        rows: &Vec<descriptors::DescriptorRow>,
        _: &Progress,
    ) -> Result<Self::Out> {
        self.vocab.assign(rows).map_err(|source| Error::Assign {
            origin: self.origin.clone(),
            source,
        })
    }
}

/// The words stage's work on one batch of descriptors (a [`crate::batches::DESCRIPTOR_BATCH`]
/// of a descriptors table, or a message of them): each descriptor's word, in order.
pub fn words_batch(
    vocab: &Vocabulary,
    descriptors: &[descriptors::DescriptorRow],
) -> Result<Vec<words::WordRow>> {
    Ok(vocab.assign(descriptors)?)
}

/// The provenance of a words table. Every writer of words (local, distributed, node) uses it,
/// so that their tables are byte-identical.
pub fn words_provenance(
    vocab: &Vocabulary,
    vocabulary_provenance: &Provenance,
    (vocabulary_name, vocabulary_hash): (&str, &str),
    (descriptors_name, descriptors_hash): (&str, &str),
    traversals: larc_schemas::TraversalCounts,
) -> Result<Provenance> {
    let channels: Vec<&str> = vocab.channels().iter().map(|c| c.channel()).collect();
    Ok(
        Provenance::new(Table::Words, "words", serde_json::json!({}))
            .with_input(vocabulary_name, vocabulary_hash)
            .with_input(descriptors_name, descriptors_hash)
            .with_traversals(traversals)
            .with_extra("method", vocab.method().as_str())
            .with_extra("k", vocab.k().to_string())
            .with_extra("depth", vocab.depth().to_string())
            .with_extra("channels", serde_json::to_string(&channels)?)
            .with_extra(
                "vocabulary_seed",
                vocabulary_provenance
                    .extra
                    .get("seed")
                    .cloned()
                    .unwrap_or_default(),
            ),
    )
}
