//! `larc demo`: the thesis' two experiments on data larc makes itself, through the real
//! pipeline.
//!
//! The synthetic data (`larc-datasets`) is generated into `OUT/data` (or reused), pipeline
//! files are written into `OUT/pipelines`, and each experiment is an ordinary `larc run` into
//! `OUT/runs/<name>` — the same code paths, so the run folders can be inspected, compared and
//! rerun like any other:
//!
//! - `kidnap`: the forced-choice experiment of thesis §3.2: 8 rooms × 4 positions, 69-image
//!   panoramas, two partitions of 16, each once the known set and once the queries.
//! - `lab`, `offices`, `garden`: the route experiment of §4.2 per setting: traversal t1 trains
//!   the vocabulary, t2 is the map, t3 is localised, with ground truth from the camera poses.
//! - `combined`: the three settings in one map of three routes (§4.3).
//!
//! With `--data DIR` the demo runs on a real dataset in one of the supported layouts instead.
//!
//! **The demo writes only into its own folder.** It replaces pipeline files and reuses run
//! folders under `OUT`, so `OUT` must be new, empty, or made by an earlier demo: the demo marks
//! the folders it makes with [`MARKER`] and refuses any other ([`claim_folder`]), so a user's
//! `OUT/pipelines/lab.toml` or a run folder of another pipeline at `OUT/runs/lab` is never
//! replaced or taken for the demo's.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use larc_datasets::{Layout, Manifest, Size};
use serde::Serialize;

use crate::{Error, Result, RunReport, RunRequest, create_dir_all};
use larc_io::progress::Progress;

/// The file that marks a folder as one `larc demo` made (and may write into again).
pub const MARKER: &str = ".larc-demo";

/// Makes `out` the demo's: creates it (or takes it when empty) and writes [`MARKER`]; a folder
/// that already has the marker is the demo's. Any other folder, or a file, is refused, naming
/// what would be accepted.
pub fn claim_folder(out: &Path) -> Result<()> {
    let marker = out.join(MARKER);
    if marker.is_file() {
        return Ok(());
    }
    if out.exists() {
        if !out.is_dir() {
            return Err(Error::DemoOutNotFolder {
                out: out.to_path_buf(),
            });
        }
        let mut entries = std::fs::read_dir(out).map_err(|source| Error::DemoReadOut {
            out: out.to_path_buf(),
            source,
        })?;
        if entries.next().is_some() {
            return Err(Error::DemoOutNotEmpty {
                out: out.to_path_buf(),
            });
        }
    }
    std::fs::create_dir_all(out).map_err(|source| Error::DemoCreateOut {
        out: out.to_path_buf(),
        source,
    })?;
    let text = format!(
        "This folder was made by `larc demo` (larc {}); the demo may write into it again.\n",
        larc_schemas::LARC_VERSION
    );
    larc_io::run_folder::write_atomic(&marker, text.as_bytes())?;
    Ok(())
}

/// What to run.
#[derive(Clone, Debug)]
pub struct DemoRequest {
    pub out: PathBuf,
    pub size: Size,
    pub seed: u64,
    /// A real dataset instead of the synthetic one.
    pub data: Option<PathBuf>,
}

/// One row of the kidnapping table.
#[derive(Clone, Debug, Serialize)]
pub struct KidnapRow {
    pub partition: String,
    pub correct: u64,
    pub queries: u64,
    pub accuracy: f64,
    pub chance_correct: f64,
    pub roc_auc: Option<f64>,
}

/// One row of the route table.
#[derive(Clone, Debug, Serialize)]
pub struct RouteRow {
    pub setting: String,
    pub queries: u64,
    /// Filtered Recall@1 over the whole query traversal.
    pub recall_at_1: f64,
    /// Single-image LA-R Recall@1 of the same scores.
    pub lar_recall_at_1: f64,
    /// Multistart Recall@1 at steps 1, 4 and 10.
    pub recall_at_steps: [Option<f64>; 3],
    /// Mean positional entropy (bits) at steps 1, 4 and 10.
    pub mean_entropy_at_steps: [Option<f64>; 3],
    /// Fraction of estimates outside the query's own setting at steps 1, 4 and 10.
    pub misses_at_steps: [Option<f64>; 3],
}

/// What `larc demo` reports.
#[derive(Clone, Debug, Serialize)]
pub struct DemoReport {
    pub data: PathBuf,
    pub runs: Vec<PathBuf>,
    pub kidnap: Vec<KidnapRow>,
    pub routes: Vec<RouteRow>,
    /// Each run's report page, drawn by the caller (`larc demo`: the report is a layer above
    /// the engines).
    pub reports: Vec<PathBuf>,
}

fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_owned()).to_string()
}

fn list(names: &[String]) -> String {
    format!(
        "[{}]",
        names
            .iter()
            .map(|n| toml_str(n))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// Runs one pipeline file into `OUT/runs/<name>`, reusing whatever earlier demo runs made.
fn run_one(
    out: &Path,
    name: &str,
    pipeline: &str,
    from: &[PathBuf],
    progress: &Progress,
) -> Result<(PathBuf, RunReport)> {
    let pipelines = out.join("pipelines");
    create_dir_all(&pipelines)?;
    let file = pipelines.join(format!("{name}.toml"));
    larc_io::run_folder::write_atomic(&file, pipeline.as_bytes())?;
    let run = out.join("runs").join(name);
    create_dir_all(&run)?;
    let base = std::env::current_dir().map_err(Error::CurrentDir)?;
    progress.note(&format!("demo: running {}", file.display()));
    let result = crate::run(
        &RunRequest {
            pipeline: Some(file),
            out: run.clone(),
            sets: Vec::new(),
            from: from.to_vec(),
            force_stage: None,
        },
        &base,
        progress,
    );
    Ok((run, result?))
}

/// A folder's name as a traversal name: the characters a traversal name cannot hold (`/`,
/// `\`, `:`) become `_`.
fn traversal_part(name: &str) -> String {
    name.replace(['/', '\\', ':'], "_")
}

fn traversal_name(file: &str) -> String {
    Path::new(file)
        .with_extension("")
        .to_string_lossy()
        .trim_start_matches("kidnap/")
        .trim_start_matches("routes/")
        .replace(['/', '\\', ':'], "_")
}

/// Writes the ground truth of query traversals as the 4-column CSV the pipeline reads.
fn write_matches(
    path: &Path,
    tables: &[(String, String, larc_datasets::GroundTruth)],
) -> Result<()> {
    let mut text = String::from("query_traversal,query,reference_traversal,reference_frame\n");
    for (q, r, gt) in tables {
        for (frame, refs) in &gt.matches {
            for rf in refs {
                let _ = writeln!(text, "{q},{frame},{r},{rf}");
            }
        }
    }
    larc_io::run_folder::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// The synthetic experiments.
fn synthetic(
    req: &DemoRequest,
    data: &Path,
    manifest: &Manifest,
    progress: &Progress,
) -> Result<Vec<(String, PathBuf, RunReport)>> {
    let mut runs = Vec::new();
    // The kidnapping experiment.
    let mut inputs = String::new();
    let (mut a, mut b, mut all) = (Vec::new(), Vec::new(), Vec::new());
    let mut labels = String::new();
    for p in &manifest.panoramas {
        let name = traversal_name(&p.file);
        let _ = writeln!(
            inputs,
            "[inputs.{name}]\npath = {}\n",
            toml_str(&data.join(&p.file).to_string_lossy())
        );
        let _ = writeln!(labels, "{name} = {}", toml_str(&p.room));
        if p.partition == "a" {
            a.push(name.clone())
        } else {
            b.push(name.clone())
        }
        all.push(name);
    }
    let kidnap = format!(
        "# The kidnapping experiment of thesis §3.2 on the synthetic panoramas.\nprofile = \"thesis\"\n{inputs}\n[roles]\nvocabulary = {}\nreference = {}\nqueries = []\n\n[tfidf]\nlocation = \"group\"\n\n[kidnap]\na = {}\nb = {}\nlocation = \"group\"\n\n[kidnap.labels]\n{labels}",
        list(&all),
        list(&a),
        list(&a),
        list(&b)
    );
    let (run, report) = run_one(&req.out, "kidnap", &kidnap, &[], progress)?;
    runs.push(("kidnap".to_owned(), run, report));

    // The route experiments, one setting at a time, then combined.
    let gt_dir = req.out.join("ground_truth");
    create_dir_all(&gt_dir)?;
    let mut combined_tables = Vec::new();
    let mut combined_inputs = String::new();
    let (mut cv, mut cr, mut cq) = (Vec::new(), Vec::new(), Vec::new());
    let mut setting_runs = Vec::new();
    for setting in larc_datasets::SETTINGS {
        let trav: Vec<_> = manifest
            .traversals
            .iter()
            .filter(|t| t.setting == setting)
            .collect();
        let name_of = |role: larc_datasets::Role| {
            trav.iter()
                .find(|t| t.role == role)
                .map(|t| (traversal_name(&t.file), t.traversal.clone()))
        };
        let (Some((train, _)), Some((reference, ref_short)), Some((query, q_short))) = (
            name_of(larc_datasets::Role::Train),
            name_of(larc_datasets::Role::Reference),
            name_of(larc_datasets::Role::Query),
        ) else {
            return Err(Error::SettingIncomplete {
                data: data.to_path_buf(),
                setting: setting.to_owned(),
            });
        };
        let entry = manifest
            .ground_truth
            .iter()
            .find(|g| g.setting == setting && g.query == q_short && g.reference == ref_short)
            .ok_or_else(|| Error::NoGroundTruth {
                data: data.to_path_buf(),
                setting: setting.to_owned(),
                query: q_short.clone(),
                reference: ref_short.clone(),
            })?;
        let gt = manifest.read_ground_truth(data, entry)?;
        let tables = vec![(query.clone(), reference.clone(), gt)];
        let csv = gt_dir.join(format!("{setting}.csv"));
        write_matches(&csv, &tables)?;
        combined_tables.extend(tables);
        let mut inputs = String::new();
        for t in &trav {
            let _ = writeln!(
                inputs,
                "[inputs.{}]\npath = {}\n",
                traversal_name(&t.file),
                toml_str(&data.join(&t.file).to_string_lossy())
            );
        }
        combined_inputs += &inputs;
        let text = format!(
            "# The route experiment of thesis §4.2, setting {setting}: t1 trains the vocabulary, t2 is the map, t3 is localised.\nprofile = \"thesis\"\n{inputs}\n[roles]\nvocabulary = [{}]\nreference = [{}]\nqueries = [{}]\n\n[ground_truth]\nmatches_csv = {}\n",
            toml_str(&train),
            toml_str(&reference),
            toml_str(&query),
            toml_str(&csv.to_string_lossy())
        );
        let (run, report) = run_one(&req.out, setting, &text, &[], progress)?;
        setting_runs.push(run.clone());
        runs.push((setting.to_owned(), run, report));
        cv.push(train);
        cr.push(reference);
        cq.push(query);
    }
    let csv = gt_dir.join("combined.csv");
    write_matches(&csv, &combined_tables)?;
    let text = format!(
        "# Thesis §4.3: the three settings as three routes of one map (block-diagonal HMM).\nprofile = \"thesis\"\n{combined_inputs}\n[roles]\nvocabulary = {}\nreference = {}\nqueries = {}\n\n[ground_truth]\nmatches_csv = {}\n",
        list(&cv),
        list(&cr),
        list(&cq),
        toml_str(&csv.to_string_lossy())
    );
    let (run, report) = run_one(&req.out, "combined", &text, &setting_runs, progress)?;
    runs.push(("combined".to_owned(), run, report));
    Ok(runs)
}

/// The experiments on a real dataset.
fn real(
    req: &DemoRequest,
    dir: &Path,
    progress: &Progress,
) -> Result<Vec<(String, PathBuf, RunReport)>> {
    let layout = larc_datasets::detect_layout(dir).map_err(|source| Error::UnknownLayout {
        dir: dir.to_path_buf(),
        source: Box::new(source),
    })?;
    match layout {
        Layout::Synthetic { root, manifest } => synthetic(req, &root, &manifest, progress),
        Layout::Traversals {
            traversals,
            frame_aligned,
            ..
        } => {
            if !frame_aligned || traversals.len() < 2 {
                return Err(Error::TooFewTraversals {
                    dir: dir.to_path_buf(),
                });
            }
            // Folder names as traversal names, told apart where the characters a traversal
            // name cannot hold made two of them one.
            let folders: Vec<String> = traversals.iter().map(|t| t.name.clone()).collect();
            let names = larc_io::names::distinct(&folders, traversal_part);
            let mut inputs = String::new();
            for (t, n) in traversals.iter().zip(&names) {
                let _ = writeln!(
                    inputs,
                    "[inputs.{}]\npath = {}\n",
                    toml_str(n),
                    toml_str(&t.dir.to_string_lossy())
                );
            }
            let text = format!(
                "# {}: the first traversal is the map, the others are localised against it (frame-aligned, ±2 frames).\nprofile = \"thesis\"\n{inputs}\n[roles]\nvocabulary = [{m}]\nreference = [{m}]\nqueries = {}\n\n[ground_truth]\ntolerance = 2\n\n[kidnap]\na = [{m}]\nb = [{}]\nlocation = \"window:10\"\n",
                dir.display(),
                list(&names[1..]),
                toml_str(&names[1]),
                m = toml_str(&names[0])
            );
            let (run, report) = run_one(&req.out, "dataset", &text, &[], progress)?;
            Ok(vec![("dataset".to_owned(), run, report)])
        }
        Layout::Sequence {
            traversal,
            ground_truth,
            ..
        } => {
            let gt = ground_truth
                .iter()
                .find(|g| g.kind == larc_datasets::GroundTruthKind::Bmp);
            let mut text = format!(
                "# {}: loop closure, every frame against the earlier frames of the same run.\nprofile = \"thesis\"\n[inputs.sequence]\npath = {}\n\n[roles]\nvocabulary = [\"sequence\"]\nreference = [\"sequence\"]\nqueries = [\"sequence\"]\n\n[tfidf]\nexclude_recent = 10\n",
                dir.display(),
                toml_str(&traversal.dir.to_string_lossy())
            );
            match gt {
                Some(g) => {
                    text += &format!(
                        "\n[ground_truth]\nmatches_bmp = {}\n",
                        toml_str(&g.path.to_string_lossy())
                    )
                }
                None => {
                    return Err(Error::SequenceWithoutTruth {
                        dir: dir.to_path_buf(),
                    });
                }
            }
            let (run, report) = run_one(&req.out, "dataset", &text, &[], progress)?;
            Ok(vec![("dataset".to_owned(), run, report)])
        }
        Layout::Places { places, .. } => {
            // Kidnapping: each place's panoramas alternate between the two sets.
            let (mut a, mut b, mut inputs, mut labels) =
                (Vec::new(), Vec::new(), String::new(), String::new());
            // `place_panorama`, told apart where two (place, panorama) pairs give one name.
            let pairs: Vec<String> = places
                .iter()
                .flat_map(|p| {
                    p.panoramas
                        .iter()
                        .map(|q| format!("{}\0{}", p.name, q.name))
                })
                .collect();
            let mut names =
                larc_io::names::distinct(&pairs, |pair| traversal_part(&pair.replace('\0', "_")))
                    .into_iter();
            for place in &places {
                for (i, pano) in place.panoramas.iter().enumerate() {
                    let name = names.next().unwrap_or_default();
                    let _ = writeln!(
                        inputs,
                        "[inputs.{}]\npath = {}\n",
                        toml_str(&name),
                        toml_str(&pano.dir.to_string_lossy())
                    );
                    let _ = writeln!(labels, "{} = {}", toml_str(&name), toml_str(&place.name));
                    if i % 2 == 0 {
                        a.push(name)
                    } else {
                        b.push(name)
                    }
                }
            }
            if a.is_empty() || b.is_empty() {
                return Err(Error::TooFewPanoramas {
                    dir: dir.to_path_buf(),
                });
            }
            let all: Vec<String> = a.iter().chain(&b).cloned().collect();
            let text = format!(
                "profile = \"thesis\"\n{inputs}\n[roles]\nvocabulary = {}\nreference = {}\nqueries = []\n\n[tfidf]\nlocation = \"group\"\n\n[kidnap]\na = {}\nb = {}\nlocation = \"group\"\n\n[kidnap.labels]\n{labels}",
                list(&all),
                list(&a),
                list(&a),
                list(&b)
            );
            let (run, report) = run_one(&req.out, "kidnap", &text, &[], progress)?;
            Ok(vec![("kidnap".to_owned(), run, report)])
        }
        Layout::Mcap { .. } => Err(Error::RecordingsWithoutTruth {
            dir: dir.to_path_buf(),
        }),
    }
}

fn f(v: &serde_json::Value) -> Option<f64> {
    v.as_f64()
}

/// Runs the demo.
pub fn demo(req: &DemoRequest, progress: &Progress) -> Result<DemoReport> {
    claim_folder(&req.out)?;
    let out = req
        .out
        .canonicalize()
        .map_err(|source| Error::DemoResolveOut {
            out: req.out.clone(),
            source,
        })?;
    let req = DemoRequest {
        out: out.clone(),
        ..req.clone()
    };
    let (data, runs) = match &req.data {
        Some(dir) => {
            let dir = dir.canonicalize().map_err(|source| Error::NoDataset {
                dir: dir.clone(),
                source,
            })?;
            (dir.clone(), real(&req, &dir, progress)?)
        }
        None => {
            let data = out.join("data");
            progress.start("generate", 0);
            let manifest = larc_datasets::generate(&data, req.size, req.seed, &|done, total| {
                progress.advance_to(done as u64, total as u64)
            })?;
            progress.finish();
            (data.clone(), synthetic(&req, &data, &manifest, progress)?)
        }
    };
    let mut kidnap = Vec::new();
    let mut routes = Vec::new();
    for (name, _, report) in &runs {
        let m = &report.metrics;
        for v in m["kidnap"]["partitions"].as_array().into_iter().flatten() {
            kidnap.push(KidnapRow {
                partition: v["partition"].as_str().unwrap_or("?").to_owned(),
                correct: v["correct"].as_u64().unwrap_or(0),
                queries: v["queries"].as_f64().unwrap_or(0.0) as u64,
                accuracy: f(&v["accuracy"]).unwrap_or(0.0),
                chance_correct: f(&v["chance_correct"]).unwrap_or(0.0),
                roc_auc: f(&v["roc_auc"]),
            });
        }
        let larc_runs: BTreeMap<String, serde_json::Value> = m["larc"]
            .as_object()
            .cloned()
            .unwrap_or_default()
            .into_iter()
            .collect();
        if larc_runs.is_empty() {
            continue;
        }
        // Pooled over the run's query traversals (one per setting, three when combined).
        let v = larc_runs
            .values()
            .next()
            .filter(|_| larc_runs.len() == 1)
            .cloned()
            .unwrap_or_else(|| pooled(&larc_runs));
        let at = |key: &str| [0usize, 3, 9].map(|i| v[key].get(i).and_then(|x| x.as_f64()));
        routes.push(RouteRow {
            setting: name.clone(),
            queries: v["queries"].as_f64().unwrap_or(0.0) as u64,
            recall_at_1: f(&v["recall_at_1"]).unwrap_or(0.0),
            lar_recall_at_1: f(&v["lar_recall_at_1"]).unwrap_or(0.0),
            recall_at_steps: at("accuracy"),
            mean_entropy_at_steps: at("mean_entropy"),
            misses_at_steps: at("miss_fraction"),
        });
    }
    Ok(DemoReport {
        data,
        runs: runs.into_iter().map(|(_, r, _)| r).collect(),
        kidnap,
        routes,
        reports: Vec::new(),
    })
}

/// Query-weighted means of several traversals' route numbers (the combined run).
fn pooled(runs: &BTreeMap<String, serde_json::Value>) -> serde_json::Value {
    let total: f64 = runs.values().filter_map(|v| v["queries"].as_f64()).sum();
    let weight = |v: &serde_json::Value| v["queries"].as_f64().unwrap_or(0.0) / total.max(1.0);
    let scalar = |key: &str| {
        runs.values()
            .map(|v| weight(v) * v[key].as_f64().unwrap_or(0.0))
            .sum::<f64>()
    };
    let vector = |key: &str| -> Vec<f64> {
        (0..10)
            .map(|i| {
                runs.values()
                    .map(|v| weight(v) * v[key].get(i).and_then(|x| x.as_f64()).unwrap_or(0.0))
                    .sum()
            })
            .collect()
    };
    serde_json::json!({
        "queries": total,
        "recall_at_1": scalar("recall_at_1"),
        "lar_recall_at_1": scalar("lar_recall_at_1"),
        "accuracy": vector("accuracy"),
        "mean_entropy": vector("mean_entropy"),
        "miss_fraction": vector("miss_fraction"),
    })
}

/// The report as the short table in the thesis' terms.
pub fn render(r: &DemoReport) -> String {
    let mut s = format!("data: {}\n\n", r.data.display());
    if !r.kidnap.is_empty() {
        s += "LA-R, kidnapping (thesis §3.2): forced choice of a panorama's room\n";
        s += "partition   correct/queries   accuracy   chance   ROC AUC\n";
        for k in &r.kidnap {
            let _ = writeln!(
                s,
                "{:<10}  {:>7}/{:<7}   {:>8.3}   {:>6.1}   {}",
                k.partition,
                k.correct,
                k.queries,
                k.accuracy,
                k.chance_correct,
                k.roc_auc
                    .map(|a| format!("{a:.3}"))
                    .unwrap_or_else(|| "-".into())
            );
        }
        s += "\n";
    }
    if !r.routes.is_empty() {
        s += "LA-RC, routes (thesis §4.2–4.3): map = one traversal, query = another\n";
        s += "setting     queries  Recall@1 (LA-R)   Recall@1 at steps 1/4/10   mean entropy (bits) at 1/4/10   misses at 1/4/10\n";
        let three = |v: &[Option<f64>; 3], p: usize| {
            v.iter()
                .map(|x| x.map(|x| format!("{x:.p$}")).unwrap_or_else(|| "-".into()))
                .collect::<Vec<_>>()
                .join("/")
        };
        for x in &r.routes {
            let _ = writeln!(
                s,
                "{:<10}  {:>7}  {:.3} ({:.3})     {:<26} {:<31} {}",
                x.setting,
                x.queries,
                x.recall_at_1,
                x.lar_recall_at_1,
                three(&x.recall_at_steps, 3),
                three(&x.mean_entropy_at_steps, 2),
                three(&x.misses_at_steps, 3)
            );
        }
    }
    s += "\nrun folders:\n";
    for run in &r.runs {
        let _ = writeln!(s, "  {}", run.display());
    }
    for rep in &r.reports {
        let _ = writeln!(s, "report: {}", rep.display());
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_claims_new_empty_and_its_own_folders_only() {
        let tmp = tempfile::tempdir().unwrap();
        let new = tmp.path().join("new");
        claim_folder(&new).unwrap();
        assert!(new.join(MARKER).is_file());
        std::fs::create_dir_all(new.join("runs/lab")).unwrap();
        claim_folder(&new).unwrap();
        let empty = tmp.path().join("empty");
        std::fs::create_dir(&empty).unwrap();
        claim_folder(&empty).unwrap();
        let mine = tmp.path().join("mine");
        std::fs::create_dir_all(mine.join("pipelines")).unwrap();
        std::fs::write(mine.join("pipelines/lab.toml"), "x").unwrap();
        let err = claim_folder(&mine).unwrap_err().to_string();
        assert!(err.contains("not made by `larc demo`"), "{err}");
        assert!(!mine.join(MARKER).exists());
        let file = tmp.path().join("file");
        std::fs::write(&file, "x").unwrap();
        assert!(claim_folder(&file).is_err());
    }
}
