//! One flat k-means run: k-means++ seeding, then Lloyd iterations under a hard cap.
//!
//! Both vocabulary methods are built from runs of this function, so its guarantees are theirs:
//!
//! - **It terminates.** The loop is `for` over at most `max_iter` iterations, plus one final
//!   assignment; there is no "until nothing changes" loop. Duplicate points, all-identical data
//!   and fewer distinct points than k only make it stop earlier.
//! - **It is deterministic for any thread count.** Work is split into chunks whose length
//!   depends only on the number of points; each chunk's centroid sums, counts and inertia are
//!   accumulated in f64 in point order, and the chunks' partials are added in chunk order on one
//!   thread. No float is ever reduced by rayon.
//! - **Labels are consistent with centroids.** The last step is always an assignment, so every
//!   point's label is its nearest returned centroid (ties to the lowest index) and the counts are
//!   those of the labels; a vocabulary applied to its own training data reproduces its counts.
//! - **No empty clusters come out.** An empty cluster is re-seeded at the point farthest from its
//!   centroid (taken from a cluster that keeps at least one point); when no point is away from
//!   its centroid, the cluster is dropped. Clusters that end empty are dropped too, keeping the
//!   others in order. So a run returns between 1 and k clusters.
//!
//! The points are not a slice of rows but anything implementing [`Rows`]: a subset of a
//! channel's flat data given by indices (tree nodes) or residuals computed on the fly (residual
//! levels), so that no copy of the descriptors is ever made.

use rayon::prelude::*;

use crate::distance::{nearest, squared_distance};
use crate::rng::SplitMix64;

/// Points to cluster: `len()` rows of `dim()` values.
pub(crate) trait Rows: Sync {
    fn len(&self) -> usize;
    fn dim(&self) -> usize;
    /// Row `i`, either borrowed from the data or computed into `buf` (`dim()` long).
    fn row<'a>(&'a self, i: usize, buf: &'a mut [f32]) -> &'a [f32];
}

/// The settings of a run (from [`crate::Params`]).
pub(crate) struct Settings {
    pub k: usize,
    pub max_iter: u32,
    pub tolerance: f64,
    /// 0 = seed on all points.
    pub seed_sample: usize,
}

/// What a run returns.
pub(crate) struct Clustering {
    /// `m × dim`, `1 <= m <= k` (m = 0 only for zero points).
    pub centroids: Vec<f32>,
    /// Per point, its nearest centroid.
    pub labels: Vec<u32>,
    /// Points per centroid, all at least 1.
    pub counts: Vec<u64>,
    /// Lloyd iterations run (assignment steps minus one at most).
    #[cfg_attr(not(test), allow(dead_code))]
    pub iterations: u32,
}

impl Clustering {
    pub(crate) fn len(&self) -> usize {
        self.counts.len()
    }
}

const MIN_CHUNK: usize = 2048;
const MAX_CHUNKS: usize = 64;

/// Chunk length for `n` points: fixed-size work items for rayon, at most `MAX_CHUNKS` of them so
/// that per-chunk partial sums stay small. A function of `n` only.
pub(crate) fn chunk_len(n: usize) -> usize {
    MIN_CHUNK.max(n.div_ceil(MAX_CHUNKS))
}

/// Partial results of an assignment step over one chunk.
struct Partial {
    sums: Vec<f64>,
    counts: Vec<u64>,
    inertia: f64,
    changed: u64,
}

/// k-means of `rows` into at most `settings.k` clusters.
pub(crate) fn kmeans<R: Rows>(rows: &R, settings: &Settings, seed: u64) -> Clustering {
    let n = rows.len();
    let dim = rows.dim();
    let mut rng = SplitMix64::new(seed);
    let mut centroids = seed_plus_plus(rows, settings, &mut rng);
    let mut labels = vec![u32::MAX; n];
    let mut dist = vec![0.0f32; n];
    if centroids.is_empty() {
        return Clustering {
            centroids,
            labels,
            counts: Vec::new(),
            iterations: 0,
        };
    }
    let mut prev_inertia = f64::INFINITY;
    let mut iterations = 0;
    let mut last: Option<Partial> = None;
    for it in 0..settings.max_iter {
        let mut p = assign_step(rows, &centroids, &mut labels, &mut dist);
        // A perfect fit, no label change, or too small a gain: the labels are those of the
        // current centroids, so stop without moving them.
        let gain = prev_inertia - p.inertia;
        if p.inertia == 0.0
            || (it > 0 && (p.changed == 0 || gain <= settings.tolerance * prev_inertia))
        {
            last = Some(p);
            break;
        }
        prev_inertia = p.inertia;
        reseed_empty(rows, &mut p, &mut labels, &mut dist);
        drop_empty(&mut centroids, &mut p, &mut labels, dim);
        for (j, c) in centroids.chunks_exact_mut(dim).enumerate() {
            let count = p.counts[j] as f64;
            for (c, s) in c.iter_mut().zip(&p.sums[j * dim..(j + 1) * dim]) {
                *c = (*s / count) as f32;
            }
        }
        iterations = it + 1;
    }
    let mut p = match last {
        Some(p) => p,
        None => assign_step(rows, &centroids, &mut labels, &mut dist),
    };
    drop_empty(&mut centroids, &mut p, &mut labels, dim);
    Clustering {
        centroids,
        labels,
        counts: p.counts,
        iterations,
    }
}

/// Assigns every point to its nearest centroid, recording its label and squared distance, and
/// returns the per-cluster sums and counts, the inertia and how many labels changed.
fn assign_step<R: Rows>(
    rows: &R,
    centroids: &[f32],
    labels: &mut [u32],
    dist: &mut [f32],
) -> Partial {
    let n = rows.len();
    let dim = rows.dim();
    let m = centroids.len() / dim;
    let chunk = chunk_len(n);
    let partials: Vec<Partial> = labels
        .par_chunks_mut(chunk)
        .zip(dist.par_chunks_mut(chunk))
        .enumerate()
        .map(|(ci, (labels, dist))| {
            let mut buf = vec![0.0f32; dim];
            let mut p = Partial {
                sums: vec![0.0; m * dim],
                counts: vec![0; m],
                inertia: 0.0,
                changed: 0,
            };
            for (o, (label, d)) in labels.iter_mut().zip(dist.iter_mut()).enumerate() {
                let x = rows.row(ci * chunk + o, &mut buf);
                let (j, dj) = nearest(x, centroids, dim);
                if *label != j as u32 {
                    p.changed += 1;
                    *label = j as u32;
                }
                *d = dj;
                p.inertia += f64::from(dj);
                p.counts[j] += 1;
                for (s, v) in p.sums[j * dim..(j + 1) * dim].iter_mut().zip(x) {
                    *s += f64::from(*v);
                }
            }
            p
        })
        .collect();
    let mut total = Partial {
        sums: vec![0.0; m * dim],
        counts: vec![0; m],
        inertia: 0.0,
        changed: 0,
    };
    for p in partials {
        for (t, s) in total.sums.iter_mut().zip(&p.sums) {
            *t += s;
        }
        for (t, c) in total.counts.iter_mut().zip(&p.counts) {
            *t += c;
        }
        total.inertia += p.inertia;
        total.changed += p.changed;
    }
    total
}

/// Moves each empty cluster to the point farthest from its own centroid among clusters with
/// more than one point (ties to the lowest point index). Empty clusters for which no such point
/// lies away from its centroid stay empty (and are dropped by the caller).
fn reseed_empty<R: Rows>(rows: &R, p: &mut Partial, labels: &mut [u32], dist: &mut [f32]) {
    let dim = rows.dim();
    let mut buf = vec![0.0f32; dim];
    for j in 0..p.counts.len() {
        if p.counts[j] != 0 {
            continue;
        }
        let mut far: Option<(usize, f32)> = None;
        for (i, (&d, &l)) in dist.iter().zip(labels.iter()).enumerate() {
            if d > 0.0 && p.counts[l as usize] > 1 && far.is_none_or(|(_, best)| d > best) {
                far = Some((i, d));
            }
        }
        let Some((i, _)) = far else { continue };
        let old = labels[i] as usize;
        let x = rows.row(i, &mut buf);
        for (s, v) in p.sums[old * dim..(old + 1) * dim].iter_mut().zip(x) {
            *s -= f64::from(*v);
        }
        for (s, v) in p.sums[j * dim..(j + 1) * dim].iter_mut().zip(x) {
            *s = f64::from(*v);
        }
        p.counts[old] -= 1;
        p.counts[j] = 1;
        labels[i] = j as u32;
        dist[i] = 0.0;
    }
}

/// Removes clusters with no point, keeping the others in order and relabelling the points.
fn drop_empty(centroids: &mut Vec<f32>, p: &mut Partial, labels: &mut [u32], dim: usize) {
    if p.counts.iter().all(|&c| c > 0) {
        return;
    }
    let mut map = vec![u32::MAX; p.counts.len()];
    let mut next = 0usize;
    for (j, slot) in map.iter_mut().enumerate() {
        if p.counts[j] > 0 {
            *slot = next as u32;
            if next != j {
                centroids.copy_within(j * dim..(j + 1) * dim, next * dim);
                p.sums.copy_within(j * dim..(j + 1) * dim, next * dim);
                p.counts[next] = p.counts[j];
            }
            next += 1;
        }
    }
    centroids.truncate(next * dim);
    p.sums.truncate(next * dim);
    p.counts.truncate(next);
    labels.par_iter_mut().for_each(|l| {
        if let Some(&m) = map.get(*l as usize) {
            *l = m;
        }
    });
}

/// k-means++ seeding (Arthur & Vassilvitskii 2007): the first centre uniformly, every next one
/// with probability proportional to the squared distance to the nearest centre chosen so far.
/// Runs on a stratified subsample when the points outnumber `seed_sample`, and again on all
/// points if the subsample held fewer than k distinct points. Returns fewer than k centres only
/// when there are fewer distinct points.
fn seed_plus_plus<R: Rows>(rows: &R, settings: &Settings, rng: &mut SplitMix64) -> Vec<f32> {
    let n = rows.len();
    if n == 0 {
        return Vec::new();
    }
    let sampled = settings.seed_sample > 0 && n > settings.seed_sample;
    if sampled {
        let m = settings.seed_sample;
        // Stratified: one point from each of m equal strata, so an ordered input (frames in
        // route order) is covered evenly.
        let sample: Vec<usize> = (0..m)
            .map(|s| {
                let lo = s * n / m;
                let hi = (s + 1) * n / m;
                lo + rng.below(hi - lo)
            })
            .collect();
        let c = seed_on(rows, &sample, settings.k, rng);
        if c.len() == settings.k * rows.dim() {
            return c;
        }
    }
    let all: Vec<usize> = (0..n).collect();
    seed_on(rows, &all, settings.k, rng)
}

fn seed_on<R: Rows>(rows: &R, sample: &[usize], k: usize, rng: &mut SplitMix64) -> Vec<f32> {
    let dim = rows.dim();
    let mut buf = vec![0.0f32; dim];
    let mut centres: Vec<f32> = Vec::with_capacity(k * dim);
    let first = sample[rng.below(sample.len())];
    centres.extend_from_slice(rows.row(first, &mut buf));
    let mut d2 = vec![f64::INFINITY; sample.len()];
    let chunk = chunk_len(sample.len());
    while centres.len() < k * dim {
        let Some(c) = centres.chunks_exact(dim).next_back() else {
            break;
        };
        d2.par_chunks_mut(chunk)
            .zip(sample.par_chunks(chunk))
            .for_each(|(d2, idx)| {
                let mut buf = vec![0.0f32; dim];
                for (d, &i) in d2.iter_mut().zip(idx) {
                    let x = rows.row(i, &mut buf);
                    *d = d.min(f64::from(squared_distance(x, c)));
                }
            });
        let total: f64 = d2.iter().sum();
        let pick = if total == 0.0 {
            // Every sampled point coincides with a centre: no more distinct points.
            None
        } else if total.is_finite() {
            let target = rng.next_f64() * total;
            let mut acc = 0.0;
            let mut pick = None;
            for (s, &d) in d2.iter().enumerate() {
                if d > 0.0 {
                    acc += d;
                    pick = Some(s);
                    if acc > target {
                        break;
                    }
                }
            }
            pick
        } else {
            // Distances overflowed f32: take the farthest point.
            let mut far: Option<(usize, f64)> = None;
            for (s, &d) in d2.iter().enumerate() {
                if far.is_none_or(|(_, best)| d > best) {
                    far = Some((s, d));
                }
            }
            far.map(|(s, _)| s)
        };
        let Some(s) = pick else { break };
        centres.extend_from_slice(rows.row(sample[s], &mut buf));
        d2[s] = 0.0;
    }
    centres
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Rows of a flat slice.
    pub(crate) struct Flat<'a> {
        pub data: &'a [f32],
        pub dim: usize,
    }

    impl Rows for Flat<'_> {
        fn len(&self) -> usize {
            self.data.len() / self.dim
        }
        fn dim(&self) -> usize {
            self.dim
        }
        fn row<'a>(&'a self, i: usize, _buf: &'a mut [f32]) -> &'a [f32] {
            &self.data[i * self.dim..(i + 1) * self.dim]
        }
    }

    fn settings(k: usize, max_iter: u32) -> Settings {
        Settings {
            k,
            max_iter,
            tolerance: 1e-4,
            seed_sample: 0,
        }
    }

    #[test]
    fn identical_points_give_one_cluster() {
        let data = vec![0.25f32; 3 * 100];
        let c = kmeans(
            &Flat {
                data: &data,
                dim: 3,
            },
            &settings(10, 50),
            1,
        );
        assert_eq!(c.counts, vec![100]);
        assert_eq!(c.centroids, vec![0.25; 3]);
        assert!(c.labels.iter().all(|&l| l == 0));
    }

    #[test]
    fn fewer_distinct_points_than_k_give_one_cluster_each() {
        let mut data = Vec::new();
        for i in 0..1000 {
            data.push((i % 4) as f32);
        }
        let c = kmeans(
            &Flat {
                data: &data,
                dim: 1,
            },
            &settings(10, 50),
            3,
        );
        assert_eq!(c.len(), 4);
        assert_eq!(c.counts, vec![250; 4]);
        for (i, l) in c.labels.iter().enumerate() {
            assert_eq!(c.centroids[*l as usize], (i % 4) as f32);
        }
    }

    #[test]
    fn labels_are_the_nearest_returned_centroid_even_at_the_iteration_cap() {
        let data: Vec<f32> = (0..5000)
            .map(|i| ((i * 7919) % 1000) as f32 / 7.0)
            .collect();
        for max_iter in [1, 2, 5] {
            let c = kmeans(
                &Flat {
                    data: &data,
                    dim: 2,
                },
                &settings(7, max_iter),
                9,
            );
            assert!(c.iterations <= max_iter);
            let mut counts = vec![0u64; c.len()];
            for (x, &l) in data.chunks_exact(2).zip(&c.labels) {
                assert_eq!(nearest(x, &c.centroids, 2).0, l as usize);
                counts[l as usize] += 1;
            }
            assert_eq!(counts, c.counts);
            assert!(c.counts.iter().all(|&n| n > 0));
        }
    }

    #[test]
    fn an_empty_cluster_is_reseeded_at_the_farthest_point() {
        // Two centroids, all points nearest the first: the second is empty after assignment.
        let data = [0.0f32, 1.0, 2.0, 10.0];
        let rows = Flat {
            data: &data,
            dim: 1,
        };
        let centroids = [1.0f32, 100.0];
        let mut labels = vec![u32::MAX; 4];
        let mut dist = vec![0.0; 4];
        let mut p = assign_step(&rows, &centroids, &mut labels, &mut dist);
        assert_eq!(p.counts, vec![4, 0]);
        reseed_empty(&rows, &mut p, &mut labels, &mut dist);
        assert_eq!(p.counts, vec![3, 1]);
        assert_eq!(labels, vec![0, 0, 0, 1]);
        assert_eq!(p.sums, vec![3.0, 10.0]);
    }

    #[test]
    fn sums_and_inertia_are_bit_identical_for_any_thread_count() {
        // f64 sums rounded to f32 centroids hide most order effects, so compare the f64
        // partials themselves: they are only equal if the summation order is fixed.
        let mut state = 1u64;
        let data: Vec<f32> = (0..30_000 * 7)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let u = (state >> 40) as f32 / (1u64 << 24) as f32;
                u * 10f32.powi((state >> 20) as i32 % 9 - 4)
            })
            .collect();
        let rows = Flat {
            data: &data,
            dim: 7,
        };
        let centroids: Vec<f32> = data[..5 * 7].to_vec();
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut labels = vec![u32::MAX; 30_000];
                let mut dist = vec![0.0; 30_000];
                let p = assign_step(&rows, &centroids, &mut labels, &mut dist);
                let sums: Vec<u64> = p.sums.iter().map(|s| s.to_bits()).collect();
                (sums, p.inertia.to_bits(), p.counts, labels)
            })
        };
        let one = run(1);
        for threads in [2, 3] {
            let other = run(threads);
            assert!(
                one.0 == other.0,
                "centroid sums differ on {threads} threads"
            );
            assert_eq!(one.1, other.1, "inertia differs on {threads} threads");
            assert!(
                one.2 == other.2 && one.3 == other.3,
                "counts or labels differ"
            );
        }
    }

    #[test]
    fn huge_values_terminate() {
        let data: Vec<f32> = (0..300)
            .map(|i| if i % 2 == 0 { 3e38 } else { -3e38 })
            .collect();
        let c = kmeans(
            &Flat {
                data: &data,
                dim: 3,
            },
            &settings(4, 20),
            5,
        );
        assert!(c.len() >= 1 && c.len() <= 4);
        assert_eq!(c.counts.iter().sum::<u64>(), 100);
    }

    #[test]
    fn seeding_on_a_subsample_still_finds_k_centres() {
        let data: Vec<f32> = (0..10_000).map(|i| (i % 5) as f32).collect();
        let s = Settings {
            seed_sample: 16,
            ..settings(5, 10)
        };
        let c = kmeans(
            &Flat {
                data: &data,
                dim: 1,
            },
            &s,
            11,
        );
        assert_eq!(c.len(), 5);
    }
}
