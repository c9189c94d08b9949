//! `larc report` on real Gardens Point run folders: built in-process here with the stage
//! functions (day_left as map and vocabulary, day_right as queries, LA-R, LA-RC and the
//! kidnapping experiment), and one made by `larc run` from the example pipeline file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use larc_io::progress::{Progress, Verbosity};
use larc_report::{Report, ReportOptions, report};

fn shared(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared")
        .join(rel)
}

/// Builds a run folder the way `larc run` lays it out: tables per traversal, metrics.json,
/// metrics.parquet, kidnap/, a manifest and a pipeline file.
fn build_run(root: &Path) {
    let progress = Progress::new(Verbosity::Quiet);
    for d in [
        "frames",
        "keypoints",
        "descriptors",
        "words",
        "scores",
        "posteriors",
        "kidnap",
    ] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    let p = |rel: &str| root.join(rel);
    let i = |rel: &str| larc_io::tables::Input::in_run(root, rel);
    for t in ["day_left", "day_right"] {
        let req = larc_ingest::decode::DecodeRequest {
            inputs: vec![shared(&format!("fixtures/mcap/gardens_point_{t}.mcap"))],
            out: p(&format!("frames/{t}.parquet")),
            traversal: Some(t.to_owned()),
            ..Default::default()
        };
        larc_ingest::decode::decode(&req, &progress).unwrap();
        larc_kernels::keypoints::keypoints(
            &i(&format!("frames/{t}.parquet")),
            &p(&format!("keypoints/{t}.parquet")),
            &larc_keypoints::Params::default(),
            None,
            &progress,
        )
        .unwrap();
        larc_kernels::histograms::histograms(
            &i(&format!("frames/{t}.parquet")),
            &i(&format!("keypoints/{t}.parquet")),
            &p(&format!("descriptors/{t}.parquet")),
            &larc_histograms::Params::default(),
            &progress,
        )
        .unwrap();
    }
    larc_kernels::vocabulary::train(
        &i("descriptors/day_left.parquet"),
        &p("vocabulary.parquet"),
        &larc_clustering::Params::default(),
        &progress,
    )
    .unwrap();
    for t in ["day_left", "day_right"] {
        larc_kernels::vocabulary::assign(
            &i("vocabulary.parquet"),
            &i(&format!("descriptors/{t}.parquet")),
            &p(&format!("words/{t}.parquet")),
            &progress,
        )
        .unwrap();
    }
    larc_kernels::index::index(
        &[i("words/day_left.parquet")],
        &p("location_index.parquet"),
        &larc_tfidf::IndexParams::default(),
        None,
        &progress,
    )
    .unwrap();
    let scores = p("scores/day_right.parquet");
    larc_kernels::score::score(
        &i("location_index.parquet"),
        &i("words/day_right.parquet"),
        &scores,
        &larc_tfidf::ScoreParams::default(),
        None,
        0,
        &progress,
    )
    .unwrap();
    let posteriors = p("posteriors/day_right.parquet");
    larc_kernels::filter::filter(
        &i("scores/day_right.parquet"),
        &posteriors,
        &larc_hmm::Params::default(),
        &progress,
    )
    .unwrap();
    // The ground truth the metrics count against, as the truth stage writes it.
    std::fs::create_dir_all(p("truth")).unwrap();
    larc_kernels::metrics::truth(
        &i("scores/day_right.parquet"),
        &larc_kernels::metrics::TruthSpec::FrameAligned {
            tolerance: 2,
            settings: vec![],
        },
        serde_json::json!({}),
        &p("truth/day_right.parquet"),
    )
    .unwrap();
    let truth = larc_kernels::metrics::read_truth(&p("truth/day_right.parquet")).unwrap();
    let (lar, mut rows) =
        larc_kernels::metrics::retrieval_metrics(&scores, &truth, &Default::default()).unwrap();
    let (larc_report, larc_rows) =
        larc_kernels::metrics::route_metrics(&posteriors, Some(&scores), &truth).unwrap();
    rows.extend(larc_rows);
    let (kidnap, kidnap_rows) = larc_kernels::kidnap::kidnap(
        &[i("words/day_left.parquet")],
        &[i("words/day_right.parquet")],
        "window:10".parse().unwrap(),
        larc_tfidf::Norm::Thesis,
        &BTreeMap::new(),
        Some(&p("kidnap")),
    )
    .unwrap();
    rows.extend(kidnap_rows);
    let metrics = serde_json::json!({
        "lar": {"day_right": lar},
        "larc": {"day_right": larc_report},
        "kidnap": kidnap,
    });
    std::fs::write(
        p("metrics.json"),
        serde_json::to_string_pretty(&metrics).unwrap(),
    )
    .unwrap();
    let prov = larc_schemas::Provenance::new(
        larc_schemas::Table::Metrics,
        "metrics",
        serde_json::json!({}),
    );
    larc_io::tables::write_table(
        &p("metrics.parquet"),
        &prov,
        &[larc_schemas::metrics::to_batch(&rows).unwrap()],
    )
    .unwrap();
    write_manifest(root);
    std::fs::write(
        p("pipeline.toml"),
        // What `larc run` writes: the resolved pipeline (its inputs need not be here).
        "profile = \"thesis\"\n[inputs.day_left]\npath = \"day_left.mcap\"\n[inputs.day_right]\npath = \"day_right.mcap\"\n[roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n\n[ground_truth]\ntolerance = 2\n",
    )
    .unwrap();
}

fn write_manifest(root: &Path) {
    let manifest = larc_io::run_folder::Manifest {
        larc_version: larc_schemas::LARC_VERSION.to_owned(),
        artifacts: BTreeMap::new(),
    };
    std::fs::write(
        root.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

struct Fixture {
    _dir: tempfile::TempDir,
    /// The complete run.
    full: PathBuf,
    /// The same run without LA-RC and kidnapping: scores and LA-R metrics only.
    lar_only: PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let full = dir.path().join("full");
        build_run(&full);
        let lar_only = dir.path().join("lar_only");
        std::fs::create_dir_all(lar_only.join("scores")).unwrap();
        std::fs::copy(
            full.join("scores/day_right.parquet"),
            lar_only.join("scores/day_right.parquet"),
        )
        .unwrap();
        let mut m: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(full.join("metrics.json")).unwrap())
                .unwrap();
        let o = m.as_object_mut().unwrap();
        o.remove("larc");
        o.remove("kidnap");
        std::fs::write(lar_only.join("metrics.json"), m.to_string()).unwrap();
        std::fs::create_dir_all(lar_only.join("truth")).unwrap();
        std::fs::copy(
            full.join("truth/day_right.parquet"),
            lar_only.join("truth/day_right.parquet"),
        )
        .unwrap();
        let (_, rows) = larc_io::tables::read_rows(
            &full.join("metrics.parquet"),
            larc_schemas::Table::Metrics,
            larc_schemas::metrics::from_batch,
        )
        .unwrap();
        let rows: Vec<_> = rows
            .into_iter()
            .filter(|r| {
                r.group.is_none()
                    && !r.metric.starts_with("route")
                    && !r.metric.starts_with("multistart")
            })
            .collect();
        larc_io::tables::write_table(
            &lar_only.join("metrics.parquet"),
            &larc_schemas::Provenance::new(
                larc_schemas::Table::Metrics,
                "metrics",
                serde_json::json!({}),
            ),
            &[larc_schemas::metrics::to_batch(&rows).unwrap()],
        )
        .unwrap();
        write_manifest(&lar_only);
        Fixture {
            _dir: dir,
            full,
            lar_only,
        }
    })
}

/// Reports of one folder must not run at the same time (they write the same report/).
fn report_of(run: &Path, opts: &ReportOptions) -> anyhow::Result<Report> {
    static LOCK: Mutex<()> = Mutex::new(());
    let _g = LOCK.lock().unwrap_or_else(|e| e.into_inner());
    Ok(report(run, opts)?)
}

/// PNG file names referenced by a page (`(x.png)` in Markdown, `src="x.png"` in HTML).
fn referenced(text: &str, open: &str, close: char) -> Vec<String> {
    let mut out: Vec<String> = text
        .split(open)
        .skip(1)
        .filter_map(|rest| rest.split(close).next())
        .filter(|n| n.ends_with(".png"))
        .map(str::to_owned)
        .collect();
    out.sort();
    out.dedup();
    out
}

fn pngs_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".png"))
        .collect();
    v.sort();
    v
}

/// Every PNG decodes at its recorded size and has both dark and light pixels in quantity.
fn check_pngs(r: &Report) {
    for f in &r.figures {
        let img = image::open(r.dir.join(&f.file)).unwrap().to_rgb8();
        assert_eq!(
            (img.width(), img.height()),
            (f.width, f.height),
            "{}",
            f.file
        );
        assert!(
            f.width >= 600 && f.height >= 400,
            "{}: {}×{}",
            f.file,
            f.width,
            f.height
        );
        let luma = |p: &image::Rgb<u8>| {
            (u32::from(p[0]) * 299 + u32::from(p[1]) * 587 + u32::from(p[2]) * 114) / 1000
        };
        let n = u64::from(img.width()) * u64::from(img.height());
        let dark = img.pixels().filter(|p| luma(p) < 80).count() as u64;
        let light = img.pixels().filter(|p| luma(p) > 200).count() as u64;
        assert!(dark * 500 > n, "{}: only {dark} dark pixels of {n}", f.file);
        assert!(
            light * 10 > n,
            "{}: only {light} light pixels of {n}",
            f.file
        );
    }
}

/// The rows of the Markdown table under `### {title}…`, header and rule removed.
fn md_table(md: &str, title: &str) -> Vec<Vec<String>> {
    let at = md
        .find(&format!("### {title}"))
        .unwrap_or_else(|| panic!("no table `{title}` in:\n{md}"));
    md[at..]
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2)
        .map(|l| {
            l.trim_matches('|')
                .split('|')
                .map(|c| c.trim().to_owned())
                .collect()
        })
        .collect()
}

fn num(cell: &str) -> f64 {
    cell.parse()
        .unwrap_or_else(|_| panic!("`{cell}` is not a number"))
}

fn close(cell: &str, want: f64, what: &str) {
    assert!(
        (num(cell) - want).abs() <= 5e-4,
        "{what}: report.md says {cell}, metrics.json {want}"
    );
}

/// The summary tables of report.md hold metrics.json's numbers (LA-R, LA-RC and kidnapping;
/// the kidnapping numbers in `larc kidnap`'s or the runner's layout).
fn check_summary(md: &str, metrics: &serde_json::Value) {
    let lar = md_table(md, "LA-R");
    for (q, m) in metrics["lar"].as_object().unwrap() {
        let row = lar.iter().find(|r| r[0] == *q).unwrap();
        assert_eq!(row[2], m["queries"].to_string());
        close(&row[5], m["recall_at_1"].as_f64().unwrap(), "Recall@1");
        close(&row[6], m["recall_at_5"].as_f64().unwrap(), "Recall@5");
        close(&row[7], m["roc_auc"].as_f64().unwrap(), "ROC AUC");
        close(&row[8], m["pr_auc"].as_f64().unwrap(), "PR AUC");
    }
    if let Some(larc) = metrics["larc"].as_object().filter(|m| !m.is_empty()) {
        let rows = md_table(md, "LA-RC");
        for (q, m) in larc {
            let row = rows.iter().find(|r| r[0] == *q).unwrap();
            let s = m["traversals"]
                .as_array()
                .unwrap()
                .iter()
                .find(|s| s["query_traversal"] == q.as_str())
                .unwrap();
            close(
                &row[3],
                s["lar_recall_at_1"].as_f64().unwrap(),
                "LA-R Recall@1",
            );
            close(
                &row[4],
                s["recall_at_1"].as_f64().unwrap(),
                "LA-RC Recall@1",
            );
            for (i, step) in [1usize, 4, 10].into_iter().enumerate() {
                close(
                    &row[5 + i],
                    s["accuracy"][step - 1].as_f64().unwrap(),
                    "accuracy",
                );
                close(
                    &row[8 + i],
                    s["mean_entropy"][step - 1].as_f64().unwrap(),
                    "mean entropy",
                );
            }
        }
    }
    let k = &metrics["kidnap"];
    if !k.is_null() {
        let rows = md_table(md, "Kidnapping");
        for part in ["A", "B"] {
            let row = rows.iter().find(|r| r[0] == part).unwrap();
            let (accuracy, auc) = match k["partitions"].as_array() {
                Some(ps) => {
                    let p = ps.iter().find(|p| p["partition"] == part).unwrap();
                    assert_eq!(row[1], format!("{}/{}", p["correct"], p["queries"]));
                    (
                        p["accuracy"].as_f64().unwrap(),
                        p["roc_auc"].as_f64().unwrap(),
                    )
                }
                None => (
                    k[part]["recall_at_k_1"].as_f64().unwrap(),
                    k[part]["roc_auc"].as_f64().unwrap(),
                ),
            };
            close(&row[2], accuracy, "kidnap accuracy");
            close(&row[4], auc, "kidnap ROC AUC");
        }
    }
}

#[test]
fn a_full_run_gets_every_figure_inline_with_the_metrics_numbers() {
    larc_shared_data::require!();
    let f = fixture();
    let r = report_of(&f.full, &ReportOptions::default()).unwrap();
    assert_eq!(r.query.as_deref(), Some("day_right"));
    assert_eq!(r.start, Some(100), "the middle of 200 frames");
    assert!(r.skipped.is_empty(), "{:?}", r.skipped);
    let mut theses: Vec<&str> = r.figures.iter().map(|f| f.thesis.as_str()).collect();
    theses.sort();
    assert_eq!(
        theses,
        [
            "3.4",
            "3.4",
            "3.6",
            "3.6",
            "3.7",
            "3.7",
            "3.7",
            "4.12",
            "4.3–4.5",
            "4.6",
            "4.7",
            "4.8",
            "4.9"
        ]
    );
    let files: Vec<String> = {
        let mut v: Vec<String> = r.figures.iter().map(|f| f.file.clone()).collect();
        v.sort();
        v
    };
    assert_eq!(pngs_in(&r.dir), files);
    let md = std::fs::read_to_string(&r.markdown).unwrap();
    let html = std::fs::read_to_string(&r.index_html).unwrap();
    assert_eq!(referenced(&md, "](", ')'), files);
    assert_eq!(referenced(&html, "src=\"", '"'), files);
    check_pngs(&r);
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.full.join("metrics.json")).unwrap())
            .unwrap();
    check_summary(&md, &metrics);
    // Captions carry the figure's numbers: the ROC AUC of day_right and the kidnap counts.
    let auc = format!(
        "{:.3}",
        metrics["lar"]["day_right"]["roc_auc"].as_f64().unwrap()
    );
    let roc = r
        .figures
        .iter()
        .find(|f| f.file == "fig3_6_roc.png")
        .unwrap();
    assert!(roc.caption.contains(&auc), "{}", roc.caption);
    // The single run re-filtered from the scores is the table's multistart run from frame 100.
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("reproduces the posteriors table")),
        "{:?}",
        r.notes
    );
    assert!(md.contains("None: every figure was drawn."));
    assert!(
        md.contains("Profile: `thesis`"),
        "a run whose pipeline names no profile"
    );
    // True matches are the metrics' own (truth/day_right.parquet), named in the captions.
    let fig34 = r.figures.iter().find(|f| f.thesis == "3.4").unwrap();
    assert!(
        fig34
            .caption
            .contains("true matches (frame-aligned ±2 frames along day_left) in black"),
        "{}",
        fig34.caption
    );
}

/// The report marks the true matches the metrics counted against, never ones it rebuilt:
/// with `truth/day_right.parquet` gone the captions say the marks are left out and why; with
/// the table rewritten the marks follow it.
#[test]
fn true_matches_come_from_the_truth_table_the_metrics_read() {
    larc_shared_data::require!();
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    copy_dir(&f.full, &run);
    let table = run.join("truth/day_right.parquet");
    std::fs::remove_file(&table).unwrap();
    let r = report_of(&run, &ReportOptions::default()).unwrap();
    let fig34 = r.figures.iter().find(|f| f.thesis == "3.4").unwrap();
    assert!(
        fig34
            .caption
            .contains("true matches not marked: the run has no truth/day_right.parquet"),
        "{}",
        fig34.caption
    );
    // Every query's matches replaced by location 0 alone: one true match for the picked query.
    let mut truth =
        larc_kernels::metrics::read_truth(&f.full.join("truth/day_right.parquet")).unwrap();
    truth.meta.caption = "edited by hand".into();
    let rows: Vec<_> = truth
        .rows()
        .iter()
        .cloned()
        .map(|mut r| {
            r.locations = vec![0];
            r
        })
        .collect();
    let prov =
        larc_schemas::Provenance::new(larc_schemas::Table::Truth, "truth", serde_json::json!({}))
            .with_extra(larc_schemas::truth::META_KEY, truth.meta.to_json());
    larc_io::tables::write_table(
        &table,
        &prov,
        &[larc_schemas::truth::to_batch(&rows).unwrap()],
    )
    .unwrap();
    let r = report_of(&run, &ReportOptions::default()).unwrap();
    let fig34 = r.figures.iter().find(|f| f.thesis == "3.4").unwrap();
    assert!(
        fig34
            .caption
            .contains("1 true matches (edited by hand) in black"),
        "{}",
        fig34.caption
    );
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            if e.file_name() != "report" {
                copy_dir(&e.path(), &dst);
            }
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

#[test]
fn the_same_run_gives_the_same_bytes() {
    larc_shared_data::require!();
    let f = fixture();
    let read = |r: &Report| -> Vec<(String, Vec<u8>)> {
        let mut names = pngs_in(&r.dir);
        names.push("report.md".into());
        names.push("index.html".into());
        names
            .into_iter()
            .map(|n| (n.clone(), std::fs::read(r.dir.join(&n)).unwrap()))
            .collect()
    };
    let a = read(&report_of(&f.full, &ReportOptions::default()).unwrap());
    let b = read(&report_of(&f.full, &ReportOptions::default()).unwrap());
    assert_eq!(a.len(), b.len());
    for ((na, ba), (nb, bb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert!(ba == bb, "{na} differs between two reports of the same run");
    }
}

#[test]
fn query_and_start_choose_the_single_run_and_bad_ones_are_refused() {
    larc_shared_data::require!();
    let f = fixture();
    let opts = ReportOptions {
        query: Some("day_right".into()),
        start: Some(20),
    };
    let r = report_of(&f.full, &opts).unwrap();
    assert_eq!(r.start, Some(20));
    let conv = r.figures.iter().find(|f| f.thesis == "4.3–4.5").unwrap();
    assert!(conv.title.contains("from frame 20"), "{}", conv.title);
    let scores = r
        .figures
        .iter()
        .find(|f| f.file == "fig3_4_scores_day_right.png")
        .unwrap();
    assert!(scores.title.contains("frame 20"), "{}", scores.title);
    let err = report_of(
        &f.full,
        &ReportOptions {
            query: Some("night_left".into()),
            start: None,
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("night_left") && err.contains("day_right"),
        "{err}"
    );
    let err = report_of(
        &f.full,
        &ReportOptions {
            query: None,
            start: Some(200),
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("--start 200") && err.contains("200 query frames"),
        "{err}"
    );
    // Back to the default for the other tests' sake.
    report_of(&f.full, &ReportOptions::default()).unwrap();
}

#[test]
fn a_run_without_posteriors_gets_the_la_r_figures_and_says_why_not_the_others() {
    larc_shared_data::require!();
    let f = fixture();
    let r = report_of(&f.lar_only, &ReportOptions::default()).unwrap();
    let mut theses: Vec<&str> = r.figures.iter().map(|f| f.thesis.as_str()).collect();
    theses.sort();
    assert_eq!(theses, ["3.4", "3.6", "3.7"]);
    assert!(
        pngs_in(&r.dir).iter().all(|n| n.starts_with("fig3_")),
        "{:?}",
        pngs_in(&r.dir)
    );
    check_pngs(&r);
    for fig in ["4.3–4.5", "4.6", "4.7", "4.8", "4.9", "4.12"] {
        let s = r
            .skipped
            .iter()
            .find(|s| s.thesis == fig)
            .unwrap_or_else(|| panic!("{fig} not skipped"));
        assert!(s.reason.contains("posteriors"), "{fig}: {}", s.reason);
    }
    assert!(
        r.skipped
            .iter()
            .any(|s| s.what.starts_with("kidnapping") && s.reason.contains("did not run")),
        "{:?}",
        r.skipped
    );
    let md = std::fs::read_to_string(&r.markdown).unwrap();
    assert!(
        md.contains("## Skipped figures")
            && md.contains("Fig. 4.8 (maxima maps): the run has no posteriors"),
        "{md}"
    );
    assert!(
        !md.contains("### LA-RC"),
        "no LA-RC table without LA-RC metrics"
    );
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(f.lar_only.join("metrics.json")).unwrap())
            .unwrap();
    check_summary(&md, &metrics);
}

#[test]
fn a_folder_that_is_not_a_run_folder_is_refused_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let err = format!(
        "{:#}",
        anyhow::Error::from(report(dir.path(), &ReportOptions::default()).unwrap_err())
    );
    assert!(
        err.contains("not a run folder") && err.contains("manifest.json"),
        "{err}"
    );
    assert!(
        !dir.path().join("report").exists(),
        "nothing is written into a non-run folder"
    );
    let missing = dir.path().join("nowhere");
    let err = format!(
        "{:#}",
        anyhow::Error::from(report(&missing, &ReportOptions::default()).unwrap_err())
    );
    assert!(
        err.contains("nowhere") && err.contains("not a run folder"),
        "{err}"
    );
    std::fs::write(dir.path().join("manifest.json"), "{\"not\": 1}").unwrap();
    let err = format!(
        "{:#}",
        anyhow::Error::from(report(dir.path(), &ReportOptions::default()).unwrap_err())
    );
    assert!(err.contains("not a larc manifest"), "{err}");
}

#[test]
fn larc_report_prints_the_page_of_a_larc_run_folder() {
    larc_shared_data::require!();
    // A run folder made by `larc run` from the example pipeline file (three traversals, two
    // query traversals, kidnapping), reported by the `larc` command.
    let bin = env!("CARGO_BIN_EXE_larc");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("gp");
    let out = std::process::Command::new(bin)
        .current_dir(&repo)
        .args(["run", "examples/gardens_point.toml", "--out"])
        .arg(&run)
        .arg("-q")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = std::process::Command::new(bin)
        .args(["report"])
        .arg(&run)
        .args(["--query", "night_right", "--start", "30"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let index = run.join("report/index.html");
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        index.display().to_string()
    );
    let md = std::fs::read_to_string(run.join("report/report.md")).unwrap();
    assert!(md.contains("None: every figure was drawn."), "{md}");
    let files = pngs_in(&run.join("report"));
    for want in [
        "fig3_7_matrix_day_right.png",
        "fig3_7_matrix_night_right.png",
        "fig4_3_convergence_night_right.png",
        "fig3_6_kidnap_roc.png",
    ] {
        assert!(files.iter().any(|f| f == want), "{want} missing: {files:?}");
    }
    assert_eq!(referenced(&md, "](", ')'), files);
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("metrics.json")).unwrap()).unwrap();
    check_summary(&md, &metrics);
}
