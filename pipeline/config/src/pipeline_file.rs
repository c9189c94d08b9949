//! Pipeline files: which recordings go in, which role each traversal plays, the ground truth,
//! and every stage's parameters (defaults: the thesis).
//!
//! ```toml
//! [inputs.day_left]
//! path = "../shared/fixtures/mcap/gardens_point_day_left.mcap"
//! [inputs.day_right]
//! path = "../shared/fixtures/mcap/gardens_point_day_right.mcap"
//!
//! [roles]
//! vocabulary = ["day_left"]   # trains the visual vocabulary
//! reference = ["day_left"]    # the map; several = several routes (block-diagonal HMM)
//! queries = ["day_right"]     # localised against the map
//!
//! [ground_truth]
//! tolerance = 2               # frame-aligned: query frame i matches reference frames i±2
//!
//! [tfidf]
//! norm = "thesis"
//! ```
//!
//! Every section is optional except `inputs` and `roles`; unknown keys are errors. Relative
//! paths are resolved against the directory larc is run from, like paths on the command line.
//! `--set section.key=value` overrides any parameter (the value is TOML: `--set
//! hmm.transition=[0.5,0.25,0.25]`, `--set tfidf.norm=l2`; a bare word is a string).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// One input: a traversal, named by its key in `[inputs]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    /// An MCAP recording or a folder of images.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// Several files joined into one traversal in this order (a bag split into files).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub paths: Vec<PathBuf>,
    /// Image topic(s) of the recording; default: its only image topic.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub topics: Vec<String>,
    /// Time range, as `larc decode --start/--end` takes it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<String>,
}

impl InputSpec {
    /// The files of the input, in order.
    pub fn files(&self) -> Vec<PathBuf> {
        self.path
            .iter()
            .cloned()
            .chain(self.paths.iter().cloned())
            .collect()
    }
}

/// Which traversal plays which part.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Roles {
    /// Traversals whose descriptors train the vocabulary (only the profiles that use visual
    /// words need them: thesis, fused, or any profile with `[kidnap]`; the fused profile, the
    /// default, trains on the `reference` traversals when none are named).
    #[serde(default)]
    pub vocabulary: Vec<String>,
    /// The map: its images are the known locations. Several traversals are several routes.
    pub reference: Vec<String>,
    /// Traversals localised against the map.
    #[serde(default)]
    pub queries: Vec<String>,
}

/// How the right answers are known.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GroundTruthSpec {
    /// Frame-aligned tolerance: query frame i matches reference frames within ±tolerance.
    pub tolerance: u32,
    /// Which reference traversal each query traversal follows (default: the only one).
    pub settings: BTreeMap<String, String>,
    /// Instead of frame alignment: a match matrix image (RTAB-Map `samples_GT.bmp`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matches_bmp: Option<PathBuf>,
    /// Instead of frame alignment: a CSV of matches.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub matches_csv: Option<PathBuf>,
}

impl Default for GroundTruthSpec {
    fn default() -> Self {
        GroundTruthSpec {
            tolerance: 2,
            settings: BTreeMap::new(),
            matches_bmp: None,
            matches_csv: None,
        }
    }
}

/// The kidnapping experiment (thesis §3.2), when wanted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KidnapSpec {
    /// Traversals of the first set of locations.
    pub a: Vec<String>,
    /// Traversals of the second set.
    pub b: Vec<String>,
    /// What a location is: `group` (one traversal, e.g. a panorama), `window:N`, `time:S`.
    #[serde(default = "default_kidnap_location")]
    pub location: String,
    /// Which place each traversal shows (traversal → label), for group locations.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub labels: BTreeMap<String, String>,
}

fn default_kidnap_location() -> String {
    "window:10".to_owned()
}

/// The TF-IDF stage's parameters: the index part and the scoring part in one section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TfidfSection {
    /// What a location is: image, group, window:N, time:S.
    pub location: larc_tfidf::Grouping,
    /// Vocabulary levels that count as terms (empty: all).
    pub levels: Vec<u8>,
    /// Channels used (empty: all).
    pub channels: Vec<String>,
    /// Locations whose self-score is below this fraction of the median are reported as
    /// under-represented (thesis §3.3).
    pub under_fraction: f64,
    /// What a query is: image, group, window:N, time:S.
    pub query: larc_tfidf::Grouping,
    /// thesis, l1, l2, cosine, dbow-l1.
    pub norm: larc_tfidf::Norm,
    /// Best K locations kept per query (0: all non-zero scores).
    pub top_k: u32,
    /// Loop closure: a query frame matches only locations of its own traversal that end at
    /// least this many frames before it (0: off).
    pub exclude_recent: u32,
}

impl Default for TfidfSection {
    fn default() -> Self {
        let i = larc_tfidf::IndexParams::default();
        let s = larc_tfidf::ScoreParams::default();
        TfidfSection {
            location: i.location,
            levels: i.levels,
            channels: i.channels,
            under_fraction: i.under_fraction,
            query: s.query,
            norm: s.norm,
            top_k: s.top_k,
            exclude_recent: 0,
        }
    }
}

impl TfidfSection {
    pub fn index_params(&self) -> larc_tfidf::IndexParams {
        larc_tfidf::IndexParams {
            location: self.location,
            levels: self.levels.clone(),
            channels: self.channels.clone(),
            under_fraction: self.under_fraction,
            ..Default::default()
        }
    }
    pub fn score_params(&self) -> larc_tfidf::ScoreParams {
        larc_tfidf::ScoreParams {
            query: self.query,
            norm: self.norm,
            top_k: self.top_k,
            ..Default::default()
        }
    }
}

/// What evidence a run localises with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// The thesis, exactly: DoG keypoints, colour/edge/texture histograms, visual words,
    /// TF-IDF relevance (LA-R) and the HMM filter (LA-RC).
    Thesis,
    /// Two whole-image channels, shift-HOG (gradient orientations, block-normalised,
    /// histogram-equalised, matched over small shifts) and the regional channel (CoHOG: the most
    /// informative regions, each matched to its best counterpart), each scored against every
    /// location, fused and calibrated per run without ground truth, filtered by the same HMM.
    Robust,
    /// The classical baseline every place-recognition paper compares against: SeqSLAM as
    /// published (patch-normalised 64 × 32 thumbnails, SAD, local contrast enhancement and the
    /// straight-line sequence search).
    Baseline,
    /// The default: the robust profile's channels and the thesis' TF-IDF over visual words,
    /// fused and calibrated together per run (a channel that carries little is weighed down).
    /// It filters at least as well as the robust profile on every shared pair.
    #[default]
    Fused,
}

impl Profile {
    pub fn name(self) -> &'static str {
        match self {
            Profile::Thesis => "thesis",
            Profile::Robust => "robust",
            Profile::Baseline => "baseline",
            Profile::Fused => "fused",
        }
    }
}

/// `[global]`: the whole-image channels of the robust, fused and baseline profiles (the profile
/// chooses them; `channels` overrides the robust and fused profiles' choice).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GlobalSection {
    /// The whole-image channels fused (robust and fused profiles): `shift_hog`, `regional`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub channels: Option<Vec<larc_global::Channel>>,
    pub shift_hog: larc_global::ShiftHogParams,
    pub regional: larc_global::RegionalParams,
    pub thumbnail: larc_global::ThumbnailParams,
    pub seqslam: larc_global::SeqSlamParams,
    pub normalise: larc_global::NormaliseParams,
    /// How many locations a query is compared with exactly on a large map (shift-HOG and
    /// regional channels): `candidates` by compact code, plus an even `sample`.
    pub shortlist: larc_global::ShortlistParams,
}

impl GlobalSection {
    fn is_default(&self) -> bool {
        *self == GlobalSection::default()
    }

    /// The parameters of one whole-image channel: its own section and the normalisation, the
    /// other channels' sections at their defaults (so that they do not enter its key).
    pub fn channel_params(&self, channel: larc_global::Channel) -> larc_global::GlobalParams {
        use larc_global::Channel;
        larc_global::GlobalParams {
            channel,
            shift_hog: if channel == Channel::ShiftHog {
                self.shift_hog.clone()
            } else {
                Default::default()
            },
            regional: if channel == Channel::Regional {
                self.regional.clone()
            } else {
                Default::default()
            },
            thumbnail: if channel == Channel::Thumbnail {
                self.thumbnail.clone()
            } else {
                Default::default()
            },
            normalise: self.normalise.clone(),
            shortlist: if channel == Channel::Thumbnail {
                Default::default()
            } else {
                self.shortlist
            },
        }
    }
}

/// A whole pipeline file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineFile {
    /// What evidence the run localises with (default: fused).
    #[serde(default)]
    pub profile: Profile,
    pub inputs: BTreeMap<String, InputSpec>,
    pub roles: Roles,
    #[serde(default)]
    pub ground_truth: GroundTruthSpec,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kidnap: Option<KidnapSpec>,
    #[serde(default)]
    pub decode: larc_decode::Params,
    #[serde(default)]
    pub keypoints: larc_keypoints::Params,
    #[serde(default)]
    pub histograms: larc_histograms::Params,
    #[serde(default)]
    pub vocabulary: larc_clustering::Params,
    #[serde(default)]
    pub tfidf: TfidfSection,
    #[serde(default)]
    pub hmm: larc_hmm::Params,
    #[serde(default)]
    pub metrics: larc_metrics::retrieval::Params,
    #[serde(default, skip_serializing_if = "GlobalSection::is_default")]
    pub global: GlobalSection,
}

/// The defaults that depend on the profile, written into the document where it does not set
/// them, so that the resolved `pipeline.toml` says what ran. Every profile but the thesis
/// learns its filter per query traversal, without ground truth: it calibrates its observations
/// (`[hmm] calibrate`), then learns the motion band and jump by Baum–Welch on the calibrated
/// observations (`[hmm] learn`), and it scores the locations a top-K truncation dropped at the
/// lowest score kept (`unscored = "lowest_kept"`). The thesis filters its TF-IDF scores with the
/// thesis' model.
fn profile_defaults(doc: &mut toml::Table) {
    let profile = doc
        .get("profile")
        .and_then(toml::Value::as_str)
        .map(str::to_owned);
    let profile = profile.as_deref();
    // The fused profile (the default) trains its vocabulary on the map unless told otherwise:
    // a pipeline file names the map and its queries, and localises.
    if matches!(profile, None | Some("fused"))
        && let Some(roles) = doc.get_mut("roles").and_then(toml::Value::as_table_mut)
        && !roles.contains_key("vocabulary")
        && let Some(reference) = roles.get("reference").cloned()
    {
        roles.insert("vocabulary".to_owned(), reference);
    }
    // The thesis filters as the thesis does.
    if profile == Some("thesis") {
        return;
    }
    // The baseline is SeqSLAM as published, which has no HMM and, searching trajectories
    // centred on each frame, no runs from each start.
    if profile == Some("baseline") {
        let centred = doc
            .get("global")
            .and_then(|g| g.get("seqslam"))
            .and_then(|s| s.get("centred"))
            .and_then(toml::Value::as_bool)
            .unwrap_or(true);
        if centred
            && let Some(hmm) = doc
                .entry("hmm".to_owned())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
        {
            hmm.entry("multistart".to_owned())
                .or_insert(toml::Value::Boolean(false));
        }
        return;
    }
    let hmm = doc
        .entry("hmm".to_owned())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    if let Some(hmm) = hmm.as_table_mut() {
        hmm.entry("calibrate".to_owned())
            .or_insert(toml::Value::Boolean(true));
        hmm.entry("learn".to_owned())
            .or_insert(toml::Value::Boolean(true));
        hmm.entry("unscored".to_owned())
            .or_insert_with(|| toml::Value::String("lowest_kept".to_owned()));
    }
}

/// An input must be a recording (a regular file) or a folder: a FIFO, socket or device would
/// block the run when it is hashed for the artifact keys (and `larc decode` refuses them: it
/// reads a recording's summary at its end and seeks back). A path that does not exist is left
/// to the stages, which name it.
fn refuse_special_file(name: &str, path: &Path) -> Result<()> {
    let Ok(meta) = std::fs::metadata(path) else {
        return Ok(());
    };
    if meta.is_file() || meta.is_dir() {
        return Ok(());
    }
    Err(Error::SpecialFile {
        input: name.to_owned(),
        path: path.to_path_buf(),
        kind: larc_io::tables::file_kind(&meta),
    })
}

/// Applies `section.key=value` to a TOML document.
fn apply_set(doc: &mut toml::Table, set: &str) -> Result<()> {
    let (key, value) = set.split_once('=').ok_or_else(|| Error::SetSyntax {
        set: set.to_owned(),
    })?;
    let path: Vec<&str> = key.trim().split('.').collect();
    if path == ["profile"] {
        doc.insert(
            "profile".to_owned(),
            toml::Value::String(value.trim().trim_matches('"').to_owned()),
        );
        return Ok(());
    }
    if path.len() < 2 || path.iter().any(|p| p.is_empty()) {
        return Err(Error::SetKey {
            set: set.to_owned(),
        });
    }
    let value = value.trim();
    let parsed: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {value}")) {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(value.to_owned())),
        Err(_) => toml::Value::String(value.to_owned()),
    };
    let mut table = doc;
    for part in &path[..path.len() - 1] {
        let entry = table
            .entry((*part).to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        // A section written as a switch (`hmm.learn = true`) becomes its settings when one of
        // them is set: setting one turns it on.
        if entry.is_bool() {
            *entry = toml::Value::Table(toml::Table::new());
        }
        table = entry.as_table_mut().ok_or_else(|| Error::SetNotSection {
            set: set.to_owned(),
            part: (*part).to_owned(),
        })?;
    }
    if let Some(last) = path.last() {
        table.insert((*last).to_owned(), parsed);
    }
    Ok(())
}

impl PipelineFile {
    /// Parses pipeline TOML, applying `--set` overrides; `origin` names it in errors.
    pub fn parse(text: &str, sets: &[String], origin: &str) -> Result<PipelineFile> {
        let mut doc: toml::Table = toml::from_str(text).map_err(|source| Error::NotToml {
            origin: origin.to_owned(),
            source,
        })?;
        for s in sets {
            apply_set(&mut doc, s)?;
        }
        profile_defaults(&mut doc);
        let file: PipelineFile = doc.try_into().map_err(|source| Error::NotPipelineFile {
            origin: origin.to_owned(),
            source,
        })?;
        file.validate().map_err(|source| Error::Invalid {
            origin: origin.to_owned(),
            source: Box::new(source),
        })?;
        Ok(file)
    }

    /// The resolved pipeline of run folder `root`: its `pipeline.toml`, as the run wrote it, or
    /// `None` for a folder no `larc run` made (tables written by the stage commands). A folder
    /// from before profiles names none: it ran the thesis.
    pub fn read_run(root: &Path) -> Result<Option<PipelineFile>> {
        let path = root.join("pipeline.toml");
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(Error::ReadRun { path, source }),
        };
        let doc: toml::Table = toml::from_str(&text).map_err(|source| Error::NotToml {
            origin: path.display().to_string(),
            source,
        })?;
        let sets = if doc.contains_key("profile") {
            Vec::new()
        } else {
            vec!["profile=thesis".to_owned()]
        };
        PipelineFile::parse(&text, &sets, &path.display().to_string()).map(Some)
    }

    /// Reads a pipeline file.
    pub fn read(path: &Path, sets: &[String]) -> Result<PipelineFile> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::ReadPipelineFile {
            path: path.to_path_buf(),
            source,
        })?;
        PipelineFile::parse(&text, sets, &path.display().to_string())
    }

    /// Checks roles against inputs and every stage's parameters.
    pub fn validate(&self) -> Result<()> {
        if self.inputs.is_empty() {
            return Err(Error::NoInputs);
        }
        for (name, i) in &self.inputs {
            if i.files().is_empty() {
                return Err(Error::InputWithoutPath {
                    input: name.clone(),
                });
            }
            if name.is_empty() || name.contains(['/', '\\', ':']) {
                return Err(Error::InputName {
                    input: name.clone(),
                });
            }
        }
        let known = |role: &'static str, names: &[String]| -> Result<()> {
            for n in names {
                if !self.inputs.contains_key(n) {
                    return Err(Error::UnknownTraversal {
                        role,
                        name: n.clone(),
                        inputs: self.inputs.keys().cloned().collect::<Vec<_>>().join(", "),
                    });
                }
            }
            Ok(())
        };
        if self.roles.reference.is_empty() {
            return Err(Error::NoReference);
        }
        if self.roles.vocabulary.is_empty() && self.uses_words() {
            return Err(Error::NoVocabulary {
                profile: self.profile.name(),
                with_kidnap: self.profile != Profile::Thesis,
            });
        }
        known("vocabulary", &self.roles.vocabulary)?;
        known("reference", &self.roles.reference)?;
        known("queries", &self.roles.queries)?;
        if let Some(k) = &self.kidnap {
            known("kidnap.a", &k.a)?;
            known("kidnap.b", &k.b)?;
            let g: larc_tfidf::Grouping = k.location.parse().map_err(Error::KidnapLocation)?;
            if g == larc_tfidf::Grouping::Image {
                return Err(Error::KidnapImages);
            }
        }
        for (q, r) in &self.ground_truth.settings {
            if !self.roles.queries.contains(q) || !self.roles.reference.contains(r) {
                return Err(Error::Settings {
                    query: q.clone(),
                    reference: r.clone(),
                });
            }
        }
        self.decode.validate().map_err(Error::Decode)?;
        self.keypoints.validate().map_err(Error::Keypoints)?;
        self.histograms.validate().map_err(Error::Histograms)?;
        self.vocabulary.validate().map_err(Error::Vocabulary)?;
        self.tfidf.index_params().validate().map_err(Error::Tfidf)?;
        self.tfidf.score_params().validate().map_err(Error::Tfidf)?;
        self.hmm.validate().map_err(Error::Hmm)?;
        self.metrics.validate().map_err(Error::Metrics)?;
        for c in self.global_channels() {
            self.channel_params(c)
                .validate()
                .map_err(|source| Error::GlobalChannel {
                    channel: c.name(),
                    source,
                })?;
        }
        self.global.seqslam.validate().map_err(Error::Seqslam)?;
        self.refuse_unused()?;
        self.refuse_unused_by_profile()
    }

    /// Whether the run needs visual words: the thesis profile, or kidnapping (TF-IDF over
    /// groups of frames) in the others.
    pub fn uses_words(&self) -> bool {
        matches!(self.profile, Profile::Thesis | Profile::Fused) || self.kidnap.is_some()
    }

    /// The whole-image channels of the profile, in fusion order: none for the thesis, the
    /// thumbnail for the baseline, `[global] channels` (default shift-HOG and regional) for the
    /// robust and fused profiles.
    pub fn global_channels(&self) -> Vec<larc_global::Channel> {
        use larc_global::Channel;
        match self.profile {
            Profile::Thesis => Vec::new(),
            Profile::Baseline => vec![Channel::Thumbnail],
            Profile::Robust | Profile::Fused => self
                .global
                .channels
                .clone()
                .unwrap_or_else(|| vec![Channel::ShiftHog, Channel::Regional]),
        }
    }

    /// Whether the scores are fused from several channels (the whole-image ones and, in the
    /// fused profile, the words'), each scored into `channels/<name>/<q>` first.
    pub fn fuses(&self) -> bool {
        self.global_channels().len() + usize::from(self.profile == Profile::Fused) > 1
    }

    /// The global stage's parameters for one channel: the channel with its `[global]` section
    /// (the other channels' sections at their defaults) and the normalisation.
    pub fn channel_params(&self, channel: larc_global::Channel) -> larc_global::GlobalParams {
        self.global.channel_params(channel)
    }

    /// The first whole-image channel's parameters (the baseline's thumbnail; shift-HOG when the
    /// profile has none, for the checks of `[global]`).
    pub fn global_params(&self) -> larc_global::GlobalParams {
        let first = self
            .global_channels()
            .first()
            .copied()
            .unwrap_or(larc_global::Channel::ShiftHog);
        self.channel_params(first)
    }

    /// Sections the profile does not use, set to something other than their defaults, are
    /// errors naming the profile that would use them.
    fn refuse_unused_by_profile(&self) -> Result<()> {
        if self.profile == Profile::Thesis {
            if !self.global.is_default() {
                return Err(Error::GlobalInThesis);
            }
            return Ok(());
        }
        let name = self.profile.name();
        self.refuse_unused_channels()?;
        if self.tfidf.query != larc_tfidf::Grouping::Image {
            return Err(Error::GroupQueries {
                query: self.tfidf.query,
                profile: name,
            });
        }
        if self.uses_words() {
            return Ok(());
        }
        let tfidf = TfidfSection::default();
        let keypoint_sections = [
            (
                "keypoints",
                self.keypoints != larc_keypoints::Params::default(),
            ),
            (
                "histograms",
                self.histograms != larc_histograms::Params::default(),
            ),
            (
                "vocabulary",
                self.vocabulary != larc_clustering::Params::default(),
            ),
            (
                "tfidf",
                self.tfidf.index_params() != tfidf.index_params() || self.tfidf.norm != tfidf.norm,
            ),
        ];
        for (section, set) in keypoint_sections {
            if set {
                return Err(Error::KeypointSection {
                    section,
                    profile: name,
                });
            }
        }
        Ok(())
    }

    /// `[global]` sections of channels the profile does not use are refused, naming what would
    /// use them; so are an empty or repeated channel list and channels the profile cannot fuse.
    fn refuse_unused_channels(&self) -> Result<()> {
        use larc_global::Channel;
        let name = self.profile.name();
        let channels = self.global_channels();
        if let Some(list) = &self.global.channels {
            if self.profile == Profile::Baseline {
                return Err(Error::BaselineChannels);
            }
            if list.is_empty() && self.profile == Profile::Robust {
                return Err(Error::NoChannels);
            }
            if list.contains(&Channel::Thumbnail) {
                return Err(Error::ThumbnailChannel);
            }
            let mut sorted = list.clone();
            sorted.sort_by_key(|c| c.name());
            sorted.dedup();
            if sorted.len() != list.len() {
                return Err(Error::RepeatedChannel { list: list.clone() });
            }
        }
        let g = &self.global;
        for (section, channel, set) in [
            (
                "shift_hog",
                Channel::ShiftHog,
                g.shift_hog != Default::default(),
            ),
            (
                "regional",
                Channel::Regional,
                g.regional != Default::default(),
            ),
            (
                "thumbnail",
                Channel::Thumbnail,
                g.thumbnail != Default::default(),
            ),
        ] {
            if set && !channels.contains(&channel) {
                return Err(Error::UnusedChannel {
                    section,
                    profile: name,
                    channels: channels
                        .iter()
                        .map(|c| c.name())
                        .collect::<Vec<_>>()
                        .join(", "),
                });
            }
        }
        if g.seqslam != Default::default() && self.profile != Profile::Baseline {
            return Err(Error::SeqslamOutsideBaseline { profile: name });
        }
        if g.shortlist != Default::default() && self.profile == Profile::Baseline {
            return Err(Error::BaselineShortlist);
        }
        if self.profile == Profile::Baseline {
            let rows_only = larc_hmm::Params {
                top_k: self.hmm.top_k,
                peak_window: self.hmm.peak_window,
                steps: self.hmm.steps,
                route: self.hmm.route,
                multistart: self.hmm.multistart,
                full_posterior: self.hmm.full_posterior,
                ..larc_hmm::Params::default()
            };
            if self.hmm != rows_only {
                return Err(Error::BaselineHmm);
            }
            if g.seqslam.centred && self.hmm.multistart {
                return Err(Error::CentredMultistart);
            }
        }
        Ok(())
    }

    /// A parameter set to something other than its default that cannot act in this pipeline is
    /// an error, never silence: it names the parameter and what it would need.
    fn refuse_unused(&self) -> Result<()> {
        let vocabulary = larc_clustering::Params::default();
        if self.vocabulary.method == larc_clustering::Method::Residual
            && self.vocabulary.min_split != vocabulary.min_split
        {
            return Err(Error::ResidualMinSplit);
        }
        let hmm = larc_hmm::Params::default();
        if !self.hmm.multistart && self.hmm.steps != hmm.steps {
            return Err(Error::StepsWithoutMultistart);
        }
        if self.tfidf.query != larc_tfidf::Grouping::Image && self.hmm != hmm {
            return Err(Error::HmmGroupQueries {
                query: self.tfidf.query,
            });
        }
        let gt = &self.ground_truth;
        let table = gt.matches_bmp.is_some() || gt.matches_csv.is_some();
        if gt.matches_bmp.is_some() && gt.matches_csv.is_some() {
            return Err(Error::TwoMatchTables);
        }
        if table && gt.tolerance != GroundTruthSpec::default().tolerance {
            return Err(Error::ToleranceWithTable);
        }
        if table && !gt.settings.is_empty() {
            return Err(Error::SettingsWithTable);
        }
        if let Some(k) = &self.kidnap
            && !k.labels.is_empty()
            && k.location != "group"
        {
            return Err(Error::LabelsWithoutGroups {
                location: k.location.clone(),
            });
        }
        if self.tfidf.exclude_recent > 0
            && !self
                .roles
                .queries
                .iter()
                .any(|q| self.roles.reference.contains(q))
        {
            return Err(Error::ExcludeRecentWithoutLoop);
        }
        Ok(())
    }

    /// Checks what depends on the kind of each input (an image folder or a recording); call it
    /// once the paths are resolved.
    pub fn check_inputs(&self) -> Result<()> {
        let mut any_folder = false;
        for (name, i) in &self.inputs {
            for f in i.files() {
                refuse_special_file(name, &f)?;
            }
            let folders = i.files().iter().filter(|p| p.is_dir()).count();
            any_folder |= folders > 0;
            if folders > 0 && folders == i.files().len() {
                for (key, set) in [
                    ("topics", !i.topics.is_empty()),
                    ("start", i.start.is_some()),
                    ("end", i.end.is_some()),
                ] {
                    if set {
                        return Err(Error::FolderSelection {
                            input: name.clone(),
                            key,
                            folder: i.files()[0].clone(),
                        });
                    }
                }
            }
        }
        if !any_folder && self.decode.folder_fps != larc_decode::Params::default().folder_fps {
            return Err(Error::FolderFpsUnused);
        }
        Ok(())
    }

    /// Every traversal some role uses, in name order.
    pub fn used_traversals(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .roles
            .vocabulary
            .iter()
            .chain(&self.roles.reference)
            .chain(&self.roles.queries)
            .chain(self.kidnap.iter().flat_map(|k| k.a.iter().chain(&k.b)))
            .cloned()
            .collect();
        v.sort();
        v.dedup();
        v
    }

    /// Makes every path absolute (relative to `base`), so the resolved file works from anywhere.
    pub fn resolve_paths(&mut self, base: &Path) {
        let abs = |p: &Path| {
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                base.join(p)
            }
        };
        for i in self.inputs.values_mut() {
            i.path = i.path.as_deref().map(abs);
            i.paths = i.paths.iter().map(|p| abs(p)).collect();
        }
        self.ground_truth.matches_bmp = self.ground_truth.matches_bmp.as_deref().map(abs);
        self.ground_truth.matches_csv = self.ground_truth.matches_csv.as_deref().map(abs);
    }

    /// The resolved file as TOML.
    pub fn to_toml(&self) -> Result<String> {
        Ok(toml::to_string_pretty(self)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The error and its sources, as the binary prints them.
    fn chain(e: Error) -> String {
        format!("{:#}", anyhow::Error::from(e))
    }

    const MINIMAL: &str = r#"
[inputs.a]
path = "a.mcap"
[inputs.b]
path = "b.mcap"
[roles]
vocabulary = ["a"]
reference = ["a"]
queries = ["b"]
"#;

    #[test]
    fn defaults_are_the_thesis_and_sets_override_them() {
        let p = PipelineFile::parse(MINIMAL, &[], "p.toml").unwrap();
        assert_eq!(p.profile, Profile::Fused, "the default profile");
        assert_eq!(p.keypoints.keypoints, 20);
        assert_eq!(p.hmm.transition, vec![0.25, 0.5, 0.25]);
        assert_eq!(p.ground_truth.tolerance, 2);
        let p = PipelineFile::parse(
            MINIMAL,
            &[
                "profile=thesis".into(),
                "tfidf.norm=l2".into(),
                "hmm.transition=[0.5,0.25,0.25]".into(),
                "keypoints.keypoints=30".into(),
            ],
            "p.toml",
        )
        .unwrap();
        assert_eq!(p.tfidf.norm, larc_tfidf::Norm::L2);
        assert_eq!(p.hmm.transition, vec![0.5, 0.25, 0.25]);
        assert_eq!(p.keypoints.keypoints, 30);
        let text = p.to_toml().unwrap();
        assert_eq!(PipelineFile::parse(&text, &[], "resolved").unwrap(), p);
    }

    #[test]
    fn unknown_keys_and_impossible_parameters_are_errors_that_say_where() {
        let err =
            chain(PipelineFile::parse(MINIMAL, &["tfidf.nrom=l2".into()], "p.toml").unwrap_err());
        assert!(err.contains("p.toml") && err.contains("nrom"), "{err}");
        let err =
            chain(PipelineFile::parse(MINIMAL, &["vocabulary.k=0".into()], "p.toml").unwrap_err());
        assert!(err.contains("[vocabulary]"), "{err}");
        // The chain reads as it did with anyhow's contexts: where, then the stage's message.
        assert!(
            err.starts_with("p.toml: [vocabulary]: clustering parameter `k`"),
            "{err}"
        );
        let err = chain(
            PipelineFile::parse(
                &MINIMAL.replace("queries = [\"b\"]", "queries = [\"c\"]"),
                &[],
                "p.toml",
            )
            .unwrap_err(),
        );
        assert!(err.contains("`c` is not one of the inputs"), "{err}");
        let err = chain(PipelineFile::parse(MINIMAL, &["norm".into()], "p.toml").unwrap_err());
        assert!(err.contains("section.key=value"), "{err}");
        let err = chain(PipelineFile::parse("[inputs", &[], "p.toml").unwrap_err());
        assert!(err.contains("not valid TOML"), "{err}");
    }
}
