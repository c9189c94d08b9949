//! Invariants on arbitrary images and parameters (including enlargement and covering regions):
//! no panics, keypoints inside the image, ranked, at most N, valid σ and orientation.

use larc_keypoints::{Params, detect};
use larc_schemas::pixels::GrayImage;
use proptest::prelude::*;

fn image() -> impl Strategy<Value = GrayImage> {
    (1u32..90, 1u32..90, any::<u64>(), 0u8..3).prop_map(|(w, h, seed, kind)| {
        let mut s = seed | 1;
        let pixels = (0..w * h)
            .map(|i| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                match kind {
                    0 => (s >> 56) as u8,                  // noise
                    1 => ((i % w) * 255 / w.max(1)) as u8, // ramp
                    _ => {
                        if (i % w / 7 + i / w / 7) % 2 == 0 {
                            30
                        } else {
                            220
                        }
                    } // checks
                }
            })
            .collect();
        GrayImage {
            width: w,
            height: h,
            pixels,
        }
    })
}

fn params() -> impl Strategy<Value = Params> {
    (
        1usize..60,
        prop_oneof![Just(0u32), 16u32..100],
        prop_oneof![Just(0u32), 16u32..200],
        1u32..5,
        any::<bool>(),
    )
        .prop_map(
            |(keypoints, working_size, min_working_size, scales_per_octave, upsample)| Params {
                keypoints,
                working_size,
                // Valid only up to the working size, when there is one.
                min_working_size: match working_size {
                    0 => min_working_size,
                    most => min_working_size.min(most),
                },
                scales_per_octave,
                upsample,
                ..Params::default()
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(120))]

    #[test]
    fn keypoints_are_valid_for_any_image(img in image(), p in params()) {
        let kps = detect(&img, &p).unwrap();
        prop_assert!(kps.len() <= p.keypoints);
        let (w, h) = (img.width as f32, img.height as f32);
        for k in &kps {
            prop_assert!(k.x >= -0.5 && k.x <= w - 0.5 && k.y >= -0.5 && k.y <= h - 0.5, "{:?}", k);
            prop_assert!(k.sigma.is_finite() && k.sigma > 0.0);
            prop_assert!((0.0..std::f32::consts::TAU).contains(&k.orientation));
            prop_assert!(k.response.abs() * p.scales_per_octave as f32 >= 0.04 * 0.999);
            prop_assert!(k.layer >= 1 && k.layer <= p.scales_per_octave as i32);
        }
        prop_assert!(kps.windows(2).all(|w| w[0].response.abs() >= w[1].response.abs()));
        // Deterministic.
        prop_assert_eq!(detect(&img, &p).unwrap(), kps);
    }

    #[test]
    fn covering_regions_keep_as_many_keypoints_chosen_among_all(
        img in image(),
        p in params(),
        cols in 1u32..=16,
        rows in 1u32..=16,
    ) {
        let every = detect(&img, &Params { keypoints: usize::MAX, ..p.clone() }).unwrap();
        let covering = Params { regions: [cols, rows], ..p.clone() };
        let kps = detect(&img, &covering).unwrap();
        prop_assert_eq!(kps.len(), p.keypoints.min(every.len()));
        for k in &kps {
            prop_assert!(every.contains(k), "{:?} is not an extremum of the image", k);
        }
        prop_assert!(kps.windows(2).all(|w| w[0].response.abs() >= w[1].response.abs()));
        prop_assert_eq!(detect(&img, &covering).unwrap(), kps);
    }
}
