//! Each channel on synthetic patches whose histogram is known.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns are test code too

use larc_histograms::lbp::{self, FLAT_BIN, NON_UNIFORM_BIN};
use larc_histograms::{CHANNELS, Error, Params, TEXTURE_BINS, describe, describe_patch};
use larc_schemas::keypoints::KeypointRow;
use larc_schemas::pixels::RgbImage;
use proptest::prelude::*;

fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> RgbImage {
    let mut pixels = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            pixels.extend_from_slice(&f(x, y));
        }
    }
    RgbImage {
        width: w,
        height: h,
        pixels,
    }
}

fn grey(v: u8) -> [u8; 3] {
    [v, v, v]
}

fn kp(keypoint: u32, x: f32, y: f32, sigma: f32) -> KeypointRow {
    KeypointRow {
        traversal: "synthetic".into(),
        frame_index: 3,
        keypoint,
        x,
        y,
        sigma,
        octave: 0,
        layer: 1,
        response: 0.1,
        orientation: 0.0,
    }
}

fn close(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-5
}

fn assert_only(h: &[f32], expected: &[(usize, f32)]) {
    for (i, &v) in h.iter().enumerate() {
        let want = expected
            .iter()
            .find(|(b, _)| *b == i)
            .map_or(0.0, |&(_, w)| w);
        assert!(
            (v - want).abs() < 1e-4,
            "bin {i}: {v}, expected {want}; {h:?}"
        );
    }
}

/// Index of a colour bin with the default layout (8 hues × 4 saturations, then 4 greys).
fn hs(hue: usize, sat: usize) -> usize {
    hue * 4 + sat
}
const GREY0: usize = 32;

#[test]
fn saturated_primaries_land_in_their_hue_bins() {
    let p = Params::default();
    let at = |rgb: [u8; 3]| {
        let img = image(31, 31, |_, _| rgb);
        describe_patch(&img, 15.0, 15.0, 3.0, 0.0, &p)
            .unwrap()
            .colour
    };
    // Red is hue 0°, the centre of bin 0; full saturation is past the last saturation centre.
    assert_only(&at([255, 0, 0]), &[(hs(0, 3), 1.0)]);
    // Green, 120° = 2.67 bins: shared between bins 2 (1/3) and 3 (2/3).
    assert_only(
        &at([0, 255, 0]),
        &[(hs(2, 3), 1.0 / 3.0), (hs(3, 3), 2.0 / 3.0)],
    );
    // Blue, 240° = 5.33 bins.
    assert_only(
        &at([0, 0, 255]),
        &[(hs(5, 3), 2.0 / 3.0), (hs(6, 3), 1.0 / 3.0)],
    );
    // Magenta, 300° = 6.67 bins; cyan 180° = bin 4 exactly.
    assert_only(
        &at([255, 0, 255]),
        &[(hs(6, 3), 1.0 / 3.0), (hs(7, 3), 2.0 / 3.0)],
    );
    assert_only(&at([0, 255, 255]), &[(hs(4, 3), 1.0)]);
    // A red of saturation 0.55 sits between saturation centres 1 (0.44) and 2 (0.66).
    let s = at([200, 90, 90]);
    assert!(s[hs(0, 1)] > 0.0 && s[hs(0, 2)] > 0.0, "{s:?}");
    assert!(close(s[hs(0, 1)] + s[hs(0, 2)], 1.0));
}

#[test]
fn grey_dark_and_washed_out_pixels_go_to_the_value_bins() {
    let p = Params::default();
    let at = |rgb: [u8; 3]| {
        let img = image(31, 31, |_, _| rgb);
        describe_patch(&img, 15.0, 15.0, 3.0, 0.0, &p)
            .unwrap()
            .colour
    };
    assert_only(&at(grey(0)), &[(GREY0, 1.0)]);
    assert_only(&at(grey(255)), &[(GREY0 + 3, 1.0)]);
    // Value 0.5 sits between the centres of grey bins 1 (0.375) and 2 (0.625).
    let mid = at(grey(128));
    assert!(close(mid[GREY0 + 1] + mid[GREY0 + 2], 1.0), "{mid:?}");
    // Saturation 0.05 is below the 0.1 threshold.
    let pale = at([200, 190, 190]);
    assert!(close(pale[GREY0..].iter().sum::<f32>(), 1.0), "{pale:?}");
    // Very dark red: its hue would be noise, value 0.08 is below min_value.
    assert_only(&at([20, 2, 2]), &[(GREY0, 1.0)]);
}

#[test]
fn grey_images_use_only_grey_bins_and_say_so() {
    let img = image(40, 30, |x, y| grey(((x * 7 + y * 13) % 256) as u8));
    let rows = describe(&img, &[kp(0, 20.0, 15.0, 3.0)], &Params::default()).unwrap();
    assert_eq!(rows.len(), 3);
    assert!(rows.iter().all(|r| r.grey));
    let colour = &rows[0].values;
    assert_eq!(rows[0].channel, "colour");
    assert!(colour[..GREY0].iter().all(|&v| v == 0.0), "{colour:?}");
    assert!(close(colour.iter().sum(), 1.0));
    let colourful = image(40, 30, |x, _| [x as u8 * 6, 0, 0]);
    assert!(
        describe(&colourful, &[kp(0, 20.0, 15.0, 3.0)], &Params::default()).unwrap()[0]
            .grey
            .eq(&false)
    );
}

/// Bins of the default edge layout: (cell row, cell column, orientation).
fn edge_bin(row: usize, col: usize, o: usize) -> usize {
    (row * 2 + col) * 8 + o
}

fn orientation_mass(edge: &[f32], o: usize) -> f32 {
    (0..4).map(|cell| edge[cell * 8 + o]).sum()
}

#[test]
fn vertical_edge_fills_the_horizontal_gradient_bin() {
    let p = Params::default();
    // Dark left, bright right: the gradient points right (0°).
    let img = image(40, 40, |x, _| grey(if x < 20 { 50 } else { 200 }));
    let h = describe_patch(&img, 19.5, 20.0, 3.0, 0.0, &p).unwrap();
    assert!(close(orientation_mass(&h.edge, 0), 1.0), "{:?}", h.edge);
    // The edge runs through the middle: all four cells see it equally.
    for (r, c) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        assert!(
            (h.edge[edge_bin(r, c, 0)] - 0.25).abs() < 1e-4,
            "{:?}",
            h.edge
        );
    }
    // Off-centre edge: only the right column of cells sees it.
    let h = describe_patch(&img, 14.0, 20.0, 3.0, 0.0, &p).unwrap();
    assert!(close(
        h.edge[edge_bin(0, 1, 0)] + h.edge[edge_bin(1, 1, 0)],
        1.0
    ));
    // Opposite polarity: 180°, bin 4. A horizontal edge bright below: 90°, bin 2.
    let img = image(40, 40, |x, _| grey(if x < 20 { 200 } else { 50 }));
    let h = describe_patch(&img, 19.5, 20.0, 3.0, 0.0, &p).unwrap();
    assert!(close(orientation_mass(&h.edge, 4), 1.0), "{:?}", h.edge);
    let img = image(40, 40, |_, y| grey(if y < 20 { 50 } else { 200 }));
    let h = describe_patch(&img, 20.0, 19.5, 3.0, 0.0, &p).unwrap();
    assert!(close(orientation_mass(&h.edge, 2), 1.0), "{:?}", h.edge);
    // Top cells are row 0: a horizontal edge below the keypoint fills only the bottom row.
    let h = describe_patch(&img, 20.0, 14.0, 3.0, 0.0, &p).unwrap();
    assert!(close(
        h.edge[edge_bin(1, 0, 2)] + h.edge[edge_bin(1, 1, 2)],
        1.0
    ));
}

#[test]
fn oblique_gradient_is_shared_between_neighbouring_orientation_bins() {
    let p = Params::default();
    // A ramp whose gradient points at 22.5°, halfway between bins 0 and 1.
    let phi = 22.5f32.to_radians();
    let img = image(80, 80, |x, y| {
        grey((x as f32 * phi.cos() * 2.0 + y as f32 * phi.sin() * 2.0).round() as u8)
    });
    let h = describe_patch(&img, 40.0, 40.0, 4.0, 0.0, &p).unwrap();
    let (b0, b1) = (orientation_mass(&h.edge, 0), orientation_mass(&h.edge, 1));
    assert!(b0 + b1 > 0.97, "{:?}", h.edge);
    assert!((b0 - 0.5).abs() < 0.08, "bin 0 {b0}, bin 1 {b1}");
}

#[test]
fn constant_patch_has_a_uniform_edge_histogram_and_a_flat_texture() {
    let img = image(30, 30, |_, _| [90, 120, 30]);
    let h = describe_patch(&img, 15.0, 15.0, 2.0, 0.0, &Params::default()).unwrap();
    assert!(h.edge.iter().all(|&v| close(v, 1.0 / 32.0)), "{:?}", h.edge);
    assert_only(&h.texture, &[(FLAT_BIN, 1.0)]);
    assert_eq!(lbp::bin(255), FLAT_BIN);
}

#[test]
fn checkerboard_gives_the_flat_and_the_alternating_codes_in_proportion() {
    let p = Params {
        window: 0.0,
        ..Params::default()
    };
    let board = |x: u32, y: u32| grey(if (x + y).is_multiple_of(2) { 255 } else { 0 });
    let img = image(41, 41, board);
    let (cx, cy, sigma) = (20.0f32, 20.0f32, 2.0f32);
    let r = 3.0 * sigma;
    // A dark centre has bright 4-neighbours and equal diagonals: all bits set (flat bin).
    // A bright one has dark 4-neighbours: 0b1010_1010, eight transitions, non-uniform.
    let (mut dark, mut bright) = (0, 0);
    for y in 0..41 {
        for x in 0..41 {
            let (dx, dy) = (x as f32 - cx, y as f32 - cy);
            if dx * dx + dy * dy <= r * r {
                if board(x, y)[0] == 0 {
                    dark += 1;
                } else {
                    bright += 1;
                }
            }
        }
    }
    let n = (dark + bright) as f32;
    assert_eq!(lbp::bin(0b1010_1010), NON_UNIFORM_BIN);
    let h = describe_patch(&img, cx, cy, sigma, 0.0, &p).unwrap();
    assert_eq!(h.samples, dark + bright);
    assert_only(
        &h.texture,
        &[
            (FLAT_BIN, dark as f32 / n),
            (NON_UNIFORM_BIN, bright as f32 / n),
        ],
    );
}

#[test]
fn step_edge_gives_the_three_dark_neighbours_code() {
    let img = image(40, 40, |x, _| grey(if x < 20 { 50 } else { 200 }));
    let h = describe_patch(&img, 19.5, 20.0, 3.0, 0.0, &Params::default()).unwrap();
    // Bright pixels at x = 20: SW, W, NW (bits 3, 4, 5) are darker.
    let edge_code = 0b1100_0111u8;
    assert_ne!(lbp::bin(edge_code), NON_UNIFORM_BIN);
    let (f, e) = (h.texture[FLAT_BIN], h.texture[lbp::bin(edge_code)]);
    assert!(close(f + e, 1.0) && e > 0.05, "{:?}", h.texture);
}

#[test]
fn clipping_and_radius_are_recorded() {
    let img = image(50, 40, |x, y| [x as u8 * 5, y as u8 * 6, 100]);
    let kps = [
        kp(0, 25.0, 20.0, 2.0),
        kp(1, 1.0, 20.0, 2.0),
        kp(2, 25.0, 38.0, 2.0),
        kp(3, -0.5, -0.5, 4.0),
        kp(4, 25.0, 20.0, 0.3),
    ];
    let rows = describe(&img, &kps, &Params::default()).unwrap();
    assert_eq!(rows.len(), 15);
    let by_kp: Vec<_> = rows.chunks(3).collect();
    for (i, chunk) in by_kp.iter().enumerate() {
        for (row, name) in chunk.iter().zip(CHANNELS) {
            assert_eq!(row.channel, name);
            assert_eq!(row.keypoint, i as u32);
            assert_eq!(row.frame_index, 3);
        }
    }
    let clipped: Vec<bool> = by_kp.iter().map(|c| c[0].clipped).collect();
    assert_eq!(clipped, [false, true, true, true, false]);
    let radius: Vec<f32> = by_kp.iter().map(|c| c[0].radius_px).collect();
    assert_eq!(radius, [6.0, 6.0, 6.0, 12.0, 2.0]);
    for r in &rows {
        assert!(close(r.values.iter().sum(), 1.0));
    }
}

#[test]
fn large_keypoints_are_read_from_a_coarser_level_with_bounded_samples() {
    let img = image(640, 480, |x, y| [(x % 251) as u8, (y % 241) as u8, 77]);
    let p = Params::default();
    let small = describe_patch(&img, 320.0, 240.0, 1.6, 0.0, &p).unwrap();
    assert_eq!(small.level, 0);
    // Pixel centres within 4.8 px of a pixel centre.
    assert_eq!(small.samples, 69);
    for sigma in [6.0f32, 12.0, 25.0, 40.0, 70.0] {
        let h = describe_patch(&img, 320.0, 240.0, sigma, 0.0, &p).unwrap();
        let r_level = 3.0 * sigma / (1 << h.level) as f32;
        assert!(r_level <= 16.0 && r_level > 8.0, "σ {sigma}: {r_level}");
        assert!(
            h.samples <= 830 && h.samples >= 190,
            "σ {sigma}: {}",
            h.samples
        );
    }
    assert_eq!(
        describe_patch(&img, 320.0, 240.0, 40.0, 0.0, &p)
            .unwrap()
            .level,
        3
    );
}

/// Rotates a square image by +90° in image coordinates (x right, y down): the pixel at
/// (x, y) moves to (n − 1 − y, x), and a direction at angle a moves to a + 90°.
fn rotate90(img: &RgbImage) -> RgbImage {
    let n = img.width;
    assert_eq!(n, img.height);
    let mut out = img.clone();
    for y in 0..n {
        for x in 0..n {
            let (nx, ny) = (n - 1 - y, x);
            let s = ((y * n + x) * 3) as usize;
            let d = ((ny * n + nx) * 3) as usize;
            out.pixels[d..d + 3].copy_from_slice(&img.pixels[s..s + 3]);
        }
    }
    out
}

fn textured(n: u32) -> RgbImage {
    // A seeded hash per pixel, blurred a little by mixing neighbours' hashes.
    let hash = |x: u32, y: u32| {
        let mut z = (u64::from(x) << 32 | u64::from(y)).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) as u8
    };
    image(n, n, |x, y| {
        let v = hash(x, y) / 2 + hash(x / 3, y / 3) / 2;
        [v, v.wrapping_mul(3), 255 - v]
    })
}

fn l1(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

#[test]
fn relative_orientation_makes_edge_and_texture_rotation_invariant() {
    let img = textured(61);
    let rot = rotate90(&img);
    let rel = Params {
        relative_orientation: true,
        ..Params::default()
    };
    let theta = 0.3f32;
    let a = describe_patch(&img, 30.0, 30.0, 3.0, theta, &rel).unwrap();
    let b = describe_patch(
        &rot,
        30.0,
        30.0,
        3.0,
        theta + std::f32::consts::FRAC_PI_2,
        &rel,
    )
    .unwrap();
    assert!(l1(&a.edge, &b.edge) < 1e-4, "{:?}\n{:?}", a.edge, b.edge);
    // Same samples visited in another order: equal up to the rounding of the sums.
    assert!(l1(&a.texture, &b.texture) < 1e-5);
    assert!(l1(&a.colour, &b.colour) < 1e-5);
    // A full turn of the keypoint's orientation changes nothing.
    let c = describe_patch(&img, 30.0, 30.0, 3.0, theta + std::f32::consts::TAU, &rel).unwrap();
    assert!(l1(&a.edge, &c.edge) < 1e-4);
    assert_eq!(a.texture, c.texture);

    // Upright descriptors (the default) see the rotation: edge bins move by 90° and cells
    // turn; orientation is ignored.
    let up = Params::default();
    let a = describe_patch(&img, 30.0, 30.0, 3.0, 0.0, &up).unwrap();
    let b = describe_patch(&rot, 30.0, 30.0, 3.0, 2.0, &up).unwrap();
    assert!(l1(&a.edge, &b.edge) > 0.2, "{}", l1(&a.edge, &b.edge));
    assert!(l1(&a.texture, &b.texture) > 0.05);
    assert!(l1(&a.colour, &b.colour) < 1e-5);
    let same = describe_patch(&img, 30.0, 30.0, 3.0, 2.0, &up).unwrap();
    assert_eq!(a, same);
    // Precisely: the rotated image's upright edge histogram is the original's with every
    // orientation moved two bins on, and the cells turned (top-left → top-right → ...).
    for (row, col) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let (nrow, ncol) = (col, 1 - row);
        for o in 0..8 {
            let want = a.edge[edge_bin(row, col, o)];
            let got = b.edge[edge_bin(nrow, ncol, (o + 2) % 8)];
            assert!((want - got).abs() < 1e-4, "cell {row},{col} bin {o}");
        }
    }
}

#[test]
fn invalid_inputs_are_errors_that_say_where() {
    let img = image(20, 10, |_, _| grey(9));
    let p = Params::default();
    let e = describe(&img, &[kp(7, 25.0, 5.0, 2.0)], &p)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("synthetic/3") && e.contains("keypoint 7") && e.contains("outside"),
        "{e}"
    );
    let e = describe(&img, &[kp(1, 5.0, f32::NAN, 2.0)], &p).unwrap_err();
    assert!(matches!(e, Error::Keypoint { keypoint: 1, .. }), "{e}");
    let e = describe(&img, &[kp(1, 5.0, 5.0, 0.0)], &p).unwrap_err();
    assert!(e.to_string().contains("sigma"), "{e}");
    let bad = Params {
        orientation_bins: 0,
        ..Params::default()
    };
    assert!(matches!(
        describe(&img, &[], &bad),
        Err(Error::Params {
            param: "orientation_bins",
            ..
        })
    ));
    let mut short = img.clone();
    short.pixels.pop();
    assert!(matches!(
        describe(&short, &[], &p),
        Err(Error::Image { .. })
    ));
    assert!(describe(&img, &[], &p).unwrap().is_empty());
    // Keypoints on the outermost half pixel are inside.
    assert_eq!(
        describe(&img, &[kp(0, -0.5, 9.5, 1.0)], &p).unwrap().len(),
        3
    );
}

fn arb_params() -> impl Strategy<Value = Params> {
    (
        (1u32..10, 1u32..6, 1u32..6),
        (1u32..4, 1u32..12),
        (
            0.5f32..4.0,
            1.0f32..3.0,
            2u32..20,
            prop_oneof![Just(0.0f32), 0.05f32..2.0],
        ),
        (0.0f32..0.9, 0.0f32..0.9, any::<bool>()),
    )
        .prop_map(
            |((hue, sat, grey), (cells, orients), (rf, minr, maxr, window), (st, mv, rel))| {
                Params {
                    radius_factor: rf,
                    min_radius_px: minr,
                    max_sample_radius: maxr,
                    window,
                    hue_bins: hue,
                    saturation_bins: sat,
                    grey_bins: grey,
                    saturation_threshold: st,
                    min_value: mv,
                    edge_cells: cells,
                    orientation_bins: orients,
                    relative_orientation: rel,
                    ..Params::default()
                }
            },
        )
}

/// A `w` × `h` image of seeded colour noise.
fn noise(w: u32, h: u32, seed: u64) -> RgbImage {
    image(w, h, |x, y| {
        let z = seed ^ (u64::from(x) * 0x9E37_79B9) ^ (u64::from(y) * 0xC2B2_AE35);
        let z = z.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        [(z >> 24) as u8, (z >> 40) as u8, (z >> 56) as u8]
    })
}

/// [`arb_params`] with the illumination-robust keys drawn too.
fn arb_robust_params() -> impl Strategy<Value = Params> {
    (
        arb_params(),
        0.1f32..4.0,
        prop_oneof![Just(0.0f32), 0.01f32..1.0],
        any::<bool>(),
    )
        .prop_map(|(p, gamma, edge_clip, root)| Params {
            gamma,
            edge_clip,
            root,
            ..p
        })
}

#[test]
fn square_root_gamma_evens_out_dark_and_bright_gradients() {
    // Along x: a bright step 200 → 220 at 20, a fall to 10 at 30 and a dark step 10 → 30 at
    // 40. The two rising steps (orientation bin 0) are as strong as each other as the luma is,
    // and lie symmetrically in the left and right cells of the patch centred at 29.5; under
    // √-gamma the dark one is the stronger (a lamp-lit night scene has its structure in the
    // shadows). The fall is in bin 4 and does not enter the comparison.
    let img = image(60, 40, |x, _| {
        grey(match x {
            0..20 => 200,
            20..30 => 220,
            30..40 => 10,
            _ => 30,
        })
    });
    let rising = |p: &Params| {
        let h = describe_patch(&img, 29.5, 20.0, 4.0, 0.0, p).unwrap();
        let bright = h.edge[edge_bin(0, 0, 0)] + h.edge[edge_bin(1, 0, 0)];
        let dark = h.edge[edge_bin(0, 1, 0)] + h.edge[edge_bin(1, 1, 0)];
        (bright, dark, h)
    };
    let (bright, dark, plain) = rising(&Params::default());
    assert!(
        bright > 0.0 && (dark / bright - 1.0).abs() < 0.02,
        "{bright} {dark}"
    );
    let sqrt_gamma = Params {
        gamma: 0.5,
        ..Params::default()
    };
    let (bright, dark, robust) = rising(&sqrt_gamma);
    // 255·√(v/255): (√30 − √10) / (√220 − √200) = 2.315 / 0.690.
    let want = (30f32.sqrt() - 10f32.sqrt()) / (220f32.sqrt() - 200f32.sqrt());
    assert!(
        (dark / bright / want - 1.0).abs() < 0.05,
        "dark / bright = {}, want {want}",
        dark / bright
    );
    // Colour and texture are untouched by γ (LBP only compares lumas).
    assert_eq!(plain.texture, robust.texture);
    assert_eq!(plain.colour, robust.colour);
}

#[test]
fn edge_clip_caps_a_dominant_edge_as_hog_l2_hys() {
    // A strong rising step (0 → 250) in the left cells, a weak fall (250 → 240) in the right.
    let img = image(60, 40, |x, _| {
        grey(match x {
            0..20 => 0,
            20..40 => 250,
            _ => 240,
        })
    });
    let p = Params {
        edge_clip: 0.2,
        ..Params::default()
    };
    let plain = describe_patch(&img, 29.5, 20.0, 4.0, 0.0, &Params::default()).unwrap();
    let clipped = describe_patch(&img, 29.5, 20.0, 4.0, 0.0, &p).unwrap();
    let weak = |e: &[f32]| e[edge_bin(0, 1, 4)] + e[edge_bin(1, 1, 4)];
    // Unclipped the weak edge is 10 / 260 of the mass; clipped it gains several times.
    assert!(
        (weak(&plain.edge) - 10.0 / 260.0).abs() < 0.01,
        "{:?}",
        plain.edge
    );
    assert!(
        weak(&clipped.edge) > 2.0 * weak(&plain.edge),
        "{:?}",
        clipped.edge
    );
    // By the definition, from the unclipped histogram (which is proportional to the raw one).
    let l2 = plain.edge.iter().map(|v| v * v).sum::<f32>().sqrt();
    let capped: Vec<f32> = plain.edge.iter().map(|v| (v / l2).min(0.2)).collect();
    let total: f32 = capped.iter().sum();
    for (c, got) in capped.iter().zip(&clipped.edge) {
        assert!((c / total - got).abs() < 1e-5, "{:?}", clipped.edge);
    }
    // The edge channel only: colour and texture are the thesis' own.
    assert_eq!(plain.colour, clipped.colour);
    assert_eq!(plain.texture, clipped.texture);
}

#[test]
fn root_normalisation_is_the_square_root_of_the_l1_histogram() {
    let img = textured(64);
    let plain = describe_patch(&img, 31.5, 31.5, 5.0, 0.0, &Params::default()).unwrap();
    let root = describe_patch(
        &img,
        31.5,
        31.5,
        5.0,
        0.0,
        &Params {
            root: true,
            ..Params::default()
        },
    )
    .unwrap();
    for (a, b) in [
        (&plain.colour, &root.colour),
        (&plain.edge, &root.edge),
        (&plain.texture, &root.texture),
    ] {
        for (x, y) in a.iter().zip(b.iter()) {
            assert!(close(x.sqrt(), *y), "{x} {y}");
        }
        let squares: f32 = b.iter().map(|v| v * v).sum();
        assert!(close(squares, 1.0), "{squares}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]
    #[test]
    fn every_histogram_is_finite_non_negative_and_sums_to_one(
        (w, h) in (1u32..48, 1u32..48),
        seed in any::<u64>(),
        params in arb_params(),
        spots in proptest::collection::vec((0.0f32..1.0, 0.0f32..1.0, 0.2f32..60.0, 0.0f32..7.0), 0..6),
    ) {
        let img = noise(w, h, seed);
        let kps: Vec<KeypointRow> = spots
            .iter()
            .enumerate()
            .map(|(i, &(fx, fy, sigma, o))| {
                let mut k = kp(i as u32, fx * w as f32 - 0.5, fy * h as f32 - 0.5, sigma);
                k.orientation = o;
                k
            })
            .collect();
        let rows = describe(&img, &kps, &params).unwrap();
        prop_assert_eq!(rows.len(), 3 * kps.len());
        let lens = params.channel_lens();
        for (i, r) in rows.iter().enumerate() {
            prop_assert_eq!(r.values.len(), lens[i % 3]);
            prop_assert!(r.values.iter().all(|v| v.is_finite() && *v >= 0.0));
            let sum: f32 = r.values.iter().sum();
            prop_assert!((sum - 1.0).abs() < 1e-4, "row {} sums to {}", i, sum);
        }
        prop_assert_eq!(lens[2], TEXTURE_BINS);
    }

    #[test]
    fn robust_histograms_are_finite_and_normalised_in_their_own_norm(
        (w, h) in (1u32..48, 1u32..48),
        seed in any::<u64>(),
        params in arb_robust_params(),
        spots in proptest::collection::vec((0.0f32..1.0, 0.0f32..1.0, 0.2f32..60.0), 1..5),
    ) {
        let img = noise(w, h, seed);
        let kps: Vec<KeypointRow> = spots
            .iter()
            .enumerate()
            .map(|(i, &(fx, fy, sigma))| kp(i as u32, fx * w as f32 - 0.5, fy * h as f32 - 0.5, sigma))
            .collect();
        let rows = describe(&img, &kps, &params).unwrap();
        for (i, r) in rows.iter().enumerate() {
            prop_assert!(r.values.iter().all(|v| v.is_finite() && *v >= 0.0));
            // Root-normalised histograms have unit L2 norm (their squares are the L1 histogram).
            let total: f32 = if params.root {
                r.values.iter().map(|v| v * v).sum()
            } else {
                r.values.iter().sum()
            };
            prop_assert!((total - 1.0).abs() < 1e-4, "row {} totals {}", i, total);
        }
    }
}
