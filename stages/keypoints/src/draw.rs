//! Keypoints drawn on their image, as thesis Figure 2.1 shows them.

use larc_schemas::keypoints::KeypointRow;
use larc_schemas::pixels::RgbImage;

/// Circle radius per unit of keypoint σ: 3σ is the default patch the histograms stage
/// describes, so the circle shows what each keypoint contributes.
pub const DRAW_RADIUS_PER_SIGMA: f32 = 3.0;

const RED: [u8; 3] = [255, 0, 0];

/// A copy of `rgb` with a red circle of radius [`DRAW_RADIUS_PER_SIGMA`]·σ around each
/// keypoint and a red tick from its centre to the circle along its orientation. Keypoint
/// coordinates are pixels of `rgb`; parts outside the image are clipped.
pub fn draw(rgb: &RgbImage, keypoints: &[KeypointRow]) -> RgbImage {
    let mut out = rgb.clone();
    let (w, h) = (out.width as i64, out.height as i64);
    if out.pixels.len() != (w * h * 3) as usize {
        return out;
    }
    let mut plot = |x: i64, y: i64| {
        if (0..w).contains(&x) && (0..h).contains(&y) {
            let i = ((y * w + x) * 3) as usize;
            if let Some(p) = out.pixels.get_mut(i..i + 3) {
                p.copy_from_slice(&RED);
            }
        }
    };
    for k in keypoints {
        if !(k.x.is_finite() && k.y.is_finite() && k.sigma.is_finite()) {
            continue;
        }
        let (cx, cy) = (f64::from(k.x), f64::from(k.y));
        let radius = (f64::from(DRAW_RADIUS_PER_SIGMA * k.sigma)).clamp(2.0, (w.max(h) * 2) as f64);
        // The ring: pixels whose centre is within 0.75 px of the circle (about 1.5 px wide).
        let (x0, x1) = (
            (cx - radius - 1.0).floor() as i64,
            (cx + radius + 1.0).ceil() as i64,
        );
        let (y0, y1) = (
            (cy - radius - 1.0).floor() as i64,
            (cy + radius + 1.0).ceil() as i64,
        );
        for y in y0.max(0)..=y1.min(h - 1) {
            for x in x0.max(0)..=x1.min(w - 1) {
                let d = ((x as f64 - cx).powi(2) + (y as f64 - cy).powi(2)).sqrt();
                if (d - radius).abs() <= 0.75 {
                    plot(x, y);
                }
            }
        }
        let (dx, dy) = (
            f64::from(k.orientation).cos(),
            f64::from(k.orientation).sin(),
        );
        let steps = (radius * 2.0).ceil() as i64;
        for i in 0..=steps {
            let t = radius * i as f64 / steps as f64;
            plot((cx + t * dx).round() as i64, (cy + t * dy).round() as i64);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_a_red_ring_and_tick_and_leaves_the_rest() {
        let rgb = RgbImage {
            width: 40,
            height: 30,
            pixels: vec![9; 40 * 30 * 3],
        };
        let kp = KeypointRow {
            traversal: "t".into(),
            frame_index: 0,
            keypoint: 0,
            x: 20.0,
            y: 15.0,
            sigma: 2.0,
            octave: 0,
            layer: 1,
            response: 0.1,
            orientation: 0.0,
        };
        let out = draw(&rgb, std::slice::from_ref(&kp));
        assert_eq!(rgb.pixels, vec![9; 40 * 30 * 3], "input untouched");
        let px = |x: usize, y: usize| &out.pixels[(y * 40 + x) * 3..(y * 40 + x) * 3 + 3];
        assert_eq!(px(26, 15), &RED, "ring at radius 6 on the tick side");
        assert_eq!(px(20, 9), &RED, "ring above");
        assert_eq!(px(14, 15), &RED, "ring left");
        assert_eq!(px(23, 15), &RED, "tick along orientation 0 (to the right)");
        assert_eq!(px(17, 15), &[9, 9, 9], "no tick to the left");
        assert_eq!(px(0, 0), &[9, 9, 9]);
        // Keypoints off the image are clipped, not a crash.
        let mut far = kp;
        far.x = -100.0;
        assert_eq!(draw(&rgb, &[far]), rgb);
    }
}
