//! Bad input is a clear error naming the table, the channel and the row at fault.

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use larc_clustering::{
    Error, Method, Params, Vocabulary, assign_channel, no_progress, train, train_channel,
};

fn err(r: Result<impl std::fmt::Debug, Error>) -> String {
    r.unwrap_err().to_string()
}

#[test]
fn fewer_descriptors_than_k() {
    let e = err(train_channel(
        "edge",
        &[0.0; 18],
        2,
        &Params::default(),
        &no_progress,
    ));
    assert_eq!(
        e,
        "descriptors table, channel `edge`: 9 descriptors, but k = 10 clusters need at least 10"
    );
    let rows = common::rows(&[("colour", &[0.5; 40], 2), ("edge", &[0.5; 6], 2)]);
    let e = err(train(&rows, &Params::default(), &no_progress));
    assert!(e.contains("channel `edge`: 3 descriptors"), "{e}");
    assert!(
        err(train(&[], &Params::default(), &no_progress)).contains("descriptors table is empty")
    );
}

#[test]
fn nan_and_infinite_values() {
    let mut data = vec![0.1f32; 40];
    data[23] = f32::NAN;
    let e = err(train_channel(
        "edge",
        &data,
        4,
        &Params {
            k: 2,
            ..Params::default()
        },
        &no_progress,
    ));
    assert!(
        e.contains("channel `edge`, descriptor 5: value NaN at position 3 is not finite"),
        "{e}"
    );
    let mut rows = common::rows(&[("colour", &[0.5; 40], 2)]);
    rows[7].values[1] = f32::INFINITY;
    let e = err(train(&rows, &Params::default(), &no_progress));
    assert!(
        e.contains("channel `colour`, row 7: value inf at position 1"),
        "{e}"
    );

    let v = train(
        &common::rows(&[("colour", &[0.5; 40], 2)]),
        &Params::default(),
        &no_progress,
    )
    .unwrap();
    let e = err(v.assign(&rows));
    assert!(e.contains("row 7: value inf"), "{e}");
    let mut flat = vec![0.5f32; 10];
    flat[9] = f32::NEG_INFINITY;
    let e = err(assign_channel(&v.channels()[0], &flat, 2));
    assert!(e.contains("descriptor 4: value -inf at position 1"), "{e}");
}

#[test]
fn mixed_dimensions_within_a_channel() {
    let mut rows = common::rows(&[("texture", &[0.25; 80], 4)]);
    rows[12].values.push(0.0);
    let e = err(train(&rows, &Params::default(), &no_progress));
    assert_eq!(
        e,
        "descriptors table, channel `texture`, row 12: 5 values, but the channel's first row (row 0) has 4; every descriptor of a channel must have the same length"
    );
    let e = err(train_channel(
        "texture",
        &[0.0; 81],
        4,
        &Params::default(),
        &no_progress,
    ));
    assert!(
        e.contains("81 values do not form descriptors of dimension 4"),
        "{e}"
    );
    assert!(
        err(train_channel(
            "texture",
            &[],
            0,
            &Params::default(),
            &no_progress
        ))
        .contains("dimension 0")
    );
}

#[test]
fn a_vocabulary_applied_to_another_channel_layout() {
    let train_rows = common::rows(&[
        ("colour", &common::histograms(200, 6, 3, 1, 1), 6),
        ("edge", &common::histograms(200, 4, 3, 1, 2), 4),
    ]);
    let p = Params {
        k: 3,
        depth: 2,
        ..Params::default()
    };
    for method in [Method::Tree, Method::Residual] {
        let v = train(
            &train_rows,
            &Params {
                method,
                ..p.clone()
            },
            &no_progress,
        )
        .unwrap();
        let mut rows = common::rows(&[("sift", &[0.0; 128], 128)]);
        let e = err(v.assign(&rows));
        assert_eq!(
            e,
            "descriptors table, row 0: channel `sift` has no vocabulary; the vocabulary's channels are: `colour`, `edge`"
        );
        rows = common::rows(&[("edge", &[0.0; 30], 5)]);
        let e = err(v.assign(&rows));
        assert!(
            e.contains(
                "channel `edge`, row 0: 5 values, but the vocabulary's `edge` centroids have 4"
            ),
            "{e}"
        );
        let e = err(assign_channel(v.channel("colour").unwrap(), &[0.0; 16], 4));
        assert!(e.contains("channel `colour`, every descriptor: 4 values, but the vocabulary's `colour` centroids have 6"), "{e}");
        let e = err(v.channel("edge").unwrap().path(&[0.0; 3]));
        assert!(e.contains("3 values"), "{e}");
    }
}

#[test]
fn bad_parameters_and_mismatched_channels() {
    let e = err(train_channel(
        "c",
        &[0.0; 100],
        1,
        &Params {
            k: 1,
            ..Params::default()
        },
        &no_progress,
    ));
    assert!(e.starts_with("clustering parameter `k` = 1"), "{e}");
    let e = err(Vocabulary::from_rows(&[], Method::Tree, 1));
    assert!(e.contains("`k` = 1"), "{e}");
    let data = common::histograms(100, 3, 2, 1, 1);
    let a = train_channel("a", &data, 3, &Params::default(), &no_progress).unwrap();
    let b = train_channel(
        "b",
        &data,
        3,
        &Params {
            method: Method::Residual,
            ..Params::default()
        },
        &no_progress,
    )
    .unwrap();
    let e = err(Vocabulary::from_channels(vec![a.clone(), b]));
    assert!(e.contains("one vocabulary has one method and k"), "{e}");
    let e = err(Vocabulary::from_channels(vec![a.clone(), a.clone()]));
    assert!(e.contains("given twice"), "{e}");
    let v = Vocabulary::from_channels(vec![a]).unwrap();
    assert_eq!(v.channels().len(), 1);
}
