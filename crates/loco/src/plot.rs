//! Learning curves as PNG, from a run's metrics CSV.

use std::path::Path;

use plotters::prelude::*;

use crate::LocoError;

/// DejaVu Sans from Debian's fonts-dejavu-core (scripts/setup.sh installs it): plotters needs a
/// font for labels, and the font-kit route would need fontconfig's development files.
const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

fn register_font() -> Result<(), LocoError> {
    static REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    REGISTERED
        .get_or_init(|| {
            let bytes = std::fs::read(FONT).map_err(|e| format!("{FONT}: {e} (install fonts-dejavu-core)"))?;
            let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
                .map_err(|_| format!("{FONT} is not a usable font"))
        })
        .clone()
        .map_err(LocoError::Invalid)
}

/// Panels of columns of `csv` against `x_column` into a PNG: each panel is a title and the
/// columns drawn in it (the first in blue, the second in red).
pub fn plot_columns(csv: &Path, x_column: &str, panels: &[(&str, &[&str])], out: &Path) -> Result<(), LocoError> {
    register_font()?;
    let text =
        std::fs::read_to_string(csv).map_err(|e| LocoError::Invalid(format!("cannot read {}: {e}", csv.display())))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let column = |name: &str| header.iter().position(|h| *h == name);
    let x_index =
        column(x_column).ok_or_else(|| LocoError::Invalid(format!("no column {x_column} in {}", csv.display())))?;
    let draw_error = |e: String| LocoError::Io(out.display().to_string(), e);
    let root = BitMapBackend::new(out, (1200, 300 * panels.len().div_ceil(2) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_error(e.to_string()))?;
    let areas = root.split_evenly((panels.len().div_ceil(2), 2));
    for (area, (label, names)) in areas.iter().zip(panels) {
        let series: Vec<Vec<(f64, f64)>> = names
            .iter()
            .filter_map(|name| column(name))
            .map(|y_index| {
                rows.iter()
                    .filter_map(|r| Some((r.get(x_index)?.parse().ok()?, r.get(y_index)?.parse().ok()?)))
                    .filter(|(_, y): &(f64, f64)| y.is_finite())
                    .collect()
            })
            .collect();
        let all: Vec<&(f64, f64)> = series.iter().flatten().collect();
        if all.is_empty() {
            continue;
        }
        let (x0, x1) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (y0, y1) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
        // 5 % of the range (of the value for a flat series): a fixed floor would flatten series
        // as small as a learning rate.
        let pad = if y1 > y0 { (y1 - y0) * 0.05 } else { (y1.abs() * 0.05).max(1e-3) };
        let mut chart = ChartBuilder::on(area)
            .caption(*label, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1.max(x0 + 1e-3), (y0 - pad)..(y1 + pad))
            .map_err(|e| draw_error(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc(x_column)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| draw_error(e.to_string()))?;
        for (points, color) in series.into_iter().zip([BLUE, RED]) {
            chart.draw_series(LineSeries::new(points, &color)).map_err(|e| draw_error(e.to_string()))?;
        }
    }
    root.present().map_err(|e| draw_error(e.to_string()))
}

/// The learning curve of a training run.
pub fn learning_curve(run: &Path) -> Result<std::path::PathBuf, LocoError> {
    let out = run.join("learning_curve.png");
    plot_columns(
        &run.join(crate::METRICS),
        "samples",
        &[
            ("episode return", &["episode_return"]),
            ("vx tracking error (m/s)", &["vte_vx"]),
            ("share of episodes ending in a fall", &["fell"]),
            ("mean terrain level", &["terrain_level"]),
            ("linear tracking reward (per s)", &["reward_tracking_lin_vel"]),
            ("action noise σ", &["action_std"]),
        ],
        &out,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A series as small as a learning rate fills its panel's height instead of a flat line.
    #[test]
    fn a_small_series_spans_its_panel() {
        let dir = std::env::temp_dir().join(format!("quadnav-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("metrics.csv");
        let rows: String = (0..100).map(|i| format!("{i},{:e}\n", 5e-4 * f64::from(i) / 100.0)).collect();
        std::fs::write(&csv, format!("samples,learning_rate\n{rows}")).unwrap();
        let png = dir.join("curves.png");
        plot_columns(&csv, "samples", &[("learning rate", &["learning_rate"])], &png).unwrap();
        let image = image::open(&png).unwrap().to_rgb8();
        let blue_rows: Vec<u32> = (0..image.height())
            .filter(|&y| (0..image.width()).any(|x| image.get_pixel(x, y).0 == [0, 0, 255]))
            .collect();
        let extent = blue_rows.last().unwrap() - blue_rows.first().unwrap();
        assert!(extent > image.height() / 2, "the line spans {extent} of {} pixel rows", image.height());
        std::fs::remove_dir_all(&dir).ok();
    }
}
