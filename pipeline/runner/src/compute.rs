//! What each node of the plan computes: the stage functions over whole tables, called with the
//! run folder's artifacts as [`Input`]s (opened under the run root, named relative to it, so
//! tables name their inputs the same way in every run folder).

use std::path::{Path, PathBuf};

use crate::plan::{Node, NodeKind, frames_of, needs_time};
use crate::{Error, PipelineFile, Result, read_kidnap_json};
use larc_io::progress::Progress;
use larc_io::run_folder::write_atomic;
use larc_io::tables::{Input, WrittenTable};

/// Computes `node` of pipeline `p` into `out` (its artifact's path).
pub fn compute(
    node: &Node,
    p: &PipelineFile,
    root: &Path,
    out: &Path,
    progress: &Progress,
) -> Result<WrittenTable> {
    let at = |rel: String| Input::in_run(root, rel);
    let all = |kind: &str, ts: &[String]| -> Vec<Input> {
        ts.iter()
            .map(|t| at(format!("{kind}/{t}.parquet")))
            .collect()
    };
    // larc-kernels' stage functions return its error: `?` makes it [`Error::Kernels`].
    Ok(match &node.kind {
        NodeKind::Decode(t) => decode(p, t, out, progress)?,
        NodeKind::Keypoints(t) => {
            larc_kernels::keypoints::keypoints(
                &Input::in_run(root, frames_of(t)),
                out,
                &p.keypoints,
                None,
                progress,
            )?
            .0
        }
        NodeKind::Histograms(t) => larc_kernels::histograms::histograms(
            &Input::in_run(root, frames_of(t)),
            &at(format!("keypoints/{t}.parquet")),
            out,
            &p.histograms,
            progress,
        )?,
        NodeKind::Vocabulary => larc_kernels::vocabulary::train_many(
            &all("descriptors", &p.roles.vocabulary),
            out,
            &p.vocabulary,
            progress,
        )?,
        NodeKind::Words(t) => larc_kernels::vocabulary::assign(
            &at("vocabulary.parquet".into()),
            &at(format!("descriptors/{t}.parquet")),
            out,
            progress,
        )?,
        NodeKind::Index => {
            let iparams = p.tfidf.index_params();
            let words = all("words", &p.roles.reference);
            let ts = timestamps(root, needs_time(iparams.location), &p.roles.reference)?;
            larc_kernels::index::index(&words, out, &iparams, ts.as_ref(), progress)?
        }
        NodeKind::Scores(q) => {
            let sparams = p.tfidf.score_params();
            let ts = timestamps(root, needs_time(sparams.query), std::slice::from_ref(q))?;
            larc_kernels::score::score(
                &at("location_index.parquet".into()),
                &at(format!("words/{q}.parquet")),
                out,
                &sparams,
                ts.as_ref(),
                p.tfidf.exclude_recent,
                progress,
            )?
        }
        NodeKind::Global(c, t) => larc_kernels::global::global_descriptors(
            &Input::in_run(root, frames_of(t)),
            out,
            &p.channel_params(*c),
            progress,
        )?,
        NodeKind::GlobalScores(c, q) => {
            let dir = crate::plan::descriptor_dir(*c);
            larc_kernels::global::global_scores(
                &all(dir, &p.roles.reference),
                &at(format!("{dir}/{q}.parquet")),
                out,
                &p.channel_params(*c),
                (p.tfidf.exclude_recent, p.tfidf.top_k),
                progress,
            )?
        }
        NodeKind::Fusion(q) => {
            use larc_kernels::fusion::{ChannelScores, FusionChannel};
            let mut channels: Vec<FusionChannel> = p
                .global_channels()
                .iter()
                .map(|c| FusionChannel {
                    name: c.name().to_owned(),
                    table: at(format!("channels/{}/{q}.parquet", c.name())),
                    kind: ChannelScores::ZExp,
                })
                .collect();
            if p.profile == crate::pipeline_file::Profile::Fused {
                channels.push(FusionChannel {
                    name: "words".to_owned(),
                    table: at(format!("channels/words/{q}.parquet")),
                    kind: ChannelScores::Tfidf,
                });
            }
            larc_kernels::fusion::fuse(&channels, out, &p.hmm, p.tfidf.top_k, progress)?
        }
        NodeKind::Posteriors(q) => {
            larc_kernels::filter::filter(&at(format!("scores/{q}.parquet")), out, &p.hmm, progress)?
                .written
        }
        NodeKind::Sequence(q) => {
            let c = larc_global::Channel::Thumbnail;
            let dir = crate::plan::descriptor_dir(c);
            larc_kernels::sequence::seqslam(
                &all(dir, &p.roles.reference),
                &at(format!("{dir}/{q}.parquet")),
                out,
                (&p.channel_params(c), &p.global.seqslam),
                &p.hmm,
                progress,
            )?
        }
        NodeKind::Truth(q) => larc_kernels::metrics::truth(
            &at(format!("scores/{q}.parquet")),
            &truth_of(p, q),
            node.params.clone(),
            out,
        )?,
        NodeKind::Kidnap => kidnap(p, root, out)?,
        NodeKind::Metrics => metrics(p, root, out)?,
    })
}

fn decode(p: &PipelineFile, t: &str, out: &Path, progress: &Progress) -> Result<WrittenTable> {
    let input = &p.inputs[t];
    let bound = |b: &Option<String>| {
        b.as_deref()
            .map(larc_ingest::decode::TimeBound::parse)
            .transpose()
    };
    let req = larc_ingest::decode::DecodeRequest {
        inputs: input.files(),
        out: out.to_path_buf(),
        topics: input.topics.clone(),
        traversal: Some(t.to_owned()),
        skip_bad: false,
        start: bound(&input.start)?,
        end: bound(&input.end)?,
        params: p.decode.clone(),
    };
    let summary = larc_ingest::decode::decode(&req, progress)?;
    Ok(WrittenTable {
        path: summary.out,
        rows: summary.rows,
        bytes: summary.bytes,
        hash: larc_io::tables::hash_file(out)?,
    })
}

/// Frame timestamps of traversals, when a time grouping needs them.
fn timestamps(
    root: &Path,
    wanted: bool,
    traversals: &[String],
) -> Result<Option<larc_tfidf::Timestamps>> {
    if !wanted {
        return Ok(None);
    }
    let paths: Vec<PathBuf> = traversals.iter().map(|t| root.join(frames_of(t))).collect();
    Ok(Some(larc_kernels::index::read_timestamps(&paths)?))
}

fn kidnap(p: &PipelineFile, root: &Path, out: &Path) -> Result<WrittenTable> {
    let Some(k) = &p.kidnap else {
        return Err(Error::NoKidnap);
    };
    let grouping: larc_tfidf::Grouping = k.location.parse().map_err(Error::KidnapLocation)?;
    let words = |ts: &[String]| -> Vec<Input> {
        ts.iter()
            .map(|t| Input::in_run(root, format!("words/{t}.parquet")))
            .collect()
    };
    let (outcome, _) = larc_kernels::kidnap::kidnap(
        &words(&k.a),
        &words(&k.b),
        grouping,
        p.tfidf.norm,
        &k.labels,
        out.parent(),
    )?;
    write_atomic(
        &root.join("kidnap/outcome.json"),
        serde_json::to_string_pretty(&outcome)?.as_bytes(),
    )?;
    Ok(WrittenTable {
        path: out.to_path_buf(),
        rows: larc_io::tables::peek(out)?.1,
        bytes: std::fs::metadata(out)
            .map_err(|source| Error::Read {
                path: out.to_path_buf(),
                source,
            })?
            .len(),
        hash: larc_io::tables::hash_file(out)?,
    })
}

/// The ground truth of query traversal `q`'s metrics.
fn truth_of(p: &PipelineFile, q: &str) -> larc_kernels::metrics::TruthSpec {
    let gt = &p.ground_truth;
    match (&gt.matches_bmp, &gt.matches_csv) {
        (Some(b), _) => larc_kernels::metrics::TruthSpec::MatchBmp(b.clone()),
        (None, Some(c)) => larc_kernels::metrics::TruthSpec::MatchCsv(c.clone()),
        (None, None) if p.tfidf.query != larc_tfidf::Grouping::Image => {
            larc_kernels::metrics::TruthSpec::Labels
        }
        (None, None) => larc_kernels::metrics::TruthSpec::FrameAligned {
            tolerance: gt.tolerance,
            settings: gt
                .settings
                .iter()
                .filter(|(a, _)| *a == q)
                .map(|(a, b)| (a.clone(), b.clone()))
                .collect(),
        },
    }
}

/// The metrics table and `metrics.json` (written with it, so that the two always agree), each
/// query traversal's counted against its `truth/<q>` table.
fn metrics(p: &PipelineFile, root: &Path, out: &Path) -> Result<WrittenTable> {
    let mut rows = Vec::new();
    let (mut lar, mut larc) = (serde_json::Map::new(), serde_json::Map::new());
    let mut filtered = Vec::new();
    for q in &p.roles.queries {
        let scores = root.join(format!("scores/{q}.parquet"));
        let spec = truth_of(p, q);
        let truth = larc_kernels::metrics::read_truth(&root.join(format!("truth/{q}.parquet")))?;
        let (report, r) = larc_kernels::metrics::retrieval_metrics(&scores, &truth, &p.metrics)?;
        rows.extend(r);
        lar.insert(q.clone(), serde_json::to_value(&report)?);
        // Route metrics: frame-aligned ground truth or a table of matches.
        let post = root.join(format!("posteriors/{q}.parquet"));
        if p.tfidf.query == larc_tfidf::Grouping::Image
            && !matches!(spec, larc_kernels::metrics::TruthSpec::Labels)
        {
            let (report, r) = larc_kernels::metrics::route_metrics(&post, Some(&scores), &truth)?;
            rows.extend(r);
            larc.insert(q.clone(), serde_json::to_value(&report)?);
        }
        if p.tfidf.query == larc_tfidf::Grouping::Image {
            filtered.push(q.clone());
        }
    }
    filtered.sort();
    let mut m = serde_json::Map::new();
    m.insert("lar".into(), serde_json::Value::Object(lar));
    m.insert("larc".into(), serde_json::Value::Object(larc));
    m.insert(
        "models".into(),
        crate::filter_models(root, filtered.iter())?,
    );
    if p.kidnap.is_some() {
        let (_, krows) = larc_io::tables::read_rows(
            &root.join("kidnap/metrics.parquet"),
            larc_schemas::Table::Metrics,
            larc_schemas::metrics::from_batch,
        )?;
        rows.extend(krows);
    }
    let prov = larc_schemas::Provenance::new(
        larc_schemas::Table::Metrics,
        "metrics",
        serde_json::json!({"ground_truth": p.ground_truth}),
    );
    let written =
        larc_io::tables::write_table(out, &prov, &[larc_schemas::metrics::to_batch(&rows)?])
            .map_err(|e| Error::WriteMetrics(Box::new(e)))?;
    m.insert("kidnap".into(), read_kidnap_json(root, p.kidnap.is_some())?);
    write_atomic(
        &root.join("metrics.json"),
        serde_json::to_string_pretty(&serde_json::Value::Object(m))?.as_bytes(),
    )?;
    Ok(written)
}
