//! The stages of larc: the one list of them, each with what it is called, what it reads and
//! writes, which section of a pipeline file sets it, and how it is batched. The planner, the
//! engines, `larc stage`, the Zenoh nodes and the report name a stage by a [`StageId`], never
//! by a string of their own.
//!
//! The stages follow the thesis: decode, the DoG keypoints and histograms around them (§2), the
//! vocabulary and words (§3.1), the TF-IDF index and relevance scores (LA-R, eq. 3.1–3.4), the
//! whole-image channels beside them, the HMM filter (LA-RC, eq. 4.1), the kidnapping experiment
//! (§3.2) and the metrics.

use arrow_array::RecordBatch;
use larc_io::progress::Progress;
use larc_io::tables::TableReader;
use larc_schemas::Table;
use serde::{Deserialize, Serialize};

use crate::Result;
use crate::batches::{DESCRIPTOR_BATCH, FRAME_BATCH, READ_BATCH};

/// A stage's work on one batch: what every engine runs. The local stage, a Ray shard (a row
/// range of the same table) and a Zenoh node (a message) hand it the same batches, so they
/// write the same bytes; what it noticed stays in the stage value, for its provenance.
pub trait BatchStage {
    /// One batch of what it reads (frames, descriptors, …).
    type In;
    /// The rows it makes of that batch, written as one batch.
    type Out;
    fn process(&mut self, batch: &Self::In, progress: &Progress) -> Result<Self::Out>;
}

/// The one loop: every batch of `source` through `stage`, each result to `sink` with the batch
/// it came from. Engines differ only in their source (a table, a row range of it, messages)
/// and their sink (a table writer, a shard file, a publisher).
pub fn drive<S: BatchStage>(
    source: impl IntoIterator<Item = Result<S::In>>,
    stage: &mut S,
    progress: &Progress,
    mut sink: impl FnMut(&S::In, S::Out) -> Result<()>,
) -> Result<()> {
    for batch in source {
        let batch = batch?;
        let out = stage.process(&batch, progress)?;
        sink(&batch, out)?;
    }
    Ok(())
}

/// The record batches of `reader` (a whole table or a row range of it) as typed rows, by the
/// schema's `from_batch`: the source of every table-reading engine.
pub fn row_batches<T>(
    mut reader: TableReader,
    from_batch: fn(&RecordBatch, &str) -> larc_schemas::Result<Vec<T>>,
) -> impl Iterator<Item = Result<Vec<T>>> {
    let origin = reader.origin();
    std::iter::from_fn(move || reader.next().map(|b| Ok(from_batch(&b?, &origin)?)))
}

/// A stage of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StageId {
    /// Recordings and image folders into `frames`.
    Decode,
    /// DoG keypoints of each frame.
    Keypoints,
    /// Colour, edge and texture histograms around each keypoint.
    Histograms,
    /// The visual vocabulary, trained on the vocabulary traversals' descriptors.
    Vocabulary,
    /// Each descriptor's word.
    Words,
    /// The TF-IDF location index of the map.
    Index,
    /// A whole-image channel's descriptors (shift-HOG, regional, thumbnail).
    Global,
    /// Scores of every query against the map: TF-IDF relevance (LA-R), a whole-image
    /// channel's, or their fusion.
    Scores,
    /// The filtered estimates along a route (LA-RC), or SeqSLAM's sequence search.
    Posteriors,
    /// The ground truth of a query traversal resolved against the map: each query's true
    /// locations, what the metrics and the report count against.
    Truth,
    /// The thesis' kidnapping experiment.
    Kidnap,
    /// Recall@K, ROC/PR AUC, per-step accuracy, entropy of everything.
    Metrics,
}

/// A name that is no stage's.
#[derive(Debug, thiserror::Error)]
#[error("unknown stage `{name}`; stages: {}", StageId::names().join(", "))]
pub struct UnknownStage {
    pub name: String,
}

impl StageId {
    /// Every stage, in pipeline order.
    pub const ALL: [StageId; 12] = [
        StageId::Decode,
        StageId::Keypoints,
        StageId::Histograms,
        StageId::Vocabulary,
        StageId::Words,
        StageId::Index,
        StageId::Global,
        StageId::Scores,
        StageId::Posteriors,
        StageId::Truth,
        StageId::Kidnap,
        StageId::Metrics,
    ];

    /// Its name: in the manifest, `larc stage NAME`, `larc node NAME` and provenance.
    pub fn name(self) -> &'static str {
        match self {
            StageId::Decode => "decode",
            StageId::Keypoints => "keypoints",
            StageId::Histograms => "histograms",
            StageId::Vocabulary => "vocabulary",
            StageId::Words => "words",
            StageId::Index => "index",
            StageId::Global => "global",
            StageId::Scores => "scores",
            StageId::Posteriors => "posteriors",
            StageId::Truth => "truth",
            StageId::Kidnap => "kidnap",
            StageId::Metrics => "metrics",
        }
    }

    /// The other names people use for it: its table's, its command's, its method's.
    pub fn aliases(self) -> &'static [&'static str] {
        match self {
            StageId::Decode => &["frames"],
            StageId::Histograms => &["descriptors"],
            StageId::Words => &["assign"],
            StageId::Index => &["location_index", "tfidf"],
            StageId::Scores => &["score"],
            StageId::Posteriors => &["filter", "hmm"],
            StageId::Truth => &["ground_truth"],
            StageId::Keypoints
            | StageId::Vocabulary
            | StageId::Global
            | StageId::Kidnap
            | StageId::Metrics => &[],
        }
    }

    /// The stage a name or alias means.
    pub fn parse(name: &str) -> std::result::Result<StageId, UnknownStage> {
        StageId::ALL
            .into_iter()
            .find(|s| s.name() == name || s.aliases().contains(&name))
            .ok_or_else(|| UnknownStage {
                name: name.to_owned(),
            })
    }

    /// Every stage's name, in pipeline order.
    pub fn names() -> Vec<&'static str> {
        StageId::ALL.into_iter().map(StageId::name).collect()
    }

    /// The tables it reads (besides parameters and files outside the run).
    pub fn inputs(self) -> &'static [Table] {
        match self {
            StageId::Decode => &[],
            StageId::Keypoints | StageId::Global => &[Table::Frames],
            StageId::Histograms => &[Table::Frames, Table::Keypoints],
            StageId::Vocabulary => &[Table::Descriptors],
            StageId::Words => &[Table::Vocabulary, Table::Descriptors],
            StageId::Index => &[Table::Words],
            StageId::Scores => &[Table::LocationIndex, Table::Words, Table::Descriptors],
            StageId::Posteriors | StageId::Truth => &[Table::Scores],
            StageId::Kidnap => &[Table::Frames, Table::Words],
            StageId::Metrics => &[Table::Scores, Table::Posteriors, Table::Truth],
        }
    }

    /// The table it writes.
    pub fn output(self) -> Table {
        match self {
            StageId::Decode => Table::Frames,
            StageId::Keypoints => Table::Keypoints,
            StageId::Histograms | StageId::Global => Table::Descriptors,
            StageId::Vocabulary => Table::Vocabulary,
            StageId::Words => Table::Words,
            StageId::Index => Table::LocationIndex,
            StageId::Scores => Table::Scores,
            StageId::Posteriors => Table::Posteriors,
            StageId::Truth => Table::Truth,
            StageId::Kidnap | StageId::Metrics => Table::Metrics,
        }
    }

    /// The section of a pipeline file that sets it.
    pub fn section(self) -> &'static str {
        match self {
            StageId::Decode => "decode",
            StageId::Keypoints => "keypoints",
            StageId::Histograms => "histograms",
            StageId::Vocabulary | StageId::Words => "vocabulary",
            StageId::Index | StageId::Scores => "tfidf",
            StageId::Global => "global",
            StageId::Posteriors => "hmm",
            StageId::Truth => "ground_truth",
            StageId::Kidnap => "kidnap",
            StageId::Metrics => "metrics",
        }
    }

    /// Rows of its input per batch. For the stages that stream, the batches decide the
    /// table's bytes: the local stage, a Ray shard (whole batches of them) and a Zenoh node cut
    /// them alike, each by this number. The others read their inputs in pieces of this size.
    pub fn batch_rows(self) -> usize {
        match self {
            StageId::Keypoints | StageId::Histograms | StageId::Global => FRAME_BATCH,
            StageId::Words => DESCRIPTOR_BATCH,
            StageId::Decode
            | StageId::Vocabulary
            | StageId::Index
            | StageId::Scores
            | StageId::Posteriors
            | StageId::Truth
            | StageId::Kidnap
            | StageId::Metrics => READ_BATCH,
        }
    }

    /// Whether it runs as a streaming Zenoh node (`larc node NAME`): a stage whose work is a
    /// traversal at a time, a message at a time.
    pub fn streams(self) -> bool {
        matches!(
            self,
            StageId::Decode
                | StageId::Keypoints
                | StageId::Histograms
                | StageId::Global
                | StageId::Words
                | StageId::Scores
                | StageId::Posteriors
        )
    }

    /// The tables a streaming stage takes a traversal at a time (a node's subscriptions); its
    /// other inputs are the map's (the vocabulary, the location index), given whole. Empty for
    /// decode (its input is recordings) and for the stages that do not stream.
    pub fn stream_inputs(self) -> &'static [Table] {
        match self {
            StageId::Keypoints | StageId::Global => &[Table::Frames],
            StageId::Histograms => &[Table::Frames, Table::Keypoints],
            StageId::Words => &[Table::Descriptors],
            StageId::Scores => &[Table::Words],
            StageId::Posteriors => &[Table::Scores],
            StageId::Decode
            | StageId::Vocabulary
            | StageId::Index
            | StageId::Truth
            | StageId::Kidnap
            | StageId::Metrics => &[],
        }
    }
}

impl std::fmt::Display for StageId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for StageId {
    type Err = UnknownStage;
    fn from_str(s: &str) -> std::result::Result<StageId, UnknownStage> {
        StageId::parse(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_and_alias_means_one_stage() {
        let mut seen = std::collections::BTreeMap::new();
        for s in StageId::ALL {
            for n in std::iter::once(s.name()).chain(s.aliases().iter().copied()) {
                assert_eq!(seen.insert(n, s), None, "`{n}` names two stages");
                assert_eq!(StageId::parse(n).unwrap(), s);
            }
            // The name is what serde writes, so the manifest and the list agree.
            assert_eq!(serde_json::to_value(s).unwrap(), s.name());
        }
        let err = StageId::parse("nightvision").unwrap_err().to_string();
        assert!(
            err.contains("`nightvision`") && err.contains("decode, keypoints"),
            "{err}"
        );
    }

    /// A stage that doubles every score and counts its batches.
    struct Doubling {
        batches: usize,
    }

    impl BatchStage for Doubling {
        type In = Vec<larc_schemas::scores::ScoreRow>;
        type Out = Vec<f64>;
        fn process(&mut self, batch: &Self::In, _: &Progress) -> Result<Vec<f64>> {
            self.batches += 1;
            Ok(batch.iter().map(|r| 2.0 * r.score).collect())
        }
    }

    fn score(query: u32, score: f64) -> larc_schemas::scores::ScoreRow {
        larc_schemas::scores::ScoreRow {
            query_traversal: "q".into(),
            query,
            location: 0,
            location_traversal: "m".into(),
            location_frame: 0,
            score,
            rank: 1,
        }
    }

    #[test]
    fn drive_runs_every_batch_of_a_table_row_range_in_order_and_stops_at_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scores.parquet");
        let rows: Vec<_> = (0..10).map(|i| score(i, f64::from(i))).collect();
        let prov = larc_schemas::Provenance::new(Table::Scores, "test", serde_json::json!({}));
        larc_io::tables::write_table(
            &path,
            &prov,
            &[larc_schemas::scores::to_batch(&rows).unwrap()],
        )
        .unwrap();
        // Rows 3..9 in batches of 4: two batches, the second short.
        let reader = TableReader::open_rows(&path, Table::Scores, 4, 3..9).unwrap();
        let mut stage = Doubling { batches: 0 };
        let mut seen = Vec::new();
        let progress = Progress::hidden();
        drive(
            row_batches(reader, larc_schemas::scores::from_batch),
            &mut stage,
            &progress,
            |batch, doubled| {
                assert_eq!(batch.len(), doubled.len());
                seen.extend(doubled);
                Ok(())
            },
        )
        .unwrap();
        assert_eq!(stage.batches, 2);
        assert_eq!(seen, [6.0, 8.0, 10.0, 12.0, 14.0, 16.0]);
        // A source that fails ends the loop with its error; nothing after it is processed.
        let source = vec![
            Ok(vec![score(0, 1.0)]),
            Err(crate::Error::Io(std::io::Error::other(
                "message 2 is not a scores batch",
            ))),
            Ok(vec![score(2, 3.0)]),
        ];
        let mut stage = Doubling { batches: 0 };
        let err = drive(source, &mut stage, &progress, |_, _| Ok(())).unwrap_err();
        assert!(err.to_string().contains("message 2"), "{err}");
        assert_eq!(stage.batches, 1);
    }

    #[test]
    fn a_node_subscribes_to_inputs_of_its_stage() {
        for s in StageId::ALL {
            assert!(
                s.stream_inputs().iter().all(|t| s.inputs().contains(t)),
                "{s}"
            );
            assert!(s.streams() || s.stream_inputs().is_empty(), "{s}");
        }
    }

    #[test]
    fn a_stage_reads_only_what_earlier_stages_write() {
        for (i, s) in StageId::ALL.into_iter().enumerate() {
            for t in s.inputs() {
                assert!(
                    StageId::ALL[..i].iter().any(|e| e.output() == *t),
                    "{s} reads {t:?}, which no earlier stage writes"
                );
            }
        }
    }
}
