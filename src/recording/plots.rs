//! PNG plots like the paper's figures: E(t), KL(t), and final positions over the desired
//! density heatmap (2-D trials), drawn with plotters and an embedded font.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::continuum::grid::Grid;

static FONT: Once = Once::new();

pub(crate) fn register_font() {
    FONT.call_once(|| {
        let _ = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

/// The outcome of drawing one plot (plotters reports its errors boxed).
pub(crate) type PlotResult = Result<(), Box<dyn std::error::Error>>;

/// A time series plot into `path`.
pub fn series(path: &Path, title: &str, y_label: &str, t: &[f64], y: &[f64]) -> PlotResult {
    register_font();
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let t_max = t.last().copied().unwrap_or(1.0).max(1e-9);
    let y_max = y
        .iter()
        .cloned()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        * 1.05
        + 1e-12;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)?;
    chart
        .configure_mesh()
        .x_desc("t (1 unit = 5 s at 20 Hz)")
        .y_desc(y_label)
        .draw()?;
    chart.draw_series(LineSeries::new(
        t.iter().zip(y).map(|(a, b)| (*a, *b)),
        BLUE.stroke_width(2),
    ))?;
    root.present()?;
    Ok(())
}

/// Final agent positions over a heatmap of the desired density (2-D only).
pub(crate) fn positions_over_density(
    path: &Path,
    grid: &Grid,
    rho_d: &[f64],
    positions: &[f64],
) -> PlotResult {
    register_font();
    let pi = std::f64::consts::PI;
    let root = BitMapBackend::new(path, (700, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "final positions over the desired density",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(46)
        .build_cartesian_2d(-pi..pi, -pi..pi)?;
    chart.configure_mesh().x_desc("x0").y_desc("x1").draw()?;
    let m = grid.mesh();
    let h = grid.spacing();
    let max = rho_d.iter().cloned().fold(1e-12, f64::max);
    chart.draw_series((0..grid.len()).map(|flat| {
        let [i, j, _] = grid.unflatten(flat);
        let v = (rho_d[i * m + j] / max).clamp(0.0, 1.0);
        let c = RGBColor(
            255,
            (255.0 * (1.0 - 0.8 * v)) as u8,
            (255.0 * (1.0 - v)) as u8,
        );
        let (x, y) = (grid.node(i), grid.node(j));
        Rectangle::new(
            [(x - h / 2.0, y - h / 2.0), (x + h / 2.0, y + h / 2.0)],
            c.filled(),
        )
    }))?;
    chart.draw_series(
        positions
            .chunks_exact(2)
            .map(|p| Circle::new((p[0], p[1]), 4, BLACK.filled())),
    )?;
    root.present()?;
    Ok(())
}
