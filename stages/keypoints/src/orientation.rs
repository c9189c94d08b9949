//! Dominant gradient orientation of a keypoint (Lowe 2004 §5).

use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// Bins of the orientation histogram (Lowe: 36, 10° each).
const BINS: usize = 36;
/// Gaussian weighting window, in keypoint σ (Lowe: 1.5).
const WINDOW_SIGMAS: f64 = 1.5;
/// The window is cut at this many window σ (OpenCV: 3).
const WINDOW_RADIUS: f64 = 3.0;

/// `atan2(y, x)` in (−π, π] by a minimax polynomial (error below 2·10⁻⁵ rad, far inside a
/// 10° bin), written out so that it is the same on every platform and cheap.
pub(crate) fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (num, den) = if ax >= ay { (ay, ax) } else { (ax, ay) };
    if den == 0.0 {
        return 0.0;
    }
    let z = num / den;
    let z2 = z * z;
    let mut a = z
        * (0.999_977_26
            + z2 * (-0.332_623_47
                + z2 * (0.193_543_46
                    + z2 * (-0.116_432_87 + z2 * (0.052_653_32 + z2 * -0.011_721_2)))));
    if ay > ax {
        a = FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    if y < 0.0 { -a } else { a }
}

/// Peak of the histogram of gradient orientations around (`x`, `y`) of the Gaussian image
/// `img` (`w` × `h`, the keypoint's octave and layer), weighted by gradient magnitude and by a
/// Gaussian of 1.5 σ, each vote split linearly between its two nearest bins; smoothed circularly with [1 4 6 4 1]/16 as OpenCV does, the peak
/// refined by a parabola through it and its neighbours. Radians in [0, 2π), image coordinates
/// (y down). 0 when there is no gradient at all.
pub(crate) fn dominant_orientation(
    img: &[f32],
    w: usize,
    h: usize,
    x: usize,
    y: usize,
    sigma: f64,
) -> f32 {
    if w < 3 || h < 3 || img.len() < w * h {
        return 0.0;
    }
    let window = WINDOW_SIGMAS * sigma;
    let radius = (WINDOW_RADIUS * window).round().max(1.0) as usize;
    let weights: Vec<f32> = (0..=radius)
        .map(|d| (-((d * d) as f64) / (2.0 * window * window)).exp() as f32)
        .collect();
    let mut hist = [0.0f32; BINS];
    let y0 = y.saturating_sub(radius).max(1);
    let y1 = (y + radius).min(h - 2);
    let x0 = x.saturating_sub(radius).max(1);
    let x1 = (x + radius).min(w - 2);
    if y0 > y1 || x0 > x1 {
        return 0.0;
    }
    let bin_per_rad = BINS as f32 / TAU;
    for yy in y0..=y1 {
        let wy = weights[yy.abs_diff(y)];
        let up = &img[(yy - 1) * w..yy * w];
        let row = &img[yy * w..(yy + 1) * w];
        let down = &img[(yy + 1) * w..(yy + 2) * w];
        for xx in x0..=x1 {
            let gx = row[xx + 1] - row[xx - 1];
            let gy = down[xx] - up[xx];
            let mag = (gx * gx + gy * gy).sqrt();
            if mag == 0.0 {
                continue;
            }
            // Linear split between the two nearest bins: nearest-bin voting (OpenCV) quantises
            // a straight edge's orientation to the bin centre, up to 5° off.
            let b = (atan2(gy, gx) * bin_per_rad).rem_euclid(BINS as f32);
            let lower = b.floor();
            let frac = b - lower;
            let vote = wy * weights[xx.abs_diff(x)] * mag;
            let i = (lower as usize) % BINS;
            hist[i] += vote * (1.0 - frac);
            hist[(i + 1) % BINS] += vote * frac;
        }
    }
    let at = |i: isize| hist[i.rem_euclid(BINS as isize) as usize];
    let smooth: Vec<f32> = (0..BINS as isize)
        .map(|i| {
            (at(i - 2) + at(i + 2)) * (1.0 / 16.0)
                + (at(i - 1) + at(i + 1)) * (4.0 / 16.0)
                + at(i) * (6.0 / 16.0)
        })
        .collect();
    let (peak, &top) =
        smooth.iter().enumerate().fold(
            (0, &smooth[0]),
            |best, cur| if cur.1 > best.1 { cur } else { best },
        );
    if top <= 0.0 {
        return 0.0;
    }
    let l = smooth[(peak + BINS - 1) % BINS];
    let r = smooth[(peak + 1) % BINS];
    let denom = l - 2.0 * top + r;
    let offset = if denom != 0.0 {
        0.5 * (l - r) / denom
    } else {
        0.0
    };
    let angle = ((peak as f32 + offset) / bin_per_rad).rem_euclid(TAU);
    if angle >= TAU { 0.0 } else { angle }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan2_matches_std() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let t = i as f32 * 0.0131;
            for r in [0.01f32, 1.0, 300.0] {
                let (y, x) = ((t * 1.7).sin() * r, (t * 0.9).cos() * r * 1.3);
                worst = worst.max((atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-5, "{worst}");
        assert_eq!(atan2(0.0, -1.0), PI);
        assert_eq!(atan2(0.0, 0.0), 0.0);
    }

    #[test]
    fn a_ramp_points_along_its_gradient() {
        let (w, h) = (41, 41);
        for &deg in &[0.0f32, 37.0, 90.0, 200.0, 355.0] {
            let a = deg.to_radians();
            let img: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f32, (i / w) as f32);
                    0.01 * (x * a.cos() + y * a.sin())
                })
                .collect();
            let got = dominant_orientation(&img, w, h, 20, 20, 3.0);
            let diff = (got - a).rem_euclid(TAU);
            let diff = diff.min(TAU - diff);
            assert!(
                diff < 1f32.to_radians(),
                "{deg}°: got {}°",
                got.to_degrees()
            );
            assert!((0.0..TAU).contains(&got));
        }
    }
}
