//! The fused observation of the robust and fused profiles: each query frame's scores from
//! several channels — the whole-image channels (shift-HOG, the regional channel; z-exp scores,
//! [`crate::global`]) and, in the fused profile, TF-IDF over visual words (LA-R, thesis eq.
//! 3.4) — combined into one scores table that the HMM (thesis eq. 4.1) filters.
//!
//! Each channel's scores of a frame become log-ratios to its best location, `ℓ_kj`, in units
//! of the frame's own spread: the z-exp scores' logarithm is `z − z_max` already; TF-IDF scores
//! are z-scored over every location of the map (unscored ones at 0) first. The fused score is
//! `exp(Σ_k β_k ℓ_kj − max_i Σ_k β_k ℓ_ki)`, with one exponent per channel learned from the
//! query traversal without ground truth by [`larc_hmm::calibrate`] (a channel that carries
//! nothing gets 0; a channel that only adds noise is outweighed): the single-frame exponents
//! `β¹` are written, so that the table is the fused single-image evidence (LA-R), and the filter
//! calibrates its own sharpness from it as it does for one channel. The table records every
//! channel's exponent and the calibration.
//!
//! The channel tables are read a query frame at a time, in lockstep (every scores table is in
//! query order), twice: once for the first frames the calibration learns from, once to write.
//! Memory holds the map, the calibration's frames and one frame of each channel.

use std::path::Path;

use larc_hmm::ChannelFrame;
use larc_schemas::location_index::LocationCatalog;
use larc_schemas::scores::{self, ScoreRow};
use larc_schemas::{Provenance, Table};

use larc_io::progress::Progress;
use larc_io::tables::{Input, TableReader, TableWriter, WrittenTable};

use crate::batches::{READ_BATCH, Rebatch};
use crate::{Error, Result};

/// How a channel's scores become log-ratios.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelScores {
    /// `exp(z − z_max)` scores of a whole-image channel: `ℓ = ln s`; locations a top-K
    /// truncation dropped at the lowest kept.
    ZExp,
    /// TF-IDF relevance: z-scored over every location (unscored ones score 0), `ℓ = z − z_max`.
    Tfidf,
}

/// One channel of a fusion: its name (as `channels/<name>/`), its scores table, their kind.
pub struct FusionChannel {
    pub name: String,
    pub table: Input,
    pub kind: ChannelScores,
}

/// The rows of a scores table one query frame at a time.
struct FrameCursor {
    reader: TableReader,
    origin: String,
    pending: std::collections::VecDeque<ScoreRow>,
}

impl FrameCursor {
    fn open(path: &Path) -> Result<FrameCursor> {
        let reader = TableReader::open_with_batch_size(path, Table::Scores, READ_BATCH)?;
        let origin = reader.origin();
        Ok(FrameCursor {
            reader,
            origin,
            pending: Default::default(),
        })
    }

    /// The rows of frame `(traversal, query)`, which must not come before the cursor.
    fn take(&mut self, traversal: &str, query: u32) -> Result<Vec<ScoreRow>> {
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
                return Err(Error::ScoresOutOfOrder {
                    origin: self.origin.clone(),
                    traversal: r.query_traversal.clone(),
                    frame: r.query,
                });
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

/// One channel's observation `(location, score)` of a frame as log-ratios (module docs), for a
/// frame scored outside a table (live localisation); `None` when it says nothing of the frame.
pub fn observation_channel(
    observation: &[(u32, f64)],
    kind: ChannelScores,
    n: usize,
) -> Result<Option<ChannelFrame>> {
    let rows: Vec<ScoreRow> = observation
        .iter()
        .map(|&(location, score)| ScoreRow {
            query_traversal: String::new(),
            query: 0,
            location,
            location_traversal: String::new(),
            location_frame: 0,
            score,
            rank: 0,
        })
        .collect();
    channel_frame(&rows, kind, n)
}

/// One channel's rows of a frame as log-ratios (module docs); `None` when it says nothing of
/// the frame (no rows, or every location alike).
fn channel_frame(rows: &[ScoreRow], kind: ChannelScores, n: usize) -> Result<Option<ChannelFrame>> {
    if let Some(r) = rows
        .iter()
        .find(|r| r.location as usize >= n || !(r.score.is_finite() && r.score >= 0.0))
    {
        return Err(Error::ChannelScore {
            location: r.location,
            score: r.score,
        });
    }
    let observation: Vec<(u32, f64)> = rows.iter().map(|r| (r.location, r.score)).collect();
    match kind {
        ChannelScores::ZExp => {
            if rows.iter().any(|r| r.score <= 0.0) {
                return Err(Error::ZeroZExpScore);
            }
            Ok(ChannelFrame::from_scores(
                &observation,
                n,
                larc_hmm::Unscored::LowestKept,
            ))
        }
        ChannelScores::Tfidf => {
            let nf = n as f64;
            let sum: f64 = observation.iter().map(|x| x.1).sum();
            let sq: f64 = observation.iter().map(|x| x.1 * x.1).sum();
            let mean = sum / nf;
            let sd = (sq / nf - mean * mean).max(0.0).sqrt();
            let max = observation.iter().map(|x| x.1).fold(0.0f64, f64::max);
            if sd < larc_global::normalise::MIN_STD || max <= 0.0 {
                return Ok(None);
            }
            let mut entries: Vec<(u32, f64)> = observation
                .iter()
                .map(|&(l, s)| (l, (s - max) / sd))
                .collect();
            entries.sort_by_key(|e| e.0);
            let rest = if entries.len() >= n { 0.0 } else { -max / sd };
            Ok(Some(ChannelFrame { entries, rest }))
        }
    }
}

/// The channels of a fusion opened: the first's catalogue and frames, which every other must
/// share.
struct Opened {
    prov: Provenance,
    catalog: LocationCatalog,
    /// Frames a channel may leave without scores: the first `exclude_recent` of a loop closure.
    unscored_allowed: u64,
}

impl Opened {
    fn open(channels: &[FusionChannel]) -> Result<Opened> {
        let Some(first) = channels.first() else {
            return Err(Error::NoFusionChannels);
        };
        let mut opened: Option<Opened> = None;
        for c in channels {
            let prov = TableReader::open(&c.table.path, Table::Scores)?.provenance_or_default();
            let Some(text) = prov.extra.get("locations") else {
                return Err(Error::NoLocations {
                    origin: c.table.name.clone(),
                });
            };
            let catalog = LocationCatalog::from_json(text, &c.table.name)?;
            match &opened {
                None => {
                    opened = Some(Opened {
                        unscored_allowed: prov
                            .extra
                            .get("exclude_recent")
                            .and_then(|v| v.parse().ok())
                            .unwrap_or(0),
                        prov,
                        catalog,
                    })
                }
                Some(o) => {
                    if catalog != o.catalog || prov.traversals != o.prov.traversals {
                        return Err(Error::FusionMismatch {
                            table: c.table.name.clone(),
                            first: first.table.name.clone(),
                        });
                    }
                }
            }
        }
        opened.ok_or(Error::NoChannelOpened)
    }

    /// Walks every channel's table frame by frame, in the order of the query traversals'
    /// frames (the first channel's `larc.traversals`, held to the rows): `f(traversal, query,
    /// channels)` with each channel's log-ratios, until it returns `false`.
    fn each_frame(
        &self,
        channels: &[FusionChannel],
        mut f: impl FnMut(&str, u32, Vec<Option<ChannelFrame>>) -> Result<bool>,
    ) -> Result<()> {
        let mut cursors = channels
            .iter()
            .map(|c| FrameCursor::open(&c.table.path))
            .collect::<Result<Vec<_>>>()?;
        let n = self.catalog.len();
        for (t, &frames) in &self.prov.traversals {
            let mut unscored = vec![0u64; channels.len()];
            for q in 0..frames {
                let mut frame = Vec::with_capacity(channels.len());
                for ((c, cursor), u) in channels.iter().zip(&mut cursors).zip(&mut unscored) {
                    let rows = cursor.take(t, q)?;
                    // A whole-image channel scores every frame (but a loop closure's first);
                    // TF-IDF has nothing to say of a frame without visual words.
                    if rows.is_empty() && c.kind == ChannelScores::ZExp {
                        *u += 1;
                        if *u > self.unscored_allowed {
                            return Err(Error::FrameWithoutScores {
                                table: c.table.name.clone(),
                                frames,
                                traversal: t.clone(),
                                frame: q,
                            });
                        }
                    }
                    frame.push(channel_frame(&rows, c.kind, n).map_err(|source| {
                        Error::QueryFrame {
                            origin: c.table.name.clone(),
                            traversal: t.clone(),
                            frame: q,
                            source: Box::new(source),
                        }
                    })?);
                }
                if !f(t, q, frame)? {
                    return Ok(());
                }
            }
        }
        Ok(())
    }
}

/// The fused observation of one frame with exponents `betas` (module docs): (location,
/// score) over the locations any channel lists, the best 1.
pub fn fused_observation(frame: &[Option<ChannelFrame>], betas: &[f64]) -> Vec<(u32, f64)> {
    let mut locs: Vec<u32> = frame
        .iter()
        .flatten()
        .flat_map(|c| c.entries.iter().map(|e| e.0))
        .collect();
    locs.sort_unstable();
    locs.dedup();
    let mut total = vec![0.0f64; locs.len()];
    for (c, &b) in frame.iter().zip(betas) {
        let Some(c) = c else { continue };
        if b == 0.0 {
            continue;
        }
        let mut e = c.entries.iter().peekable();
        for (l, t) in locs.iter().zip(&mut total) {
            let v = match e.peek() {
                Some(&&(el, v)) if el == *l => {
                    e.next();
                    v
                }
                _ => c.rest,
            };
            *t += b * v;
        }
    }
    let max = total.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    locs.into_iter()
        .zip(total)
        .map(|(l, t)| {
            let s = if max.is_finite() {
                (t - max).exp()
            } else {
                1.0
            };
            (l, s)
        })
        .collect()
}

/// Fuses the channels' scores of one query traversal into its scores table, with each
/// channel's exponent learned as the module docs say. `hmm` is the run's filter: its motion
/// model and `calibrate` settings (the defaults when it has none) are the calibration's.
pub fn fuse(
    channels: &[FusionChannel],
    out: &Path,
    hmm: &larc_hmm::Params,
    top_k: u32,
    progress: &Progress,
) -> Result<WrittenTable> {
    let opened = Opened::open(channels)?;
    let calibration = learn_weights(channels, &opened, hmm, progress)?;
    let betas = &calibration.single_frame;
    let mut writer = TableWriter::create(out, Table::Scores)?;
    let mut write = |rows: &[ScoreRow]| -> Result<()> {
        writer.write(&scores::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    opened.each_frame(channels, |t, q, frame| {
        let observation = fused_observation(&frame, betas);
        let rows = crate::global::ranked_rows(&opened.catalog, t, q, observation, top_k);
        pending.push(rows, &mut write)?;
        Ok(true)
    })?;
    pending.finish(&mut write)?;
    let extra = |k: &str| opened.prov.extra.get(k).cloned().unwrap_or_default();
    let names: Vec<&str> = channels.iter().map(|c| c.name.as_str()).collect();
    let mut prov = Provenance::new(
        Table::Scores,
        "fusion",
        serde_json::json!({"channels": names, "top_k": top_k, "hmm": hmm}),
    );
    for c in channels {
        prov = prov.with_input(c.table.name.clone(), c.table.hash()?);
    }
    let weights: serde_json::Map<String, serde_json::Value> = names
        .iter()
        .zip(betas)
        .map(|(n, b)| ((*n).to_owned(), serde_json::json!(b)))
        .collect();
    let prov = prov
        .with_traversals(opened.prov.traversals.clone())
        .with_extra("locations", opened.catalog.to_json())
        .with_extra("norm", "fused")
        .with_extra("fusion_weights", serde_json::to_string(&weights)?)
        .with_extra("calibration", serde_json::to_string(&calibration)?)
        .with_extra("reference", extra("reference"))
        .with_extra("exclude_recent", extra("exclude_recent"));
    Ok(writer.finish(&prov)?)
}

/// The channels' exponents, learned from the first query frames by [`larc_hmm::calibrate`].
fn learn_weights(
    channels: &[FusionChannel],
    opened: &Opened,
    hmm: &larc_hmm::Params,
    progress: &Progress,
) -> Result<larc_hmm::Calibration> {
    let mut params = hmm.clone();
    let settings = params
        .calibrate
        .get_or_insert_with(Default::default)
        .clone();
    params.learn = None;
    let budget = settings.max_frames as usize;
    let mut seqs: Vec<larc_hmm::EvidenceSequence> = Vec::new();
    let mut taken = 0usize;
    opened.each_frame(channels, |t, _, frame| {
        if taken >= budget {
            return Ok(false);
        }
        if seqs.last().map(|s| s.traversal.as_str()) != Some(t) {
            seqs.push(larc_hmm::EvidenceSequence {
                traversal: t.to_owned(),
                frames: Vec::new(),
            });
        }
        if let Some(s) = seqs.last_mut() {
            s.frames.push(frame);
        }
        taken += 1;
        Ok(true)
    })?;
    let catalog = &opened.catalog;
    let c = larc_hmm::calibrate(&seqs, &catalog.routes(), catalog.len(), &params)
        .map_err(Error::FusionWeights)?;
    let parts: Vec<String> = channels
        .iter()
        .zip(&c.single_frame)
        .map(|(ch, b)| format!("{} {b:.3}", ch.name))
        .collect();
    progress.note(&format!(
        "fusion: single-frame exponents {} (τ {:.2} frames; fit {:.3} nats/frame against {:.3} for none)",
        parts.join(", "),
        c.tau,
        c.fit,
        c.fit_uniform
    ));
    Ok(c)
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

    /// One channel at exponent 1 is its own z-exp scores; at exponent 2 their square.
    #[test]
    fn one_channel_at_exponent_one_is_itself() {
        let rows: Vec<ScoreRow> = [1.0, 0.5, 0.25]
            .iter()
            .enumerate()
            .map(|(l, &s)| row(l as u32, s))
            .collect();
        let c = channel_frame(&rows, ChannelScores::ZExp, 3).unwrap();
        let o = fused_observation(std::slice::from_ref(&c), &[1.0]);
        for (a, b) in o.iter().zip([1.0, 0.5, 0.25]) {
            assert!((a.1 - b).abs() < 1e-12, "{o:?}");
        }
        let o2 = fused_observation(&[c], &[2.0]);
        assert!((o2[1].1 - 0.25).abs() < 1e-12);
    }

    /// TF-IDF scores are z-scored over the whole map: unscored locations at 0 count, and a
    /// scale of the scores changes nothing.
    #[test]
    fn tfidf_channels_are_z_scored_over_every_location() {
        let a = channel_frame(&[row(1, 2.0), row(3, 1.0)], ChannelScores::Tfidf, 4)
            .unwrap()
            .unwrap();
        let b = channel_frame(&[row(1, 20.0), row(3, 10.0)], ChannelScores::Tfidf, 4)
            .unwrap()
            .unwrap();
        // s = [0, 2, 0, 1]: mean 0.75, sd √(5/4 − 9/16) = √(11/16).
        let sd = (11.0f64 / 16.0).sqrt();
        assert!((a.entries[1].1 - (1.0 - 2.0) / sd).abs() < 1e-12);
        assert!((a.rest + 2.0 / sd).abs() < 1e-12);
        for (x, y) in a.entries.iter().zip(&b.entries) {
            assert!((x.1 - y.1).abs() < 1e-12);
        }
        assert!(
            channel_frame(&[row(0, 1.0), row(1, 1.0)], ChannelScores::Tfidf, 2)
                .unwrap()
                .is_none(),
            "a flat frame says nothing"
        );
    }

    /// A channel at exponent 0 is ignored; locations one channel does not list take its rest.
    #[test]
    fn a_zero_exponent_ignores_its_channel() {
        let g = channel_frame(&[row(0, 1.0), row(1, 0.5)], ChannelScores::ZExp, 3)
            .unwrap()
            .unwrap();
        let w = channel_frame(&[row(2, 4.0)], ChannelScores::Tfidf, 3)
            .unwrap()
            .unwrap();
        let both = [Some(g.clone()), Some(w)];
        let alone = fused_observation(&[Some(g)], &[1.0]);
        let ignored = fused_observation(&both, &[1.0, 0.0]);
        // The union lists location 2 (words), at the global channel's lowest kept.
        assert_eq!(ignored.len(), 3);
        assert_eq!(&ignored[..2], &alone[..]);
        assert!((ignored[2].1 - 0.5).abs() < 1e-12);
        let words_only = fused_observation(&both, &[0.0, 1.0]);
        assert_eq!(words_only[2].1, 1.0);
    }

    #[test]
    fn scores_that_cannot_be_channels_are_refused() {
        assert!(channel_frame(&[row(0, 0.0)], ChannelScores::ZExp, 1).is_err());
        assert!(channel_frame(&[row(5, 1.0)], ChannelScores::ZExp, 2).is_err());
        assert!(channel_frame(&[row(0, f64::NAN)], ChannelScores::Tfidf, 2).is_err());
    }
}
