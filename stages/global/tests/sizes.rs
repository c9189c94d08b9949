//! Frames of any size: every grey or colour frame with pixels gets a descriptor of the
//! documented length (3,780 values on a 15 × 7 block grid, a 64 × 32 thumbnail), tiny frames
//! and extreme aspect ratios included; a frame without pixels or with a buffer that does not
//! match its size is an error, never a panic.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns are test code too

mod common;

use common::{Rng, value_noise};
use larc_global::{
    Error, ShiftHog, ShiftHogParams, Thumbnail, ThumbnailParams, preprocess::resize, similarity,
};
use larc_schemas::pixels::{GrayImage, RgbImage};
use proptest::prelude::*;

fn noise(seed: u64, w: usize, h: usize) -> GrayImage {
    let mut rng = Rng(seed);
    GrayImage {
        width: w as u32,
        height: h as u32,
        pixels: (0..w * h).map(|_| (rng.next_u64() >> 56) as u8).collect(),
    }
}

fn check_descriptor(hog: &ShiftHog, img: &GrayImage) {
    let d = hog.describe(img).unwrap();
    assert_eq!(d.values().len(), 3780, "{}×{}", img.width, img.height);
    assert_eq!(d.grid(), (15, 7));
    assert!(d.values().iter().all(|v| v.is_finite()));
    // Every block is unit length or empty.
    for e in d.block_energies() {
        assert!(*e == 0.0 || (*e - 1.0).abs() < 1e-4, "{e}");
    }
    let t = Thumbnail::new(img, &ThumbnailParams::default()).unwrap();
    assert_eq!((t.width(), t.height(), t.values().len()), (64, 32, 2048));
    assert!(t.values().iter().all(|v| v.is_finite()));
}

#[test]
fn tiny_and_extreme_frames_are_described() {
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    for (w, h) in [
        (1, 1),
        (2, 1),
        (8, 4),
        (4, 8),
        (3, 7),
        (128, 64),
        (129, 65),
        (20_000, 1),
        (1, 20_000),
        (5_000, 3),
        (2, 3_000),
    ] {
        check_descriptor(&hog, &noise(w as u64 * 31 + h as u64, w, h));
    }
    // A one-pixel frame is flat: no gradients, every block empty.
    let d = hog
        .describe(&GrayImage {
            width: 1,
            height: 1,
            pixels: vec![200],
        })
        .unwrap();
    assert!(d.values().iter().all(|&v| v == 0.0));
}

#[test]
fn frames_without_pixels_or_with_a_wrong_buffer_are_errors() {
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let p = ThumbnailParams::default();
    let bad = [
        (0, 0, 0),
        (0, 5, 0),
        (7, 0, 0),
        (4, 4, 15),
        (4, 4, 17),
        (u32::MAX, u32::MAX, 3),
    ];
    for (width, height, len) in bad {
        let img = GrayImage {
            width,
            height,
            pixels: vec![9; len],
        };
        assert!(
            matches!(hog.describe(&img), Err(Error::ImageSize { .. })),
            "{width}×{height}"
        );
        assert!(matches!(
            Thumbnail::new(&img, &p),
            Err(Error::ImageSize { .. })
        ));
        assert!(resize(&img, 8, 8).is_err());
        let rgb = RgbImage {
            width,
            height,
            pixels: vec![9; len * 3],
        };
        assert!(hog.describe_rgb(&rgb).is_err());
    }
    // A colour buffer must hold three bytes a pixel.
    let rgb = RgbImage {
        width: 4,
        height: 4,
        pixels: vec![9; 16],
    };
    assert!(matches!(
        hog.describe_rgb(&rgb),
        Err(Error::ImageSize { expected: 48, .. })
    ));
    // One bad frame fails a batch, with its own error.
    let frames = vec![
        noise(1, 30, 20),
        noise(2, 3, 3),
        GrayImage {
            pixels: vec![],
            ..noise(3, 5, 5)
        },
    ];
    assert!(hog.describe_all(&frames).is_err());
    assert!(Thumbnail::all(&frames, &p).is_err());
    // Resize targets are bounded.
    assert!(resize(&noise(4, 4, 4), 1 << 13, 1 << 12).is_err());
    assert!(resize(&noise(4, 4, 4), 0, 3).is_err());
}

#[test]
fn a_grey_frame_stored_as_colour_has_the_grey_descriptor() {
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let g = value_noise(5, 200, 100, 9, 0.0, 255.0);
    let rgb = RgbImage {
        width: g.width,
        height: g.height,
        pixels: g.pixels.iter().flat_map(|&p| [p, p, p]).collect(),
    };
    assert_eq!(hog.describe_rgb(&rgb).unwrap(), hog.describe(&g).unwrap());
}

#[test]
fn identical_frames_score_the_maximum() {
    let p = ShiftHogParams::default();
    let hog = ShiftHog::new(&p).unwrap();
    let a = hog
        .describe(&value_noise(21, 320, 180, 11, 0.0, 255.0))
        .unwrap();
    let self_sim = similarity(&a, &a, &p).unwrap();
    assert!((self_sim - 1.0).abs() < 1e-5, "{self_sim}");
    for seed in 22..30 {
        let b = hog
            .describe(&value_noise(seed, 320, 180, 11, 0.0, 255.0))
            .unwrap();
        let s = similarity(&a, &b, &p).unwrap();
        assert!(s < self_sim, "{s} vs {self_sim}");
        assert!(similarity(&b, &b, &p).unwrap() >= s);
    }
    // Parameters that do not validate, or descriptors of another grid, are refused.
    let other = ShiftHogParams {
        cell_px: 16,
        ..p.clone()
    };
    assert!(similarity(&a, &a, &other).is_err());
    let bad = ShiftHogParams {
        bins: 0,
        ..p.clone()
    };
    assert!(similarity(&a, &a, &bad).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn any_frame_size_gets_the_documented_length(
        w in 1usize..400, h in 1usize..300, seed in any::<u64>(),
    ) {
        let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
        check_descriptor(&hog, &noise(seed, w, h));
    }

    #[test]
    fn any_valid_grid_gets_its_documented_length(
        cells_x in 2u32..24, cells_y in 2u32..12, cell_px in 2u32..12, bins in 1u32..16,
        block_cells in 1u32..3, w in 1usize..200, h in 1usize..200,
    ) {
        let p = ShiftHogParams {
            width_px: cells_x * cell_px,
            height_px: cells_y * cell_px,
            cell_px,
            bins,
            block_cells,
            // A shift must leave an overlap: below the block columns and rows.
            shift_x_blocks: u32::from(cells_x - block_cells + 1 > 1),
            shift_y_blocks: u32::from(cells_y - block_cells + 1 > 1),
            ..ShiftHogParams::default()
        };
        let hog = ShiftHog::new(&p).unwrap();
        let d = hog.describe(&noise(7, w, h)).unwrap();
        let (bx, by) = ((cells_x - block_cells + 1) as usize, (cells_y - block_cells + 1) as usize);
        prop_assert_eq!(d.grid(), (bx, by));
        prop_assert_eq!(d.values().len(), bx * by * (block_cells * block_cells * bins) as usize);
        prop_assert_eq!(d.values().len(), hog.layout().descriptor_len());
        let s = similarity(&d, &d, &p).unwrap();
        prop_assert!(s.is_finite() && s <= 1.0 + 1e-5);
    }
}
