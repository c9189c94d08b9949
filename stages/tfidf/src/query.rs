//! Queries: the words of query frames, grouped (an image, a traversal, a window, a time bin)
//! and mapped onto the index's terms.

use std::collections::HashMap;

use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationSpan, Term};
use larc_schemas::words::WordRow;

use crate::grouping::{Timestamps, group_frames, names};
use crate::{Error, Grouping, Result, ScoreParams, TfidfIndex};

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
    /// without words.
    pub fn build(
        index: &TfidfIndex,
        words: &[WordRow],
        counts: &TraversalCounts,
        timestamps: Option<&Timestamps>,
        params: &ScoreParams,
    ) -> Result<Queries> {
        params.validate()?;
        let groups = group_frames(counts, timestamps, params.query, &params.order)?;
        let channel_pos: HashMap<&str, u8> = index
            .channels
            .iter()
            .enumerate()
            .map(|(i, c)| (c.as_str(), i as u8))
            .collect();
        let mut level_ok = [false; 256];
        for &l in &index.levels {
            level_ok[usize::from(l)] = true;
        }
        let mut buckets: Vec<Vec<u32>> = vec![Vec::new(); groups.spans.len()];
        let mut shared_channel = false;
        let mut query_channels: Vec<&str> = Vec::new();
        for w in words {
            let frame_group =
                groups
                    .frame_group
                    .get(&w.traversal)
                    .ok_or_else(|| Error::UnknownTraversal {
                        role: "query",
                        traversal: w.traversal.clone(),
                        known: names(counts.keys()),
                    })?;
            let &g =
                frame_group
                    .get(w.frame_index as usize)
                    .ok_or_else(|| Error::FrameOutOfRange {
                        role: "query",
                        traversal: w.traversal.clone(),
                        frame: w.frame_index,
                        count: frame_group.len() as u32,
                    })?;
            let Some(&ch) = channel_pos.get(w.channel.as_str()) else {
                if query_channels.len() < 16 && !query_channels.contains(&w.channel.as_str()) {
                    query_channels.push(&w.channel);
                }
                continue;
            };
            shared_channel = true;
            let bucket = &mut buckets[g as usize];
            for (k, &id) in w.path.iter().enumerate().take(255) {
                let level = k + 1;
                if level_ok[level]
                    && let Some(t) = index.term_index(Term::new(ch, level as u8, id))
                {
                    bucket.push(t);
                }
            }
        }
        if !words.is_empty() && !shared_channel {
            return Err(Error::NoSharedChannel {
                index: names(index.channels.iter()),
                query: names(
                    query_channels
                        .iter()
                        .map(|s| (*s).to_owned())
                        .collect::<Vec<_>>()
                        .iter(),
                ),
            });
        }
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
            .zip(buckets)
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
                    id: if params.query == Grouping::Image {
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
            grouping: params.query,
            spans: groups.spans,
            counts: counts.clone(),
        })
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
