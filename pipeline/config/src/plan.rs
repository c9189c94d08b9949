//! The graph of a run: one [`Node`] per artifact, in an order where every node comes after
//! the nodes it reads, with the stage, parameters and inputs that make its key.
//!
//! The plan is the one description of a run that every engine executes: the local engine runs
//! the nodes one after another in this process, the Ray engine runs them as tasks across
//! machines (the per-frame and per-query nodes split into shards). Both compute the same key for
//! a node from the same inputs, so a folder made by one engine is current for the other.

use std::path::{Path, PathBuf};

use crate::{Error, PipelineFile, Result};
use larc_kernels::stage::StageId;

/// What a node computes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum NodeKind {
    /// `frames/<t>`: a traversal's recordings or image folder decoded.
    Decode(String),
    /// `keypoints/<t>`.
    Keypoints(String),
    /// `descriptors/<t>`.
    Histograms(String),
    /// `vocabulary`, from the vocabulary traversals' descriptors.
    Vocabulary,
    /// `words/<t>`.
    Words(String),
    /// `location_index`, from the reference traversals' words.
    Index,
    /// `scores/<q>`.
    Scores(String),
    /// `global/<t>` (shift-HOG), `regional/<t>` or `thumbnail/<t>`: a whole-image channel's
    /// descriptors (the robust, fused and baseline profiles).
    Global(larc_global::Channel, String),
    /// A whole-image channel's scores of query traversal `q`: `scores/<q>` when it is the run's
    /// only channel, else `channels/<channel>/<q>`.
    GlobalScores(larc_global::Channel, String),
    /// `scores/<q>` fused from every channel's `channels/<channel>/<q>` (the robust profile's
    /// two whole-image channels; the fused profile's and the words').
    Fusion(String),
    /// `posteriors/<q>`.
    Posteriors(String),
    /// `posteriors/<q>` of the baseline: SeqSLAM's sequence search over the thumbnails.
    Sequence(String),
    /// `truth/<q>`: the ground truth of query traversal `q` resolved against the map of its
    /// scores.
    Truth(String),
    /// `kidnap`: the thesis §3.2 experiment.
    Kidnap,
    /// `metrics` of everything.
    Metrics,
}

/// Where a node's input comes from, for its key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// Another node's artifact (its content hash).
    Node(String),
    /// A file or folder outside the run (its content identity).
    File(PathBuf),
}

/// One artifact of the run.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    /// The manifest name: `frames/day_left`, `vocabulary`, …
    pub name: String,
    /// The stage that makes it (`larc stage NAME` takes its name).
    pub stage: StageId,
    /// Its file, relative to the run folder.
    pub rel: String,
    /// Files the stage writes besides its table, relative to the run folder.
    pub extras: Vec<String>,
    /// The parameters its key covers.
    pub params: serde_json::Value,
    /// What it reads, in key order.
    pub inputs: Vec<Source>,
    pub kind: NodeKind,
}

impl Node {
    fn new(
        kind: NodeKind,
        stage: StageId,
        name: String,
        params: serde_json::Value,
        inputs: Vec<Source>,
    ) -> Node {
        Node {
            rel: format!("{name}.parquet"),
            name,
            stage,
            extras: Vec::new(),
            params,
            inputs,
            kind,
        }
    }

    /// The names of the nodes it reads.
    pub fn upstream(&self) -> impl Iterator<Item = &str> {
        self.inputs.iter().filter_map(|i| match i {
            Source::Node(n) => Some(n.as_str()),
            Source::File(_) => None,
        })
    }
}

/// The metrics in JSON (written by the metrics node with its table; `report` and `compare`
/// read it, so it is verified like the table).
pub const METRICS_JSON: &str = "metrics.json";

/// Files that kidnapping writes besides its metrics table: each partition's scores and the
/// truth its forced choices were counted against.
pub const KIDNAP_EXTRAS: [&str; 5] = [
    "kidnap/outcome.json",
    "kidnap/scores_A.parquet",
    "kidnap/scores_B.parquet",
    "kidnap/truth_A.parquet",
    "kidnap/truth_B.parquet",
];

fn node(kind: &str, t: &str) -> Source {
    Source::Node(format!("{kind}/{t}"))
}

/// Whether a grouping needs frame timestamps (time windows).
pub fn needs_time(g: larc_tfidf::Grouping) -> bool {
    matches!(g, larc_tfidf::Grouping::Time(_))
}

/// The nodes of a (validated, path-resolved) pipeline, in execution order.
pub fn plan(p: &PipelineFile) -> Result<Vec<Node>> {
    let nodes = thesis_plan(p)?;
    if p.profile == crate::Profile::Thesis {
        return Ok(nodes);
    }
    global_plan(p, nodes)
}

/// Where a whole-image channel's descriptors go.
pub fn descriptor_dir(channel: larc_global::Channel) -> &'static str {
    match channel {
        larc_global::Channel::ShiftHog => "global",
        larc_global::Channel::Regional => "regional",
        larc_global::Channel::Thumbnail => "thumbnail",
    }
}

/// The robust, fused and baseline profiles' plan: the thesis plan with the scores made by the
/// whole-image channels (each channel's descriptors of the reference and query traversals, its
/// scores, and their fusion when there are several), and without the keypoint channels' nodes
/// unless the words are a channel (fused) or kidnapping needs them.
fn global_plan(p: &PipelineFile, thesis: Vec<Node>) -> Result<Vec<Node>> {
    let channels = p.global_channels();
    let mut described: Vec<&String> = p.roles.reference.iter().chain(&p.roles.queries).collect();
    described.sort();
    described.dedup();
    let words = p.profile == crate::Profile::Fused;
    let fuses = p.fuses();
    let mut nodes = Vec::new();
    for n in thesis {
        let keep = match &n.kind {
            NodeKind::Keypoints(_)
            | NodeKind::Histograms(_)
            | NodeKind::Vocabulary
            | NodeKind::Words(_) => p.kidnap.is_some() || words,
            NodeKind::Index => words,
            _ => true,
        };
        match &n.kind {
            NodeKind::Scores(q) => {
                for &c in &channels {
                    nodes.push(channel_scores_node(p, c, q, fuses)?);
                }
                if fuses {
                    nodes.extend(fusion_nodes(p, &n, q, &channels, words));
                }
            }
            NodeKind::Posteriors(q) if p.profile == crate::Profile::Baseline => {
                let mut n = n.clone();
                let dir = descriptor_dir(larc_global::Channel::Thumbnail);
                n.kind = NodeKind::Sequence(q.clone());
                n.params = serde_json::json!({"hmm": p.hmm, "seqslam": p.global.seqslam, "global": p.channel_params(larc_global::Channel::Thumbnail)});
                n.inputs = p.roles.reference.iter().map(|t| node(dir, t)).collect();
                n.inputs.push(node(dir, q));
                nodes.push(n);
            }
            NodeKind::Decode(t) if described.contains(&t) => {
                let t = t.clone();
                nodes.push(n);
                for &c in &channels {
                    let dir = descriptor_dir(c);
                    nodes.push(Node::new(
                        NodeKind::Global(c, t.clone()),
                        StageId::Global,
                        format!("{dir}/{t}"),
                        larc_kernels::global::descriptor_params(&p.channel_params(c)),
                        vec![node("frames", &t)],
                    ));
                }
            }
            _ if keep => nodes.push(n),
            _ => {}
        }
    }
    Ok(nodes)
}

/// A whole-image channel's scores of query traversal `q` (`channels/<channel>/<q>` when
/// `fused`, else `scores/<q>`).
fn channel_scores_node(
    p: &PipelineFile,
    c: larc_global::Channel,
    q: &str,
    fused: bool,
) -> Result<Node> {
    let dir = descriptor_dir(c);
    let mut inputs: Vec<Source> = p.roles.reference.iter().map(|t| node(dir, t)).collect();
    inputs.push(node(dir, q));
    let name = if fused {
        format!("channels/{}/{q}", c.name())
    } else {
        format!("scores/{q}")
    };
    let gparams = serde_json::to_value(p.channel_params(c))?;
    Ok(Node::new(
        NodeKind::GlobalScores(c, q.to_owned()),
        StageId::Scores,
        name,
        serde_json::json!({"global": gparams, "exclude_recent": p.tfidf.exclude_recent, "top_k": p.tfidf.top_k}),
        inputs,
    ))
}

/// The fusion of query traversal `q`'s channels into `scores/<q>`, and, with `words`, the
/// words' TF-IDF scores (the thesis' node, as `channels/words/<q>`) before it.
fn fusion_nodes(
    p: &PipelineFile,
    words_scores: &Node,
    q: &str,
    channels: &[larc_global::Channel],
    words: bool,
) -> Vec<Node> {
    let mut out = Vec::new();
    let mut inputs: Vec<Source> = channels
        .iter()
        .map(|c| node(&format!("channels/{}", c.name()), q))
        .collect();
    let mut names: Vec<&str> = channels.iter().map(|c| c.name()).collect();
    if words {
        let mut w = words_scores.clone();
        w.name = format!("channels/words/{q}");
        w.rel = format!("{}.parquet", w.name);
        out.push(w);
        inputs.push(node("channels/words", q));
        names.push("words");
    }
    let params = serde_json::json!({
        "channels": names,
        "top_k": p.tfidf.top_k,
        "hmm": p.hmm,
    });
    out.push(Node::new(
        NodeKind::Fusion(q.to_owned()),
        StageId::Scores,
        format!("scores/{q}"),
        params,
        inputs,
    ));
    out
}

/// The thesis' plan: every stage of the keypoint channels, TF-IDF scores.
fn thesis_plan(p: &PipelineFile) -> Result<Vec<Node>> {
    let mut nodes = Vec::new();
    let traversals = p.used_traversals();
    for t in &traversals {
        let input = &p.inputs[t];
        let decode_params = serde_json::json!({"decode": p.decode, "input": {"topics": input.topics, "start": input.start, "end": input.end}});
        nodes.push(Node::new(
            NodeKind::Decode(t.clone()),
            StageId::Decode,
            format!("frames/{t}"),
            decode_params,
            input.files().into_iter().map(Source::File).collect(),
        ));
        nodes.push(Node::new(
            NodeKind::Keypoints(t.clone()),
            StageId::Keypoints,
            format!("keypoints/{t}"),
            serde_json::to_value(&p.keypoints)?,
            vec![node("frames", t)],
        ));
        nodes.push(Node::new(
            NodeKind::Histograms(t.clone()),
            StageId::Histograms,
            format!("descriptors/{t}"),
            serde_json::to_value(&p.histograms)?,
            vec![node("frames", t), node("keypoints", t)],
        ));
    }
    nodes.push(Node::new(
        NodeKind::Vocabulary,
        StageId::Vocabulary,
        "vocabulary".to_owned(),
        serde_json::to_value(&p.vocabulary)?,
        p.roles
            .vocabulary
            .iter()
            .map(|t| node("descriptors", t))
            .collect(),
    ));
    for t in &traversals {
        nodes.push(Node::new(
            NodeKind::Words(t.clone()),
            StageId::Words,
            format!("words/{t}"),
            serde_json::json!({}),
            vec![
                Source::Node("vocabulary".to_owned()),
                node("descriptors", t),
            ],
        ));
    }
    let iparams = p.tfidf.index_params();
    let mut index_inputs: Vec<Source> =
        p.roles.reference.iter().map(|t| node("words", t)).collect();
    if needs_time(iparams.location) {
        index_inputs.extend(p.roles.reference.iter().map(|t| node("frames", t)));
    }
    nodes.push(Node::new(
        NodeKind::Index,
        StageId::Index,
        "location_index".to_owned(),
        serde_json::to_value(&iparams)?,
        index_inputs,
    ));
    let sparams = p.tfidf.score_params();
    let mut metric_scores = Vec::new();
    let mut metric_posteriors = Vec::new();
    let mut metric_truths = Vec::new();
    for q in &p.roles.queries {
        let mut inputs = vec![Source::Node("location_index".to_owned()), node("words", q)];
        if needs_time(sparams.query) {
            inputs.push(node("frames", q));
        }
        nodes.push(Node::new(
            NodeKind::Scores(q.clone()),
            StageId::Scores,
            format!("scores/{q}"),
            serde_json::json!({"score": sparams, "exclude_recent": p.tfidf.exclude_recent}),
            inputs,
        ));
        metric_scores.push(node("scores", q));
        if sparams.query == larc_tfidf::Grouping::Image {
            nodes.push(Node::new(
                NodeKind::Posteriors(q.clone()),
                StageId::Posteriors,
                format!("posteriors/{q}"),
                serde_json::to_value(&p.hmm)?,
                vec![node("scores", q)],
            ));
            metric_posteriors.push(node("posteriors", q));
        }
        nodes.push(truth_node(p, q)?);
        metric_truths.push(node("truth", q));
    }
    let mut metric_inputs: Vec<Source> = sorted(metric_scores);
    metric_inputs.extend(sorted(metric_posteriors));
    metric_inputs.extend(sorted(metric_truths));
    if let Some(k) = &p.kidnap {
        let mut kidnap = Node::new(
            NodeKind::Kidnap,
            StageId::Kidnap,
            "kidnap".to_owned(),
            serde_json::json!({"kidnap": k, "norm": p.tfidf.norm}),
            k.a.iter().chain(&k.b).map(|t| node("words", t)).collect(),
        );
        kidnap.rel = "kidnap/metrics.parquet".to_owned();
        kidnap.extras = KIDNAP_EXTRAS.iter().map(|e| (*e).to_owned()).collect();
        nodes.push(kidnap);
        metric_inputs.push(Source::Node("kidnap".to_owned()));
    }
    let mut metrics = Node::new(
        NodeKind::Metrics,
        StageId::Metrics,
        "metrics".to_owned(),
        serde_json::json!({"ground_truth": p.ground_truth, "metrics": p.metrics}),
        metric_inputs,
    );
    metrics.extras = vec![METRICS_JSON.to_owned()];
    nodes.push(metrics);
    Ok(nodes)
}

/// `truth/<q>`: the `[ground_truth]` resolved for the queries of `scores/<q>` (its catalogues)
/// and the match file it names, if any.
fn truth_node(p: &PipelineFile, q: &str) -> Result<Node> {
    let gt = &p.ground_truth;
    let mut inputs = vec![node("scores", q)];
    inputs.extend(
        [&gt.matches_bmp, &gt.matches_csv]
            .into_iter()
            .flatten()
            .map(|f| Source::File(f.clone())),
    );
    Ok(Node::new(
        NodeKind::Truth(q.to_owned()),
        StageId::Truth,
        format!("truth/{q}"),
        serde_json::json!({"ground_truth": gt}),
        inputs,
    ))
}

/// Inputs in name order (the metrics' key lists its scores, then its posteriors, by query name).
fn sorted(mut inputs: Vec<Source>) -> Vec<Source> {
    inputs.sort_by(|a, b| match (a, b) {
        (Source::Node(a), Source::Node(b)) => a.cmp(b),
        _ => std::cmp::Ordering::Equal,
    });
    inputs
}

/// The node called `name`.
pub fn find<'a>(nodes: &'a [Node], name: &str) -> Result<&'a Node> {
    nodes
        .iter()
        .find(|n| n.name == name)
        .ok_or_else(|| Error::NoArtifact {
            name: name.to_owned(),
        })
}

/// The frames table of a traversal, relative to the run folder.
pub fn frames_of(t: &str) -> PathBuf {
    Path::new("frames").join(format!("{t}.parquet"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plan of a two-traversal pipeline (map `a`, query `b`) with `head` (a profile line)
    /// and `tail` (more sections).
    fn plan_of(head: &str, tail: &str) -> Vec<Node> {
        let text = format!(
            "{head}\n[inputs.a]\npath = \"a\"\n[inputs.b]\npath = \"b\"\n[roles]\nreference = [\"a\"]\nqueries = [\"b\"]\n{tail}"
        );
        // The profiles that train a vocabulary on purpose name its traversals.
        let sets = if head.contains("thesis") || tail.contains("[kidnap]") {
            vec!["roles.vocabulary=[\"a\"]".to_owned()]
        } else {
            Vec::new()
        };
        plan(&PipelineFile::parse(&text, &sets, "p.toml").unwrap()).unwrap()
    }

    fn names_of(nodes: &[Node]) -> Vec<&str> {
        nodes.iter().map(|n| n.name.as_str()).collect()
    }

    /// Every node's inputs are nodes before it, and no two nodes make one artifact.
    fn assert_ordered(nodes: &[Node]) {
        let mut seen = std::collections::BTreeSet::new();
        for n in nodes {
            for up in n.upstream() {
                assert!(
                    seen.contains(up),
                    "{} reads {up}, which comes later",
                    n.name
                );
            }
            assert!(seen.insert(n.name.as_str()), "{} twice", n.name);
        }
    }

    #[test]
    fn the_default_fuses_both_whole_image_channels_and_the_words() {
        let nodes = plan_of("", "");
        assert_ordered(&nodes);
        let names = names_of(&nodes);
        for n in [
            "frames/a",
            "global/a",
            "regional/b",
            "keypoints/a",
            "vocabulary",
            "location_index",
            "channels/shift_hog/b",
            "channels/regional/b",
            "channels/words/b",
            "scores/b",
            "posteriors/b",
            "metrics",
        ] {
            assert!(names.contains(&n), "{n} is not in {names:?}");
        }
        // The vocabulary is trained on the map when no traversals are named for it.
        let vocabulary = nodes.iter().find(|n| n.name == "vocabulary").unwrap();
        assert_eq!(vocabulary.upstream().collect::<Vec<_>>(), ["descriptors/a"]);
        let fusion = nodes.iter().find(|n| n.name == "scores/b").unwrap();
        assert_eq!(fusion.kind, NodeKind::Fusion("b".into()));
        assert_eq!(fusion.stage, StageId::Scores);
    }

    #[test]
    fn the_robust_profile_has_no_keypoints_unless_kidnapping_needs_them() {
        let nodes = plan_of("profile = \"robust\"", "");
        assert_ordered(&nodes);
        let names = names_of(&nodes);
        assert!(names.contains(&"channels/regional/b"), "{names:?}");
        for n in ["keypoints/a", "vocabulary", "words/b", "channels/words/b"] {
            assert!(!names.contains(&n), "{n} in {names:?}");
        }
        let kidnap = plan_of(
            "profile = \"robust\"",
            "[kidnap]\na = [\"a\"]\nb = [\"b\"]\n",
        );
        assert!(names_of(&kidnap).contains(&"kidnap"));
        assert!(names_of(&kidnap).contains(&"words/a"));
    }

    #[test]
    fn one_channel_writes_the_scores_itself_and_the_baseline_searches_sequences() {
        let nodes = plan_of(
            "profile = \"robust\"",
            "[global]\nchannels = [\"shift_hog\"]\n",
        );
        let scores = nodes.iter().find(|n| n.name == "scores/b").unwrap();
        assert_eq!(
            scores.kind,
            NodeKind::GlobalScores(larc_global::Channel::ShiftHog, "b".into())
        );
        let baseline = plan_of("profile = \"baseline\"", "");
        assert_ordered(&baseline);
        let posteriors = baseline.iter().find(|n| n.name == "posteriors/b").unwrap();
        assert_eq!(posteriors.kind, NodeKind::Sequence("b".into()));
        assert!(names_of(&baseline).contains(&"thumbnail/a"));
    }

    #[test]
    fn the_thesis_plan_is_the_thesis_pipeline_in_stage_order() {
        let nodes = plan_of("profile = \"thesis\"", "");
        assert_ordered(&nodes);
        // Each traversal's front end, then the map, the scores, the filter, the ground truth
        // resolved for the scores' map, and the metrics.
        assert_eq!(
            names_of(&nodes),
            [
                "frames/a",
                "keypoints/a",
                "descriptors/a",
                "frames/b",
                "keypoints/b",
                "descriptors/b",
                "vocabulary",
                "words/a",
                "words/b",
                "location_index",
                "scores/b",
                "posteriors/b",
                "truth/b",
                "metrics"
            ]
        );
        let after_front_end: Vec<StageId> = nodes[6..].iter().map(|n| n.stage).collect();
        assert!(after_front_end.is_sorted(), "{after_front_end:?}");
    }
}
