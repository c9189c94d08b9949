//! The inner loop of everything: squared Euclidean distance between f32 vectors.
//!
//! Written over `chunks_exact(8)` with eight independent accumulators so that the compiler
//! vectorises it (two SSE registers on baseline x86-64, one AVX register where enabled) and the
//! result depends only on the two vectors, never on threads or call order.

const LANES: usize = 8;

/// Squared Euclidean distance `Σ (a_i − b_i)²`. `a` and `b` have the same length.
#[inline]
pub fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    let ca = a.chunks_exact(LANES);
    let cb = b.chunks_exact(LANES);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    let mut acc = [0.0f32; LANES];
    for (x, y) in ca.zip(cb) {
        for i in 0..LANES {
            let d = x[i] - y[i];
            acc[i] += d * d;
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in ra.iter().zip(rb) {
        let d = x - y;
        tail += d * d;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// The nearest of the `centroids` (row-major, `dim` values each) to `x`, and its squared
/// distance. Ties go to the lowest index, so assignment is a pure function of its inputs.
/// `centroids` must hold at least one centroid.
#[inline]
pub(crate) fn nearest(x: &[f32], centroids: &[f32], dim: usize) -> (usize, f32) {
    let mut best = (0, f32::INFINITY);
    for (j, c) in centroids.chunks_exact(dim).enumerate() {
        let d = squared_distance(x, c);
        if d < best.1 {
            best = (j, d);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squared_distance_matches_the_definition() {
        for n in 0..40 {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let want: f64 = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
                .sum();
            let got = f64::from(squared_distance(&a, &b));
            assert!(
                (got - want).abs() <= 1e-5 * (1.0 + want),
                "{n}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn nearest_breaks_ties_to_the_lowest_index() {
        let c = [1.0, 0.0, -1.0, 0.0, 0.0, 5.0];
        assert_eq!(nearest(&[0.0, 0.0], &c, 2).0, 0);
        assert_eq!(nearest(&[-0.9, 0.0], &c, 2).0, 1);
        assert_eq!(nearest(&[0.0, 4.0], &c, 2), (2, 1.0));
    }
}
