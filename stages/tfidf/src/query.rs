//! Queries: the words of query frames, grouped (an image, a traversal, a window, a time bin)
//! and mapped onto the index's terms.

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationSpan, Term};
use larc_schemas::words::WordRow;

use crate::grouping::{Timestamps, group_at, group_frames, names};
use crate::{Error, Grouping, Result, ScoreParams, TermMap, TfidfIndex};

/// Builds [`Queries`] from words given in pieces (a words table read batch by batch), keeping
/// only each query's term indices, never the word rows; the result is the same however the
/// words are split, as long as they come in the same order.
pub struct QueriesBuilder<'a> {
    index: &'a TfidfIndex,
    grouping: Grouping,
    groups: crate::grouping::Groups,
    counts: TraversalCounts,
    terms: TermMap,
    buckets: Vec<Vec<u32>>,
    any_words: bool,
    shared_channel: bool,
    /// Up to 16 query channels the index does not have, for the error message.
    query_channels: Vec<String>,
}

impl<'a> QueriesBuilder<'a> {
    /// Starts the queries over the frame slots of `counts`, grouped as `params.query` says.
    pub fn new(
        index: &'a TfidfIndex,
        counts: &TraversalCounts,
        timestamps: Option<&Timestamps>,
        params: &ScoreParams,
    ) -> Result<QueriesBuilder<'a>> {
        params.validate()?;
        let groups = group_frames(counts, timestamps, params.query, &params.order)?;
        let buckets = vec![Vec::new(); groups.spans.len()];
        Ok(QueriesBuilder {
            index,
            grouping: params.query,
            groups,
            counts: counts.clone(),
            terms: TermMap::new(index),
            buckets,
            any_words: false,
            shared_channel: false,
            query_channels: Vec::new(),
        })
    }

    /// Maps some more words onto their queries.
    pub fn add(&mut self, words: &[WordRow]) -> Result<()> {
        self.any_words |= !words.is_empty();
        for w in words {
            let frame_group = self.groups.frames_of(&w.traversal, "query", &self.counts)?;
            let g = group_at(frame_group, &w.traversal, w.frame_index, "query")?;
            if !self.terms.knows(w) {
                if self.query_channels.len() < 16 && !self.query_channels.contains(&w.channel) {
                    self.query_channels.push(w.channel.clone());
                }
                continue;
            }
            self.shared_channel = true;
            let bucket = &mut self.buckets[g as usize];
            bucket.extend(self.terms.terms(w).filter_map(|t| self.index.term_index(t)));
        }
        Ok(())
    }

    /// The queries of every word added.
    pub fn finish(self) -> Result<Queries> {
        if self.any_words && !self.shared_channel {
            return Err(Error::NoSharedChannel {
                index: names(self.index.channels.iter()),
                query: names(self.query_channels.iter()),
            });
        }
        let groups = self.groups;
        let traversals: Vec<String> = {
            let mut seen: Vec<String> = Vec::new();
            for s in &groups.spans {
                if seen.last() != Some(&s.traversal) {
                    seen.push(s.traversal.clone());
                }
            }
            seen
        };
        let mut t_index = 0usize;
        let items = groups
            .spans
            .iter()
            .zip(self.buckets)
            .enumerate()
            .map(|(g, (span, mut bucket))| {
                while traversals.get(t_index) != Some(&span.traversal) {
                    t_index += 1;
                }
                bucket.sort_unstable();
                let mut terms: Vec<(u32, u32)> = Vec::new();
                for t in bucket {
                    match terms.last_mut() {
                        Some(last) if last.0 == t => last.1 += 1,
                        _ => terms.push((t, 1)),
                    }
                }
                QueryItem {
                    traversal: t_index,
                    id: if self.grouping == Grouping::Image {
                        span.first_frame
                    } else {
                        g as u32
                    },
                    terms,
                }
            })
            .collect();
        Ok(Queries {
            traversals,
            items,
            grouping: self.grouping,
            spans: groups.spans,
            counts: self.counts,
        })
    }
}

/// The queries of a score run, in query order: by traversal (sorted by name unless
/// `ScoreParams::order` says otherwise), then by frame.
#[derive(Clone, Debug)]
pub struct Queries {
    pub(crate) traversals: Vec<String>,
    pub(crate) items: Vec<QueryItem>,
    grouping: Grouping,
    spans: Vec<LocationSpan>,
    counts: TraversalCounts,
}

#[derive(Clone, Debug)]
pub(crate) struct QueryItem {
    /// Index into `traversals`.
    pub traversal: usize,
    /// The frame index (image queries) or the group id.
    pub id: u32,
    /// (dictionary index, count), ascending.
    pub terms: Vec<(u32, u32)>,
}

impl Queries {
    /// Groups the query words as `params.query` says and maps them onto the index's terms.
    /// Words of channels or levels the index does not count, and terms no location has, are
    /// left out (they cannot match). Every frame slot of `counts` is in some query, with or
    /// without words. The same as a [`QueriesBuilder`] fed all the words at once.
    pub fn build(
        index: &TfidfIndex,
        words: &[WordRow],
        counts: &TraversalCounts,
        timestamps: Option<&Timestamps>,
        params: &ScoreParams,
    ) -> Result<Queries> {
        let mut builder = QueriesBuilder::new(index, counts, timestamps, params)?;
        builder.add(words)?;
        builder.finish()
    }

    /// Number of queries.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether there are no queries.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The query groups as a catalogue (`larc.queries` of the scores table), or `None` for image
    /// queries, whose ids are frame indices.
    pub fn catalog(&self) -> Option<LocationCatalog> {
        (self.grouping != Grouping::Image).then(|| LocationCatalog::new(self.spans.clone()))
    }

    /// The query frame counts (`larc.traversals` of the scores table).
    pub fn counts(&self) -> &TraversalCounts {
        &self.counts
    }

    /// The (term, count) list of query `i` in query order, for inspection.
    pub fn terms(&self, index: &TfidfIndex, i: usize) -> Vec<(Term, u32)> {
        self.items.get(i).map_or_else(Vec::new, |q| {
            q.terms
                .iter()
                .map(|&(t, f)| (Term(index.terms[t as usize]), f))
                .collect()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::IndexParams;
    use crate::synthetic::{Synthetic, SyntheticParams};

    #[test]
    fn queries_built_in_pieces_are_the_queries_built_at_once_and_score_the_same() {
        let world = Synthetic::new(&SyntheticParams {
            places: 300,
            ..Default::default()
        });
        let map = world.traversal("map", 0.2, 1);
        let query = world.traversal("query", 0.4, 2);
        let counts: TraversalCounts = [("map".to_owned(), 300)].into();
        let index = TfidfIndex::build(&map, &counts, None, &IndexParams::default()).unwrap();
        let qcounts: TraversalCounts = [("query".to_owned(), 300)].into();
        for params in [
            ScoreParams::default(),
            ScoreParams {
                query: Grouping::Window(7),
                top_k: 5,
                ..Default::default()
            },
        ] {
            let whole = Queries::build(&index, &query, &qcounts, None, &params).unwrap();
            let mut b = QueriesBuilder::new(&index, &qcounts, None, &params).unwrap();
            for piece in query.chunks(1000) {
                b.add(piece).unwrap();
            }
            let pieces = b.finish().unwrap();
            assert_eq!(whole.len(), pieces.len());
            for i in 0..whole.len() {
                assert_eq!(whole.items[i].id, pieces.items[i].id);
                assert_eq!(whole.items[i].terms, pieces.items[i].terms);
            }
            let all = index.score(&whole, &params).unwrap();
            let mut ranged = Vec::new();
            for start in (0..pieces.len()).step_by(17) {
                ranged.extend(
                    index
                        .score_range(&pieces, &params, start..(start + 17).min(pieces.len()))
                        .unwrap(),
                );
            }
            assert_eq!(all, ranged);
        }
    }
}
