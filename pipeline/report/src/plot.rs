//! Drawing helpers shared by the figures: the embedded font, an RGB canvas that plotters draws
//! into and the `image` crate encodes, colours and chart styling.
//!
//! Plotters runs at opt-level 0 in the dev profile, so large raster content (the score matrix,
//! photographs) is prepared with the `image` crate (optimised) and blitted in one copy as a
//! [`BitMapElement`]; plotters draws only axes, text and a few thousand shapes.

use std::ops::Range;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::{Error, Result};

/// The font family every text uses (DejaVu Sans, registered from the embedded file).
pub(crate) const FONT: &str = "sans-serif";

static FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded font once; plotters' `ab_glyph` text has no other source of glyphs.
pub(crate) fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok { Ok(()) } else { Err(Error::Font) }
}

/// A finished figure: PNG bytes and the image size.
pub(crate) struct Png {
    pub bytes: Vec<u8>,
    pub width: u32,
    pub height: u32,
}

/// The drawing area figures draw on.
pub(crate) type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
/// A chart with f64 axes.
pub(crate) type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Plotters' errors carry the backend's error type; figures only need the message.
pub(crate) trait Drawn<T> {
    fn drawn(self) -> Result<T>;
}

impl<T, E: std::fmt::Display> Drawn<T> for Result<T, E> {
    fn drawn(self) -> Result<T> {
        self.map_err(|e| Error::Draw(e.to_string()))
    }
}

/// Draws a `width × height` figure on white and encodes it as PNG.
pub(crate) fn render(
    width: u32,
    height: u32,
    draw: impl FnOnce(&Area<'_>) -> Result<()>,
) -> Result<Png> {
    ensure_font()?;
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        draw(&root)?;
        root.present().drawn()?;
    }
    Ok(Png {
        bytes: encode_png(&buf, width, height)?,
        width,
        height,
    })
}

fn encode_png(rgb: &[u8], width: u32, height: u32) -> Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut bytes = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut bytes,
        image::codecs::png::CompressionType::Default,
        image::codecs::png::FilterType::Adaptive,
    )
    .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
    .map_err(Error::EncodePng)?;
    Ok(bytes)
}

/// Colours: true matches and chance lines follow the thesis (black bars, red diagonals, red
/// match marks); series use a colour-blind-friendly palette (Tableau 10).
pub(crate) const INK: RGBColor = RGBColor(0, 0, 0);
pub(crate) const BAR: RGBColor = RGBColor(165, 165, 165);
pub(crate) const MATCH_RED: RGBColor = RGBColor(220, 20, 20);
pub(crate) const TRUTH_BAND: RGBColor = RGBColor(255, 208, 208);
pub(crate) const GRID: RGBColor = RGBColor(232, 232, 232);
pub(crate) const SERIES: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

/// The colour of series `i`.
pub(crate) fn series(i: usize) -> RGBColor {
    SERIES[i % SERIES.len()]
}

/// Font sizes: titles, axis descriptions, tick labels, legends.
pub(crate) const TITLE: u32 = 22;
pub(crate) const SUBTITLE: u32 = 15;
pub(crate) const DESC: u32 = 16;
pub(crate) const TICKS: u32 = 13;
pub(crate) const LEGEND: u32 = 14;

/// Splits off a header with a title (and an optional smaller second line); returns the rest.
pub(crate) fn titled<'a>(area: &Area<'a>, title: &str, subtitle: Option<&str>) -> Result<Area<'a>> {
    let h = if subtitle.is_some() { 54 } else { 34 };
    let (head, rest) = area.split_vertically(h);
    let (w, _) = head.dim_in_pixel();
    let centre = (w / 2) as i32;
    let style = (FONT, TITLE)
        .into_font()
        .color(&INK)
        .pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Top,
        ));
    head.draw(&Text::new(title.to_owned(), (centre, 8), style))
        .drawn()?;
    if let Some(sub) = subtitle {
        let style = (FONT, SUBTITLE)
            .into_font()
            .color(&RGBColor(70, 70, 70))
            .pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Center,
                plotters::style::text_anchor::VPos::Top,
            ));
        head.draw(&Text::new(sub.to_owned(), (centre, 34), style))
            .drawn()?;
    }
    Ok(rest)
}

/// Width of the y label area: room for tick labels such as `150-159` and the description.
pub(crate) const Y_LABELS: u32 = 84;

/// A chart with f64 axes over `x × y`, the label areas sized for the tick labels.
pub(crate) fn chart<'a, 'b>(
    area: &'a Area<'b>,
    x: Range<f64>,
    y: Range<f64>,
) -> Result<Chart<'a, 'b>> {
    ChartBuilder::on(area)
        .margin(12)
        .margin_left(8)
        .x_label_area_size(46)
        .y_label_area_size(Y_LABELS)
        .build_cartesian_2d(x, y)
        .drawn()
}

/// Axes with descriptions and light grid lines; `x_fmt` formats the x ticks.
pub(crate) fn axes(
    chart: &mut Chart<'_, '_>,
    x_desc: &str,
    y_desc: &str,
    x_labels: usize,
    x_fmt: &dyn Fn(&f64) -> String,
    y_fmt: &dyn Fn(&f64) -> String,
    grid: bool,
) -> Result<()> {
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(x_desc)
        .y_desc(y_desc)
        .axis_desc_style((FONT, DESC))
        .label_style((FONT, TICKS))
        .x_labels(x_labels)
        .y_labels(8)
        .x_label_formatter(x_fmt)
        .y_label_formatter(y_fmt)
        .light_line_style(TRANSPARENT)
        .bold_line_style(GRID);
    if !grid {
        mesh.disable_mesh();
    }
    mesh.draw().drawn()
}

/// A legend box at `pos`.
pub(crate) fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    pos: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(pos)
        .label_font((FONT, LEGEND))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(120, 120, 120))
        .draw()
        .drawn()
}

/// Integer tick labels (locations, frames, steps); others are left blank.
pub(crate) fn int_ticks(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-6 {
        format!("{}", v.round() as i64)
    } else {
        String::new()
    }
}

/// Tick labels for an axis from 0 (or so) to `max`: as many decimals as its tick spacing
/// (about an eighth of the range, as plotters picks 8 labels) needs, so that neighbouring labels differ.
pub(crate) fn ticks_for(max: f64) -> impl Fn(&f64) -> String {
    let step = (max.abs() / 8.0).max(1e-300);
    let decimals = (-step.log10().floor()).clamp(0.0, 12.0) as usize;
    move |v: &f64| {
        if v.abs() < step * 1e-6 {
            "0".to_owned()
        } else {
            format!("{v:.decimals$}")
        }
    }
}

/// An RGB picture scaled into `max_w × max_h` (aspect kept, never enlarged beyond 2×).
pub(crate) fn fit(img: &image::RgbImage, max_w: u32, max_h: u32) -> image::RgbImage {
    let (w, h) = (img.width().max(1), img.height().max(1));
    let s = (f64::from(max_w) / f64::from(w))
        .min(f64::from(max_h) / f64::from(h))
        .min(2.0);
    let (tw, th) = (
        ((f64::from(w) * s).round() as u32).max(1),
        ((f64::from(h) * s).round() as u32).max(1),
    );
    image::imageops::resize(img, tw, th, image::imageops::FilterType::Triangle)
}

/// Blits an RGB picture with its top-left corner at pixel `(x, y)` of `area`.
pub(crate) fn blit(area: &Area<'_>, img: image::RgbImage, x: i32, y: i32) -> Result<()> {
    let (w, h) = img.dimensions();
    let elem = BitMapElement::<(i32, i32)>::with_owned_buffer((x, y), (w, h), img.into_raw())
        .ok_or(Error::PictureBuffer)?;
    area.draw(&elem).drawn()
}
