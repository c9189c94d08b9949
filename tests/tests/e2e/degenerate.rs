//! Robustness, round three (issue 26): degenerate evaluations are flagged, never scored as if
//! they meant something. A map of one location, a tolerance under which every pair is a match,
//! blank or 1 × 1 frames whose best answers are tie-breaks, and a kidnapping window covering
//! the whole route each get, in the command's output and in `metrics.json`, the reason their
//! numbers measure nothing; an ordinary run gets none.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use larc_e2e::*;

fn gp(t: &str) -> String {
    fixture(&format!("gardens_point_{t}.mcap"))
        .display()
        .to_string()
}

/// `larc run` of the pipeline `text` into `dir/name`: its stdout and metrics.json.
fn run(dir: &Path, name: &str, text: &str) -> (String, serde_json::Value) {
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    let out = dir.join(name);
    let stdout = larc([
        "run".as_ref(),
        p.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
        "-q".as_ref(),
    ])
    .success();
    let m =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    (stdout, m)
}

/// The warnings of one part of metrics.json (`lar`, `larc` of query `q`; `kidnap`).
fn warnings(m: &serde_json::Value, part: &str, q: Option<&str>) -> Vec<String> {
    let v = match q {
        Some(q) => &m[part][q]["warnings"],
        None => &m[part]["warnings"],
    };
    v.as_array()
        .map(|a| a.iter().map(|w| w.as_str().unwrap().to_owned()).collect())
        .unwrap_or_default()
}

fn assert_flagged(stdout: &str, m: &serde_json::Value, part: &str, q: Option<&str>, why: &str) {
    let w = warnings(m, part, q);
    assert!(
        w.iter().any(|w| w.contains(why)),
        "{part} {q:?}: metrics.json says {w:?}, not `{why}`"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.contains("NOT A MEASUREMENT") && l.contains(why)),
        "{part} {q:?}: the output does not say `{why}`:\n{stdout}"
    );
}

fn two(profile: &str, left_end: &str, right_end: &str, extra: &str) -> String {
    format!(
        "profile = \"{profile}\"\n[inputs.day_left]\npath = \"{}\"\nend = \"{left_end}\"\n[inputs.day_right]\npath = \"{}\"\nend = \"{right_end}\"\n[roles]\nvocabulary = [\"day_left\"]\nreference = [\"day_left\"]\nqueries = [\"day_right\"]\n{extra}",
        gp("day_left"),
        gp("day_right")
    )
}

/// A map of one location, a tolerance as wide as the map, and kidnapping windows as long as
/// the route are flagged with what makes them meaningless; the same pipeline without them
/// gets no warning at all.
#[test]
fn one_location_maps_all_matching_tolerances_and_whole_route_windows_are_flagged() {
    require!();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (out, m) = run(dir, "one", &two("robust", "+0.1", "+5.8", ""));
    assert_flagged(&out, &m, "lar", Some("day_right"), "the map has 1 location");
    assert_flagged(
        &out,
        &m,
        "larc",
        Some("day_right"),
        "the map has 1 location",
    );

    let (out, m) = run(
        dir,
        "wide",
        &two(
            "robust",
            "+5.8",
            "+5.8",
            "[ground_truth]\ntolerance = 1000\n",
        ),
    );
    assert_eq!(m["lar"]["day_right"]["negative_pairs"], 0);
    for part in ["lar", "larc"] {
        assert_flagged(&out, &m, part, Some("day_right"), "0 negative pairs");
    }
    // Most pairs matching: a random answer is mostly right.
    let (out, m) = run(
        dir,
        "half",
        &two("robust", "+5.8", "+5.8", "[ground_truth]\ntolerance = 12\n"),
    );
    assert_flagged(&out, &m, "lar", Some("day_right"), "chosen at random");

    let (out, m) = run(
        dir,
        "kidnap",
        &two(
            "thesis",
            "+5.8",
            "+5.8",
            "[kidnap]\na = [\"day_left\"]\nb = [\"day_right\"]\nlocation = \"window:30\"\n",
        ),
    );
    assert_flagged(
        &out,
        &m,
        "kidnap",
        None,
        "partition A: the map has 1 location",
    );
    assert_flagged(
        &out,
        &m,
        "kidnap",
        None,
        "partition B: the map has 1 location",
    );

    // The ordinary pipeline: nothing flagged, nowhere.
    let (out, _) = run(
        dir,
        "ordinary",
        &two(
            "thesis",
            "+5.8",
            "+5.8",
            "[kidnap]\na = [\"day_left\"]\nb = [\"day_right\"]\nlocation = \"window:10\"\n",
        ),
    );
    assert!(!out.contains("NOT A MEASUREMENT"), "{out}");
    assert!(
        !std::fs::read_to_string(dir.join("ordinary/metrics.json"))
            .unwrap()
            .contains("warnings")
    );
}

/// A folder of `n` PNGs of `w` × `h` pixels, all of one grey.
fn flat_frames(dir: &Path, name: &str, n: u32, w: u32, h: u32) -> PathBuf {
    let folder = dir.join(name);
    std::fs::create_dir_all(&folder).unwrap();
    for i in 0..n {
        image::GrayImage::from_pixel(w, h, image::Luma([128]))
            .save(folder.join(format!("{i:03}.png")))
            .unwrap();
    }
    folder
}

/// Blank frames and 1 × 1 frames describe no place: every location scores the same, so
/// Recall@1 is the tie-break's (the lowest location id) and the filter follows its motion
/// model. Both are said, by `larc run` and by `larc metrics` on the same scores.
#[test]
fn blank_and_one_pixel_frames_are_flagged_as_tie_breaks() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for (name, w, h) in [("blank", 64, 48), ("pixel", 1, 1)] {
        let a = flat_frames(dir, &format!("{name}_a"), 20, w, h);
        let b = flat_frames(dir, &format!("{name}_b"), 20, w, h);
        let text = format!(
            "[inputs.a]\npath = \"{}\"\n[inputs.b]\npath = \"{}\"\n[roles]\nreference = [\"a\"]\nqueries = [\"b\"]\n",
            a.display(),
            b.display()
        );
        let (out, m) = run(dir, name, &text);
        assert_flagged(&out, &m, "lar", Some("b"), "decided by the tie-break");
        assert_flagged(
            &out,
            &m,
            "larc",
            Some("b"),
            "every location scored the same",
        );
        // The default fuses the visual words too: with no keypoint to train on, its vocabulary
        // has no words (the run goes on), and the whole-image channels are flagged alike.
        let run_dir = dir.join(name);
        assert!(run_dir.join("channels/words/b.parquet").is_file());
        let (_, words, _) = larc_io::tables::peek(&run_dir.join("vocabulary.parquet")).unwrap();
        assert_eq!(words, 0, "a vocabulary of no descriptors has no words");
        let scores = dir.join(name).join("scores/b.parquet");
        let metrics = larc([
            "metrics".as_ref(),
            "--scores".as_ref(),
            scores.as_os_str(),
            "--tolerance".as_ref(),
            "2".as_ref(),
        ])
        .success();
        assert!(
            metrics.contains("NOT A MEASUREMENT") && metrics.contains("decided by the tie-break"),
            "{metrics}"
        );
    }
}
