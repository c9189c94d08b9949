//! Separable Gaussian blur, the hot loop of the detector.
//!
//! One output row at a time: the vertical pass accumulates the `2r + 1` input rows into a
//! padded row buffer, the buffer's ends are filled by reflection, and the horizontal pass
//! accumulates shifted views of that buffer into the output row. Both passes are sequences
//! of `acc[x] += w · (a[x] + b[x])` over whole rows (the kernel is symmetric, so a tap pair
//! costs one multiply), which the compiler vectorises without bounds checks. The scratch row
//! stays in L1, and the input rows a vertical pass reads were mostly read for the previous
//! output row. Borders are mirrored without repeating the edge sample (OpenCV's
//! `BORDER_REFLECT_101`), so a blur of a mirrored image is the mirrored blur.

/// How far the kernel reaches, in σ. Measured on a Gardens Point frame (640×480, [0, 1]),
/// DoG images made with kernels cut at 3σ differ from ones cut at 6σ by at most 3·10⁻⁴: 2 %
/// of the contrast threshold (0.04 / 3), under the grey-level quantisation of the input, and
/// the blob, repeatability and grey/colour tests are unchanged. Cutting at 4σ (OpenCV's
/// choice for float images) would cost 25 % more taps for nothing those tests can see.
const TRUNCATE_SIGMAS: f64 = 3.0;

/// A symmetric, normalised Gaussian kernel: `half[0]` is the centre weight, `half[k]` the
/// weight at ±k.
#[derive(Clone, Debug)]
pub(crate) struct Kernel {
    half: Vec<f32>,
}

impl Kernel {
    pub(crate) fn gaussian(sigma: f64) -> Kernel {
        let radius = (TRUNCATE_SIGMAS * sigma).ceil().max(1.0) as usize;
        let w: Vec<f64> = (0..=radius)
            .map(|k| (-((k * k) as f64) / (2.0 * sigma * sigma)).exp())
            .collect();
        let total = w.first().copied().unwrap_or(1.0) + 2.0 * w.iter().skip(1).sum::<f64>();
        Kernel {
            half: w.iter().map(|v| (v / total) as f32).collect(),
        }
    }

    /// The kernel that leaves an image as it is (radius 0, weight 1).
    pub(crate) fn identity() -> Kernel {
        Kernel { half: vec![1.0] }
    }

    pub(crate) fn radius(&self) -> usize {
        self.half.len().saturating_sub(1)
    }
}

/// Mirror an index into `0..n` without repeating the edge (… 2 1 | 0 1 2 … n−1 | n−2 …),
/// for any distance outside.
#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    // Inside, and one reflection either side, without the division of the general case.
    let last = n as isize - 1;
    if (0..=last).contains(&i) {
        return i as usize;
    }
    if i < 0 && -i <= last {
        return (-i) as usize;
    }
    if i > last && i - last <= last {
        return (2 * last - i) as usize;
    }
    if n <= 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    (if m < n as isize { m } else { period - m }) as usize
}

/// `acc = w0 · c + Σ_k w_k · (a_k + b_k)` where `a_k`, `b_k` are the rows given by `pair(k)`.
/// Taps are taken four (then two) at a time so each pass over `acc` does several tap pairs:
/// fewer loads and stores of the accumulator, the dominant cost once the loop is vectorised.
/// The slices are cut to `acc`'s length first so the indexed loop has no bounds checks.
#[inline(always)]
fn accumulate<'a>(
    acc: &mut [f32],
    centre: &[f32],
    half: &[f32],
    mut pair: impl FnMut(usize) -> (&'a [f32], &'a [f32]),
) {
    let w0 = half.first().copied().unwrap_or(1.0);
    for (o, &c) in acc.iter_mut().zip(centre) {
        *o = w0 * c;
    }
    let r = half.len().saturating_sub(1);
    let mut k = 1;
    while k + 3 <= r {
        let (w1, w2, w3, w4) = (half[k], half[k + 1], half[k + 2], half[k + 3]);
        let (a1, b1) = pair(k);
        let (a2, b2) = pair(k + 1);
        let (a3, b3) = pair(k + 2);
        let (a4, b4) = pair(k + 3);
        let n = acc.len();
        let (a1, b1, a2, b2) = (&a1[..n], &b1[..n], &a2[..n], &b2[..n]);
        let (a3, b3, a4, b4) = (&a3[..n], &b3[..n], &a4[..n], &b4[..n]);
        for i in 0..n {
            acc[i] += (w1 * (a1[i] + b1[i]) + w2 * (a2[i] + b2[i]))
                + (w3 * (a3[i] + b3[i]) + w4 * (a4[i] + b4[i]));
        }
        k += 4;
    }
    while k < r {
        let (w1, w2) = (half[k], half[k + 1]);
        let (a1, b1) = pair(k);
        let (a2, b2) = pair(k + 1);
        for ((((o, &a1), &b1), &a2), &b2) in acc.iter_mut().zip(a1).zip(b1).zip(a2).zip(b2) {
            *o += w1 * (a1 + b1) + w2 * (a2 + b2);
        }
        k += 2;
    }
    if k == r {
        let wk = half[k];
        let (a, b) = pair(k);
        for ((o, &a), &b) in acc.iter_mut().zip(a).zip(b) {
            *o += wk * (a + b);
        }
    }
}

/// Blurs the `w` × `h` image `src` into `dst` (same size); `row` is scratch.
#[cfg(test)]
pub(crate) fn blur(
    src: &[f32],
    dst: &mut [f32],
    w: usize,
    h: usize,
    kernel: &Kernel,
    row: &mut Vec<f32>,
) {
    blur_rows(src, dst, w, h, kernel, 0..h, row);
}

/// Rows `rows` of the blur of `src` into the same rows of `dst`.
///
/// Only the rows of `src` within the kernel radius of `rows` are read, mirrored at the image
/// borders, so a caller can produce an image band by band as its source becomes available
/// (see the pyramid's streaming build).
#[allow(clippy::too_many_arguments)]
pub(crate) fn blur_rows(
    src: &[f32],
    dst: &mut [f32],
    w: usize,
    h: usize,
    kernel: &Kernel,
    rows: std::ops::Range<usize>,
    row: &mut Vec<f32>,
) {
    if w == 0 || h == 0 || src.len() < w * h || dst.len() < w * h {
        return;
    }
    let r = kernel.radius();
    let half = &kernel.half[..];
    row.clear();
    row.resize(w + 2 * r, 0.0);
    let src_row = |y: isize| -> &[f32] {
        let y = reflect101(y, h);
        &src[y * w..(y + 1) * w]
    };
    for y in rows.start..rows.end.min(h) {
        let yi = y as isize;
        let (pad_lo, rest) = row.split_at_mut(r);
        let (mid, pad_hi) = rest.split_at_mut(w);
        accumulate(mid, src_row(yi), half, |k| {
            (src_row(yi - k as isize), src_row(yi + k as isize))
        });
        for (j, p) in pad_lo.iter_mut().enumerate() {
            // pad_lo[j] holds column j − r.
            *p = mid[reflect101(j as isize - r as isize, w)];
        }
        for (j, p) in pad_hi.iter_mut().enumerate() {
            *p = mid[reflect101((w + j) as isize, w)];
        }
        let padded = &row[..];
        let out = &mut dst[y * w..(y + 1) * w];
        accumulate(out, &padded[r..r + w], half, |k| {
            (&padded[r - k..r - k + w], &padded[r + k..r + k + w])
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(src: &[f32], w: usize, h: usize, k: &Kernel) -> Vec<f32> {
        let r = k.radius() as isize;
        let wt = |d: isize| k.half[d.unsigned_abs()];
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                tmp[y * w + x] = (-r..=r)
                    .map(|d| wt(d) * src[reflect101(y as isize + d, h) * w + x])
                    .sum();
            }
        }
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                out[y * w + x] = (-r..=r)
                    .map(|d| wt(d) * tmp[y * w + reflect101(x as isize + d, w)])
                    .sum();
            }
        }
        out
    }

    #[test]
    fn reflection_mirrors_without_repeating_the_edge() {
        let got: Vec<usize> = (-4..9).map(|i| reflect101(i, 4)).collect();
        assert_eq!(got, vec![2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2]);
        assert_eq!(reflect101(-7, 1), 0);
    }

    #[test]
    fn kernel_is_normalised_gaussian() {
        let k = Kernel::gaussian(1.6);
        assert_eq!(k.radius(), 5);
        let sum: f32 = k.half[0] + 2.0 * k.half[1..].iter().sum::<f32>();
        assert!((sum - 1.0).abs() < 1e-6);
        let var: f64 = 2.0
            * k.half
                .iter()
                .enumerate()
                .map(|(i, &w)| (i * i) as f64 * f64::from(w))
                .sum::<f64>();
        // The 3σ cut loses 1.3 % of σ; sampling a small Gaussian adds some back.
        assert!((var.sqrt() - 1.6).abs() < 0.02, "{}", var.sqrt());
    }

    #[test]
    fn matches_a_naive_two_pass_blur_including_tiny_images() {
        for &(w, h, sigma) in &[
            (37usize, 23usize, 1.2f64),
            (5, 3, 3.1),
            (1, 9, 0.8),
            (16, 16, 2.45),
        ] {
            let src: Vec<f32> = (0..w * h)
                .map(|i| ((i * 7919) % 101) as f32 / 101.0)
                .collect();
            let k = Kernel::gaussian(sigma);
            let mut dst = vec![0.0; w * h];
            blur(&src, &mut dst, w, h, &k, &mut Vec::new());
            for (a, b) in dst.iter().zip(naive(&src, w, h, &k)) {
                assert!((a - b).abs() < 1e-5, "{w}×{h} σ {sigma}: {a} vs {b}");
            }
        }
    }
}
