//! Renders a contact sheet of synthetic views to a PNG, to look at what the generator makes:
//! the first image of every kidnapping panorama position 0 and 1, and frames along each route.
//!
//! `cargo run -p larc-datasets --example preview -- preview.png [seed]`

use std::time::Instant;

use image::{GenericImage, RgbImage, imageops};
use larc_datasets::{Size, render_view, worlds};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args.next().unwrap_or_else(|| "preview.png".into());
    let seed: u64 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(1);
    let t = Instant::now();
    let small = std::env::var("PREVIEW_SMALL").is_ok();
    let (plan, rooms, traversals) = worlds(if small { Size::Small } else { Size::Full }, seed);
    eprintln!("worlds built in {:.2} s", t.elapsed().as_secs_f64());
    let mut tiles = Vec::new();
    for p in plan.panoramas.iter().filter(|p| p.position < 2) {
        let n = p.poses.len();
        let picks: Vec<usize> = if small {
            (0..n).collect()
        } else {
            vec![0, 17, 34, 51]
        };
        for k in picks {
            tiles.push(render_view(&rooms[p.room_index], p.poses[k]));
        }
    }
    // PREVIEW_SETTING=offices shows 16 frames of each traversal of one setting instead.
    let only = std::env::var("PREVIEW_SETTING").ok();
    if only.is_some() {
        tiles.clear();
    }
    for (tp, w) in plan.traversals.iter().zip(&traversals) {
        let n = tp.frames.len();
        let (want, count) = match &only {
            Some(s) => (tp.setting == s, 16),
            None => (tp.name == "t1" && !small, 8),
        };
        if want {
            for k in 0..count {
                tiles.push(render_view(w, tp.frames[k * (n - 1) / (count - 1)].pose));
            }
        }
    }
    let t = Instant::now();
    let n = tiles.len();
    eprintln!("{n} views");
    let (tw, th) = (320u32, 240u32);
    let cols = if small { 12u32 } else { 8 };
    let rows = (n as u32).div_ceil(cols);
    let mut sheet = RgbImage::new(cols * tw, rows * th);
    for (i, img) in tiles.iter().enumerate() {
        let small = imageops::resize(img, tw, th, imageops::FilterType::Triangle);
        sheet.copy_from(&small, (i as u32 % cols) * tw, (i as u32 / cols) * th)?;
    }
    sheet.save(&out)?;
    // PREVIEW_FRAMES=3,40 also writes those views at full size next to the sheet.
    if let Ok(list) = std::env::var("PREVIEW_FRAMES") {
        for i in list.split(',').filter_map(|s| s.parse::<usize>().ok()) {
            if let Some(img) = tiles.get(i) {
                img.save(format!("{out}.{i}.png"))?;
            }
        }
    }
    eprintln!("wrote {out} in {:.2} s", t.elapsed().as_secs_f64());
    Ok(())
}
