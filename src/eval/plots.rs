//! SVG plots of a result table (plotters): success with 95 % intervals, the sub-goal rubric as
//! a matrix, and K_eff per row.

use std::path::Path;

use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::eval::report::{Row, Table};

fn perr<E: std::error::Error + Send + Sync>(path: &Path) -> impl Fn(DrawingAreaErrorKind<E>) -> Error + '_ {
    move |e| Error::Runtime(format!("{}: plotting failed: {e}", path.display()))
}

fn label(r: &Row) -> String {
    if r.variant == "gated" { format!("{} {}", r.task, r.label()) } else { format!("{} {} ({})", r.task, r.label(), r.variant) }
}

fn split_colour(r: &Row) -> RGBColor {
    match (r.split.name(), r.variant.as_str()) {
        (_, v) if v != "gated" => RGBColor(150, 150, 150),
        ("seen", _) => RGBColor(46, 110, 180),
        ("unseen", _) => RGBColor(230, 140, 40),
        _ => RGBColor(90, 160, 90),
    }
}

fn bars(path: &Path, t: &Table, title: &str, y_desc: &str, y_max: f64, value: &dyn Fn(&Row) -> f64, whisker: Option<&dyn Fn(&Row) -> (f64, f64)>) -> Result<()> {
    let n = t.rows.len().max(1);
    let root = SVGBackend::new(path, ((60 * n as u32).max(480), 420)).into_drawing_area();
    root.fill(&WHITE).map_err(perr(path))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(110)
        .y_label_area_size(50)
        .build_cartesian_2d((0..n).into_segmented(), 0f64..y_max)
        .map_err(perr(path))?;
    let labels: Vec<String> = t.rows.iter().map(label).collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .y_desc(y_desc)
        .x_labels(n)
        .x_label_style(("sans-serif", 11).into_font().transform(FontTransform::Rotate90))
        .x_label_formatter(&|v| match v {
            SegmentValue::CenterOf(i) => labels.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        })
        .draw()
        .map_err(perr(path))?;
    chart
        .draw_series(t.rows.iter().enumerate().map(|(i, r)| {
            let mut b = Rectangle::new([(SegmentValue::Exact(i), 0.0), (SegmentValue::Exact(i + 1), value(r))], split_colour(r).filled());
            b.set_margin(0, 0, 6, 6);
            b
        }))
        .map_err(perr(path))?;
    if let Some(w) = whisker {
        chart
            .draw_series(t.rows.iter().enumerate().map(|(i, r)| {
                let (lo, hi) = w(r);
                PathElement::new(vec![(SegmentValue::CenterOf(i), lo), (SegmentValue::CenterOf(i), hi)], BLACK.stroke_width(2))
            }))
            .map_err(perr(path))?;
    }
    root.present().map_err(perr(path))
}

/// Success per task (groups), one bar per policy and split (legend), with 95 % intervals.
pub fn success(path: &Path, t: &Table) -> Result<()> {
    let (mut groups, mut series): (Vec<String>, Vec<String>) = (Vec::new(), Vec::new());
    let mut bars = Vec::new();
    for r in &t.rows {
        let name = if r.variant == "gated" { r.label() } else { format!("{} ({})", r.label(), r.variant) };
        let g = index_of(&mut groups, &r.task);
        let s = index_of(&mut series, &name);
        bars.push(Bar { group: g, series: s, value: r.rate, ci: Some(r.ci95) });
    }
    grouped_bars(path, &format!("{}: success rate (95% Wilson interval)", t.suite), "success", &groups, &series, &[(String::new(), bars)])
}

/// The position of `name` in `list`, appended when new.
pub fn index_of(list: &mut Vec<String>, name: &str) -> usize {
    list.iter().position(|x| x == name).unwrap_or_else(|| {
        list.push(name.to_string());
        list.len() - 1
    })
}

pub fn k_eff(path: &Path, t: &Table) -> Result<()> {
    let max = t.rows.iter().map(|r| r.k_eff_mean).fold(1.0, f64::max) * 1.1;
    bars(path, t, &format!("{}: effective keypoints K_eff = 1 / sum w^2", t.suite), "K_eff", max, &|r| r.k_eff_mean, None)
}

/// Rows × sub-goals, each cell shaded by the share of episodes reaching it.
pub fn rubric(path: &Path, t: &Table) -> Result<()> {
    let cols = t.rows.iter().map(|r| r.subgoal_names.len()).max().unwrap_or(1).max(1);
    let (cw, ch, left, top) = (110i32, 26i32, 220i32, 40i32);
    let h = top + ch * t.rows.len().max(1) as i32 + 10;
    let root = SVGBackend::new(path, ((left + cw * cols as i32 + 10) as u32, h as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(perr(path))?;
    let font = ("sans-serif", 13).into_font();
    root.draw(&Text::new(format!("{}: sub-goals reached", t.suite), (10, 10), font.clone())).map_err(perr(path))?;
    for (i, r) in t.rows.iter().enumerate() {
        let y = top + ch * i as i32;
        root.draw(&Text::new(label(r), (10, y + 7), font.clone())).map_err(perr(path))?;
        for (j, (name, &v)) in r.subgoal_names.iter().zip(&r.subgoal_rates).enumerate() {
            let x = left + cw * j as i32;
            let shade = (255.0 - 180.0 * v) as u8;
            root.draw(&Rectangle::new([(x, y), (x + cw - 2, y + ch - 2)], RGBColor(shade, shade, 255).filled())).map_err(perr(path))?;
            let colour = if v > 0.6 { WHITE } else { BLACK };
            root.draw(&Text::new(format!("{name} {:.0}%", 100.0 * v), (x + 4, y + 7), font.clone().color(&colour))).map_err(perr(path))?;
        }
    }
    root.present().map_err(perr(path))
}

/// Training and validation loss against the step (log scale), the kept check marked: written
/// beside each checkpoint as `<stem>.losses.svg`.
pub fn losses(path: &Path, title: &str, s: &crate::policy::train::TrainSummary) -> Result<()> {
    let all = s.losses.iter().chain(&s.val_losses).map(|l| l.1).filter(|v| v.is_finite() && *v > 0.0);
    let (lo, hi) = all.fold((f32::INFINITY, 0.0f32), |(a, b), v| (a.min(v), b.max(v)));
    if !(lo.is_finite() && hi > 0.0) {
        return Ok(());
    }
    let root = SVGBackend::new(path, (640, 400)).into_drawing_area();
    root.fill(&WHITE).map_err(perr(path))?;
    let steps = s.steps.max(s.losses.last().map_or(1, |l| l.0 + 1));
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0..steps, ((lo * 0.8) as f64..(hi * 1.2) as f64).log_scale())
        .map_err(perr(path))?;
    chart.configure_mesh().x_desc("AdamW step").y_desc("loss").draw().map_err(perr(path))?;
    let blue = RGBColor(46, 110, 180);
    let orange = RGBColor(230, 140, 40);
    chart.draw_series(LineSeries::new(s.losses.iter().map(|l| (l.0, l.1 as f64)), &blue)).map_err(perr(path))?.label("training (augmented batch)").legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], blue));
    chart.draw_series(LineSeries::new(s.val_losses.iter().map(|l| (l.0, l.1 as f64)), orange.stroke_width(2))).map_err(perr(path))?.label("validation demos").legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], orange));
    if let Some(v) = s.val_losses.iter().find(|v| v.0 == s.selected_step) {
        chart.draw_series(std::iter::once(Circle::new((v.0, v.1 as f64), 5, orange.filled()))).map_err(perr(path))?.label("kept").legend(move |(x, y)| Circle::new((x + 8, y), 4, orange.filled()));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(perr(path))?;
    root.present().map_err(perr(path))
}

/// One bar of a grouped chart: group (x position), series (colour, legend), value and an
/// optional interval.
#[derive(Debug, Clone)]
pub struct Bar {
    pub group: usize,
    pub series: usize,
    pub value: f64,
    pub ci: Option<(f64, f64)>,
}

const PALETTE: [RGBColor; 10] = [
    RGBColor(46, 110, 180),
    RGBColor(230, 140, 40),
    RGBColor(90, 160, 90),
    RGBColor(200, 70, 70),
    RGBColor(140, 100, 190),
    RGBColor(140, 90, 70),
    RGBColor(220, 120, 180),
    RGBColor(120, 120, 120),
    RGBColor(180, 180, 50),
    RGBColor(40, 180, 190),
];

/// The colour of series `i` (ten colours, then lighter repeats).
pub fn colour(i: usize) -> RGBColor {
    let c = PALETTE[i % PALETTE.len()];
    let lift = |v: u8| if i < PALETTE.len() { v } else { v + (255 - v) / 2 };
    RGBColor(lift(c.0), lift(c.1), lift(c.2))
}

/// Bars grouped by `groups` (tasks, on the x axis, named under each group), one colour per
/// `series` (arms, variants or splits, named in the legend), one panel per `(title, bars)`,
/// stacked: dozens of bars stay readable where one row of rotated labels was not.
pub fn grouped_bars(path: &Path, title: &str, y_desc: &str, groups: &[String], series: &[String], panels: &[(String, Vec<Bar>)]) -> Result<()> {
    let (ng, ns) = (groups.len().max(1), series.len().max(1));
    let width = (ng as u32 * (ns as u32 * 14 + 30) + 260).max(640);
    let panel_h = 300u32;
    let root = SVGBackend::new(path, (width, 40 + panel_h * panels.len().max(1) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(perr(path))?;
    let (head, body) = root.split_vertically(40);
    head.draw(&Text::new(title.to_string(), (12, 12), ("sans-serif", 18).into_font())).map_err(perr(path))?;
    let areas = body.split_evenly((panels.len().max(1), 1));
    let centres: Vec<f64> = (0..ng).map(|g| g as f64 + 0.5).collect();
    for (area, (ptitle, bars)) in areas.iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(ptitle, ("sans-serif", 14))
            .margin(8)
            .margin_right(195)
            .x_label_area_size(28)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..ng as f64, 0f64..1.05)
            .map_err(perr(path))?;
        chart.configure_mesh().disable_x_mesh().x_labels(0).y_desc(y_desc).draw().map_err(perr(path))?;
        // Group names under each group's centre, placed in pixels (the axis has no such ticks).
        for (g, name) in groups.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(centres[g], 0.0));
            root.draw(&Text::new(name.clone(), (px - 4 * name.len() as i32, py + 6), ("sans-serif", 13).into_font())).map_err(perr(path))?;
        }
        let slot = 0.8 / ns as f64;
        let x0 = |b: &Bar| b.group as f64 + 0.1 + slot * b.series as f64;
        for s in 0..series.len() {
            let c = colour(s);
            let mine: Vec<&Bar> = bars.iter().filter(|b| b.series == s).collect();
            chart.draw_series(mine.iter().map(|b| Rectangle::new([(x0(b) + 0.1 * slot, 0.0), (x0(b) + 0.9 * slot, b.value)], c.filled()))).map_err(perr(path))?;
            chart
                .draw_series(mine.iter().filter_map(|b| b.ci.map(|(lo, hi)| PathElement::new(vec![(x0(b) + 0.5 * slot, lo), (x0(b) + 0.5 * slot, hi)], BLACK.stroke_width(1)))))
                .map_err(perr(path))?;
        }
    }
    // One legend for every panel, in the right margin (drawn on the root: a chart's own
    // legend is clipped to its plotting area).
    let x = width as i32 - 185;
    for (s, name) in series.iter().enumerate() {
        let y = 60 + 18 * s as i32;
        root.draw(&Rectangle::new([(x, y), (x + 12, y + 12)], colour(s).filled())).map_err(perr(path))?;
        root.draw(&Text::new(name.clone(), (x + 18, y), ("sans-serif", 12).into_font())).map_err(perr(path))?;
    }
    root.present().map_err(perr(path))
}

/// A named line of `(x, y, (low, high))` points.
pub type Line = (String, Vec<(f64, f64, (f64, f64))>);

/// One line per series against a numeric axis (K, demonstrations), points with whiskers.
pub fn curve(path: &Path, title: &str, x_desc: &str, y_desc: &str, lines: &[Line]) -> Result<()> {
    let xs = lines.iter().flat_map(|l| l.1.iter().map(|p| p.0));
    let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    if !(lo.is_finite() && hi.is_finite()) {
        return Ok(());
    }
    let pad = ((hi - lo) * 0.08).max(0.5);
    let width = 760;
    let root = SVGBackend::new(path, (width, 440)).into_drawing_area();
    root.fill(&WHITE).map_err(perr(path))?;
    let mut chart = ChartBuilder::on(&root).caption(title, ("sans-serif", 18)).margin(12).margin_right(150).x_label_area_size(40).y_label_area_size(50).build_cartesian_2d(lo - pad..hi + pad, 0f64..1.05).map_err(perr(path))?;
    chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).draw().map_err(perr(path))?;
    // The mean in black and thicker; the legend in the right margin, drawn on the root (a
    // chart's own legend is clipped to its plotting area: its swatches never showed).
    let style = |i: usize, name: &str| if name == "mean" { (BLACK.to_rgba(), 3) } else { (colour(i).to_rgba(), 2) };
    for (i, (name, pts)) in lines.iter().enumerate() {
        let (c, width) = style(i, name);
        chart.draw_series(LineSeries::new(pts.iter().map(|p| (p.0, p.1)), c.stroke_width(width))).map_err(perr(path))?;
        chart.draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 3, c.filled()))).map_err(perr(path))?;
        chart.draw_series(pts.iter().map(|p| PathElement::new(vec![(p.0, p.2.0), (p.0, p.2.1)], c.mix(0.6).stroke_width(1)))).map_err(perr(path))?;
    }
    let x = width as i32 - 135;
    for (i, (name, _)) in lines.iter().enumerate() {
        let (c, width) = style(i, name);
        let y = 50 + 18 * i as i32;
        root.draw(&PathElement::new(vec![(x, y + 6), (x + 18, y + 6)], c.stroke_width(width + 1))).map_err(perr(path))?;
        root.draw(&Text::new(name.clone(), (x + 24, y), ("sans-serif", 12).into_font())).map_err(perr(path))?;
    }
    root.present().map_err(perr(path))
}
