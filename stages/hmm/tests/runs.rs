//! `filter`: route and multistart runs from score rows, as posteriors rows.

#![allow(clippy::single_range_in_vec_init, clippy::unwrap_used, clippy::panic)]

mod common;

use common::Rng;
use larc_hmm::{ForwardFilter, Params, filter};
use larc_schemas::TraversalCounts;
use larc_schemas::location_index::{LocationCatalog, LocationSpan};
use larc_schemas::posteriors::RunKind;
use larc_schemas::scores::ScoreRow;

fn catalog(routes: &[(&str, u32)]) -> LocationCatalog {
    LocationCatalog::new(
        routes
            .iter()
            .flat_map(|&(name, n)| {
                (0..n).map(move |f| LocationSpan {
                    traversal: name.to_owned(),
                    first_frame: f,
                    last_frame: f,
                    label: None,
                })
            })
            .collect(),
    )
}

/// Scores of a query traversal that follows reference route `offset..` at one location per
/// frame, with noise: the true location scores high, random others lower.
fn scores(
    traversal: &str,
    frames: u32,
    cat: &LocationCatalog,
    offset: u32,
    rng: &mut Rng,
) -> Vec<ScoreRow> {
    let mut rows = Vec::new();
    for q in 0..frames {
        let mut locs = vec![offset + q];
        for _ in 0..5 {
            locs.push(rng.below(cat.len()) as u32);
        }
        locs.sort_unstable();
        locs.dedup();
        for l in locs {
            let span = cat.get(l).unwrap();
            rows.push(ScoreRow {
                query_traversal: traversal.to_owned(),
                query: q,
                location: l,
                location_traversal: span.traversal.clone(),
                location_frame: span.first_frame,
                score: if l == offset + q {
                    1.0
                } else {
                    rng.f64() * 1.2
                },
                rank: 0,
            });
        }
    }
    rows
}

#[test]
fn route_and_multistart_rows_in_order_and_equal_to_the_online_filter() {
    let cat = catalog(&[("ref_a", 30), ("ref_b", 12)]);
    let mut rng = Rng(3);
    let mut rows = scores("qa", 25, &cat, 0, &mut rng);
    rows.extend(scores("qb", 8, &cat, 30, &mut rng));
    let queries = TraversalCounts::from([("qa".to_owned(), 25), ("qb".to_owned(), 9)]);
    let params = Params {
        steps: 4,
        top_k: 3,
        ..Params::default()
    };
    let out = filter(&rows, &cat, &queries, &params).unwrap();
    // qa: 25 route rows + multistart 22·4 + 3 + 2 + 1; qb (9 frames, the last unscored):
    // 9 + 6·4 + 3 + 2 + 1.
    let qa = 25 + 22 * 4 + 6;
    let qb = 9 + 6 * 4 + 6;
    assert_eq!(out.len(), qa + qb);
    assert!(
        out[..25]
            .iter()
            .enumerate()
            .all(|(t, r)| r.run == RunKind::Route
                && r.query_traversal == "qa"
                && r.step as usize == t + 1
                && r.query as usize == t
                && r.start == 0)
    );
    let ms: Vec<_> = out[25..qa].iter().collect();
    assert!(ms.iter().all(|r| r.run == RunKind::Multistart));
    assert_eq!((ms[0].start, ms[0].step, ms[0].query), (0, 1, 0));
    assert_eq!((ms[5].start, ms[5].step, ms[5].query), (1, 2, 2));
    let last = ms.last().unwrap();
    assert_eq!((last.start, last.step, last.query), (24, 1, 24));

    // The route rows are the online filter's beliefs, summarised.
    let mut f = ForwardFilter::new(&cat, &params).unwrap();
    for t in 0..25u32 {
        let obs: Vec<(u32, f64)> = rows
            .iter()
            .filter(|r| r.query_traversal == "qa" && r.query == t)
            .map(|r| (r.location, r.score))
            .collect();
        let p = f.step(&obs).unwrap();
        let row = &out[t as usize];
        let (arg, best) = p
            .iter()
            .enumerate()
            .fold((0, -1.0), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
        assert_eq!(row.argmax as usize, arg);
        assert_eq!(row.probability, best);
        assert_eq!(row.top_locations.len(), 3);
        assert_eq!(row.top_locations[0], row.argmax);
        assert_eq!(row.argmax_traversal, cat.get(row.argmax).unwrap().traversal);
        let h: f64 = p.iter().filter(|&&v| v > 0.0).map(|&v| -v * v.log2()).sum();
        assert!((row.entropy - h).abs() < 1e-12);
        assert!(row.peak_entropy <= row.entropy + 1e-12);
        assert!(row.posterior.is_none());
    }
    // By the end of the route run the filter has found the route.
    assert!(out[20..25].iter().all(|r| r.argmax.abs_diff(r.query) <= 2));
}

#[test]
fn the_output_does_not_depend_on_the_thread_count() {
    let cat = catalog(&[("ref", 300)]);
    let mut rng = Rng(9);
    let rows = scores("q", 300, &cat, 0, &mut rng);
    let queries = TraversalCounts::from([("q".to_owned(), 300)]);
    let params = Params::default();
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| filter(&rows, &cat, &queries, &params).unwrap())
    };
    assert_eq!(run(1), run(2));
    assert_eq!(run(2), run(3));
}

#[test]
fn full_posteriors_for_small_maps_only() {
    let cat = catalog(&[("ref", 20)]);
    let mut rng = Rng(1);
    let rows = scores("q", 10, &cat, 0, &mut rng);
    let queries = TraversalCounts::from([("q".to_owned(), 10)]);
    let params = Params {
        full_posterior: true,
        ..Params::default()
    };
    let out = filter(&rows, &cat, &queries, &params).unwrap();
    for r in &out {
        let p = r.posterior.as_ref().unwrap();
        assert_eq!(p.len(), 20);
        assert_eq!(p[r.argmax as usize], r.probability as f32);
    }
    let big = catalog(&[("ref", 10_001)]);
    let rows = scores("q", 2, &big, 0, &mut rng);
    let queries = TraversalCounts::from([("q".to_owned(), 2)]);
    let err = filter(&rows, &big, &queries, &params)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("full_posterior") && err.contains("10001 locations"),
        "{err}"
    );
}

#[test]
fn rows_that_do_not_fit_are_refused_with_where_and_why() {
    let cat = catalog(&[("ref", 5)]);
    let row = |qt: &str, q: u32, l: u32, lt: &str, s: f64| ScoreRow {
        query_traversal: qt.into(),
        query: q,
        location: l,
        location_traversal: lt.into(),
        location_frame: l,
        score: s,
        rank: 1,
    };
    let queries = TraversalCounts::from([("q".to_owned(), 3)]);
    let cases = [
        (vec![row("other", 0, 0, "ref", 1.0)], "`other`"),
        (
            vec![row("q", 3, 0, "ref", 1.0)],
            "beyond the traversal's 3 frames",
        ),
        (vec![row("q", 0, 5, "ref", 1.0)], "not in the catalogue"),
        (
            vec![row("q", 0, 1, "elsewhere", 1.0)],
            "come from different indexes",
        ),
        (
            vec![row("q", 0, 1, "ref", 1.0), row("q", 0, 1, "ref", 2.0)],
            "same (query, location)",
        ),
        (vec![row("q", 1, 1, "ref", -2.0)], "non-negative"),
    ];
    for (rows, what) in cases {
        let err = filter(&rows, &cat, &queries, &Params::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains(what), "{what}: {err}");
    }
}

/// What the pipeline does on long traversals: score rows fed a batch at a time, posteriors
/// taken a chunk of starts at a time. Both must be the whole-table results exactly.
#[test]
fn sequences_in_pieces_and_posteriors_in_chunks_are_the_whole_results() {
    let cat = catalog(&[("map", 40), ("other", 20)]);
    let mut rng = Rng(7);
    let frames = larc_hmm::MULTISTART_CHUNK as u32 + 300;
    let mut rows = scores("q", frames, &catalog(&[("map", frames + 2)]), 0, &mut rng);
    // Point the rows at the 60-location map (the helper drew them on a longer route).
    for r in &mut rows {
        r.location %= 60;
        let span = cat.get(r.location).unwrap();
        r.location_traversal = span.traversal.clone();
        r.location_frame = span.first_frame;
    }
    rows.sort_by_key(|r| (r.query, r.location));
    rows.dedup_by_key(|r| (r.query, r.location));
    let counts: TraversalCounts = [("q".to_owned(), frames)].into();
    let whole = larc_hmm::sequences(&rows, &cat, &counts).unwrap();
    let mut b = larc_hmm::SequencesBuilder::new(&cat, &counts);
    for piece in rows.chunks(997) {
        b.add(piece).unwrap();
    }
    let pieces = b.finish().unwrap();
    assert_eq!(whole, pieces);
    let params = Params {
        steps: 4,
        ..Params::default()
    };
    let all = larc_hmm::filter_sequences(&whole, &cat, &params).unwrap();
    let mut chunks = Vec::new();
    let mut sizes = Vec::new();
    larc_hmm::filter_sequences_with(&pieces, &cat, &params, |rows| {
        sizes.push(rows.len());
        chunks.extend(rows);
        Ok::<(), larc_hmm::Error>(())
    })
    .unwrap();
    assert!(
        sizes.len() >= 3,
        "route, then two chunks of starts: {sizes:?}"
    );
    assert_eq!(all, chunks);
    assert_eq!(all.len(), frames as usize + (frames as usize * 4 - 6));
    assert!(all.iter().all(|r| r.run == RunKind::Route || r.step <= 4));
}

/// The frame-at-a-time path (rows in pieces of any size → frames → route and multistart runs)
/// gives the rows of the in-memory `filter`, in the same order.
#[test]
fn rows_fed_in_pieces_through_frame_observations_give_the_in_memory_rows() {
    use larc_hmm::{FrameObservations, MultistartRuns, RouteRun};
    let cat = catalog(&[("ref_a", 30), ("ref_b", 12)]);
    let mut rng = Rng(11);
    let mut rows = scores("qa", 25, &cat, 0, &mut rng);
    rows.extend(scores("qb", 8, &cat, 30, &mut rng));
    // Frame 3 of qa without any row, and qb's last frame unscored.
    rows.retain(|r| !(r.query_traversal == "qa" && r.query == 3));
    let queries = TraversalCounts::from([("qa".to_owned(), 25), ("qb".to_owned(), 9)]);
    for steps in [1, 4, 30] {
        let params = Params {
            steps,
            top_k: 3,
            ..Params::default()
        };
        let want = filter(&rows, &cat, &queries, &params).unwrap();
        for (piece, starts, entries) in [(1, 1, 0), (7, 3, 10), (rows.len(), 4096, 1 << 22)] {
            let proto = ForwardFilter::new(&cat, &params).unwrap();
            let mut got = Vec::new();
            for (name, &len) in &queries {
                let mut route = RouteRun::new(&proto, name, &cat, &params);
                let mut multi = MultistartRuns::new(&proto, name, len as usize, &cat, &params)
                    .with_limits(starts, entries);
                let mut route_rows = Vec::new();
                let mut multi_rows = Vec::new();
                let mut frames = FrameObservations::new(&cat, &queries);
                let mut emit = |t: &str, _q: u32, o: &[(u32, f64)]| -> larc_hmm::Result<()> {
                    if t == name {
                        route_rows.push(route.step(o)?);
                        multi_rows.extend(multi.push(o.to_vec())?);
                    }
                    Ok(())
                };
                for chunk in rows.chunks(piece) {
                    frames.add(chunk, &mut emit).unwrap();
                }
                frames.finish(&mut emit).unwrap();
                multi_rows.extend(multi.finish().unwrap());
                got.extend(route_rows);
                got.extend(multi_rows);
            }
            assert_eq!(got, want, "steps {steps}, pieces of {piece} rows");
        }
    }
}

#[test]
fn frame_observations_refuse_rows_that_go_back_in_time() {
    use larc_hmm::FrameObservations;
    let cat = catalog(&[("ref", 10)]);
    let mut rng = Rng(5);
    let mut rows = scores("q", 4, &cat, 0, &mut rng);
    let last = rows.len() - 1;
    rows.swap(0, last);
    let queries = TraversalCounts::from([("q".to_owned(), 4)]);
    let mut frames = FrameObservations::new(&cat, &queries);
    let mut emit = |_: &str, _: u32, _: &[(u32, f64)]| -> larc_hmm::Result<()> { Ok(()) };
    let err = frames.add(&rows, &mut emit).unwrap_err().to_string();
    assert!(err.contains("grouped by query traversal"), "{err}");
}
