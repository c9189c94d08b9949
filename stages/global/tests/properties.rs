//! Properties of the whole-image channel on random scenes.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns are test code too

mod common;

use common::{crop, value_noise};
use larc_global::{
    Normalisation, NormaliseParams, ShiftHog, ShiftHogParams, Thumbnail, ThumbnailParams, fused,
    normalised,
};
use larc_schemas::pixels::GrayImage;
use proptest::prelude::*;

fn hog(equalise: bool) -> ShiftHog {
    ShiftHog::new(&ShiftHogParams {
        equalise,
        ..ShiftHogParams::default()
    })
    .unwrap()
}

fn sim(h: &ShiftHog, q: &GrayImage, r: &GrayImage) -> f32 {
    let (q, r) = (h.describe(q).unwrap(), h.describe(r).unwrap());
    h.similarity(&h.query(&q).unwrap(), &h.reference(&r).unwrap())
        .unwrap()
}

fn gain(img: &GrayImage, g: f64) -> GrayImage {
    GrayImage {
        pixels: img
            .pixels
            .iter()
            .map(|&p| (f64::from(p) * g).round().min(255.0) as u8)
            .collect(),
        ..img.clone()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn similarity_is_symmetric_and_at_most_one(
        a in 0u64..1000, b in 0u64..1000, sa in 4usize..16, sb in 4usize..16, eq in any::<bool>(),
    ) {
        let h = hog(eq);
        let (x, y) = (value_noise(a, 200, 120, sa, 0.0, 255.0), value_noise(b, 160, 90, sb, 30.0, 200.0));
        let (xy, yx) = (sim(&h, &x, &y), sim(&h, &y, &x));
        prop_assert!((xy - yx).abs() < 1e-5, "{} vs {}", xy, yx);
        // The best shift one way is the opposite shift the other way.
        let (dx, dy) = (h.describe(&x).unwrap(), h.describe(&y).unwrap());
        let m_xy = h.best_shift(&h.query(&dx).unwrap(), &h.reference(&dy).unwrap()).unwrap();
        let m_yx = h.best_shift(&h.query(&dy).unwrap(), &h.reference(&dx).unwrap()).unwrap();
        prop_assert_eq!((m_xy.dx, m_xy.dy), (-m_yx.dx, -m_yx.dy), "{:?} vs {:?}", m_xy, m_yx);
        prop_assert!(xy <= 1.0 + 1e-5);
        prop_assert!((sim(&h, &x, &x) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn a_brightness_gain_changes_nothing_after_equalisation(
        seed in 0u64..1000, spacing in 4usize..16, g in 1.0f64..2.0, other in 1000u64..2000,
    ) {
        // At the working size the resize is the identity, and v → round(g·v) is strictly
        // increasing for g ≥ 1 without clipping: the equalised images are identical.
        let h = hog(true);
        let img = value_noise(seed, 128, 64, spacing, 0.0, 120.0);
        let bright = gain(&img, g);
        prop_assert_eq!(h.describe(&img).unwrap(), h.describe(&bright).unwrap());
        // Without equalisation, block normalisation makes it nearly so.
        let h = hog(false);
        let r = value_noise(other, 128, 64, spacing, 0.0, 255.0);
        prop_assert!(sim(&h, &bright, &img) > 0.97, "{}", sim(&h, &bright, &img));
        prop_assert!((sim(&h, &bright, &r) - sim(&h, &img, &r)).abs() < 0.03);
    }

    #[test]
    fn the_best_shift_of_a_synthetic_shift_is_recovered(
        seed in 0u64..1000, dx in -3i32..=3, dy in -1i32..=1, spacing in 4usize..9, eq in any::<bool>(),
    ) {
        // Reference window at (24, 8) of the scene; the query window moved by (−8dx, −8dy), so
        // its content lies dx blocks right and dy blocks down of the reference's.
        let scene = value_noise(seed, 128 + 48, 64 + 16, spacing, 10.0, 240.0);
        let r = crop(&scene, 24, 8, 128, 64);
        let q = crop(&scene, (24 - 8 * dx) as usize, (8 - 8 * dy) as usize, 128, 64);
        let h = hog(eq);
        let (qd, rd) = (h.describe(&q).unwrap(), h.describe(&r).unwrap());
        let m = h.best_shift(&h.query(&qd).unwrap(), &h.reference(&rd).unwrap()).unwrap();
        prop_assert_eq!((m.dx, m.dy), (dx, dy), "{:?}", m);
    }

    #[test]
    fn the_best_normalised_score_is_one(
        s in prop::collection::vec(-10.0f32..10.0, 1..300), tau in 0.1f64..5.0,
    ) {
        let p = NormaliseParams { method: Normalisation::ZExp, temperature: tau };
        let o = normalised(&s, &p).unwrap();
        let max = o.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        prop_assert_eq!(max, 1.0);
        prop_assert!(o.iter().all(|&v| v > 0.0 && v <= 1.0));
        // The argmax is the similarity's, and the order is kept.
        for (i, j) in (0..s.len()).zip(1..s.len()) {
            prop_assert_eq!(s[i] < s[j], o[i] < o[j]);
        }
        // An affine change of the similarities (positive scale) changes nothing.
        let t: Vec<f32> = s.iter().map(|v| 3.0 * v + 1.0).collect();
        let ot = normalised(&t, &p).unwrap();
        for (a, b) in o.iter().zip(&ot) {
            prop_assert!((a - b).abs() < 1e-4);
        }
        let p = NormaliseParams { method: Normalisation::Softmax, temperature: tau };
        let sum: f64 = normalised(&s, &p).unwrap().iter().sum();
        prop_assert!((sum - 1.0).abs() < 1e-9);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn fusion_is_invariant_to_affine_rescaling_of_each_channel(
        a in prop::collection::vec(-10.0f32..10.0, 2..200), seed in any::<u64>(),
        scale_a in 0.1f32..10.0, shift_a in -5.0f32..5.0, scale_b in 0.1f32..10.0,
        shift_b in -5.0f32..5.0, w in 0.0f64..1.0, tau in 0.2f64..3.0,
    ) {
        let mut rng = common::Rng(seed);
        let b: Vec<f32> = a.iter().map(|_| rng.unit() as f32 * 4.0 - 2.0).collect();
        let p = NormaliseParams { method: Normalisation::ZExp, temperature: tau };
        let weights = [w, 1.0 - w + 1e-3];
        let o = fused(&[&a, &b], &weights, &p).unwrap();
        let a2: Vec<f32> = a.iter().map(|v| scale_a * v + shift_a).collect();
        let b2: Vec<f32> = b.iter().map(|v| scale_b * v + shift_b).collect();
        let o2 = fused(&[&a2, &b2], &weights, &p).unwrap();
        for (x, y) in o.iter().zip(&o2) {
            prop_assert!((x - y).abs() < 1e-3, "{} vs {}", x, y);
        }
        let max = o.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        prop_assert_eq!(max, 1.0);
        prop_assert!(o.iter().all(|&v| v > 0.0 && v <= 1.0));
    }
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn results_are_bit_identical_for_any_thread_count() {
    let h = hog(true);
    let images: Vec<GrayImage> = (0..24)
        .map(|s| value_noise(s, 320, 240, 5 + (s % 7) as usize, 0.0, 255.0))
        .collect();
    let run = |threads| {
        in_pool(threads, || {
            let d = h.describe_all(&images).unwrap();
            let (q, r) = (h.queries(&d).unwrap(), h.references(&d).unwrap());
            let m = h.score_matrix(&q, &r).unwrap();
            let mut row = vec![0.0; r.len()];
            h.par_similarities(&q[3], &r, &mut row).unwrap();
            let t = Thumbnail::all(&images, &ThumbnailParams::default()).unwrap();
            let sad = Thumbnail::sad_matrix(&t, &t).unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            (d, bits(&m), bits(&row), bits(&sad))
        })
    };
    let one = run(1);
    for threads in [2, 3, 5] {
        assert_eq!(one, run(threads), "{threads} threads");
    }
}
