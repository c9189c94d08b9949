//! Generation speed: the full default data set on two threads (the budget: well under a
//! minute), and its two per-frame costs, rendering a view and encoding it as JPEG.
//!
//! `cargo bench -p larc-datasets --bench generate`

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers outside #[test] fns

use divan::counter::ItemsCount;
use divan::{Bencher, black_box};
use larc_datasets::{Size, generate, plan, render_view, worlds};

fn main() {
    divan::main();
}

/// The whole default (full-size) data set, written to a fresh folder, on a 2-thread pool.
#[divan::bench(sample_count = 1, sample_size = 1)]
fn full_set_2_threads(b: Bencher<'_, '_>) {
    let frames = plan(Size::Full, 1).frame_count();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    b.counter(ItemsCount::new(frames))
        .with_inputs(|| tempfile::tempdir().unwrap())
        .bench_refs(|dir| {
            pool.install(|| generate(dir.path(), Size::Full, 1, &|_, _| {}).unwrap());
        });
}

/// The small (test) data set on a 2-thread pool.
#[divan::bench(sample_count = 3, sample_size = 1)]
fn small_set_2_threads(b: Bencher<'_, '_>) {
    let frames = plan(Size::Small, 1).frame_count();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    b.counter(ItemsCount::new(frames))
        .with_inputs(|| tempfile::tempdir().unwrap())
        .bench_refs(|dir| {
            pool.install(|| generate(dir.path(), Size::Small, 1, &|_, _| {}).unwrap());
        });
}

/// One 640 × 480 view per iteration, cycling through route frames of all three settings.
#[divan::bench(sample_count = 20, sample_size = 10)]
fn render_one_view(b: Bencher<'_, '_>) {
    let (plan, _, traversals) = worlds(Size::Small, 1);
    let views: Vec<_> = plan
        .traversals
        .iter()
        .zip(&traversals)
        .flat_map(|(t, w)| t.frames.iter().step_by(7).map(move |f| (w, f.pose)))
        .collect();
    let mut i = 0;
    b.counter(ItemsCount::new(1usize)).bench_local(|| {
        i = (i + 1) % views.len();
        let (w, p) = views[i];
        black_box(render_view(w, p))
    });
}

/// JPEG encoding of one rendered view at the generator's quality (the `image` crate encoder).
#[divan::bench(sample_count = 20, sample_size = 10)]
fn encode_one_view(b: Bencher<'_, '_>) {
    let (plan, rooms, _) = worlds(Size::Small, 1);
    let img = render_view(&rooms[0], plan.panoramas[0].poses[0]);
    b.counter(ItemsCount::new(1usize)).bench_local(|| {
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, larc_datasets::JPEG_QUALITY)
            .encode(
                img.as_raw(),
                img.width(),
                img.height(),
                image::ExtendedColorType::Rgb8,
            )
            .unwrap();
        black_box(out)
    });
}
