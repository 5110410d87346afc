//! Training curves as PNG (plotters, bitmap backend, DejaVu Sans from the system fonts): the
//! paper's training-dynamics figure — training reward (± its spread), validation SR (± its
//! standard error, the weight EMA's beside it when kept), episode length and early-stop rate
//! per RL iteration, with the update's diagnostics (entropy, approx KL, clip fractions,
//! gradient norm); IL's loss, accuracy and validation SR per step.

use std::path::Path;

use plotters::prelude::*;

/// One panel: a title, the y axis's label (with its unit) and `(x, y)` points, optionally
/// with a band of spread around them and a second, labelled series (then both are in the
/// legend, the first as `first_label`).
pub struct Curve<'a> {
    /// Panel title.
    pub title: &'a str,
    /// The y axis's label.
    pub y_label: &'a str,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// `(x, low, high)` drawn as a shaded band (empty: none).
    pub band: Vec<(f64, f64, f64)>,
    /// A second series drawn in red: its label, the first series' label and its points.
    pub second: Option<Second<'a>>,
}

impl<'a> Curve<'a> {
    /// A single series without a band.
    pub fn line(title: &'a str, y_label: &'a str, points: Vec<(f64, f64)>) -> Self {
        Self {
            title,
            y_label,
            points,
            band: Vec::new(),
            second: None,
        }
    }
}

/// The second series of a [`Curve`].
pub struct Second<'a> {
    /// Its legend label.
    pub label: &'a str,
    /// The first series' legend label.
    pub first_label: &'a str,
    /// Points.
    pub points: Vec<(f64, f64)>,
}

const FONT_PATHS: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

pub(crate) fn register_font() -> bool {
    static DONE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DONE.get_or_init(|| {
        for p in FONT_PATHS {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}

/// The standard error of a success rate `sr` measured over `n` episodes (binomial).
pub fn success_se(sr: f64, n: usize) -> f64 {
    (sr * (1.0 - sr) / n.max(1) as f64).sqrt()
}

/// Draws `curves` as a grid of panels (two columns) into `path`. Returns false (and draws
/// nothing) when no font is available for the labels.
pub fn save_panels(path: &Path, x_label: &str, curves: &[Curve<'_>]) -> anyhow::Result<bool> {
    if !register_font() {
        tracing::warn!("no DejaVu Sans font found; skipping {}", path.display());
        return Ok(false);
    }
    let rows = curves.len().div_ceil(2) as u32;
    let root = BitMapBackend::new(path, (1000, 320 * rows.max(1))).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let panels = root.split_evenly((rows as usize, 2));
    for (panel, c) in panels.iter().zip(curves) {
        let band = c.band.iter().flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)]);
        let all = || {
            (c.points.iter().copied())
                .chain(c.second.iter().flat_map(|s| s.points.iter().copied()))
                .chain(band.clone())
                .filter(|p| p.0.is_finite() && p.1.is_finite())
        };
        let (x0, x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
        let (y0, y1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
        let (x0, x1) = if x0.is_finite() {
            (x0, x1.max(x0 + 1.0))
        } else {
            (0.0, 1.0)
        };
        let (y0, y1) = if y0.is_finite() {
            (y0.min(0.0), (y1 + (y1 - y0).abs() * 0.1).max(y0 + 1e-3))
        } else {
            (0.0, 1.0)
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(c.title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(c.y_label)
            .draw()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if c.band.len() > 1 {
            let upper = c.band.iter().map(|&(x, _, hi)| (x, hi));
            let lower = c.band.iter().rev().map(|&(x, lo, _)| (x, lo));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    BLUE.mix(0.15).filled(),
                )))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        let first = chart
            .draw_series(LineSeries::new(
                c.points.iter().copied(),
                BLUE.stroke_width(2),
            ))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(s) = &c.second {
            first
                .label(s.first_label)
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE.stroke_width(2)));
        }
        chart
            .draw_series(c.points.iter().map(|&p| Circle::new(p, 3, BLUE.filled())))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        if let Some(s) = &c.second {
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    RED.stroke_width(2),
                ))
                .map_err(|e| anyhow::anyhow!("{e}"))?
                .label(s.label)
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED.stroke_width(2)));
            chart
                .draw_series(s.points.iter().map(|&p| Circle::new(p, 3, RED.filled())))
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
    }
    root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(true)
}

/// One rollout for [`save_lengths`]: the expert's length |τ*| and the rollout's primitive
/// steps, and how it ended.
#[derive(Clone, Copy, Debug)]
pub struct Length {
    /// |τ*| (primitive actions, STOP included).
    pub expert: f64,
    /// The rollout's primitive steps.
    pub rollout: f64,
    /// Whether it succeeded; whether the step budget stopped it.
    pub success: bool,
    /// Early-stopped.
    pub early_stopped: bool,
}

/// The paper's episode-length figure: every rollout's length against its expert's, coloured by
/// outcome (success blue, other stops grey, early stops red), with the early-stop threshold
/// `budget(|τ*|)` drawn over it. False when no font is available.
pub fn save_lengths(
    path: &Path,
    title: &str,
    points: &[Length],
    budget: impl Fn(f64) -> f64,
) -> anyhow::Result<bool> {
    if !register_font() {
        tracing::warn!("no DejaVu Sans font found; skipping {}", path.display());
        return Ok(false);
    }
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("{e}");
    let x1 = points.iter().map(|p| p.expert).fold(10.0f64, f64::max) * 1.05;
    let y1 = points.iter().map(|p| p.rollout).fold(budget(x1), f64::max) * 1.05;
    let root = BitMapBackend::new(path, (800, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(14)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..x1, 0.0..y1)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("expert episode length |τ*| (primitive steps)")
        .y_desc("rollout length (primitive steps)")
        .draw()
        .map_err(|e| err(&e))?;
    let grey = RGBColor(150, 150, 150);
    for (label, colour, pick) in [
        (
            "stopped, failed",
            grey,
            (|p: &Length| !p.success && !p.early_stopped) as fn(&Length) -> bool,
        ),
        ("success", BLUE, |p: &Length| p.success),
        ("early-stopped", RED, |p: &Length| p.early_stopped),
    ] {
        chart
            .draw_series(
                points
                    .iter()
                    .filter(|p| pick(p))
                    .map(|p| Circle::new((p.expert, p.rollout), 2, colour.mix(0.5).filled())),
            )
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 8, y), 4, colour.filled()));
    }
    let steps = 200;
    chart
        .draw_series(LineSeries::new(
            (0..=steps).map(|i| {
                let x = x1 * i as f64 / steps as f64;
                (x, budget(x))
            }),
            BLACK.stroke_width(2),
        ))
        .map_err(|e| err(&e))?
        .label("early-stop threshold")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_series_is_drawn_in_red_beside_the_first() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let line = |k: f64| (0..5).map(|i| (i as f64, k * i as f64)).collect();
        let panels = [
            Curve {
                title: "one",
                y_label: "y",
                points: line(1.0),
                band: (0..5)
                    .map(|i| (i as f64, i as f64 - 1.0, i as f64 + 1.0))
                    .collect(),
                second: None,
            },
            Curve {
                title: "two",
                y_label: "y",
                points: line(1.0),
                band: Vec::new(),
                second: Some(Second {
                    label: "b",
                    first_label: "a",
                    points: line(2.0),
                }),
            },
        ];
        assert!(
            save_panels(&path, "x", &panels).unwrap(),
            "no DejaVu Sans font (Debian: fonts-dejavu-core)"
        );
        let img = image::open(&path).unwrap().to_rgb8();
        let (w, _) = img.dimensions();
        let red_in = |x0: u32, x1: u32| {
            img.enumerate_pixels()
                .filter(|(x, _, p)| (x0..x1).contains(x) && p.0 == [255, 0, 0])
                .count()
        };
        assert_eq!(red_in(0, w / 2), 0, "the single-series panel has no red");
        assert!(red_in(w / 2, w) > 100, "the second series is drawn");
        // The band: BLUE at 15 % over white, (217, 217, 255), filling an area in the first
        // panel; in the second only the lines' anti-aliased edges come near that colour.
        let pale = |x0: u32, x1: u32| {
            (img.enumerate_pixels())
                .filter(|(x, _, p)| {
                    let [r, g, b] = p.0;
                    (x0..x1).contains(x) && b == 255 && r == g && r.abs_diff(217) <= 2
                })
                .count()
        };
        let (with, without) = (pale(0, w / 2), pale(w / 2, w));
        assert!(with > 2000, "the band is drawn ({with} px)");
        assert!(with > 20 * without, "no band without one ({without} px)");
    }
}
