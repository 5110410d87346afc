//! A study's bar chart (PNG): per split a panel, per arm the SR before and after
//! post-training with error bars of one standard error across seeds.

use std::path::Path;

use plotters::prelude::*;

use super::table::{Cell, StudyResult};

/// Draws `r` into `path`; false (nothing drawn) when no font is available for the labels.
pub fn draw(r: &StudyResult, path: &Path) -> anyhow::Result<bool> {
    if !crate::plots::register_font() {
        tracing::warn!("no DejaVu Sans font found; skipping {}", path.display());
        return Ok(false);
    }
    let n_splits = r.arms.iter().map(|a| a.splits.len()).min().unwrap_or(0);
    let width = (160 * r.arms.len() as u32).max(480);
    let root = BitMapBackend::new(path, (width * n_splits.max(1) as u32, 420)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{e}");
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let panels = root.split_evenly((1, n_splits.max(1)));
    for (k, panel) in panels.iter().enumerate().take(n_splits) {
        let bars: Vec<(&str, Cell, Cell, bool)> = r
            .arms
            .iter()
            .map(|a| {
                let s = &a.splits[k];
                (a.label.as_str(), s.before[2], s.after[2], a.post)
            })
            .collect();
        let top = bars
            .iter()
            .flat_map(|(_, b, a, _)| [b, a])
            .map(|c| 100.0 * (c.mean + if c.se.is_nan() { 0.0 } else { c.se }))
            .fold(1.0f64, f64::max)
            * 1.2;
        let split = &r.arms[0].splits[k];
        let mut chart = ChartBuilder::on(panel)
            .caption(
                format!(
                    "{} — SR (%), mean ± SE over {} seed{}",
                    split.split,
                    r.seeds.len(),
                    if r.seeds.len() == 1 { "" } else { "s" }
                ),
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(10)
            .y_label_area_size(48)
            .build_cartesian_2d(0f64..bars.len() as f64, -0.1 * top..top)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_x_axis()
            .y_desc("SR (%)")
            .draw()
            .map_err(|e| err(&e))?;
        let before = RGBColor(150, 150, 150);
        let after = RGBColor(40, 90, 170);
        for (i, (label, b, a, post)) in bars.iter().enumerate() {
            let x = i as f64;
            let mut draw_bar =
                |c: &Cell, x0: f64, x1: f64, colour: RGBColor| -> anyhow::Result<()> {
                    let y = 100.0 * c.mean;
                    chart
                        .draw_series([Rectangle::new([(x0, 0.0), (x1, y)], colour.filled())])
                        .map_err(|e| err(&e))?;
                    if !c.se.is_nan() {
                        let (lo, hi, mid) = (y - 100.0 * c.se, y + 100.0 * c.se, (x0 + x1) / 2.0);
                        let line = |p: Vec<(f64, f64)>| PathElement::new(p, BLACK.stroke_width(2));
                        chart
                            .draw_series([
                                line(vec![(mid, lo), (mid, hi)]),
                                line(vec![(mid - 0.05, lo), (mid + 0.05, lo)]),
                                line(vec![(mid - 0.05, hi), (mid + 0.05, hi)]),
                            ])
                            .map_err(|e| err(&e))?;
                    }
                    Ok(())
                };
            if *post {
                draw_bar(b, x + 0.12, x + 0.48, before)?;
                draw_bar(a, x + 0.52, x + 0.88, after)?;
            } else {
                draw_bar(a, x + 0.3, x + 0.7, before)?;
            }
            chart
                .draw_series([Text::new(
                    label.to_string(),
                    (x + 0.1, -0.04 * top),
                    ("sans-serif", 14),
                )])
                .map_err(|e| err(&e))?;
        }
        // Legend: grey is the IL start, blue the post-trained policy.
        for (j, (name, colour)) in [("before (IL)", before), ("after", after)]
            .iter()
            .enumerate()
        {
            let y = top * (0.95 - 0.07 * j as f64);
            let x0 = bars.len() as f64 - 1.0;
            chart
                .draw_series([Rectangle::new(
                    [(x0, y - 0.02 * top), (x0 + 0.1, y + 0.02 * top)],
                    colour.filled(),
                )])
                .map_err(|e| err(&e))?;
            chart
                .draw_series([Text::new(
                    name.to_string(),
                    (x0 + 0.13, y + 0.02 * top),
                    ("sans-serif", 14),
                )])
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(true)
}
