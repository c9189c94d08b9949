//! `larc bench quality`: how well each profile localises on the shared datasets, in one table.
//!
//! Every pair (reference → query) of Gardens Point Walking at its own size and downsampled to
//! 160 × 120 and 64 × 32, RTAB-Map's loop (lap 1 → lap 2), and the combined map of
//! `examples/combined.toml`, each run with every profile (the thesis, the robust default, the
//! SAD baseline) through `larc run`'s own engine, one configuration for every pair: LA-R and
//! LA-RC Recall@1 (±2 frames), ROC and PR AUC, misses at step 10 where it matters, the front
//! end's milliseconds per frame and the whole run's seconds. The downsampled traversals are
//! made here from the shared recordings: each frame decoded and area-averaged (`image`'s
//! `thumbnail`) into a PNG folder.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use larc_io::progress::Progress;
use larc_kernels::stage::StageId;

use crate::{Error, Result, RunReport, RunRequest, create_dir_all};

/// One pipeline of the benchmark: its name, the pipeline text (inputs, roles, ground truth)
/// and the query traversals to report, with the reference each follows.
struct Case {
    name: String,
    text: String,
    /// (query traversal, reference traversal, size label).
    rows: Vec<(String, String, String)>,
    /// Whether to report misses at step 10 (the combined map).
    misses: bool,
}

/// One row of the table.
#[derive(Debug, serde::Serialize)]
pub struct QualityRow {
    pub pair: String,
    pub size: String,
    pub profile: String,
    pub lar_recall_at_1: f64,
    pub larc_recall_at_1: f64,
    pub roc_auc: Option<f64>,
    pub pr_auc: Option<f64>,
    pub misses_at_10: Option<f64>,
    pub frontend_ms_per_frame: f64,
    pub run_s: f64,
}

/// Runs every case with every profile under `work`, each run with the pipeline keys `sets`
/// overridden (the same for every case), and returns the rows.
pub fn quality(
    shared: &Path,
    work: &Path,
    profiles: &[&str],
    sets: &[String],
    progress: &Progress,
) -> Result<Vec<QualityRow>> {
    let shared = shared
        .canonicalize()
        .map_err(|source| Error::NoSharedData {
            path: shared.to_path_buf(),
            source,
        })?;
    create_dir_all(work)?;
    let mut cases = gardens_point_cases(&shared, work, progress)?;
    cases.push(rtab_case(&shared));
    cases.push(combined_case(&shared)?);
    let mut rows = Vec::new();
    for case in &cases {
        // One pipeline per case; each profile is a --set of it.
        let pipeline = work.join("pipelines").join(format!("{}.toml", case.name));
        create_dir_all(pipeline.parent().unwrap_or(work))?;
        write(&pipeline, case.text.as_bytes())?;
        for profile in profiles {
            progress.note(&format!(
                "bench quality: {} with profile {profile}",
                case.name
            ));
            let out = work.join("runs").join(&case.name).join(profile);
            let t = Instant::now();
            let report = crate::run(
                &RunRequest {
                    pipeline: Some(pipeline.clone()),
                    out,
                    sets: std::iter::once(format!("profile={profile}"))
                        .chain(sets.iter().cloned())
                        .collect(),
                    from: Vec::new(),
                    force_stage: None,
                },
                work,
                &Progress::hidden(),
            )
            .map_err(|e| Error::BenchRun {
                case: case.name.clone(),
                profile: (*profile).to_owned(),
                source: Box::new(e),
            })?;
            let run_s = t.elapsed().as_secs_f64();
            let label = if sets.is_empty() {
                (*profile).to_owned()
            } else {
                format!("{profile} ({})", sets.join(", "))
            };
            rows.extend(rows_of(case, &label, &report, run_s)?);
        }
    }
    Ok(rows)
}

/// The rows of one run: its queries' metrics from `metrics.json`.
fn rows_of(case: &Case, profile: &str, report: &RunReport, run_s: f64) -> Result<Vec<QualityRow>> {
    let m = &report.metrics;
    let frontend: f64 = report
        .nodes
        .iter()
        .filter(|n| {
            matches!(
                StageId::parse(&n.stage),
                Ok(StageId::Keypoints | StageId::Histograms | StageId::Global)
            )
        })
        .map(|n| n.wall_s)
        .sum();
    let frames: u64 = report
        .nodes
        .iter()
        .filter(|n| StageId::parse(&n.stage).is_ok_and(|s| s == StageId::Decode))
        .map(|n| n.rows)
        .sum();
    let num = |v: &serde_json::Value| v.as_f64();
    let mut out = Vec::new();
    for (q, r, size) in &case.rows {
        let lar = &m["lar"][q];
        let larc = &m["larc"][q];
        let larc = larc["traversals"]
            .as_array()
            .and_then(|ts| ts.iter().find(|t| t["query_traversal"] == q.as_str()))
            .unwrap_or(larc);
        out.push(QualityRow {
            pair: format!("{r} → {q}"),
            size: size.clone(),
            profile: profile.to_owned(),
            lar_recall_at_1: num(&lar["recall_at_1"]).ok_or(Error::NoMetric {
                metric: "LA-R Recall@1",
            })?,
            larc_recall_at_1: num(&m["larc"][q]["recall_at_1"]).ok_or(Error::NoMetric {
                metric: "LA-RC Recall@1",
            })?,
            roc_auc: num(&lar["roc_auc"]),
            pr_auc: num(&lar["pr_auc"]),
            misses_at_10: if case.misses {
                larc["miss_fraction"].get(9).and_then(num)
            } else {
                None
            },
            frontend_ms_per_frame: 1000.0 * frontend / frames.max(1) as f64,
            run_s,
        });
    }
    Ok(out)
}

/// Gardens Point at its own size and downsampled: day_left the map of day_right and
/// night_right, day_right the map of night_right.
fn gardens_point_cases(shared: &Path, work: &Path, progress: &Progress) -> Result<Vec<Case>> {
    let mcap = |t: &str| shared.join(format!("fixtures/mcap/gardens_point_{t}.mcap"));
    let mut cases = Vec::new();
    for size in [None, Some((160, 120)), Some((64, 32))] {
        let label = size.map_or("native".to_owned(), |(w, h)| format!("{w}x{h}"));
        let path = |t: &str| -> Result<PathBuf> {
            match size {
                None => Ok(mcap(t)),
                Some(wh) => downsampled(
                    &mcap(t),
                    &work.join("frames").join(&label).join(t),
                    wh,
                    progress,
                ),
            }
        };
        let inputs = ["day_left", "day_right", "night_right"]
            .iter()
            .map(|t| {
                Ok(format!(
                    "[inputs.{t}]\npath = {:?}\n",
                    path(t)?.display().to_string()
                ))
            })
            .collect::<Result<String>>()?;
        for (map, queries) in [
            ("day_left", &["day_right", "night_right"][..]),
            ("day_right", &["night_right"][..]),
        ] {
            let q: Vec<String> = queries.iter().map(|q| format!("{q:?}")).collect();
            cases.push(Case {
                name: format!("gardens_point_{label}_{map}"),
                text: format!(
                    "{inputs}\n[roles]\nvocabulary = [{map:?}]\nreference = [{map:?}]\nqueries = [{}]\n\n[ground_truth]\ntolerance = 2\n",
                    q.join(", ")
                ),
                rows: queries
                    .iter()
                    .map(|q| ((*q).to_owned(), map.to_owned(), label.clone()))
                    .collect(),
                misses: false,
            });
        }
    }
    Ok(cases)
}

/// RTAB-Map's loop: lap 1 (frames 0–39) the map, lap 2 (40–79) the queries, frame-aligned ±2.
fn rtab_case(shared: &Path) -> Case {
    let mcap = shared.join("fixtures/mcap/rtabmap_ros2_and_foxglove.mcap");
    let text = format!(
        "[inputs.rtab_lap1]\npath = {p:?}\ntopics = [\"/camera/image/compressed\"]\nend = \"+19.5\"\n\
         [inputs.rtab_lap2]\npath = {p:?}\ntopics = [\"/camera/image/compressed\"]\nstart = \"+20\"\nend = \"+39.5\"\n\n\
         [roles]\nvocabulary = [\"rtab_lap1\"]\nreference = [\"rtab_lap1\"]\nqueries = [\"rtab_lap2\"]\n\n[ground_truth]\ntolerance = 2\n",
        p = mcap.display().to_string()
    );
    Case {
        name: "rtabmap_laps".to_owned(),
        text,
        rows: vec![("rtab_lap2".into(), "rtab_lap1".into(), "native".into())],
        misses: false,
    }
}

/// `examples/combined.toml` (Gardens Point day_left and RTAB-Map lap 1 as two routes of one
/// map), its paths made absolute and its profile left to the run.
fn combined_case(shared: &Path) -> Result<Case> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let example = repo.join("examples/combined.toml");
    let text = std::fs::read_to_string(&example).map_err(|source| Error::Read {
        path: example.clone(),
        source,
    })?;
    let shared_text = shared.display().to_string();
    let text: String = text
        .lines()
        .filter(|l| !l.starts_with("profile"))
        .map(|l| l.replace("../shared", &shared_text) + "\n")
        .collect();
    Ok(Case {
        name: "combined".to_owned(),
        text,
        rows: ["day_right", "night_right", "rtab_lap2"]
            .iter()
            .map(|q| {
                let r = if *q == "rtab_lap2" {
                    "rtab_lap1"
                } else {
                    "day_left"
                };
                (
                    (*q).to_owned(),
                    format!("combined: {r}"),
                    "native".to_owned(),
                )
            })
            .collect(),
        misses: true,
    })
}

/// A PNG folder of a recording's frames, each area-averaged to `w` × `h` (made once).
fn downsampled(
    recording: &Path,
    dir: &Path,
    (w, h): (u32, u32),
    progress: &Progress,
) -> Result<PathBuf> {
    let done = dir.join(".complete");
    if done.is_file() {
        return Ok(dir.to_path_buf());
    }
    create_dir_all(dir)?;
    let frames = dir.with_extension("frames.parquet");
    larc_ingest::decode::decode(
        &larc_ingest::decode::DecodeRequest {
            inputs: vec![recording.to_path_buf()],
            out: frames.clone(),
            ..Default::default()
        },
        progress,
    )?;
    let mut reader = larc_io::tables::TableReader::open_with_batch_size(
        &frames,
        larc_schemas::Table::Frames,
        64,
    )?;
    let origin = reader.origin();
    for batch in reader.by_ref() {
        for f in larc_schemas::frames::from_batch(&batch?, &origin)? {
            let rgb = larc_schemas::pixels::decode_rgb(f.format, f.width, f.height, &f.data)?;
            let img = image::RgbImage::from_raw(rgb.width, rgb.height, rgb.pixels)
                .ok_or(Error::FrameSize)?;
            let small = image::imageops::thumbnail(&img, w, h);
            small
                .save(dir.join(format!("{:03}.png", f.frame_index)))
                .map_err(|source| Error::WriteImage {
                    dir: dir.to_path_buf(),
                    source,
                })?;
        }
    }
    std::fs::remove_file(&frames).map_err(|source| Error::Remove {
        path: frames.clone(),
        source,
    })?;
    write(&done, b"")?;
    Ok(dir.to_path_buf())
}

/// `std::fs::write`, its error naming the file.
fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|source| Error::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The rows as one Markdown table.
pub fn render(rows: &[QualityRow]) -> String {
    let mut s = String::from(
        "| pair | size | profile | LA-R R@1 | LA-RC R@1 | ROC AUC | PR AUC | misses@10 | front end ms/frame | run s |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let f = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.3}"));
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.3} | {:.3} | {} | {} | {} | {:.1} | {:.1} |",
            r.pair,
            r.size,
            r.profile,
            r.lar_recall_at_1,
            r.larc_recall_at_1,
            f(r.roc_auc),
            f(r.pr_auc),
            f(r.misses_at_10),
            r.frontend_ms_per_frame,
            r.run_s
        );
    }
    s
}
