//! Reading the dataset layouts users have, on the real shared datasets and on small folders
//! made here.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers outside #[test] fns

use std::path::{Path, PathBuf};

use larc_datasets::{
    GroundTruth, GroundTruthKind, Layout, LayoutKind, detect_layout, list_images, read_layout,
};

const SHARED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared");

fn shared(p: &str) -> PathBuf {
    Path::new(SHARED).join(p)
}

fn names(paths: &[PathBuf]) -> Vec<String> {
    paths
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect()
}

#[test]
fn gardens_point_is_three_frame_aligned_traversals() {
    larc_shared_data::require!();
    let root = shared("datasets/gardens_point_walking");
    let Layout::Traversals {
        traversals,
        frame_aligned,
        ground_truth,
        ..
    } = detect_layout(&root).unwrap()
    else {
        panic!("not traversals");
    };
    assert!(frame_aligned);
    assert!(
        ground_truth.is_empty(),
        "the .npy ground truth is not a supported file: {ground_truth:?}"
    );
    let t: Vec<&str> = traversals.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(t, ["day_left", "day_right", "night_right"]);
    for tr in &traversals {
        assert_eq!(tr.len(), 200, "{}", tr.name);
        let n = names(&tr.images);
        assert_eq!(n[0], "Image000.jpg");
        assert_eq!(n[9], "Image009.jpg");
        assert_eq!(n[10], "Image010.jpg");
        assert_eq!(n[199], "Image199.jpg");
        assert!(
            tr.images
                .iter()
                .all(|p| p.parent() == Some(tr.dir.as_path()))
        );
    }
    // Frame-aligned ground truth at the usual ±2 frames (VPR-Bench's |i − j| ≤ 2).
    let gt = GroundTruth::aligned(200, 200, 2);
    assert_eq!(gt.references(0), Some(&[0, 1, 2][..]));
    assert_eq!(gt.references(100), Some(&[98, 99, 100, 101, 102][..]));
    assert_eq!(gt.references(199), Some(&[197, 198, 199][..]));
    assert_eq!(gt.pairs().count(), 200 * 5 - 6);
}

#[test]
fn rtabmap_is_a_sequence_in_numeric_order_with_bmp_ground_truth() {
    larc_shared_data::require!();
    let root = shared("datasets/rtabmap_samples");
    let Layout::Sequence {
        traversal,
        ground_truth,
        ..
    } = detect_layout(&root).unwrap()
    else {
        panic!("not a sequence");
    };
    assert_eq!(traversal.name, "sequence");
    assert_eq!(traversal.len(), 84);
    let n = names(&traversal.images);
    let expected: Vec<String> = (1..=84).map(|i| format!("{i}.jpg")).collect();
    assert_eq!(n, expected, "natural order: 1, 2, … 10, not 1, 10, 11");
    assert_eq!(ground_truth.len(), 1);
    assert_eq!(ground_truth[0].kind, GroundTruthKind::Bmp);
    let gt = ground_truth[0].read().unwrap();
    assert_eq!(gt.len(), 84, "every row is a query");
    for q in 0..84u32 {
        let refs = gt.references(q).unwrap();
        // Rows 40–79 match i − 40 ± 2; rows 80–83 match i − 40 ± 2 and i − 80 ± 1 (the
        // shared README says ± 2 for the latter, the file says ± 1: an independent decoder
        // agrees with this one).
        let around = |c: i64, tol: i64| (c - tol..=c + tol).filter(|&j| j >= 0).map(|j| j as u32);
        let q64 = i64::from(q);
        let expect: Vec<u32> = match q {
            0..=39 => vec![],
            40..=79 => around(q64 - 40, 2).collect(),
            _ => around(q64 - 80, 1).chain(around(q64 - 40, 2)).collect(),
        };
        assert_eq!(refs, expect.as_slice(), "row {q}");
    }
}

#[test]
fn mcap_fixtures_and_single_files() {
    larc_shared_data::require!();
    let root = shared("fixtures/mcap");
    let Layout::Mcap { files, .. } = detect_layout(&root).unwrap() else {
        panic!("not mcap");
    };
    assert_eq!(
        names(&files),
        [
            "gardens_point_day_left.mcap",
            "gardens_point_day_right.mcap",
            "gardens_point_night_right.mcap",
            "rtabmap_raw_rgb8.mcap",
            "rtabmap_ros2_and_foxglove.mcap"
        ]
    );
    let one = root.join("rtabmap_raw_rgb8.mcap");
    assert_eq!(
        detect_layout(&one).unwrap(),
        Layout::Mcap {
            root: root.clone(),
            files: vec![one.clone()]
        }
    );
}

fn touch(p: &Path) {
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, b"x").unwrap();
}

#[test]
fn places_csv_traversals_and_forced_layouts() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path();
    // Places with different image counts.
    for (place, n) in [("kitchen", 3), ("lab", 5), ("hall", 4)] {
        for i in 0..n {
            touch(&r.join("places").join(place).join(format!("{i}.png")));
        }
    }
    let Layout::Places { places, .. } = detect_layout(&r.join("places")).unwrap() else {
        panic!("not places");
    };
    let p: Vec<(&str, usize)> = places
        .iter()
        .map(|p| (p.name.as_str(), p.panoramas[0].len()))
        .collect();
    assert_eq!(p, [("hall", 4), ("kitchen", 3), ("lab", 5)]);
    // Places with several panoramas each (room/position/images).
    for (room, pos) in [("a", "p0"), ("a", "p1"), ("b", "p0")] {
        for i in [1, 2, 10] {
            touch(
                &r.join("nested")
                    .join(room)
                    .join(pos)
                    .join(format!("img{i}.jpg")),
            );
        }
    }
    let Layout::Places { places, .. } = detect_layout(&r.join("nested")).unwrap() else {
        panic!("not nested places");
    };
    assert_eq!(places.len(), 2);
    assert_eq!(
        places[0]
            .panoramas
            .iter()
            .map(|p| p.name.as_str())
            .collect::<Vec<_>>(),
        ["p0", "p1"]
    );
    assert_eq!(
        names(&places[0].panoramas[0].images),
        ["img1.jpg", "img2.jpg", "img10.jpg"]
    );
    // Traversals of different lengths with a matches CSV.
    for (t, n) in [("run1", 6), ("run2", 4)] {
        for i in 0..n {
            touch(&r.join("routes").join(t).join(format!("{i:04}.jpeg")));
        }
    }
    std::fs::write(
        r.join("routes/gt.csv"),
        "query,reference\n0,0\n1,1\n1,2\n3,5\n",
    )
    .unwrap();
    std::fs::write(r.join("routes/notes.csv"), "a,b\n1,2\n").unwrap();
    let Layout::Traversals {
        traversals,
        frame_aligned,
        ground_truth,
        ..
    } = detect_layout(&r.join("routes")).unwrap()
    else {
        panic!("not traversals");
    };
    assert!(!frame_aligned);
    assert_eq!(
        traversals.iter().map(|t| t.len()).collect::<Vec<_>>(),
        [6, 4]
    );
    assert_eq!(
        ground_truth.len(),
        1,
        "only the CSV with query/reference columns"
    );
    let gt = ground_truth[0].read().unwrap();
    assert_eq!(
        gt.matches,
        vec![(0, vec![0]), (1, vec![1, 2]), (3, vec![5])]
    );
    // Equal counts read as frame-aligned traversals, unless places are asked for.
    for (p, n) in [("x", 3), ("y", 3)] {
        for i in 0..n {
            touch(&r.join("equal").join(p).join(format!("{i}.jpg")));
        }
    }
    assert_eq!(
        detect_layout(&r.join("equal")).unwrap().kind(),
        LayoutKind::Traversals
    );
    assert_eq!(
        read_layout(&r.join("equal"), LayoutKind::Places)
            .unwrap()
            .kind(),
        LayoutKind::Places
    );
    assert_eq!(list_images(&r.join("equal/x")).unwrap().len(), 3);
    assert_eq!("places".parse::<LayoutKind>().unwrap(), LayoutKind::Places);
    assert!(
        "bags"
            .parse::<LayoutKind>()
            .unwrap_err()
            .contains("traversals")
    );
}

#[test]
fn errors_say_what_was_found_and_what_is_supported() {
    let d = tempfile::tempdir().unwrap();
    touch(&d.path().join("readme.txt"));
    touch(&d.path().join("empty_dir/notes.md"));
    let e = detect_layout(d.path()).unwrap_err().to_string();
    assert!(e.contains("no dataset recognised"), "{e}");
    assert!(
        e.contains("1 sub-folder(s) (empty_dir), 0 with images"),
        "{e}"
    );
    assert!(e.contains("1 .txt"), "{e}");
    assert!(
        e.contains("supported:") && e.contains("Gardens Point") && e.contains(".mcap"),
        "{e}"
    );
    let e = detect_layout(&d.path().join("missing"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing") && e.contains("cannot open"), "{e}");
    let e = detect_layout(&d.path().join("readme.txt"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("is a file"), "{e}");
    let e = read_layout(d.path(), LayoutKind::Synthetic)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no valid manifest.json"), "{e}");
}
