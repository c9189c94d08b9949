//! The LA-R figures of thesis chapter 3: one query's scores over all locations (Fig. 3.4), ROC
//! curves (Fig. 3.6) and the score matrix (Fig. 3.7).

use plotters::prelude::*;

use crate::Result;
use crate::plot::{self, Drawn, Png};

/// One query's scores over every location, for Fig. 3.4.
pub(crate) struct QueryScores<'a> {
    pub title: String,
    pub subtitle: String,
    /// Score per location id (0 where the query has no row).
    pub scores: Vec<f64>,
    /// True locations, ascending.
    pub matches: Option<Vec<u32>>,
    /// What the x axis counts, e.g. "location (day_left frame)".
    pub x_desc: String,
    /// Tick label of a location id.
    pub x_label: &'a dyn Fn(u32) -> String,
    pub match_label: String,
}

/// Fig. 3.4: a bar per location, true matches black, the others grey, the best marked.
pub(crate) fn query_scores(q: &QueryScores<'_>) -> Result<Png> {
    let n = q.scores.len();
    let max = q.scores.iter().copied().fold(0.0f64, f64::max);
    let best = best_location(&q.scores);
    let width = (n as u32 * 4 + 160).clamp(900, 1400);
    plot::render(width, 520, |root| {
        let area = plot::titled(root, &q.title, Some(&q.subtitle))?;
        let top = if max > 0.0 { max * 1.1 } else { 1.0 };
        let mut chart = plot::chart(&area, -0.5..n as f64 - 0.5, 0.0..top)?;
        let fmt = |v: &f64| {
            let r = v.round();
            if (v - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < n {
                (q.x_label)(r as u32)
            } else {
                String::new()
            }
        };
        // As many tick labels as fit side by side.
        let widest = (0..n as u32)
            .map(|j| (q.x_label)(j).chars().count())
            .max()
            .unwrap_or(1);
        let fit = (width as usize - 160) / (widest * 8 + 16);
        plot::axes(
            &mut chart,
            &q.x_desc,
            "TF-IDF score",
            n.min(20).min(fit.max(2)),
            &fmt,
            &plot::ticks_for(top),
            true,
        )?;
        let half = if n > 400 { 0.5 } else { 0.4 };
        let is_match = |j: usize| {
            q.matches
                .as_ref()
                .is_some_and(|m| m.binary_search(&(j as u32)).is_ok())
        };
        let bars = |want: bool, colour: RGBColor| {
            q.scores
                .iter()
                .enumerate()
                .filter(move |&(j, &s)| s > 0.0 && is_match(j) == want)
                .map(move |(j, &s)| {
                    Rectangle::new(
                        [(j as f64 - half, 0.0), (j as f64 + half, s)],
                        colour.filled(),
                    )
                })
        };
        chart
            .draw_series(bars(false, plot::BAR))
            .drawn()?
            .label("other location")
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], plot::BAR.filled()));
        if q.matches.is_some() {
            chart
                .draw_series(bars(true, plot::INK))
                .drawn()?
                .label(q.match_label.clone())
                .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], plot::INK.filled()));
        }
        if let Some(b) = best {
            let s = q.scores.get(b).copied().unwrap_or(0.0);
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (b as f64, s + top * 0.035),
                    7,
                    plot::MATCH_RED.filled(),
                )))
                .drawn()?
                .label(format!("best: {}", (q.x_label)(b as u32)))
                .legend(|(x, y)| TriangleMarker::new((x + 7, y), 6, plot::MATCH_RED.filled()));
        }
        plot::legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}

/// The highest-scoring location (ties: lowest id, as the scores' rank), if any score is > 0.
pub(crate) fn best_location(scores: &[f64]) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (j, &s) in scores.iter().enumerate() {
        if s > 0.0 && best.is_none_or(|(_, b)| s > b) {
            best = Some((j, s));
        }
    }
    best.map(|(j, _)| j)
}

/// One ROC curve of Fig. 3.6.
pub(crate) struct RocCurve {
    pub name: String,
    pub auc: Option<f64>,
    /// (false positive rate, true positive rate) from (0, 0) to (1, 1).
    pub points: Vec<(f64, f64)>,
}

/// Fig. 3.6: ROC curves with their AUC in the legend and the chance diagonal in red.
pub(crate) fn roc(title: &str, subtitle: &str, curves: &[RocCurve]) -> Result<Png> {
    plot::render(720, 680, |root| {
        let area = plot::titled(root, title, Some(subtitle))?;
        let mut chart = plot::chart(&area, 0.0..1.0, 0.0..1.0)?;
        plot::axes(
            &mut chart,
            "false positive rate",
            "true positive rate",
            6,
            &|v| format!("{v:.1}"),
            &|v| format!("{v:.1}"),
            true,
        )?;
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, 0.0), (1.0, 1.0)],
                8,
                6,
                plot::MATCH_RED.stroke_width(2),
            ))
            .drawn()?
            .label("chance (AUC 0.5)")
            .legend(|(x, y)| {
                PathElement::new([(x, y), (x + 20, y)], plot::MATCH_RED.stroke_width(2))
            });
        for (i, c) in curves.iter().enumerate() {
            let colour = plot::series(i);
            let label = match c.auc {
                Some(a) => format!("{} (AUC {a:.3})", c.name),
                None => format!("{} (AUC undefined)", c.name),
            };
            chart
                .draw_series(LineSeries::new(
                    c.points.iter().copied(),
                    colour.stroke_width(3),
                ))
                .drawn()?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(3))
                });
        }
        plot::legend(&mut chart, SeriesLabelPosition::LowerRight)
    })
}

/// Cells above which the score matrix is not drawn (a 5000 × 5000 map).
pub(crate) const MAX_MATRIX_CELLS: usize = 25_000_000;

/// The score matrix of Fig. 3.7.
pub(crate) struct ScoreMatrix<'a> {
    pub title: String,
    pub subtitle: String,
    pub queries: usize,
    pub locations: usize,
    /// Query-major scores, `queries × locations`.
    pub scores: Vec<f32>,
    /// True locations per query, ascending (absent: not marked).
    pub matches: Option<Vec<Vec<u32>>>,
    pub x_desc: String,
    pub y_desc: String,
    pub x_label: &'a dyn Fn(u32) -> String,
    pub y_label: &'a dyn Fn(u32) -> String,
}

/// Fig. 3.7: queries left to right, locations bottom to top, darker = higher score (each query
/// scaled to its own best), true matches marked in red. The grey image is built with the
/// `image` crate and blitted; plotters draws the axes and the marks.
pub(crate) fn score_matrix(m: &ScoreMatrix<'_>) -> Result<Png> {
    let (q, n) = (m.queries.max(1), m.locations.max(1));
    // About 640 px on the long side, whole pixels per cell when the matrix is small.
    let long = q.max(n) as f64;
    let scale = if long <= 640.0 {
        (640.0 / long).floor().min(40.0)
    } else {
        640.0 / long
    };
    let (pw, ph) = (
        ((q as f64 * scale).round() as u32).max(1),
        ((n as f64 * scale).round() as u32).max(1),
    );
    // Header, margins and label areas as `plot::titled` and `plot::chart` lay them out, so that
    // the plotting area is (about) pw × ph.
    let (left, right, top, bottom) = (plot::Y_LABELS + 8, 12, 54 + 12, 46 + 12);
    // Wide enough for the title lines; the chart stays pw × ph, centred.
    let need = pw + left + right;
    let width = need.max(900);
    let pad = width - need;
    plot::render(width, ph + top + bottom, |root| {
        let area = plot::titled(root, &m.title, Some(&m.subtitle))?;
        let area = area.margin(0, 0, pad / 2, pad - pad / 2);
        let mut chart = plot::chart(&area, -0.5..q as f64 - 0.5, -0.5..n as f64 - 0.5)?;
        let fx = |v: &f64| tick(*v, q, m.x_label);
        let fy = |v: &f64| tick(*v, n, m.y_label);
        plot::axes(&mut chart, &m.x_desc, &m.y_desc, q.min(10), &fx, &fy, false)?;
        let pixels = chart.plotting_area().strip_coord_spec();
        let (aw, ah) = pixels.dim_in_pixel();
        let grey = grey_image(m, q, n);
        let filter = if scale >= 1.0 {
            image::imageops::FilterType::Nearest
        } else {
            image::imageops::FilterType::Triangle
        };
        plot::blit(
            &pixels,
            image::imageops::resize(&grey, aw, ah, filter),
            0,
            0,
        )?;
        if let Some(matches) = &m.matches {
            let cell_px = f64::from(aw) / q as f64;
            let red = plot::MATCH_RED.stroke_width(if cell_px >= 8.0 {
                3
            } else if cell_px >= 3.0 {
                2
            } else {
                1
            });
            for (x, locs) in matches.iter().enumerate() {
                let (x0, x1) = (x as f64 - 0.5, x as f64 + 0.5);
                for (a, b) in runs_of(locs) {
                    let (y0, y1) = (f64::from(a) - 0.5, f64::from(b) + 0.5);
                    if cell_px >= 8.0 {
                        chart
                            .draw_series(std::iter::once(Rectangle::new([(x0, y0), (x1, y1)], red)))
                            .drawn()?;
                    } else {
                        // Cells too small to outline: the run's lower and upper edges, which
                        // join column to column into the two borders of the true band.
                        chart
                            .draw_series([
                                PathElement::new([(x0, y0), (x1, y0)], red),
                                PathElement::new([(x0, y1), (x1, y1)], red),
                            ])
                            .drawn()?;
                    }
                }
            }
        }
        Ok(())
    })
}

fn tick(v: f64, len: usize, label: &dyn Fn(u32) -> String) -> String {
    let r = v.round();
    if (v - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < len {
        label(r as u32)
    } else {
        String::new()
    }
}

/// The matrix as a grey image (one pixel per cell): white = 0, black = the query's best score.
fn grey_image(m: &ScoreMatrix<'_>, q: usize, n: usize) -> image::RgbImage {
    let mut img = image::RgbImage::from_pixel(q as u32, n as u32, image::Rgb([255, 255, 255]));
    for (x, col) in m.scores.chunks(m.locations.max(1)).enumerate().take(q) {
        let max = col.iter().copied().fold(0.0f32, f32::max);
        if max <= 0.0 {
            continue;
        }
        for (j, &s) in col.iter().enumerate().take(n) {
            let g = (255.0 - 255.0 * (s / max).clamp(0.0, 1.0)).round() as u8;
            img.put_pixel(x as u32, (n - 1 - j) as u32, image::Rgb([g, g, g]));
        }
    }
    img
}

/// Maximal runs of consecutive ids, as (first, last).
pub(crate) fn runs_of(ids: &[u32]) -> Vec<(u32, u32)> {
    let mut out: Vec<(u32, u32)> = Vec::new();
    for &i in ids {
        match out.last_mut() {
            Some(last) if last.1 + 1 == i => last.1 = i,
            _ => out.push((i, i)),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_join_consecutive_ids() {
        assert_eq!(runs_of(&[1, 2, 3, 7, 9, 10]), vec![(1, 3), (7, 7), (9, 10)]);
        assert!(runs_of(&[]).is_empty());
    }

    #[test]
    fn best_location_breaks_ties_by_id_and_ignores_zeros() {
        assert_eq!(best_location(&[0.0, 0.5, 0.5, 0.1]), Some(1));
        assert_eq!(best_location(&[0.0, 0.0]), None);
    }
}
