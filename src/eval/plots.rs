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

pub fn success(path: &Path, t: &Table) -> Result<()> {
    bars(path, t, &format!("{}: success rate (95% Wilson interval)", t.suite), "success", 1.05, &|r| r.rate, Some(&|r| r.ci95))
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
