//! Robustness, round three (issue 26): names made from user strings never collide. Query
//! traversals whose names differ only in punctuation or in non-ASCII letters (`n 1` / `n_1`,
//! `夜` / `昼`) get report figures of their own, and frames of traversals so named get
//! drawings of their own; a name that is a plain file name keeps its files' names.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeSet;
use std::path::Path;

use larc_e2e::*;

const NAMES: [&str; 4] = ["n 1", "n_1", "夜", "昼"];

fn figures(report: &Path, prefix: &str) -> BTreeSet<String> {
    files_in(report)
        .into_iter()
        .filter(|f| f.starts_with(prefix) && f.ends_with(".png"))
        .collect()
}

/// Four query traversals named `n 1`, `n_1`, `夜`, `昼`: one score matrix figure each, every
/// one referenced by the report; the single-query figures of `n 1` and `n_1` are two files.
#[test]
fn report_figures_of_traversals_whose_names_differ_only_in_punctuation_or_script_are_distinct() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut text = format!(
        "[inputs.day_left]\npath = \"{}\"\nend = \"+3.8\"\n",
        fixture("gardens_point_day_left.mcap").display()
    );
    for n in NAMES {
        text += &format!(
            "[inputs.\"{n}\"]\npath = \"{}\"\nend = \"+3.8\"\n",
            fixture("gardens_point_day_right.mcap").display()
        );
    }
    let queries: Vec<String> = NAMES.iter().map(|n| format!("\"{n}\"")).collect();
    text += &format!(
        "[roles]\nreference = [\"day_left\"]\nqueries = [{}]\n",
        queries.join(", ")
    );
    let p = dir.join("p.toml");
    std::fs::write(&p, text).unwrap();
    let run = dir.join("run");
    larc([
        "run".as_ref(),
        p.as_os_str(),
        "--out".as_ref(),
        run.as_os_str(),
        "-q".as_ref(),
    ])
    .success();
    larc(["report".as_ref(), run.as_os_str(), "-q".as_ref()]).success();
    let report = run.join("report");
    let matrices = figures(&report, "fig3_7_matrix_");
    assert_eq!(matrices.len(), NAMES.len(), "{matrices:?}");
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    for f in &matrices {
        assert_eq!(md.matches(f.as_str()).count(), 1, "{f} in report.md");
    }
    // The plain name keeps its plain file name.
    assert!(matrices.contains("fig3_7_matrix_n_1.png"), "{matrices:?}");
    let mut single = BTreeSet::new();
    for q in ["n 1", "n_1"] {
        larc([
            "report".as_ref(),
            run.as_os_str(),
            "--query".as_ref(),
            q.as_ref(),
            "-q".as_ref(),
        ])
        .success();
        let f = figures(&report, "fig4_3_convergence_");
        assert_eq!(f.len(), 1, "{q}: {f:?}");
        single.extend(f);
    }
    assert_eq!(single.len(), 2, "{single:?}");
}

/// Frames of traversals `n 1` and `n_1` (two image folders decoded into one table) drawn with
/// their keypoints: one picture per frame of each, none overwritten.
#[test]
fn keypoint_drawings_of_traversals_whose_names_differ_only_in_punctuation_are_distinct() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let mut inputs = Vec::new();
    for (k, n) in NAMES.iter().enumerate() {
        let folder = dir.join(n);
        std::fs::create_dir(&folder).unwrap();
        for i in 0..3u32 {
            image::RgbImage::from_fn(96, 64, |x, y| {
                let v = ((x * 7 + y * 13 + i * 31 + k as u32 * 17) % 256) as u8;
                image::Rgb([v, v / 2, 255 - v])
            })
            .save(folder.join(format!("{i}.png")))
            .unwrap();
        }
        inputs.push(folder);
    }
    let frames = dir.join("frames.parquet");
    let mut args: Vec<std::ffi::OsString> = vec!["decode".into()];
    args.extend(inputs.iter().map(|p| p.clone().into_os_string()));
    args.extend(["--out".into(), frames.clone().into_os_string()]);
    larc(&args).success();
    let draw = dir.join("drawn");
    larc([
        "keypoints".as_ref(),
        "--frames".as_ref(),
        frames.as_os_str(),
        "--out".as_ref(),
        dir.join("k.parquet").as_os_str(),
        "--draw".as_ref(),
        draw.as_os_str(),
        "-q".as_ref(),
    ])
    .success();
    let drawn = files_in(&draw);
    assert_eq!(drawn.len(), NAMES.len() * 3, "{drawn:?}");
    assert!(drawn.contains(&"n_1_000000.png".to_owned()), "{drawn:?}");
}
