//! SeqSLAM as published (Milford & Wyeth 2012; OpenSeqSLAM2's defaults), the baseline
//! profile's route matcher: each query frame's patch-normalised thumbnail differences to every
//! reference, SeqSLAM's local contrast enhancement, and the straight-line sequence search at
//! velocities `min_velocity..=max_velocity`: by default OpenSeqSLAM2's, trajectories of
//! `sequence_length + 1` frames centred on the query frame ([`larc_global::centred_scores`];
//! offline: a frame's match looks `sequence_length / 2` frames ahead, fewer at the traversal's
//! ends), or with `centred = false` the online form ([`larc_global::SeqSlam`]: the frame and
//! the ones before).
//!
//! Written as a `posteriors` table, so that a paper's classical row comes from larc with the
//! same metrics and figures as the HMM's: the `route` run over each query traversal and, for the
//! online form, the `multistart` runs (R = `steps` frames from every query frame, a fresh search
//! from each start) of thesis Fig. 4.8. SeqSLAM has no posterior of its own; a row's distribution is its
//! sequence scores normalised as every channel's similarities are (`exp((x − x_max) / σ)`,
//! summing to 1), so that the argmax is SeqSLAM's match and the entropy says how much it stands
//! out. The table's `larc.params` are the HMM section's row settings (top K, peak window,
//! steps, which runs); the search's own parameters are in `larc.sequence`.
//!
//! The query table is read twice per query traversal (the route run, then the multistart runs),
//! a batch at a time: memory holds the map's thumbnails and `steps` difference vectors.

use std::collections::VecDeque;
use std::path::Path;

use larc_global::{GlobalParams, SeqSlam, SeqSlamParams};
use larc_schemas::descriptors;
use larc_schemas::posteriors::{self, PosteriorRow, RunKind};
use larc_schemas::{Provenance, Table, TraversalCounts};

use larc_io::progress::Progress;
use larc_io::tables::{Input, TableReader, TableWriter, WrittenTable};

use crate::batches::{READ_BATCH, Rebatch};
use crate::global::GlobalMap;
use crate::{Error, Result};

/// SeqSLAM's sequence scores as a distribution over locations (module docs).
fn distribution(scores: &[f32]) -> Vec<f64> {
    let n = scores.len().max(1) as f64;
    let mean = scores.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = scores
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / n;
    let sd = var.sqrt();
    if sd < larc_global::normalise::MIN_STD {
        return vec![1.0 / n; scores.len()];
    }
    let max = scores.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    let mut p: Vec<f64> = scores
        .iter()
        .map(|&v| ((f64::from(v) - f64::from(max)) / sd).exp())
        .collect();
    let total: f64 = p.iter().sum();
    for v in &mut p {
        *v /= total;
    }
    p
}

/// A query frame's differences to every reference, contrast-enhanced as SeqSLAM's
/// `contrast_window` says (its online matcher enhances them itself).
fn enhanced(
    map: &GlobalMap,
    values: &[f32],
    seq: &SeqSlamParams,
    routes: &[std::ops::Range<u32>],
) -> Result<Vec<f32>> {
    let d = map.differences(values)?;
    if seq.contrast_window == 0 {
        return Ok(d);
    }
    let mut out = vec![0.0f32; d.len()];
    larc_global::enhance_contrast(&d, seq.contrast_window as usize, routes, &mut out)?;
    Ok(out)
}

/// The query descriptors table, read one query traversal's frames at a time.
struct QueryFrames<'a> {
    input: &'a Input,
    traversals: TraversalCounts,
}

impl QueryFrames<'_> {
    /// Every frame of traversal `t` in order, its thumbnail values to `f`.
    fn each(&self, t: &str, mut f: impl FnMut(u32, &[f32]) -> Result<()>) -> Result<()> {
        let mut reader =
            TableReader::open_with_batch_size(&self.input.path, Table::Descriptors, READ_BATCH)?;
        let origin = reader.origin();
        let mut next = 0u32;
        for batch in reader.by_ref() {
            for r in descriptors::from_batch(&batch?, &origin)? {
                if r.traversal != t {
                    continue;
                }
                if r.frame_index != next {
                    return Err(Error::QueryFrameOrder {
                        origin,
                        traversal: t.to_owned(),
                        found: r.frame_index,
                        expected: next,
                    });
                }
                f(next, &r.values)?;
                next += 1;
            }
        }
        Ok(())
    }
}

/// SeqSLAM over every query traversal of `queries` (thumbnail descriptors) against the map of
/// `map_tables`, written as posteriors (module docs).
pub fn seqslam(
    map_tables: &[Input],
    queries: &Input,
    out: &Path,
    (gparams, seq): (&GlobalParams, &SeqSlamParams),
    hmm: &larc_hmm::Params,
    progress: &Progress,
) -> Result<WrittenTable> {
    seq.validate()?;
    hmm.validate()?;
    let map = GlobalMap::open(map_tables, gparams)?;
    let catalog = &map.catalog;
    let routes32 = catalog.routes();
    let routes: Vec<std::ops::Range<usize>> = routes32
        .iter()
        .map(|r| r.start as usize..r.end as usize)
        .collect();
    let reader = TableReader::open(&queries.path, Table::Descriptors)?;
    let qprov = reader.provenance_or_default();
    let frames = QueryFrames {
        input: queries,
        traversals: qprov.traversals.clone(),
    };
    if hmm.full_posterior {
        let lens: Vec<usize> = frames.traversals.values().map(|&n| n as usize).collect();
        larc_hmm::check_full_posterior(&lens, catalog.len(), hmm)?;
    }
    let mut writer = TableWriter::create(out, Table::Posteriors)?;
    let mut write = |rows: &[PosteriorRow]| -> Result<()> {
        writer.write(&posteriors::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    let total: u64 = frames.traversals.values().map(|&n| u64::from(n)).sum();
    progress.start("sequence", total);
    let fresh = || SeqSlam::with_routes(seq, &routes32, catalog.len());
    let row = |t: &str, run, start: usize, step0: usize, query: usize, scores: &[f32]| {
        let at = larc_hmm::RowPlace {
            traversal: t,
            run,
            start,
            step0,
            query,
        };
        larc_hmm::posterior_row(&at, &distribution(scores), &routes, catalog, hmm)
    };
    for (t, &len) in &frames.traversals {
        if hmm.route && seq.centred {
            let half = seq.sequence_length as usize / 2;
            let mut window: VecDeque<Vec<f32>> = VecDeque::with_capacity(2 * half + 1);
            // Frames of the window: `first..first + window.len()`; query `next` is emitted once
            // `half` frames after it are in (or the traversal ends).
            let (mut first, mut next) = (0usize, 0usize);
            let mut scores = vec![0.0f32; catalog.len()];
            let mut emit = |window: &VecDeque<Vec<f32>>,
                            first: usize,
                            q: usize,
                            pending: &mut Rebatch<PosteriorRow>|
             -> Result<()> {
                let views: Vec<&[f32]> = window.iter().map(Vec::as_slice).collect();
                larc_global::centred_scores(&views, q - first, seq, &routes32, &mut scores)
                    .map_err(|source| Error::SeqslamFrame {
                        traversal: t.clone(),
                        frame: q,
                        source,
                    })?;
                pending.push(vec![row(t, RunKind::Route, 0, q, q, &scores)], &mut write)?;
                progress.inc(1);
                Ok(())
            };
            frames.each(t, |q, values| {
                window.push_back(enhanced(&map, values, seq, &routes32)?);
                while next + half <= q as usize {
                    emit(&window, first, next, &mut pending)?;
                    next += 1;
                    if next > half + first {
                        window.pop_front();
                        first += 1;
                    }
                }
                Ok(())
            })?;
            while next < len as usize {
                emit(&window, first, next, &mut pending)?;
                next += 1;
                if next > half + first {
                    window.pop_front();
                    first += 1;
                }
            }
        } else if hmm.route {
            let mut s = fresh()?;
            frames.each(t, |q, values| {
                let d = map.differences(values)?;
                let scores = s.step(&d).map_err(|source| Error::SeqslamFrame {
                    traversal: t.clone(),
                    frame: q as usize,
                    source,
                })?;
                pending.push(
                    vec![row(t, RunKind::Route, 0, q as usize, q as usize, scores)],
                    &mut write,
                )?;
                progress.inc(1);
                Ok(())
            })?;
        }
        if hmm.multistart && !seq.centred {
            let steps = hmm.steps as usize;
            let mut window: VecDeque<Vec<f32>> = VecDeque::with_capacity(steps);
            let mut first = 0usize;
            let mut run_start = |window: &VecDeque<Vec<f32>>,
                                 start: usize,
                                 pending: &mut Rebatch<PosteriorRow>|
             -> Result<()> {
                let mut s = fresh()?;
                let mut rows = Vec::with_capacity(window.len());
                for (k, d) in window.iter().enumerate() {
                    let scores = s.step(d)?;
                    rows.push(row(t, RunKind::Multistart, start, k, start + k, scores));
                }
                pending.push(rows, &mut write)
            };
            frames.each(t, |_, values| {
                window.push_back(map.differences(values)?);
                if window.len() == steps {
                    run_start(&window, first, &mut pending)?;
                    window.pop_front();
                    first += 1;
                }
                Ok(())
            })?;
            // Starts less than R frames before the end stop at the last frame.
            while first < len as usize && !window.is_empty() {
                run_start(&window, first, &mut pending)?;
                window.pop_front();
                first += 1;
            }
        }
    }
    pending.finish(&mut write)?;
    progress.finish();
    let mut prov = Provenance::new(Table::Posteriors, "sequence", serde_json::to_value(hmm)?);
    for input in map_tables {
        prov = prov.with_input(input.name.clone(), input.hash()?);
    }
    let prov = prov
        .with_input(queries.name.clone(), queries.hash()?)
        .with_traversals(frames.traversals.clone())
        .with_extra("locations", catalog.to_json())
        .with_extra(
            "sequence",
            serde_json::to_string(
                &serde_json::json!({"matcher": "seqslam", "seqslam": seq, "global": gparams}),
            )?,
        );
    Ok(writer.finish(&prov)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distribution_of_sequence_scores_sums_to_one_and_keeps_the_best() {
        let p = distribution(&[-3.0, -1.0, -2.0]);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(p[1] > p[2] && p[2] > p[0]);
        assert_eq!(distribution(&[1.0; 4]), vec![0.25; 4]);
    }
}
