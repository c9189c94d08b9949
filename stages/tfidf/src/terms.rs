//! How a query's words become terms of an index, and the rows of a scored query: the one
//! mapping every query path uses (whole traversals through [`crate::Queries`], one live frame
//! through [`crate::Scorer::score_words`], a Zenoh node's frames).

use std::collections::HashMap;

use larc_schemas::location_index::{LocationCatalog, Term};
use larc_schemas::scores::ScoreRow;
use larc_schemas::words::WordRow;

use crate::TfidfIndex;
use crate::score::Scored;

/// The terms of an index a word maps to: one per level the index counts, of a channel it has;
/// a word of another channel maps to none.
#[derive(Clone, Debug)]
pub struct TermMap {
    channel_pos: HashMap<String, u8>,
    level_ok: [bool; 256],
}

impl TermMap {
    pub fn new(index: &TfidfIndex) -> TermMap {
        let mut level_ok = [false; 256];
        for &l in index.levels() {
            level_ok[usize::from(l)] = true;
        }
        TermMap {
            channel_pos: index
                .channels()
                .iter()
                .enumerate()
                .map(|(i, c)| (c.clone(), i as u8))
                .collect(),
            level_ok,
        }
    }

    /// Whether the index has the channel of `word`.
    pub fn knows(&self, word: &WordRow) -> bool {
        self.channel_pos.contains_key(word.channel.as_str())
    }

    /// The terms of `word`, coarse level first.
    pub fn terms<'w>(&'w self, word: &'w WordRow) -> impl Iterator<Item = Term> + 'w {
        let ch = self.channel_pos.get(word.channel.as_str()).copied();
        word.path
            .iter()
            .enumerate()
            .take(255)
            .filter_map(move |(k, &id)| {
                let level = k + 1;
                match ch {
                    Some(ch) if self.level_ok[level] => Some(Term::new(ch, level as u8, id)),
                    _ => None,
                }
            })
    }
}

/// The `scores` rows of one query: its scored locations in rank order (rank 1 = best).
pub fn score_rows(
    catalog: &LocationCatalog,
    traversal: &str,
    query: u32,
    scored: &[Scored],
) -> Vec<ScoreRow> {
    scored
        .iter()
        .enumerate()
        .map(|(r, s)| {
            let span = catalog.get(s.location);
            ScoreRow {
                query_traversal: traversal.to_owned(),
                query,
                location: s.location,
                location_traversal: span.map(|x| x.traversal.clone()).unwrap_or_default(),
                location_frame: span.map_or(0, |x| x.first_frame),
                score: s.score,
                rank: r as u32 + 1,
            }
        })
        .collect()
}

/// Loop closure: a query frame may only match locations of its own traversal that end at least
/// `window` frames before it (otherwise a sequence scored against itself finds itself). Rows of
/// each query come together; ranks are recomputed (score descending, location id ascending) and
/// the best `top_k` kept (0: all). Score with every location kept (top K 0) before, so that
/// dropping recent locations cannot leave fewer than K.
pub fn exclude_recent(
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
