//! Shift-HOG on images whose descriptor and best shift are known by hand.

#![allow(clippy::unwrap_used)] // helpers outside #[test] fns are test code too

mod common;

use common::{crop, direct_similarity, value_noise};
use larc_global::{Error, GlobalDescriptor, ShiftHog, ShiftHogParams};
use larc_schemas::pixels::GrayImage;

/// 16 × 16 pixels: 2 × 2 cells of 8 px, one 2 × 2 block, no shifts.
fn tiny(equalise: bool, sqrt_gamma: bool) -> ShiftHog {
    ShiftHog::new(&ShiftHogParams {
        width_px: 16,
        height_px: 16,
        shift_x_blocks: 0,
        shift_y_blocks: 0,
        equalise,
        sqrt_gamma,
        ..ShiftHogParams::default()
    })
    .unwrap()
}

fn image(w: usize, h: usize, f: impl Fn(usize, usize) -> u8) -> GrayImage {
    GrayImage {
        width: w as u32,
        height: h as u32,
        pixels: (0..w * h).map(|i| f(i % w, i / w)).collect(),
    }
}

fn close(a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol, "value {i}: {x} vs {y}\n{a:?}\n{b:?}");
    }
}

#[test]
fn a_vertical_edge_votes_half_into_bins_0_and_8() {
    // Columns 0..8 black, 8..16 white. Equalised: 0 → 0, 255 → 255; √: 0 → 0, 1 → 1.
    // Interior pixels x = 7 and x = 8 see gx = 1, gy = 0: θ = 0, a = 9·0/π − ½ = −½, so half of
    // m = 1 goes to bin ⌊a⌋ mod 9 = 8 and half to bin 0. Each cell has 7 interior rows of
    // one such column (rows 1..=7 or 8..=14): 3.5 in bins 0 and 8.
    let img = image(16, 16, |x, _| if x < 8 { 0 } else { 255 });
    let d = tiny(true, true).describe(&img).unwrap();
    let mut cell = [0.0f32; 9];
    cell[0] = 3.5;
    cell[8] = 3.5;
    let cells: Vec<f32> = cell.iter().cycle().take(4 * 9).copied().collect();
    close(d.cells(), &cells, 1e-6);
    // The block: the four cells over their norm 3.5·√8 (+1e-6); energy just below 1.
    let n = 3.5 * 8.0f32.sqrt() + 1e-6;
    let block: Vec<f32> = cells.iter().map(|v| v / n).collect();
    close(d.blocks(), &block, 1e-7);
    assert_eq!(d.blocks().len(), 36);
    assert!((d.block_energies()[0] - 1.0).abs() < 1e-6);
}

#[test]
fn a_horizontal_edge_votes_into_bin_4() {
    // θ = π/2: a = 4.5 − 0.5 = 4 exactly, all of m = 1 to bin 4; 7 interior columns per cell.
    let img = image(16, 16, |_, y| if y < 8 { 0 } else { 255 });
    let d = tiny(true, true).describe(&img).unwrap();
    for c in d.cells().chunks(9) {
        let mut want = [0.0f32; 9];
        want[4] = 7.0;
        close(c, &want, 1e-4);
    }
}

#[test]
fn a_diagonal_ramp_shares_votes_between_bins_1_and_2() {
    // v = 8·(x + y), no equalisation, no gamma: gx = gy = 16/255 on all 14 × 14 interior
    // pixels, m = 16√2/255, θ = π/4: a = 2.25 − 0.5 = 1.75, so 0.25·m to bin 1, 0.75·m to bin
    // 2. Each cell holds 7 × 7 interior pixels.
    let img = image(16, 16, |x, y| (8 * (x + y)) as u8);
    let d = tiny(false, false).describe(&img).unwrap();
    let m = 16.0 * 2.0f32.sqrt() / 255.0;
    for c in d.cells().chunks(9) {
        let mut want = [0.0f32; 9];
        want[1] = 49.0 * 0.25 * m;
        want[2] = 49.0 * 0.75 * m;
        close(c, &want, 1e-4);
    }
}

#[test]
fn square_root_gamma_and_equalisation_act_as_documented() {
    // A step 0 → 100 without equalisation: m = 100/255, or √(100/255) with gamma.
    let img = image(16, 16, |x, _| if x < 8 { 0 } else { 100 });
    let plain = tiny(false, false).describe(&img).unwrap();
    let gamma = tiny(false, true).describe(&img).unwrap();
    let eq = tiny(true, false).describe(&img).unwrap();
    assert!((plain.cells()[0] - 3.5 * 100.0 / 255.0).abs() < 1e-5);
    assert!((gamma.cells()[0] - 3.5 * (100.0f32 / 255.0).sqrt()).abs() < 1e-5);
    // Equalised, two levels become 0 and 255.
    assert!((eq.cells()[0] - 3.5).abs() < 1e-5);
    // After block normalisation all three are the same.
    close(plain.blocks(), gamma.blocks(), 1e-6);
    close(plain.blocks(), eq.blocks(), 1e-6);
}

#[test]
fn a_flat_frame_has_empty_blocks_and_scores_zero() {
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let flat = hog.describe(&image(64, 48, |_, _| 77)).unwrap();
    assert!(flat.cells().iter().all(|&v| v == 0.0));
    assert!(flat.block_energies().iter().all(|&e| e == 0.0));
    let (q, r) = (hog.query(&flat).unwrap(), hog.reference(&flat).unwrap());
    let m = hog.best_shift(&q, &r).unwrap();
    assert_eq!((m.similarity, m.dx, m.dy), (0.0, 0, 0));
}

#[test]
fn the_default_layout_is_the_recipes() {
    // Recipe E: 128 × 64, 8 px cells, 9 bins, 2 × 2 blocks, plain L2 (no clipping), global
    // histogram equalisation, √ gamma; shifts k = 3, vk = 1, vpen = 0.03.
    let p = ShiftHogParams::default();
    assert_eq!(
        (p.width_px, p.height_px, p.cell_px, p.bins, p.block_cells),
        (128, 64, 8, 9, 2)
    );
    assert_eq!((p.shift_x_blocks, p.shift_y_blocks), (3, 1));
    assert_eq!(p.shift_y_penalty, 0.03);
    assert!(p.equalise && p.sqrt_gamma);
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let l = hog.layout();
    assert_eq!(
        (l.cells_x(), l.cells_y(), l.blocks_x(), l.blocks_y()),
        (16, 8, 15, 7)
    );
    assert_eq!(
        (l.cells_len(), l.block_len(), l.descriptor_len()),
        (1152, 36, 3780)
    );
    assert_eq!(hog.shifts().len(), 21);
    assert_eq!(&hog.shifts()[..3], &[(0, 0), (0, -1), (0, 1)]);
    let d = hog
        .describe(&value_noise(1, 640, 480, 20, 0.0, 255.0))
        .unwrap();
    assert_eq!(d.blocks().len(), 3780);
    assert_eq!(d.block_energies().len(), 105);
    // Rebuilt from its cells, the same descriptor.
    let back = GlobalDescriptor::from_cells(*d.layout(), d.cells().to_vec()).unwrap();
    assert_eq!(back, d);
    assert!(GlobalDescriptor::from_cells(*d.layout(), vec![0.0; 5]).is_err());
}

#[test]
fn a_frame_shifted_by_two_blocks_is_found_at_dx_2() {
    // The reference sees the scene from x = 24; the query from x = 8: the query's content lies
    // 16 px = 2 cells = 2 blocks to the right of the reference's.
    let scene = value_noise(7, 128 + 48, 64 + 16, 6, 20.0, 230.0);
    let r_img = crop(&scene, 24, 8, 128, 64);
    let q_img = crop(&scene, 8, 8, 128, 64);
    for equalise in [false, true] {
        let hog = ShiftHog::new(&ShiftHogParams {
            equalise,
            ..ShiftHogParams::default()
        })
        .unwrap();
        let (q, r) = (hog.describe(&q_img).unwrap(), hog.describe(&r_img).unwrap());
        let m = hog
            .best_shift(&hog.query(&q).unwrap(), &hog.reference(&r).unwrap())
            .unwrap();
        assert_eq!((m.dx, m.dy), (2, 0), "equalise {equalise}: {m:?}");
        assert!(m.similarity > 0.95, "{m:?}");
        // The other way round, the opposite shift.
        let back = hog
            .best_shift(&hog.query(&r).unwrap(), &hog.reference(&q).unwrap())
            .unwrap();
        assert_eq!((back.dx, back.dy), (-2, 0));
        assert!((back.similarity - m.similarity).abs() < 1e-5);
        // A different place scores far lower.
        let other = hog
            .describe(&value_noise(8, 128, 64, 6, 20.0, 230.0))
            .unwrap();
        let o = hog
            .similarity(&hog.query(&other).unwrap(), &hog.reference(&r).unwrap())
            .unwrap();
        assert!(o < m.similarity - 0.3, "other {o}, same {}", m.similarity);
    }
}

#[test]
fn a_vertical_shift_pays_its_penalty() {
    // Query seen 8 px higher in the scene: its content lies one block lower (dy = +1).
    let scene = value_noise(11, 128, 64 + 16, 6, 20.0, 230.0);
    let hog = ShiftHog::new(&ShiftHogParams {
        equalise: false,
        ..ShiftHogParams::default()
    })
    .unwrap();
    let r = hog.describe(&crop(&scene, 0, 8, 128, 64)).unwrap();
    let q = hog.describe(&crop(&scene, 0, 0, 128, 64)).unwrap();
    let m = hog
        .best_shift(&hog.query(&q).unwrap(), &hog.reference(&r).unwrap())
        .unwrap();
    assert_eq!((m.dx, m.dy), (0, 1), "{m:?}");
    assert!(m.similarity < 0.97 + 1e-6 && m.similarity > 0.92, "{m:?}");
}

#[test]
fn the_factorised_kernel_equals_the_definition() {
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let frames: Vec<GlobalDescriptor> = (0..6)
        .map(|s| {
            let spacing = 4 + s as usize * 3;
            hog.describe(&value_noise(
                s,
                200 + 40 * s as usize,
                150,
                spacing,
                0.0,
                255.0,
            ))
            .unwrap()
        })
        .collect();
    for q in &frames {
        for r in &frames {
            let m = hog
                .best_shift(&hog.query(q).unwrap(), &hog.reference(r).unwrap())
                .unwrap();
            let (s, _, _) = direct_similarity(q, r, 3, 1, 0.03);
            assert!((m.similarity - s).abs() < 2e-5, "{} vs {s}", m.similarity);
        }
    }
    // Other block sizes and bin counts too.
    let p = ShiftHogParams {
        width_px: 96,
        height_px: 48,
        cell_px: 6,
        bins: 12,
        block_cells: 3,
        shift_x_blocks: 4,
        shift_y_blocks: 2,
        shift_y_penalty: 0.05,
        ..ShiftHogParams::default()
    };
    let hog = ShiftHog::new(&p).unwrap();
    let a = hog
        .describe(&value_noise(3, 300, 200, 9, 0.0, 255.0))
        .unwrap();
    let b = hog
        .describe(&crop(
            &value_noise(3, 330, 200, 9, 0.0, 255.0),
            20,
            0,
            300,
            200,
        ))
        .unwrap();
    for (q, r) in [(&a, &b), (&b, &a), (&a, &a)] {
        let m = hog
            .best_shift(&hog.query(q).unwrap(), &hog.reference(r).unwrap())
            .unwrap();
        let (s, _, _) = direct_similarity(q, r, 4, 2, 0.05);
        assert!((m.similarity - s).abs() < 2e-5, "{} vs {s}", m.similarity);
    }
}

#[test]
fn rows_and_matrices_agree_with_single_pairs() {
    let hog = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let images: Vec<GrayImage> = (0..5)
        .map(|s| value_noise(s, 160, 120, 7, 0.0, 255.0))
        .collect();
    let d = hog.describe_all(&images).unwrap();
    let (qs, rs) = (hog.queries(&d).unwrap(), hog.references(&d).unwrap());
    let matrix = hog.score_matrix(&qs, &rs).unwrap();
    let mut row = vec![0.0; rs.len()];
    let mut par_row = vec![0.0; rs.len()];
    for (i, q) in qs.iter().enumerate() {
        hog.similarities(q, &rs, &mut row).unwrap();
        hog.par_similarities(q, &rs, &mut par_row).unwrap();
        assert_eq!(row, par_row);
        assert_eq!(&matrix[i * rs.len()..(i + 1) * rs.len()], &row[..]);
        for (j, r) in rs.iter().enumerate() {
            assert_eq!(hog.similarity(q, r).unwrap(), row[j]);
        }
        assert!((row[i] - 1.0).abs() < 1e-5, "self-similarity {}", row[i]);
    }
    assert!(matches!(
        hog.similarities(&qs[0], &rs, &mut [0.0; 2]),
        Err(Error::Mismatch { .. })
    ));
}

#[test]
fn descriptors_of_other_parameters_are_refused() {
    let a = ShiftHog::new(&ShiftHogParams::default()).unwrap();
    let b = ShiftHog::new(&ShiftHogParams {
        shift_x_blocks: 2,
        ..ShiftHogParams::default()
    })
    .unwrap();
    let c = ShiftHog::new(&ShiftHogParams {
        cell_px: 16,
        ..ShiftHogParams::default()
    })
    .unwrap();
    let img = value_noise(1, 128, 64, 8, 0.0, 255.0);
    let d = a.describe(&img).unwrap();
    let (q, r) = (a.query(&d).unwrap(), a.reference(&d).unwrap());
    let e = b.similarity(&q, &r).unwrap_err().to_string();
    assert!(e.contains("query") && e.contains("prepared for"), "{e}");
    assert!(c.query(&d).is_err());
    assert!(
        a.describe(&GrayImage {
            width: 4,
            height: 4,
            pixels: vec![0; 3]
        })
        .is_err()
    );
}

#[test]
fn params_are_validated_by_name_and_round_trip() {
    let cases: Vec<(ShiftHogParams, &str)> = vec![
        (
            ShiftHogParams {
                cell_px: 1,
                ..Default::default()
            },
            "cell_px",
        ),
        (
            ShiftHogParams {
                width_px: 100,
                ..Default::default()
            },
            "width_px",
        ),
        (
            ShiftHogParams {
                height_px: 0,
                ..Default::default()
            },
            "height_px",
        ),
        (
            ShiftHogParams {
                bins: 0,
                ..Default::default()
            },
            "bins",
        ),
        (
            ShiftHogParams {
                block_cells: 9,
                ..Default::default()
            },
            "block_cells",
        ),
        (
            ShiftHogParams {
                shift_x_blocks: 15,
                ..Default::default()
            },
            "shift_x_blocks",
        ),
        (
            ShiftHogParams {
                shift_y_blocks: 7,
                ..Default::default()
            },
            "shift_y_blocks",
        ),
        (
            ShiftHogParams {
                shift_y_penalty: f32::NAN,
                ..Default::default()
            },
            "shift_y_penalty",
        ),
        (
            ShiftHogParams {
                width_px: 4096,
                height_px: 4096,
                ..Default::default()
            },
            "width_px",
        ),
    ];
    for (p, name) in cases {
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains(&format!("`{name}`")), "{e}");
        assert!(ShiftHog::new(&p).is_err());
    }
    let p = ShiftHogParams::default();
    let json = serde_json::to_string(&p).unwrap();
    assert_eq!(serde_json::from_str::<ShiftHogParams>(&json).unwrap(), p);
    let partial: ShiftHogParams = serde_json::from_str(r#"{"equalise": false}"#).unwrap();
    assert_eq!((partial.equalise, partial.width_px), (false, 128));
    assert!(serde_json::from_str::<ShiftHogParams>(r#"{"shift": 2}"#).is_err());
}
