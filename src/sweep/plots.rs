//! Sweep plots, in the style of the trial plots: for one varied key, final E and final KL
//! against it (mean over seeds, bars from the lowest to the highest seed); for two, a heatmap
//! of the mean final E. PNG files in the sweep directory.

use std::path::Path;

use plotters::prelude::*;

use super::spec::SweepSpec;
use super::table::Row;
use crate::recording::plots::register_font;

use crate::recording::plots::PlotResult;

/// Mean, lowest and highest of the finished trials' figure, per value of an axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Spread {
    pub fn of(v: &[f64]) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        Some(Self {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().cloned().fold(f64::INFINITY, f64::min),
            max: v.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            n: v.len(),
        })
    }
}

/// The spread of `figure` over the rows whose axis values equal `values` (on the axes given).
fn spread_where(
    rows: &[Row],
    figure: fn(&Row) -> Option<f64>,
    pick: &[(usize, &str)],
) -> Option<Spread> {
    let v: Vec<f64> = rows
        .iter()
        .filter(|r| pick.iter().all(|(k, val)| r.values[*k] == *val))
        .filter_map(figure)
        .filter(|x| x.is_finite())
        .collect();
    Spread::of(&v)
}

/// Draws the plots the sweep's shape allows; returns the files written.
pub fn draw(dir: &Path, spec: &SweepSpec, rows: &[Row]) -> Vec<String> {
    let mut written = Vec::new();
    let mut keep = |name: &str, r: PlotResult| match r {
        Ok(()) => written.push(name.to_string()),
        Err(e) => eprintln!("sweep: cannot draw {name}: {e}"),
    };
    match spec.vary.len() {
        1 => {
            let key = &spec.vary[0].key;
            let values = &spec.vary[0].values;
            let e: Vec<_> = values
                .iter()
                .map(|v| spread_where(rows, |r| r.final_ebar_pct, &[(0, v)]))
                .collect();
            let kl: Vec<_> = values
                .iter()
                .map(|v| spread_where(rows, |r| r.final_kl, &[(0, v)]))
                .collect();
            let title = format!("final E against {key}");
            let r = against(
                &dir.join("sweep-ebar.png"),
                &title,
                key,
                "final E (%)",
                values,
                &e,
            );
            keep("sweep-ebar.png", r);
            let title = format!("final KL against {key}");
            let r = against(
                &dir.join("sweep-kl.png"),
                &title,
                key,
                "final D_KL",
                values,
                &kl,
            );
            keep("sweep-kl.png", r);
        }
        2 => {
            let (a, b) = (&spec.vary[0], &spec.vary[1]);
            let cells: Vec<Vec<Option<Spread>>> = a
                .values
                .iter()
                .map(|x| {
                    b.values
                        .iter()
                        .map(|y| spread_where(rows, |r| r.final_ebar_pct, &[(0, x), (1, y)]))
                        .collect()
                })
                .collect();
            let r = heatmap(&dir.join("sweep-heatmap.png"), spec, &cells);
            keep("sweep-heatmap.png", r);
        }
        _ => {}
    }
    written
}

/// Positions of the axis values: the numbers themselves if all are numbers, else 0, 1, 2...
fn positions(values: &[String]) -> (Vec<f64>, bool) {
    let nums: Option<Vec<f64>> = values.iter().map(|v| v.parse::<f64>().ok()).collect();
    match nums {
        Some(n) if n.iter().all(|x| x.is_finite()) => (n, true),
        _ => ((0..values.len()).map(|i| i as f64).collect(), false),
    }
}

/// One figure against one varied key: mean over seeds, a bar over the seeds' range.
fn against(
    path: &Path,
    title: &str,
    key: &str,
    y_label: &str,
    values: &[String],
    spread: &[Option<Spread>],
) -> PlotResult {
    register_font();
    let (xs, numeric) = positions(values);
    let (lo, hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(*x), b.max(*x))
        });
    let pad = ((hi - lo) * 0.05).max(if numeric { 1e-9 } else { 0.5 });
    let y_max = spread.iter().flatten().map(|s| s.max).fold(0.0, f64::max) * 1.05 + 1e-12;
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d((lo - pad)..(hi + pad), 0.0..y_max)?;
    let label = |x: &f64| -> String {
        if numeric {
            format!("{x}")
        } else {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < values.len() {
                values[i as usize].clone()
            } else {
                String::new()
            }
        }
    };
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(key).y_desc(y_label).x_label_formatter(&label);
    if !numeric {
        mesh.x_labels(values.len().max(2) * 2 + 1);
    }
    mesh.draw()?;
    let pts: Vec<(f64, Spread)> = xs
        .iter()
        .zip(spread)
        .filter_map(|(x, s)| s.map(|s| (*x, s)))
        .collect();
    chart
        .draw_series(LineSeries::new(
            pts.iter().map(|(x, s)| (*x, s.mean)),
            BLUE.stroke_width(2),
        ))?
        .label("mean over seeds")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
    // a bar from the lowest to the highest seed, with caps
    let cap = (hi - lo + 2.0 * pad) * 0.008;
    chart
        .draw_series(pts.iter().flat_map(|(x, s)| {
            [
                vec![(*x, s.min), (*x, s.max)],
                vec![(*x - cap, s.min), (*x + cap, s.min)],
                vec![(*x - cap, s.max), (*x + cap, s.max)],
            ]
            .map(|p| PathElement::new(p, BLUE.stroke_width(1)))
        }))?
        .label("lowest to highest seed")
        .legend(|(x, y)| PathElement::new(vec![(x + 10, y - 6), (x + 10, y + 6)], BLUE));
    chart.draw_series(
        pts.iter()
            .map(|(x, s)| Circle::new((*x, s.mean), 4, BLUE.filled())),
    )?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Mean final E over seeds for every pair of values of the two varied keys.
fn heatmap(path: &Path, spec: &SweepSpec, cells: &[Vec<Option<Spread>>]) -> PlotResult {
    register_font();
    let (a, b) = (&spec.vary[0], &spec.vary[1]);
    let (nx, ny) = (a.values.len(), b.values.len());
    let means: Vec<f64> = cells.iter().flatten().flatten().map(|s| s.mean).collect();
    let lo = means.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = means.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let root = BitMapBackend::new(path, (800, 640)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("final E (%), mean over seeds", ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(90)
        .build_cartesian_2d(-0.5..(nx as f64 - 0.5), -0.5..(ny as f64 - 0.5))?;
    let pick = |values: &[String], x: f64| {
        let i = x.round();
        if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < values.len() {
            values[i as usize].clone()
        } else {
            String::new()
        }
    };
    let xl = |x: &f64| pick(&a.values, *x);
    let yl = |y: &f64| pick(&b.values, *y);
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(a.key.as_str())
        .y_desc(b.key.as_str())
        .x_labels(nx * 2 + 1)
        .y_labels(ny * 2 + 1)
        .x_label_formatter(&xl)
        .y_label_formatter(&yl)
        .draw()?;
    for (i, col) in cells.iter().enumerate() {
        for (j, cell) in col.iter().enumerate() {
            let (x, y) = (i as f64, j as f64);
            let rect = [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)];
            let (fill, text) = match cell {
                Some(s) => {
                    // the lowest value still shows against the white background
                    let v = 0.15
                        + 0.85
                            * if hi > lo {
                                (s.mean - lo) / (hi - lo)
                            } else {
                                0.5
                            };
                    let c = RGBColor(
                        255,
                        (255.0 * (1.0 - 0.8 * v)) as u8,
                        (255.0 * (1.0 - v)) as u8,
                    );
                    (c, format!("{:.2}", s.mean))
                }
                None => (RGBColor(220, 220, 220), "-".to_string()),
            };
            chart.draw_series(std::iter::once(Rectangle::new(rect, fill.filled())))?;
            chart.draw_series(std::iter::once(Text::new(
                text,
                (x - 0.15, y),
                ("sans-serif", 18).into_font().color(&BLACK),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_mean_min_max() {
        let s = Spread::of(&[1.0, 2.0, 6.0]).unwrap();
        assert_eq!((s.mean, s.min, s.max, s.n), (3.0, 1.0, 6.0, 3));
        assert!(Spread::of(&[]).is_none());
    }

    #[test]
    fn numeric_values_are_placed_at_their_value() {
        let v = |s: &[&str]| s.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        assert_eq!(positions(&v(&["5", "10.5"])), (vec![5.0, 10.5], true));
        assert_eq!(
            positions(&v(&["paper", "tracking"])),
            (vec![0.0, 1.0], false)
        );
    }
}
