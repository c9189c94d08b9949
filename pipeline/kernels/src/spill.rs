//! Sorting on disk what the metrics need in order: the scored (query, location) pairs of a
//! scores table for its ROC, and the ROC's score groups, which the curve reads twice.
//!
//! A dense scores table has up to queries × map rows; held in memory they are what made the
//! metrics' memory grow with the number of queries. Here memory holds [`SEGMENT`] pairs; each
//! full segment is sorted and written to an unnamed temporary file (in `TMPDIR`, gone when the
//! sort is dropped or the process dies), and the segments are merged as they are read back.
//!
//! Written here rather than taken from a crate: `extsort` 0.5, the maintained one, has an
//! unconditional build dependency (`skeptic`, for its README tests) that adds a dozen crates
//! to every build of larc for 9-byte records and a merge.

use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};

use larc_metrics::retrieval::{RocGroup, ScoredPair};

use crate::{Error, Result};

/// Pairs sorted in memory at once before a segment goes to disk (16 MB of them).
pub const SEGMENT: usize = 1 << 20;

const PAIR_BYTES: usize = 9;

fn write_pair(w: &mut impl Write, p: &ScoredPair) -> std::io::Result<()> {
    w.write_all(&p.score.to_le_bytes())?;
    w.write_all(&[u8::from(p.positive)])
}

fn read_pair(r: &mut impl Read) -> std::io::Result<ScoredPair> {
    let mut b = [0u8; PAIR_BYTES];
    r.read_exact(&mut b)?;
    let mut score = [0u8; 8];
    score.copy_from_slice(&b[..8]);
    Ok(ScoredPair {
        score: f64::from_le_bytes(score),
        positive: b[8] != 0,
    })
}

/// Highest score first; ties in no particular order (the ROC counts them together).
fn descending(a: &ScoredPair, b: &ScoredPair) -> Ordering {
    b.score.total_cmp(&a.score)
}

/// Scored pairs pushed in any order, read back highest score first.
#[derive(Default)]
pub struct PairSort {
    buffer: Vec<ScoredPair>,
    segments: Vec<(File, u64)>,
}

impl PairSort {
    pub fn new() -> PairSort {
        PairSort::default()
    }

    pub fn push(&mut self, p: ScoredPair) -> Result<()> {
        self.buffer.push(p);
        if self.buffer.len() >= SEGMENT {
            self.spill()?;
        }
        Ok(())
    }

    /// Sorts the buffer and writes it as one segment.
    fn spill(&mut self) -> Result<()> {
        self.buffer.sort_unstable_by(descending);
        let file = tempfile::tempfile().map_err(Error::SortFile)?;
        let mut w = BufWriter::new(file);
        for p in &self.buffer {
            write_pair(&mut w, p).map_err(Error::SortWrite)?;
        }
        let mut file = w
            .into_inner()
            .map_err(|e| Error::SortWrite(e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(Error::Io)?;
        self.segments.push((file, self.buffer.len() as u64));
        self.buffer.clear();
        Ok(())
    }

    /// The pairs, highest score first.
    pub fn sorted(mut self) -> Result<Sorted> {
        if self.segments.is_empty() {
            self.buffer.sort_unstable_by(descending);
            return Ok(Sorted(Source::Memory(self.buffer.into_iter())));
        }
        if !self.buffer.is_empty() {
            self.spill()?;
        }
        let mut readers = Vec::with_capacity(self.segments.len());
        let mut heap = BinaryHeap::new();
        for (i, (file, n)) in self.segments.into_iter().enumerate() {
            let mut r = Segment {
                reader: BufReader::with_capacity(1 << 16, file),
                left: n,
            };
            if let Some(p) = r.next()? {
                heap.push(Head(p, i));
            }
            readers.push(r);
        }
        Ok(Sorted(Source::Merge { readers, heap }))
    }
}

struct Segment {
    reader: BufReader<File>,
    left: u64,
}

impl Segment {
    fn next(&mut self) -> Result<Option<ScoredPair>> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        Ok(Some(read_pair(&mut self.reader).map_err(Error::SortRead)?))
    }
}

/// A segment's next pair in the merge heap: the highest score on top.
struct Head(ScoredPair, usize);

impl PartialEq for Head {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Head {}
impl PartialOrd for Head {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Head {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.score.total_cmp(&other.0.score)
    }
}

/// The sorted pairs of a [`PairSort`].
pub struct Sorted(Source);

enum Source {
    Memory(std::vec::IntoIter<ScoredPair>),
    Merge {
        readers: Vec<Segment>,
        heap: BinaryHeap<Head>,
    },
}

impl Iterator for Sorted {
    type Item = Result<ScoredPair>;
    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.0 {
            Source::Memory(it) => it.next().map(Ok),
            Source::Merge { readers, heap } => {
                let Head(p, i) = heap.pop()?;
                match readers.get_mut(i).map(Segment::next) {
                    Some(Ok(Some(next))) => heap.push(Head(next, i)),
                    Some(Ok(None)) | None => {}
                    Some(Err(e)) => return Some(Err(e)),
                }
                Some(Ok(p))
            }
        }
    }
}

/// ROC groups written once and read back (the curve needs their number before it reads them).
pub struct GroupFile {
    file: BufWriter<File>,
    count: u64,
}

impl GroupFile {
    pub fn new() -> Result<GroupFile> {
        let file = tempfile::tempfile().map_err(Error::GroupsFile)?;
        Ok(GroupFile {
            file: BufWriter::new(file),
            count: 0,
        })
    }

    pub fn push(&mut self, g: RocGroup) -> Result<()> {
        let w = &mut self.file;
        w.write_all(&g.score.to_le_bytes()).map_err(Error::Io)?;
        w.write_all(&g.positives.to_le_bytes()).map_err(Error::Io)?;
        w.write_all(&g.negatives.to_le_bytes()).map_err(Error::Io)?;
        self.count += 1;
        Ok(())
    }

    /// The groups in the order they were pushed.
    pub fn read(self) -> Result<impl Iterator<Item = Result<RocGroup>>> {
        let mut file = self
            .file
            .into_inner()
            .map_err(|e| Error::GroupsWrite(e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(Error::Io)?;
        let mut r = BufReader::new(file);
        Ok((0..self.count).map(move |_| {
            let mut b = [0u8; 24];
            r.read_exact(&mut b).map_err(Error::GroupsRead)?;
            let word = |i: usize| {
                let mut w = [0u8; 8];
                w.copy_from_slice(&b[i * 8..i * 8 + 8]);
                w
            };
            Ok(RocGroup {
                score: f64::from_le_bytes(word(0)),
                positives: u64::from_le_bytes(word(1)),
                negatives: u64::from_le_bytes(word(2)),
            })
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scrambled(n: usize) -> Vec<ScoredPair> {
        (0..n)
            .map(|i| ScoredPair {
                score: ((i * 7919) % 1000) as f64 / 10.0,
                positive: i % 3 == 0,
            })
            .collect()
    }

    #[test]
    fn pairs_come_back_highest_first_from_memory_and_across_segments() {
        for n in [0, 10, SEGMENT + SEGMENT / 2] {
            let pairs = scrambled(n);
            let mut sort = PairSort::new();
            for p in &pairs {
                sort.push(*p).unwrap();
            }
            let got: Vec<ScoredPair> = sort.sorted().unwrap().map(Result::unwrap).collect();
            assert_eq!(got.len(), n);
            assert!(got.windows(2).all(|w| w[0].score >= w[1].score));
            let mut want = pairs.clone();
            want.sort_by(|a, b| descending(a, b).then(a.positive.cmp(&b.positive)));
            let mut got = got;
            got.sort_by(|a, b| descending(a, b).then(a.positive.cmp(&b.positive)));
            assert_eq!(got, want, "{n} pairs");
        }
    }

    #[test]
    fn groups_round_trip_in_order() {
        let mut groups = GroupFile::new().unwrap();
        for k in 0..5u64 {
            groups
                .push(RocGroup {
                    score: k as f64 * 0.5,
                    positives: k,
                    negatives: 10 - k,
                })
                .unwrap();
        }
        let back: Vec<RocGroup> = groups.read().unwrap().map(Result::unwrap).collect();
        assert_eq!(back.len(), 5);
        assert_eq!(back[3].positives, 3);
        assert_eq!(back[4].score, 2.0);
    }
}

#[cfg(test)]
mod metrics_on_disk {
    use larc_metrics::retrieval::{
        GroundTruth, Params, QueryUniverse, RetrievalAccumulator, evaluate_rows,
    };
    use larc_schemas::location_index::{LocationCatalog, LocationSpan};
    use larc_schemas::scores::ScoreRow;

    use super::*;

    /// The retrieval metrics of a dense scores table evaluated as `larc metrics` does (one
    /// query at a time, the pairs sorted on disk in several segments) equal the in-memory
    /// evaluation of the same rows, to the last bit.
    #[test]
    fn sorted_on_disk_equals_sorted_in_memory() {
        let (queries, locations) = (1600u32, 1000u32);
        let catalog = LocationCatalog::new(
            (0..locations)
                .map(|f| LocationSpan {
                    traversal: "map".into(),
                    first_frame: f,
                    last_frame: f,
                    label: None,
                })
                .collect(),
        );
        let mut rows = Vec::new();
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        for q in 0..queries {
            for l in 0..locations {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                // Coarse values, so that many pairs tie, and the true place scores higher.
                let near = (i64::from(q % locations) - i64::from(l)).abs() <= 2;
                let score = (x % 64) as f64 / 8.0 + if near { 4.0 } else { 0.0 };
                rows.push(ScoreRow {
                    query_traversal: "query".into(),
                    query: q,
                    location: l,
                    location_traversal: "map".into(),
                    location_frame: l,
                    score,
                    rank: 0,
                });
            }
        }
        // More than a segment: one run goes to disk and is merged with the one in memory.
        assert!(rows.len() > SEGMENT, "the sort must spill");
        let universe = QueryUniverse::Frames([("query".to_owned(), queries)].into_iter().collect());
        let truth = GroundTruth::FrameAligned {
            tolerance: 2,
            reference: [("query".to_owned(), "map".to_owned())]
                .into_iter()
                .collect(),
        };
        let params = Params::default();
        let want = evaluate_rows(&rows, &catalog, &universe, &truth, &params, None).unwrap();

        let truth = larc_metrics::truth::TruthTable::resolve(&truth, &catalog, &universe).unwrap();
        let mut acc = RetrievalAccumulator::new(&catalog, &universe, &truth, &params).unwrap();
        let mut pairs = PairSort::new();
        let mut push = |p| pairs.push(p);
        for r in &rows {
            acc.add(r, &mut push).unwrap();
        }
        let tally = acc.finish(&mut push).unwrap();
        let mut groups = GroupFile::new().unwrap();
        let count = tally
            .group_pairs(pairs.sorted().unwrap(), &mut |g| groups.push(g))
            .unwrap();
        let got = tally.evaluate(count, groups.read().unwrap(), None).unwrap();
        assert_eq!(got, want);
    }
}
