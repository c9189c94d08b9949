//! Floating-point grey images and the resampling the detector needs: area downscaling to the
//! working size, bilinear enlargement of small images to the minimum working size, Lowe's
//! initial doubling and the octave decimation.

use larc_schemas::pixels::GrayImage;

use crate::{Error, Result};

/// A grey image with samples in [0, 1], rows packed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GrayF32 {
    pub width: usize,
    pub height: usize,
    /// `width * height` samples, row after row.
    pub data: Vec<f32>,
}

impl GrayF32 {
    /// A black image.
    pub fn new(width: usize, height: usize) -> GrayF32 {
        GrayF32 {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// An image from its samples, checking their count.
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Result<GrayF32> {
        check_len("f32 image", width, height, data.len())?;
        Ok(GrayF32 {
            width,
            height,
            data,
        })
    }

    /// Converts 8-bit grey (0..=255) to [0, 1].
    pub fn from_gray(img: &GrayImage) -> Result<GrayF32> {
        let mut out = GrayF32::default();
        out.assign_gray(img)?;
        Ok(out)
    }

    /// [`GrayF32::from_gray`] into an existing buffer, reusing its allocation.
    pub fn assign_gray(&mut self, img: &GrayImage) -> Result<()> {
        let (w, h) = (img.width as usize, img.height as usize);
        check_len("grey image", w, h, img.pixels.len())?;
        self.width = w;
        self.height = h;
        self.data.clear();
        self.data
            .extend(img.pixels.iter().map(|&v| f32::from(v) * (1.0 / 255.0)));
        Ok(())
    }

    /// Checks that the buffer matches the size.
    pub fn check(&self) -> Result<()> {
        check_len("f32 image", self.width, self.height, self.data.len())
    }

    /// The image downscaled to `width` × `height` by area averaging: each output pixel is the
    /// mean of the input area it covers (fractional pixels weighted by their overlap). This is
    /// the exact box prefilter for the downscale, so no aliasing from skipped pixels. Sizes
    /// larger than the input are clamped to it (this never enlarges).
    pub fn resize_area(&self, width: usize, height: usize) -> GrayF32 {
        let mut out = GrayF32::default();
        let mut row = Vec::new();
        resize_area_into(self, width, height, &mut out, &mut row);
        out
    }
}

fn check_len(what: &str, width: usize, height: usize, found: usize) -> Result<()> {
    let expected = width * height;
    if found != expected {
        return Err(Error::ImageSize {
            what: what.to_owned(),
            width,
            height,
            expected,
            found,
        });
    }
    Ok(())
}

/// For each output index, the first input index it covers and the weights of the inputs from
/// there on (summing to 1).
struct AreaTable {
    starts: Vec<usize>,
    offsets: Vec<usize>,
    weights: Vec<f32>,
}

impl AreaTable {
    fn new(n_in: usize, n_out: usize) -> AreaTable {
        let scale = n_in as f64 / n_out as f64;
        let mut starts = Vec::with_capacity(n_out);
        let mut offsets = Vec::with_capacity(n_out + 1);
        let mut weights = Vec::new();
        offsets.push(0);
        for i in 0..n_out {
            let lo = i as f64 * scale;
            let hi = ((i + 1) as f64 * scale).min(n_in as f64);
            let first = (lo.floor() as usize).min(n_in - 1);
            starts.push(first);
            let mut j = first;
            while j < n_in && (j as f64) < hi {
                let overlap = (hi.min((j + 1) as f64) - lo.max(j as f64)).max(0.0);
                weights.push((overlap / scale) as f32);
                j += 1;
            }
            offsets.push(weights.len());
        }
        AreaTable {
            starts,
            offsets,
            weights,
        }
    }

    fn taps(&self, i: usize) -> (usize, &[f32]) {
        let start = self.starts.get(i).copied().unwrap_or(0);
        let lo = self.offsets.get(i).copied().unwrap_or(0);
        let hi = self.offsets.get(i + 1).copied().unwrap_or(lo);
        (start, self.weights.get(lo..hi).unwrap_or(&[]))
    }
}

/// Area downscale into `out`; `row` is scratch.
pub(crate) fn resize_area_into(
    src: &GrayF32,
    width: usize,
    height: usize,
    out: &mut GrayF32,
    row: &mut Vec<f32>,
) {
    let (w_out, h_out) = (
        width.clamp(1, src.width.max(1)),
        height.clamp(1, src.height.max(1)),
    );
    out.width = w_out;
    out.height = h_out;
    out.data.clear();
    out.data.resize(w_out * h_out, 0.0);
    if src.width == 0 || src.height == 0 {
        return;
    }
    let cols = AreaTable::new(src.width, w_out);
    let rows = AreaTable::new(src.height, h_out);
    row.clear();
    row.resize(src.width, 0.0);
    for (y, out_row) in out.data.chunks_exact_mut(w_out).enumerate() {
        // Vertical pass over whole rows (vectorises), then a gather along the row.
        row.fill(0.0);
        let (start, ws) = rows.taps(y);
        for (k, &wk) in ws.iter().enumerate() {
            let Some(src_row) = src
                .data
                .get((start + k) * src.width..(start + k + 1) * src.width)
            else {
                continue;
            };
            for (a, &s) in row.iter_mut().zip(src_row) {
                *a += wk * s;
            }
        }
        for (x, o) in out_row.iter_mut().enumerate() {
            let (start, ws) = cols.taps(x);
            let src = row.get(start..start + ws.len()).unwrap_or(&[]);
            *o = ws.iter().zip(src).map(|(w, s)| w * s).sum();
        }
    }
}

/// For each output index, the two input indices it interpolates and the weight of the second.
/// Pixel centres are aligned (output `i` samples input `(i + 0.5) · n_in / n_out − 0.5`, the
/// map [`crate::DogPyramid`] inverts), clamped to the first and last input sample.
fn linear_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    let scale = n_in as f64 / n_out.max(1) as f64;
    let last = n_in.saturating_sub(1);
    (0..n_out)
        .map(|i| {
            let u = ((i as f64 + 0.5) * scale - 0.5).clamp(0.0, last as f64);
            let lo = (u.floor() as usize).min(last);
            let hi = (lo + 1).min(last);
            (lo, hi, (u - lo as f64) as f32)
        })
        .collect()
}

/// Bilinear resize of `src` to `width` × `height` into `out`, pixel centres aligned (see
/// [`linear_taps`]); `row` is scratch. Used to enlarge, where every output pixel lies between
/// input samples and no prefilter is needed (a downscale takes [`resize_area_into`]).
pub(crate) fn resize_bilinear_into(
    src: &GrayF32,
    width: usize,
    height: usize,
    out: &mut GrayF32,
    row: &mut Vec<f32>,
) {
    out.width = width;
    out.height = height;
    out.data.clear();
    out.data.resize(width * height, 0.0);
    let w = src.width;
    if w == 0 || src.height == 0 || width == 0 {
        return;
    }
    let cols = linear_taps(w, width);
    let rows = linear_taps(src.height, height);
    row.clear();
    row.resize(w, 0.0);
    for (out_row, &(y0, y1, ty)) in out.data.chunks_exact_mut(width).zip(&rows) {
        // Vertical pass over whole input rows (vectorises), then a gather along the row.
        let (Some(a), Some(b)) = (
            src.data.get(y0 * w..(y0 + 1) * w),
            src.data.get(y1 * w..(y1 + 1) * w),
        ) else {
            continue;
        };
        for ((r, &a), &b) in row.iter_mut().zip(a).zip(b) {
            *r = a + ty * (b - a);
        }
        for (o, &(x0, x1, tx)) in out_row.iter_mut().zip(&cols) {
            let (a, b) = (
                row.get(x0).copied().unwrap_or(0.0),
                row.get(x1).copied().unwrap_or(0.0),
            );
            *o = a + tx * (b - a);
        }
    }
}

/// Doubles the image with pixel centres kept on integers: output sample `2i` is input `i`,
/// `2i + 1` the mean of inputs `i` and `i + 1` (the last one repeated at the border). A
/// coordinate `u` in the output is `u / 2` in the input.
pub(crate) fn upsample2_into(src: &GrayF32, out: &mut GrayF32, row: &mut Vec<f32>) {
    let (w, h) = (src.width, src.height);
    out.width = 2 * w;
    out.height = 2 * h;
    out.data.clear();
    out.data.resize(4 * w * h, 0.0);
    if w == 0 || h == 0 {
        return;
    }
    row.clear();
    row.resize(w, 0.0);
    let last = h - 1;
    for (y2, out_row) in out.data.chunks_exact_mut(2 * w).enumerate() {
        let y = y2 / 2;
        let a = src.data.get(y * w..(y + 1) * w).unwrap_or(&[]);
        if y2 % 2 == 0 || y == last {
            row.copy_from_slice(a);
        } else {
            let b = src.data.get((y + 1) * w..(y + 2) * w).unwrap_or(&[]);
            for ((r, &a), &b) in row.iter_mut().zip(a).zip(b) {
                *r = 0.5 * (a + b);
            }
        }
        for (x, pair) in out_row.chunks_exact_mut(2).enumerate() {
            let v = row.get(x).copied().unwrap_or(0.0);
            let next = row.get(x + 1).copied().unwrap_or(v);
            pair[0] = v;
            pair[1] = 0.5 * (v + next);
        }
    }
}

/// Every second sample of every second row (Lowe: the next octave starts from the image of
/// twice the base blur, sampled at every second pixel). Output pixel `i` is input `2i`.
pub(crate) fn decimate2(src: &[f32], w: usize, h: usize, out: &mut Vec<f32>) -> (usize, usize) {
    let (w2, h2) = (w / 2, h / 2);
    out.clear();
    out.reserve(w2 * h2);
    for y in 0..h2 {
        let Some(r) = src.get(2 * y * w..(2 * y + 1) * w) else {
            break;
        };
        out.extend(r.iter().step_by(2).take(w2));
    }
    out.resize(w2 * h2, 0.0);
    (w2, h2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resize_keeps_constants_and_means() {
        let img = GrayF32 {
            width: 9,
            height: 6,
            data: (0..54).map(|i| (i % 7) as f32 / 7.0).collect(),
        };
        let small = img.resize_area(6, 4);
        assert_eq!((small.width, small.height), (6, 4));
        let mean = |g: &GrayF32| g.data.iter().sum::<f32>() / g.data.len() as f32;
        assert!((mean(&img) - mean(&small)).abs() < 1e-5);
        let flat = GrayF32 {
            width: 7,
            height: 5,
            data: vec![0.25; 35],
        };
        for v in flat.resize_area(3, 2).data {
            assert!((v - 0.25).abs() < 1e-6);
        }
        // An exact 2× downscale averages 2×2 blocks.
        let ramp = GrayF32 {
            width: 4,
            height: 2,
            data: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0],
        };
        assert_eq!(ramp.resize_area(2, 1).data, vec![2.5, 4.5]);
        // Never enlarges.
        assert_eq!(ramp.resize_area(8, 8), ramp);
    }

    fn enlarge(img: &GrayF32, width: usize, height: usize) -> GrayF32 {
        let mut out = GrayF32::default();
        resize_bilinear_into(img, width, height, &mut out, &mut Vec::new());
        out
    }

    #[test]
    fn bilinear_enlargement_keeps_constants_and_maps_a_ramp_with_centres_aligned() {
        let flat = GrayF32 {
            width: 5,
            height: 3,
            data: vec![0.375; 15],
        };
        let big = enlarge(&flat, 13, 8);
        assert_eq!((big.width, big.height), (13, 8));
        assert!(big.data.iter().all(|&v| v == 0.375), "{:?}", big.data);
        // A ramp v = x over 4 columns, enlarged 4×: output i samples x = (i + 0.5) / 4 − 0.5,
        // clamped to [0, 3] at both ends.
        let ramp = GrayF32 {
            width: 4,
            height: 2,
            data: vec![0.0, 1.0, 2.0, 3.0, 0.0, 1.0, 2.0, 3.0],
        };
        let big = enlarge(&ramp, 16, 8);
        let want: Vec<f32> = (0..16)
            .map(|i| ((i as f32 + 0.5) / 4.0 - 0.5).clamp(0.0, 3.0))
            .collect();
        assert_eq!(&want[..4], &[0.0, 0.0, 0.125, 0.375]);
        for y in 0..8 {
            assert_eq!(&big.data[y * 16..(y + 1) * 16], &want[..], "row {y}");
        }
        // Along the other axis too: rows 0 and 1 hold 0 and 1, enlarged 3× to 6 rows.
        let steps = GrayF32 {
            width: 1,
            height: 2,
            data: vec![0.0, 1.0],
        };
        let tall = enlarge(&steps, 1, 6);
        let want = [0.0, 0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0, 1.0];
        for (got, want) in tall.data.iter().zip(want) {
            assert!((got - want).abs() < 1e-6, "{:?}", tall.data);
        }
    }

    #[test]
    fn doubling_and_decimation_keep_integer_centres() {
        let img = GrayF32 {
            width: 3,
            height: 2,
            data: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
        };
        let mut up = GrayF32::default();
        upsample2_into(&img, &mut up, &mut Vec::new());
        assert_eq!((up.width, up.height), (6, 4));
        assert_eq!(&up.data[0..6], &[0.0, 0.5, 1.0, 1.5, 2.0, 2.0]);
        assert_eq!(&up.data[6..12], &[1.5, 2.0, 2.5, 3.0, 3.5, 3.5]);
        let mut down = Vec::new();
        assert_eq!(decimate2(&up.data, 6, 4, &mut down), (3, 2));
        assert_eq!(down, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    #[test]
    fn wrong_buffer_sizes_are_errors() {
        let bad = GrayImage {
            width: 4,
            height: 4,
            pixels: vec![0; 15],
        };
        let e = GrayF32::from_gray(&bad).unwrap_err().to_string();
        assert!(
            e.contains("4×4") && e.contains("15") && e.contains("16"),
            "{e}"
        );
    }
}
