//! The fused observation of the `fused` profile: each query frame's scores from the global
//! channel (shift-HOG) and from TF-IDF over visual words (LA-R, thesis eq. 3.4), each
//! normalised against that query's own distribution (z-scores over every location), mixed
//! with a weight `w` (global) and `1 − w` (words), re-standardised and mapped to
//! `exp((z − z_max) / τ)`: the observation the HMM (thesis eq. 4.1) filters.
//!
//! The weight is learned without ground truth: for every weight of [`WEIGHTS`] the forward
//! filter runs over the query traversal with the fused observations, and the weight whose
//! observations the filter predicted best (the largest Σ_t ln P(O_t | O_1..O_{t−1}), the
//! sequence likelihood Baum–Welch maximises) is kept. The scores table records every weight's
//! log-likelihood and the one chosen.
//!
//! Both channel tables are read a query frame at a time, in lockstep (every scores table is
//! in query order), so memory holds the map, not the queries.

use std::path::Path;

use anyhow::{Context, bail};
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table};

use larc_io::progress::Progress;
use larc_io::tables::{Input, TableReader, TableWriter, WrittenTable};

use crate::batches::{READ_BATCH, Rebatch};

/// The weights of the global channel tried (the words' weight is `1 − w`).
pub const WEIGHTS: [f64; 11] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0];

/// The rows of a scores table one query frame at a time.
struct FrameCursor {
    reader: TableReader,
    origin: String,
    pending: std::collections::VecDeque<ScoreRow>,
}

impl FrameCursor {
    fn open(path: &Path) -> anyhow::Result<(FrameCursor, Provenance)> {
        let reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
        let prov = reader.provenance_or_default();
        let origin = reader.origin();
        Ok((
            FrameCursor {
                reader,
                origin,
                pending: Default::default(),
            },
            prov,
        ))
    }

    /// The rows of frame `(traversal, query)`, which must not come before the cursor.
    fn take(&mut self, traversal: &str, query: u32) -> anyhow::Result<Vec<ScoreRow>> {
        let mut out = Vec::new();
        loop {
            if self.pending.is_empty() {
                match self.reader.next() {
                    Some(batch) => self
                        .pending
                        .extend(scores::from_batch(&batch?, &self.origin)?),
                    None => return Ok(out),
                }
                continue;
            }
            let Some(r) = self.pending.front() else {
                return Ok(out);
            };
            let key = (r.query_traversal.as_str(), r.query);
            if key < (traversal, query) {
                bail!(
                    "{}: rows of {} frame {} out of query order",
                    self.origin,
                    r.query_traversal,
                    r.query
                );
            }
            if key > (traversal, query) {
                return Ok(out);
            }
            if let Some(r) = self.pending.pop_front() {
                out.push(r);
            }
        }
    }
}

/// One query frame's two channels over the locations the global channel scored: the global
/// channel's as the logarithm of its z-exp scores (`z − z_max`, an affine image of its
/// similarities), the words' TF-IDF scores (0 where unscored).
struct FrameChannels {
    locations: Vec<u32>,
    global: Vec<f64>,
    words: Vec<f64>,
}

impl FrameChannels {
    fn new(global: &[ScoreRow], words: &[ScoreRow], n: usize) -> anyhow::Result<FrameChannels> {
        let mut locations: Vec<u32> = global.iter().map(|r| r.location).collect();
        locations.sort_unstable();
        let mut g = vec![0.0; locations.len()];
        let mut w = vec![0.0; locations.len()];
        let at = |l: u32| locations.binary_search(&l).ok();
        for r in global {
            if r.score <= 0.0 || (r.location as usize) >= n {
                bail!(
                    "global score {} of location {} is not a z-exp score of this map",
                    r.score,
                    r.location
                );
            }
            if let Some(i) = at(r.location) {
                g[i] = r.score.ln();
            }
        }
        for r in words {
            if let Some(i) = at(r.location) {
                w[i] = r.score;
            }
        }
        Ok(FrameChannels {
            global: g,
            words: w,
            locations,
        })
    }

    /// The fused observation at global weight `w` ([`larc_global::fused`]: each channel
    /// z-scored, mixed, re-standardised, normalised as `params` say): (location, score), in
    /// location order.
    fn fused(
        &self,
        w: f64,
        params: &larc_global::NormaliseParams,
    ) -> anyhow::Result<Vec<(u32, f64)>> {
        if self.locations.is_empty() {
            return Ok(Vec::new());
        }
        let obs = larc_global::fused(&[&self.global, &self.words], &[w, 1.0 - w], params)?;
        Ok(self.locations.iter().copied().zip(obs).collect())
    }
}

/// The global channel's scores table opened for fusion: its provenance and catalogue.
struct GlobalScores {
    prov: Provenance,
    catalog: LocationCatalog,
}

impl GlobalScores {
    fn open(global: &Input) -> anyhow::Result<GlobalScores> {
        let reader = TableReader::open(&global.path, Table::Scores)?;
        let prov = reader.provenance_or_default();
        let catalog = match prov.extra.get("locations") {
            Some(text) => LocationCatalog::from_json(text, &global.name)?,
            None => bail!("{}: no larc.locations metadata", global.name),
        };
        Ok(GlobalScores { prov, catalog })
    }

    /// Frames without a global score: the first `exclude_recent` of a loop closure, no more.
    fn unscored_allowed(&self) -> u64 {
        self.prov
            .extra
            .get("exclude_recent")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    }
}

/// Walks both channels' tables frame by frame, in the order of the query traversals' frames.
/// The frames come from the global table's `larc.traversals`, held to its rows: a frame the
/// global channel did not score (beyond a loop closure's first frames) ends the walk.
fn each_frame(
    global: &Input,
    words: &Input,
    scores: &GlobalScores,
    mut f: impl FnMut(&str, u32, &FrameChannels) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let (mut g, _) = FrameCursor::open(&global.path)?;
    let (mut w, _) = FrameCursor::open(&words.path)?;
    let n = scores.catalog.len();
    for (t, &frames) in &scores.prov.traversals {
        let mut unscored = 0u64;
        for q in 0..frames {
            let grows = g.take(t, q)?;
            if grows.is_empty() {
                unscored += 1;
                if unscored > scores.unscored_allowed() {
                    bail!(
                        "{}: larc.traversals declares {frames} frames of {t}, but frame {q} has no scores",
                        global.name
                    );
                }
            }
            let wrows = w.take(t, q)?;
            let ch = FrameChannels::new(&grows, &wrows, n)
                .with_context(|| format!("{}: {t} frame {q}", global.name))?;
            f(t, q, &ch)?;
        }
    }
    Ok(())
}

/// Fuses the global and the words scores of one query traversal into its scores table, with
/// the global weight learned as the module docs say.
pub fn fuse(
    global: &Input,
    words: &Input,
    out: &Path,
    hmm: &larc_hmm::Params,
    (normalise, top_k): (&larc_global::NormaliseParams, u32),
    progress: &Progress,
) -> anyhow::Result<WrittenTable> {
    normalise.validate()?;
    let scores = GlobalScores::open(global)?;
    let w = learn_weight(global, words, &scores, hmm, normalise, progress)?;
    // The fused scores at that weight.
    let mut writer = TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> anyhow::Result<()> {
        writer.write(&scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    each_frame(global, words, &scores, |t, q, ch| {
        let rows =
            crate::global::ranked_rows(&scores.catalog, t, q, ch.fused(w.0, normalise)?, top_k);
        pending.push(rows, &mut write)
    })?;
    pending.finish(&mut write)?;
    let extra = |k: &str| scores.prov.extra.get(k).cloned().unwrap_or_default();
    let prov = Provenance::new(
        Table::Scores,
        "fusion",
        serde_json::json!({"weights": WEIGHTS, "normalise": normalise, "top_k": top_k, "hmm": hmm}),
    )
    .with_input(global.name.clone(), global.hash()?)
    .with_input(words.name.clone(), words.hash()?)
    .with_traversals(scores.prov.traversals.clone())
    .with_extra("locations", scores.catalog.to_json())
    .with_extra("norm", "fused")
    .with_extra("fusion_weight", format!("{:.1}", w.0))
    .with_extra("fusion_log_likelihoods", serde_json::to_string(&w.1)?)
    .with_extra("reference", extra("reference"))
    .with_extra("exclude_recent", extra("exclude_recent"));
    Ok(writer.finish(&prov)?)
}

/// The global weight of [`WEIGHTS`] whose fused observations the filter predicts best, and
/// every weight's log-likelihood; each query traversal starts from the uniform belief.
fn learn_weight(
    global: &Input,
    words: &Input,
    scores: &GlobalScores,
    hmm: &larc_hmm::Params,
    normalise: &larc_global::NormaliseParams,
    progress: &Progress,
) -> anyhow::Result<(f64, [f64; WEIGHTS.len()])> {
    let proto = larc_hmm::ForwardFilter::new(&scores.catalog, hmm)?;
    let mut filters: Vec<larc_hmm::ForwardFilter> = vec![proto; WEIGHTS.len()];
    let mut ll = [0.0f64; WEIGHTS.len()];
    let mut current: Option<String> = None;
    each_frame(global, words, scores, |t, _, ch| {
        if current.as_deref() != Some(t) {
            filters.iter_mut().for_each(larc_hmm::ForwardFilter::reset);
            current = Some(t.to_owned());
        }
        for ((filter, l), &w) in filters.iter_mut().zip(&mut ll).zip(&WEIGHTS) {
            filter.step(&ch.fused(w, normalise)?)?;
            *l += filter.log_evidence();
        }
        Ok(())
    })?;
    let best = (0..WEIGHTS.len())
        .max_by(|&a, &b| ll[a].total_cmp(&ll[b]).then(b.cmp(&a)))
        .unwrap_or(WEIGHTS.len() - 1);
    let w = WEIGHTS[best];
    progress.note(&format!(
        "fusion: global weight {w:.1} (log-likelihood {:.1}; words alone {:.1}, global alone {:.1})",
        ll[best],
        ll[0],
        ll[WEIGHTS.len() - 1]
    ));
    Ok((w, ll))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(location: u32, score: f64) -> ScoreRow {
        ScoreRow {
            query_traversal: "q".into(),
            query: 0,
            location,
            location_traversal: "r".into(),
            location_frame: location,
            score,
            rank: 0,
        }
    }

    /// Weight 1 is the global channel alone: its z-exp scores come back exactly; weight 0 is
    /// the words alone, unscored locations at the words' lowest level.
    #[test]
    fn the_end_weights_are_each_channel_alone() {
        let global: Vec<ScoreRow> = [1.0, 0.5, 0.25]
            .iter()
            .enumerate()
            .map(|(l, &s)| row(l as u32, s))
            .collect();
        let words = vec![row(2, 3.0)];
        let ch = FrameChannels::new(&global, &words, 3).unwrap();
        let g = ch.fused(1.0, &Default::default()).unwrap();
        // ln s = z − z_max up to a scale: re-standardised and exp'd, the order and the best 1.
        assert_eq!(g.iter().map(|x| x.0).collect::<Vec<_>>(), vec![0, 1, 2]);
        assert_eq!(g[0].1, 1.0);
        assert!(g[0].1 > g[1].1 && g[1].1 > g[2].1);
        let w = ch.fused(0.0, &Default::default()).unwrap();
        assert_eq!(w[2].1, 1.0, "the only word match is the best");
        assert_eq!(w[0].1, w[1].1, "unscored locations are alike");
        assert!(w[0].1 < 1.0);
    }

    /// Scaling either channel's scores (a brighter night, a larger vocabulary) changes nothing:
    /// both are z-normalised per query.
    #[test]
    fn fusion_ignores_the_scale_of_each_channel() {
        let g: Vec<ScoreRow> = [1.0, 0.3, 0.6, 0.1]
            .iter()
            .enumerate()
            .map(|(l, &s)| row(l as u32, s))
            .collect();
        let t = vec![row(1, 2.0), row(3, 1.0)];
        let t10: Vec<ScoreRow> = t.iter().map(|r| row(r.location, r.score * 10.0)).collect();
        // Global scores raised to a power: ln s scales, z does not change.
        let g2: Vec<ScoreRow> = g
            .iter()
            .map(|r| row(r.location, r.score.powf(3.0)))
            .collect();
        let a = FrameChannels::new(&g, &t, 4)
            .unwrap()
            .fused(0.6, &Default::default())
            .unwrap();
        let b = FrameChannels::new(&g2, &t10, 4)
            .unwrap()
            .fused(0.6, &Default::default())
            .unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.0, y.0);
            assert!((x.1 - y.1).abs() < 1e-9, "{a:?} {b:?}");
        }
    }

    /// `normalise.method = "softmax"` acts on the fused observation: it sums to 1.
    #[test]
    fn the_normalisation_method_acts_on_the_fused_observation() {
        let g: Vec<ScoreRow> = [1.0, 0.5, 0.25]
            .iter()
            .enumerate()
            .map(|(l, &s)| row(l as u32, s))
            .collect();
        let ch = FrameChannels::new(&g, &[row(1, 2.0)], 3).unwrap();
        let softmax = larc_global::NormaliseParams {
            method: larc_global::Normalisation::Softmax,
            temperature: 1.0,
        };
        let s = ch.fused(0.5, &softmax).unwrap();
        let total: f64 = s.iter().map(|x| x.1).sum();
        assert!((total - 1.0).abs() < 1e-12, "{s:?}");
        assert_ne!(s, ch.fused(0.5, &Default::default()).unwrap());
    }

    #[test]
    fn a_score_that_is_not_a_z_exp_score_is_refused() {
        assert!(FrameChannels::new(&[row(0, 0.0)], &[], 1).is_err());
        assert!(FrameChannels::new(&[row(5, 1.0)], &[], 2).is_err());
    }
}
