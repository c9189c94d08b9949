//! `larc filter`: the HMM forward filter along the route (LA-RC, thesis eq. 4.1) over a scores
//! table, one query frame at a time, learning the model first (Baum–Welch) when asked.

use crate::batches::{READ_BATCH, Rebatch};
use crate::score::open_scores;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use larc_schemas::location_index::LocationCatalog;
use larc_schemas::scores::{self};
use larc_schemas::{Provenance, Table, TraversalCounts, posteriors};

use larc_io::progress::Progress;
use larc_io::tables::{self, Input, TableReader, WrittenTable};

use crate::{Error, Result};

/// What the filter stage wrote, and the model it filtered with.
pub struct Filtered {
    pub written: WrittenTable,
    pub learned: Option<larc_hmm::LearnedModel>,
    pub calibration: Option<larc_hmm::Calibration>,
}

/// The model a filter runs with, from its parameters and the query frames: the calibration of
/// the observations when `params.calibrate` asks for it ([`larc_hmm::calibrate`]), then EM
/// when `params.learn` does (on the calibrated observations), else the parameters as given.
pub struct FilterModel {
    pub params: larc_hmm::Params,
    pub calibration: Option<larc_hmm::Calibration>,
    pub learned: Option<larc_hmm::LearnedModel>,
}

impl FilterModel {
    /// Resolves the model; `sequences(budget)` gives the first `budget` query frames, as one
    /// sequence per query traversal.
    pub fn resolve(
        params: &larc_hmm::Params,
        locations: &LocationCatalog,
        sequences: impl Fn(usize) -> Result<Vec<larc_hmm::QuerySequence>>,
    ) -> Result<FilterModel> {
        params.validate()?;
        let (routes, n) = (locations.routes(), locations.len());
        let calibration = match &params.calibrate {
            Some(cp) => Some(calibration_of(params, cp, locations, &sequences)?),
            None => None,
        };
        let calibrated = calibration
            .as_ref()
            .map_or_else(|| params.clone(), |c| c.filter_params(params));
        let learned = match &params.learn {
            Some(lp) => {
                let seqs = sequences(lp.max_frames as usize)?;
                Some(
                    larc_hmm::learn_sequences(&seqs, &routes, n, &calibrated)
                        .map_err(Error::Learn)?,
                )
            }
            None => None,
        };
        let params = learned.as_ref().map_or(calibrated, |m| m.params.clone());
        Ok(FilterModel {
            params,
            calibration,
            learned,
        })
    }
}

/// [`larc_hmm::calibrate`] of the first `cp.max_frames` query frames.
fn calibration_of(
    params: &larc_hmm::Params,
    cp: &larc_hmm::CalibrateParams,
    locations: &LocationCatalog,
    sequences: impl Fn(usize) -> Result<Vec<larc_hmm::QuerySequence>>,
) -> Result<larc_hmm::Calibration> {
    let n = locations.len();
    let evidence: Vec<larc_hmm::EvidenceSequence> = sequences(cp.max_frames as usize)?
        .iter()
        .map(|s| larc_hmm::EvidenceSequence::from_observations(s, n, params.unscored))
        .collect();
    larc_hmm::calibrate(&evidence, &locations.routes(), n, params).map_err(Error::Calibrate)
}

/// The scores table the filter reads: its catalogue and query frame counts, refused when its
/// scores are of query groups (the filter runs over frames in time order).
struct FilterInput {
    path: PathBuf,
    origin: String,
    locations: LocationCatalog,
    queries: TraversalCounts,
}

impl FilterInput {
    fn open(path: &Path) -> Result<FilterInput> {
        let origin = path.display().to_string();
        let (table, _) = open_scores(path)?;
        if table.queries.is_some() {
            return Err(Error::FilterGroupQueries { origin });
        }
        Ok(FilterInput {
            path: path.to_path_buf(),
            origin,
            locations: table.locations,
            queries: table.provenance.traversals,
        })
    }

    /// One pass over the scores: every query frame's observation in order, to `emit`, until it
    /// returns `false`.
    fn frames(&self, mut emit: impl FnMut(&str, u32, &[(u32, f64)]) -> Result<bool>) -> Result<()> {
        let mut reader = TableReader::open_with_batch_size(&self.path, Table::Scores, READ_BATCH)?;
        let mut frames = larc_hmm::FrameObservations::new(&self.locations, &self.queries);
        let more = std::cell::Cell::new(true);
        let mut sink = |t: &str, q: u32, o: &[(u32, f64)]| -> Result<()> {
            if more.get() {
                more.set(emit(t, q, o)?);
            }
            Ok(())
        };
        for batch in reader.by_ref() {
            let rows = scores::from_batch(&batch?, &self.origin)?;
            frames
                .add(&rows, &mut sink)
                .map_err(|e| e.within(&self.origin))?;
            if !more.get() {
                return Ok(());
            }
        }
        frames.finish(&mut sink).map_err(|e| e.within(&self.origin))
    }

    /// The first frames of each query traversal, `budget` in all (in traversal order), as
    /// observation sequences for learning.
    fn sequences(&self, budget: usize) -> Result<Vec<larc_hmm::QuerySequence>> {
        let mut frames: BTreeMap<String, Vec<Vec<(u32, f64)>>> = BTreeMap::new();
        let mut taken = 0usize;
        self.frames(|t, _, o| {
            if taken >= budget {
                return Ok(false);
            }
            frames.entry(t.to_owned()).or_default().push(o.to_vec());
            taken += 1;
            Ok(true)
        })?;
        Ok(frames
            .into_iter()
            .map(|(t, f)| larc_hmm::QuerySequence::new(t, &f))
            .collect())
    }
}

/// The calibration of a scores table's observations ([`larc_hmm::calibrate`], with the default
/// settings when `params` has none), learned from its first query frames as a filter run with
/// `hmm.calibrate` learns it. For a run that did not calibrate (the thesis profile): what its
/// scores would have been calibrated to, without changing any table of it.
pub fn calibrate_scores(
    scores_table: &Path,
    params: &larc_hmm::Params,
) -> Result<larc_hmm::Calibration> {
    let input = FilterInput::open(scores_table)?;
    let cp = params.calibrate.clone().unwrap_or_default();
    calibration_of(params, &cp, &input.locations, |budget| {
        input.sequences(budget)
    })
    .map_err(|e| e.within(&input.origin))
}

/// Runs the HMM filter (thesis eq. 4.1) over a scores table and writes the posteriors. With
/// `params.calibrate` and/or `params.learn`, the model is resolved from the query frames first
/// ([`FilterModel::resolve`]) and the filter runs with it; the table's `larc.params` are
/// `params` as given, `larc.calibration` the calibration and `larc.learned` the learned model.
///
/// Memory holds the map's beliefs and a window of observations, not the scores: each query
/// traversal's route run and multistart runs are separate passes over the table.
pub fn filter(
    scores_table: &Input,
    out: &Path,
    params: &larc_hmm::Params,
    progress: &Progress,
) -> Result<Filtered> {
    params.validate()?;
    let input = FilterInput::open(&scores_table.path)?;
    let origin = input.origin.clone();
    if params.calibrate.is_some() || params.learn.is_some() {
        progress.start("learn", 1);
    }
    let resolved = FilterModel::resolve(params, &input.locations, |budget| input.sequences(budget))
        .map_err(|e| e.within(&origin))?;
    if params.calibrate.is_some() || params.learn.is_some() {
        progress.inc(1);
        progress.finish();
    }
    let model = &resolved.params;
    let proto = larc_hmm::ForwardFilter::new(&input.locations, model)?;
    if model.full_posterior {
        let lens: Vec<usize> = input.queries.values().map(|&n| n as usize).collect();
        larc_hmm::check_full_posterior(&lens, input.locations.len(), model)?;
    }

    let frames: u64 = input.queries.values().map(|&n| u64::from(n)).sum();
    progress.start("filter", frames);
    let prov = filter_provenance(
        params,
        (&scores_table.name, &scores_table.hash()?),
        &input.queries,
        &input.locations,
        &resolved,
    )?;
    let mut writer = tables::TableWriter::create(out, Table::Posteriors)?;
    let mut write = |rows: &[posteriors::PosteriorRow]| -> Result<()> {
        writer.write(&posteriors::to_batch(rows)?)?;
        Ok(())
    };
    let mut pending = Rebatch::new();
    let catalog = &input.locations;
    for (traversal, &len) in &input.queries {
        // Per traversal: the route run, then the multistart runs, as the table lists them.
        if model.route {
            let mut run = larc_hmm::RouteRun::new(&proto, traversal, catalog, model);
            input.frames(|t, _, o| {
                if t == traversal {
                    pending.push(vec![run.step(o)?], &mut write)?;
                    progress.inc(1);
                }
                Ok(true)
            })?;
        }
        if model.multistart {
            let mut runs =
                larc_hmm::MultistartRuns::new(&proto, traversal, len as usize, catalog, model);
            input.frames(|t, _, o| {
                if t == traversal {
                    pending.push(runs.push(o.to_vec())?, &mut write)?;
                }
                Ok(true)
            })?;
            pending.push(runs.finish()?, &mut write)?;
        }
    }
    pending.finish(&mut write)?;
    progress.finish();
    Ok(Filtered {
        written: writer.finish(&prov)?,
        learned: resolved.learned,
        calibration: resolved.calibration,
    })
}

/// The learned model of a posteriors table in a few numbers (no EM history): the band, jump,
/// calibration, log-likelihood before and after, iterations and convergence. `None` when the
/// table did not learn (or its `larc.learned` does not parse).
pub fn learned_summary(prov: &Provenance, origin: &str) -> Option<serde_json::Value> {
    let m: larc_hmm::LearnedModel = prov.extra_json("learned", origin).ok().flatten()?;
    Some(learned_json(&m))
}

/// [`learned_summary`] of a model.
pub fn learned_json(m: &larc_hmm::LearnedModel) -> serde_json::Value {
    serde_json::json!({
        "transition": m.params.transition,
        "transition_start": m.params.transition_start,
        "jump": m.params.jump,
        "beta": m.params.beta,
        "floor": m.params.floor,
        "initial_log_likelihood": m.initial_log_likelihood,
        "log_likelihood": m.log_likelihood,
        "iterations": m.iterations,
        "converged": m.converged,
        "sequences": m.sequences,
        "steps": m.steps,
    })
}

/// The calibration a posteriors table recorded (`larc.calibration`), if it calibrated.
pub fn recorded_calibration(
    prov: &Provenance,
    origin: &str,
) -> Result<Option<larc_hmm::Calibration>> {
    Ok(prov.extra_json("calibration", origin)?)
}

/// [`recorded_calibration`] in a few numbers, for reports: the filter's exponent and floor, the
/// single-frame exponents, τ and the fit.
pub fn calibration_json(
    c: &larc_hmm::Calibration,
    filtered: &larc_hmm::Params,
) -> serde_json::Value {
    serde_json::json!({
        "beta": filtered.beta,
        "floor": filtered.floor,
        "weights": c.weights,
        "single_frame": c.single_frame,
        "relative_floor": c.floor,
        "tau": c.tau,
        "fit": c.fit,
        "fit_uniform": c.fit_uniform,
        "rounds": c.rounds,
        "converged": c.converged,
        "frames": c.frames,
    })
}

/// The model a posteriors table was filtered with: its learned model (`larc.learned`) when it
/// learned one, else its `larc.params` with its calibration (`larc.calibration`) when it
/// calibrated, else its `larc.params`.
pub fn filter_model(prov: &Provenance, origin: &str) -> Result<FilterModel> {
    let learned: Option<larc_hmm::LearnedModel> = prov.extra_json("learned", origin)?;
    let calibration = recorded_calibration(prov, origin)?;
    let given: larc_hmm::Params =
        serde_json::from_value(prov.params.clone()).map_err(|source| Error::NotHmmParams {
            origin: origin.to_owned(),
            source,
        })?;
    let params = match (&learned, &calibration) {
        (Some(m), _) => m.params.clone(),
        (None, Some(c)) => c.filter_params(&given),
        (None, None) => given,
    };
    Ok(FilterModel {
        params,
        calibration,
        learned,
    })
}

/// The provenance of a posteriors table: the parameters as given, the scores it filtered (name
/// and content hash), their query frame counts and catalogue, and the learned model when it
/// learned one. Every writer of posteriors uses it.
pub fn filter_provenance(
    params: &larc_hmm::Params,
    (scores_name, scores_hash): (&str, &str),
    queries: &TraversalCounts,
    locations: &LocationCatalog,
    model: &FilterModel,
) -> Result<Provenance> {
    let mut prov = Provenance::new(Table::Posteriors, "filter", serde_json::to_value(params)?)
        .with_input(scores_name, scores_hash)
        .with_traversals(queries.clone())
        .with_extra("locations", locations.to_json());
    if let Some(c) = &model.calibration {
        prov = prov.with_extra("calibration", serde_json::to_string(c)?);
    }
    if let Some(m) = &model.learned {
        prov = prov.with_extra("learned", serde_json::to_string(m)?);
    }
    Ok(prov)
}

/// [`filter`] over score rows already in memory (the traversal a Zenoh node received): the same
/// calibration, learning and runs, rows in the table's order, with the model it filtered with.
pub fn filter_rows(
    scores: &[scores::ScoreRow],
    locations: &LocationCatalog,
    queries: &TraversalCounts,
    params: &larc_hmm::Params,
) -> Result<(Vec<posteriors::PosteriorRow>, FilterModel)> {
    let resolved = FilterModel::resolve(params, locations, |budget| {
        let seqs = larc_hmm::sequences(scores, locations, queries)?;
        Ok(first_frames(seqs, budget))
    })?;
    let rows = larc_hmm::filter(scores, locations, queries, &resolved.params)?;
    Ok((rows, resolved))
}

/// The first `budget` frames of `seqs`, shared in sequence order.
fn first_frames(seqs: Vec<larc_hmm::QuerySequence>, budget: usize) -> Vec<larc_hmm::QuerySequence> {
    let mut left = budget;
    seqs.into_iter()
        .map(|s| {
            let take = s.len().min(left);
            left -= take;
            if take == s.len() { s } else { s.prefix(take) }
        })
        .collect()
}
