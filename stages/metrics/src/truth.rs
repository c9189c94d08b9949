//! The ground truth of a query traversal, resolved once against a map: for every query, the
//! locations that show its place ([`TruthTable`]). Frame alignment, a table of matches and
//! labels ([`crate::retrieval::GroundTruth`]) are ways of knowing the truth;
//! [`TruthTable::resolve`] (with the matching it shares with the retrieval metrics, in
//! [`crate::retrieval`]) is the one place that turns them into true locations, and the retrieval metrics (LA-R, thesis ch. 3),
//! the route metrics (LA-RC, ch. 4), the kidnapping experiment (§3.2) and the report's figures
//! all count against its rows.

use std::collections::HashMap;

use larc_schemas::truth::{TruthMeta, TruthRow};

/// Every query's true locations, with how they were known.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthTable {
    pub meta: TruthMeta,
    rows: Vec<TruthRow>,
    /// Query traversal → query id → row.
    index: HashMap<String, HashMap<u32, usize>>,
    /// Query id → its first row.
    by_id: HashMap<u32, usize>,
}

impl TruthTable {
    /// A table from its rows (as read back from a `truth` table).
    pub fn new(meta: TruthMeta, rows: Vec<TruthRow>) -> TruthTable {
        let mut index: HashMap<String, HashMap<u32, usize>> = HashMap::new();
        let mut by_id = HashMap::new();
        for (i, r) in rows.iter().enumerate() {
            by_id.entry(r.query).or_insert(i);
            index
                .entry(r.query_traversal.clone())
                .or_default()
                .insert(r.query, i);
        }
        TruthTable {
            meta,
            rows,
            index,
            by_id,
        }
    }

    /// Every query's row, in query order.
    pub fn rows(&self) -> &[TruthRow] {
        &self.rows
    }

    pub fn into_rows(self) -> Vec<TruthRow> {
        self.rows
    }

    /// The row of query `query` of `traversal`, if the table covers it.
    pub fn row(&self, traversal: &str, query: u32) -> Option<&TruthRow> {
        self.index
            .get(traversal)
            .and_then(|m| m.get(&query))
            .map(|&i| &self.rows[i])
    }

    /// The ascending true locations of a query (none when the table does not cover it).
    pub fn locations(&self, traversal: &str, query: u32) -> &[u32] {
        self.row(traversal, query)
            .map_or(&[], |r| r.locations.as_slice())
    }

    /// The ascending true locations of query id `query` in a table whose ids name one query
    /// each (one query traversal's frames, or query groups), as a figure of one traversal
    /// asks for them.
    pub fn of_id(&self, query: u32) -> &[u32] {
        self.by_id
            .get(&query)
            .map_or(&[], |&i| self.rows[i].locations.as_slice())
    }

    /// Whether `location` shows the place of query `query` of `traversal`.
    pub fn is_match(&self, traversal: &str, query: u32, location: u32) -> bool {
        self.locations(traversal, query)
            .binary_search(&location)
            .is_ok()
    }

    /// The reference traversal query traversal `traversal` was recorded along.
    pub fn reference(&self, traversal: &str) -> Option<&str> {
        self.meta.settings.get(traversal).map(String::as_str)
    }
}
