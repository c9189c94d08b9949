//! The LA-RC figures of thesis chapter 4: posterior histograms of one run with the matched
//! images (Figs. 4.3–4.5), positional entropy per step (Figs. 4.6, 4.7), the maxima maps
//! (Fig. 4.8), entropy box plots (Fig. 4.9) and misses per step (Fig. 4.12).

use larc_hmm::{ForwardFilter, QuerySequence, Summary};
use larc_metrics::route::StepStats;
use larc_schemas::location_index::LocationCatalog;
use plotters::prelude::*;

use crate::plot::{self, Drawn, Png};
use crate::{Error, Result};

/// The belief after one step of a filter run.
pub(crate) struct Step {
    /// 1-based.
    pub step: u32,
    /// Query frame observed.
    pub query: u32,
    pub posterior: Vec<f64>,
    pub summary: Summary,
}

/// Runs the forward filter (thesis eq. 4.1) from the uniform belief over query frames
/// `start..start + steps` (fewer at the end of the traversal), keeping every full posterior.
pub(crate) fn run_filter(
    seq: &QuerySequence,
    catalog: &LocationCatalog,
    params: &larc_hmm::Params,
    start: u32,
    steps: u32,
) -> Result<Vec<Step>> {
    let mut f = ForwardFilter::new(catalog, params).map_err(Error::FilterSetup)?;
    let end = (start as usize + steps as usize).min(seq.len());
    let mut out = Vec::new();
    for t in start as usize..end {
        f.step(seq.frame(t)).map_err(|source| Error::FilterStep {
            traversal: seq.traversal.clone(),
            frame: t,
            source,
        })?;
        out.push(Step {
            step: (t - start as usize + 1) as u32,
            query: t as u32,
            posterior: f.posterior().to_vec(),
            summary: larc_hmm::summary(&f, params),
        });
    }
    Ok(out)
}

/// A picture with its label, for the right-hand side of Fig. 4.3.
pub(crate) struct Picture {
    pub label: String,
    pub image: image::RgbImage,
}

/// Figs. 4.3–4.5: the posterior after each of the first steps, and the query and matched images.
pub(crate) struct Convergence<'a> {
    pub title: String,
    pub subtitle: String,
    pub steps: &'a [Step],
    /// True locations at each step (absent: not marked).
    pub truth: Option<Vec<Vec<u32>>>,
    pub x_desc: String,
    pub x_label: &'a dyn Fn(u32) -> String,
    pub pictures: Vec<Picture>,
}

pub(crate) fn convergence(c: &Convergence<'_>) -> Result<Png> {
    let with_pictures = !c.pictures.is_empty();
    let width = if with_pictures { 1500 } else { 1000 };
    let panel_h = 235;
    let height = 54 + panel_h * c.steps.len().max(1) as u32;
    plot::render(width, height, |root| {
        let area = plot::titled(root, &c.title, Some(&c.subtitle))?;
        let (left, right) = if with_pictures {
            let (l, r) = area.split_horizontally(1000);
            (l, Some(r))
        } else {
            (area.clone(), None)
        };
        let panels = left.split_evenly((c.steps.len().max(1), 1));
        for (i, (panel, s)) in panels.iter().zip(c.steps).enumerate() {
            let n = s.posterior.len();
            let max = s.posterior.iter().copied().fold(0.0f64, f64::max);
            let span = (c.x_label)(s.summary.argmax);
            let head = format!(
                "t = {}: query frame {}, argmax {span} (p = {:.3}), H = {:.2} bits",
                s.step, s.query, s.summary.probability, s.summary.entropy
            );
            let inner = panel_title(panel, &head)?;
            let mut chart =
                plot::chart(&inner, -0.5..n as f64 - 0.5, 0.0..(max * 1.12).max(1e-12))?;
            let fmt = |v: &f64| {
                let r = v.round();
                if (v - r).abs() < 1e-6 && r >= 0.0 && (r as usize) < n {
                    (c.x_label)(r as u32)
                } else {
                    String::new()
                }
            };
            let last = i + 1 == c.steps.len();
            plot::axes(
                &mut chart,
                if last { &c.x_desc } else { "" },
                "P(L | O_t)",
                n.min(20),
                &fmt,
                &plot::ticks_for(max * 1.12),
                true,
            )?;
            if let Some(truth) = c.truth.as_ref().and_then(|t| t.get(i)) {
                let top = max * 1.12;
                chart
                    .draw_series(truth.iter().map(|&j| {
                        Rectangle::new(
                            [(f64::from(j) - 0.5, 0.0), (f64::from(j) + 0.5, top)],
                            plot::TRUTH_BAND.filled(),
                        )
                    }))
                    .drawn()?
                    .label("true locations")
                    .legend(|(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 14, y + 5)], plot::TRUTH_BAND.filled())
                    });
            }
            let half = if n > 400 { 0.5 } else { 0.4 };
            // Bars too small to see are not drawn (a thousand-location map is mostly such).
            let floor = max * 1e-3;
            chart
                .draw_series(
                    s.posterior
                        .iter()
                        .enumerate()
                        .filter(|(_, p)| **p > floor)
                        .map(|(j, &p)| {
                            Rectangle::new(
                                [(j as f64 - half, 0.0), (j as f64 + half, p)],
                                plot::series(0).filled(),
                            )
                        }),
                )
                .drawn()?
                .label("P(L | O_t)")
                .legend(|(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], plot::series(0).filled())
                });
            if i == 0 {
                plot::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
            }
        }
        if let Some(right) = right {
            let (w, h) = right.dim_in_pixel();
            let slot = h / c.pictures.len().max(1) as u32;
            for (i, p) in c.pictures.iter().enumerate() {
                let y0 = (i as u32 * slot) as i32;
                let img = plot::fit(&p.image, w.saturating_sub(30), slot.saturating_sub(60));
                let x = ((w - img.width()) / 2) as i32;
                right
                    .draw(&Text::new(
                        p.label.clone(),
                        (x, y0 + 16),
                        (plot::FONT, plot::DESC).into_font().color(&plot::INK),
                    ))
                    .drawn()?;
                plot::blit(&right, img, x, y0 + 42)?;
            }
        }
        Ok(())
    })
}

/// A small heading over a panel; returns the rest of the panel.
fn panel_title<'a>(area: &plot::Area<'a>, text: &str) -> Result<plot::Area<'a>> {
    let (head, rest) = area.split_vertically(24);
    head.draw(&Text::new(
        text.to_owned(),
        (plot::Y_LABELS as i32 + 8, 4),
        (plot::FONT, plot::DESC).into_font().color(&plot::INK),
    ))
    .drawn()?;
    Ok(rest)
}

/// Marker shapes of Fig. 4.7 (the thesis: triangles, circles, squares).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Marker {
    Triangle,
    Circle,
    Square,
}

/// One line of an entropy-per-step figure.
pub(crate) struct EntropyLine {
    pub name: String,
    pub marker: Marker,
    /// (step, entropy in bits).
    pub points: Vec<(u32, f64)>,
    pub dashed: bool,
}

/// Figs. 4.6 and 4.7: positional entropy (bits) against the step, with the uniform belief's
/// entropy (log₂ N) as the ceiling.
pub(crate) fn entropy_lines(
    title: &str,
    subtitle: &str,
    lines: &[EntropyLine],
    uniform: f64,
    legend_at: SeriesLabelPosition,
) -> Result<Png> {
    let steps = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(2);
    plot::render(900, 600, |root| {
        let area = plot::titled(root, title, Some(subtitle))?;
        // From just below the lowest value: the differences between lines are what matters.
        let low = lines
            .iter()
            .flat_map(|l| l.points.iter().map(|p| p.1))
            .fold(uniform, f64::min);
        let bottom = (low - 0.1 * (uniform - low).max(0.5)).floor().max(0.0);
        let mut chart = plot::chart(
            &area,
            0.5..f64::from(steps) + 0.5,
            bottom..uniform + 0.05 * (uniform - bottom).max(0.2),
        )?;
        plot::axes(
            &mut chart,
            "time step t",
            "positional entropy H (bits)",
            steps as usize,
            &plot::int_ticks,
            &plot::ticks_for(uniform - bottom),
            true,
        )?;
        let grey = RGBColor(110, 110, 110);
        chart
            .draw_series(DashedLineSeries::new(
                [(0.5, uniform), (f64::from(steps) + 0.5, uniform)],
                6,
                5,
                grey.stroke_width(1),
            ))
            .drawn()?
            .label(format!("uniform belief, log2 N = {uniform:.2}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], grey.stroke_width(1)));
        for (i, l) in lines.iter().enumerate() {
            let colour = plot::series(i);
            let pts: Vec<(f64, f64)> = l.points.iter().map(|&(s, h)| (f64::from(s), h)).collect();
            if l.dashed {
                chart
                    .draw_series(DashedLineSeries::new(
                        pts.clone(),
                        8,
                        5,
                        colour.stroke_width(2),
                    ))
                    .drawn()?;
            } else {
                chart
                    .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                    .drawn()?;
            }
            let line = colour.stroke_width(2);
            // One arm per marker shape: plotters' shapes are distinct types.
            macro_rules! markers {
                ($at:ident => $shape:expr) => {{
                    chart
                        .draw_series(pts.iter().map(|&$at| $shape))
                        .drawn()?
                        .label(l.name.clone())
                        .legend(move |(x, y)| {
                            let $at = (11, 0);
                            EmptyElement::at((x, y))
                                + PathElement::new([(0, 0), (22, 0)], line)
                                + $shape
                        });
                }};
            }
            match l.marker {
                Marker::Triangle => markers!(p => TriangleMarker::new(p, 7, colour.filled())),
                Marker::Circle => markers!(p => Circle::new(p, 5, colour.filled())),
                Marker::Square => {
                    markers!(p => EmptyElement::at(p) + Rectangle::new([(-5, -5), (5, 5)], colour.filled()))
                }
            }
        }
        plot::legend(&mut chart, legend_at)
    })
}

/// One panel of the maxima map (Fig. 4.8): the argmax of every multistart run after `step`.
pub(crate) struct MaximaPanel {
    pub step: u32,
    /// (start frame, argmax location).
    pub points: Vec<(u32, u32)>,
    /// True locations of the frame observed at this step, per start (absent: not marked).
    pub truth: Option<Vec<(u32, Vec<u32>)>>,
    /// Share of runs whose argmax is a true location, from the metrics.
    pub accuracy: Option<f64>,
}

/// Fig. 4.8: query start on x, argmax location on y, one black dot per run; the true
/// locations as a light red band.
pub(crate) fn maxima(
    title: &str,
    subtitle: &str,
    panels: &[MaximaPanel],
    starts: u32,
    locations: u32,
    y_desc: &str,
) -> Result<Png> {
    let cols = panels.len().max(1);
    plot::render(520 * cols as u32, 600, |root| {
        let area = plot::titled(root, title, Some(subtitle))?;
        for (panel, p) in area.split_evenly((1, cols)).iter().zip(panels) {
            let head = match p.accuracy {
                Some(a) => format!(
                    "t = {}: {:.1} % of {} runs correct",
                    p.step,
                    100.0 * a,
                    p.points.len()
                ),
                None => format!("t = {}: {} runs", p.step, p.points.len()),
            };
            let inner = panel_title(panel, &head)?;
            let mut chart = plot::chart(
                &inner,
                -0.5..f64::from(starts) - 0.5,
                -0.5..f64::from(locations) - 0.5,
            )?;
            plot::axes(
                &mut chart,
                "query start frame",
                y_desc,
                6,
                &plot::int_ticks,
                &plot::int_ticks,
                true,
            )?;
            if let Some(truth) = &p.truth {
                chart
                    .draw_series(truth.iter().flat_map(|(s, locs)| {
                        crate::retrieval::runs_of(locs)
                            .into_iter()
                            .map(move |(a, b)| {
                                Rectangle::new(
                                    [
                                        (f64::from(*s) - 0.5, f64::from(a) - 0.5),
                                        (f64::from(*s) + 0.5, f64::from(b) + 0.5),
                                    ],
                                    plot::TRUTH_BAND.filled(),
                                )
                            })
                    }))
                    .drawn()?
                    .label("true locations")
                    .legend(|(x, y)| {
                        Rectangle::new([(x, y - 5), (x + 14, y + 5)], plot::TRUTH_BAND.filled())
                    });
            }
            chart
                .draw_series(p.points.iter().map(|&(s, l)| {
                    Circle::new((f64::from(s), f64::from(l)), 2, plot::INK.filled())
                }))
                .drawn()?
                .label("argmax of P(L | O_t)")
                .legend(|(x, y)| Circle::new((x + 7, y), 3, plot::INK.filled()));
            plot::legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        Ok(())
    })
}

/// Fig. 4.9: per step, the box of the positional entropy over all runs: quartiles, median,
/// Tukey whiskers and outliers (circles), one panel per query traversal.
pub(crate) fn entropy_boxes(
    title: &str,
    subtitle: &str,
    panels: &[(String, Vec<StepStats>)],
) -> Result<Png> {
    let cols = panels.len().max(1);
    let top = panels
        .iter()
        .flat_map(|(_, s)| s.iter().map(|s| s.entropy.max))
        .fold(0.0f64, f64::max)
        .max(1e-6);
    plot::render((720 * cols as u32).min(2160), 600, |root| {
        let area = plot::titled(root, title, Some(subtitle))?;
        for (panel, (name, steps)) in area.split_evenly((1, cols)).iter().zip(panels) {
            let inner = panel_title(panel, &format!("queries: {name}"))?;
            let last = steps.iter().map(|s| s.step).max().unwrap_or(1);
            let mut chart = plot::chart(&inner, 0.4..f64::from(last) + 0.6, 0.0..top * 1.08)?;
            plot::axes(
                &mut chart,
                "time step t",
                "positional entropy H (bits)",
                last as usize,
                &plot::int_ticks,
                &plot::ticks_for(top * 1.08),
                true,
            )?;
            let fill = plot::series(0).mix(0.35);
            let edge = plot::series(0).stroke_width(2);
            let w = 0.3;
            for s in steps {
                let x = f64::from(s.step);
                let e = &s.entropy;
                chart
                    .draw_series([
                        PathElement::new(
                            [(x, e.whisker_low), (x, e.q1)],
                            plot::INK.stroke_width(1),
                        ),
                        PathElement::new(
                            [(x, e.q3), (x, e.whisker_high)],
                            plot::INK.stroke_width(1),
                        ),
                        PathElement::new(
                            [(x - w / 2.0, e.whisker_low), (x + w / 2.0, e.whisker_low)],
                            plot::INK.stroke_width(1),
                        ),
                        PathElement::new(
                            [(x - w / 2.0, e.whisker_high), (x + w / 2.0, e.whisker_high)],
                            plot::INK.stroke_width(1),
                        ),
                    ])
                    .drawn()?;
                chart
                    .draw_series([
                        Rectangle::new([(x - w, e.q1), (x + w, e.q3)], fill.filled()),
                        Rectangle::new([(x - w, e.q1), (x + w, e.q3)], edge),
                    ])
                    .drawn()?;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        [(x - w, e.median), (x + w, e.median)],
                        plot::MATCH_RED.stroke_width(3),
                    )))
                    .drawn()?;
                chart
                    .draw_series(
                        e.outliers
                            .iter()
                            .map(|&o| Circle::new((x, o), 3, plot::INK.stroke_width(1))),
                    )
                    .drawn()?;
            }
            // Legend entries only (drawn outside the data range).
            chart
                .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
                .drawn()?
                .label("25th–75th percentile")
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], fill.filled()));
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
                .drawn()?
                .label("median")
                .legend(|(x, y)| {
                    PathElement::new([(x, y), (x + 14, y)], plot::MATCH_RED.stroke_width(3))
                });
            chart
                .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                .drawn()?
                .label("beyond 1.5 IQR")
                .legend(|(x, y)| Circle::new((x + 7, y), 3, plot::INK.stroke_width(1)));
            plot::legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
        }
        Ok(())
    })
}

/// One query traversal's lines of Fig. 4.12.
pub(crate) struct MissLines {
    pub name: String,
    /// (step, share of estimates outside the query's own reference traversal).
    pub misses: Vec<(u32, f64)>,
    /// (step, share of estimates that are not a true location).
    pub wrong: Vec<(u32, f64)>,
}

/// Fig. 4.12: the fraction of misses per step (and, dashed, of wrong estimates).
pub(crate) fn misses(title: &str, subtitle: &str, lines: &[MissLines]) -> Result<Png> {
    let last = lines
        .iter()
        .flat_map(|l| l.misses.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(2);
    plot::render(900, 600, |root| {
        let area = plot::titled(root, title, Some(subtitle))?;
        // Room above 1 for the legend: fractions never go there.
        let top = 1.0 + (0.08 * 2.0 * lines.len() as f64).max(0.16);
        let mut chart = plot::chart(&area, 0.5..f64::from(last) + 0.5, 0.0..top)?;
        plot::axes(
            &mut chart,
            "time step t",
            "fraction of runs",
            last as usize,
            &plot::int_ticks,
            &|v| {
                if *v <= 1.0 + 1e-9 {
                    format!("{v:.1}")
                } else {
                    String::new()
                }
            },
            true,
        )?;
        for (i, l) in lines.iter().enumerate() {
            let colour = plot::series(i);
            let miss: Vec<(f64, f64)> = l.misses.iter().map(|&(s, v)| (f64::from(s), v)).collect();
            let wrong: Vec<(f64, f64)> = l.wrong.iter().map(|&(s, v)| (f64::from(s), v)).collect();
            chart
                .draw_series(LineSeries::new(miss.clone(), colour.stroke_width(3)))
                .drawn()?
                .label(format!(
                    "{}: misses (outside its reference traversal)",
                    l.name
                ))
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new([(0, 0), (22, 0)], colour.stroke_width(3))
                        + Circle::new((11, 0), 5, colour.filled())
                });
            chart
                .draw_series(miss.iter().map(|&p| Circle::new(p, 5, colour.filled())))
                .drawn()?;
            chart
                .draw_series(DashedLineSeries::new(
                    wrong.clone(),
                    8,
                    5,
                    colour.stroke_width(2),
                ))
                .drawn()?
                .label(format!("{}: wrong (not a true location), dashed", l.name))
                .legend(move |(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new([(0, 0), (22, 0)], colour.stroke_width(1))
                        + Rectangle::new([(7, -4), (15, 4)], colour.filled())
                });
            chart
                .draw_series(wrong.iter().map(|&p| {
                    EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], colour.filled())
                }))
                .drawn()?;
        }
        plot::legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}
