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

/// The columns of `csv` named in `panels` against `x_column`, one panel each, into a PNG.
pub fn plot_columns(csv: &Path, x_column: &str, panels: &[(&str, &str)], out: &Path) -> Result<(), LocoError> {
    register_font()?;
    let text = std::fs::read_to_string(csv).map_err(|e| LocoError::Io(csv.display().to_string(), e.to_string()))?;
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
    for (area, (name, label)) in areas.iter().zip(panels) {
        let Some(y_index) = column(name) else { continue };
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| Some((r.get(x_index)?.parse().ok()?, r.get(y_index)?.parse().ok()?)))
            .filter(|(_, y): &(f64, f64)| y.is_finite())
            .collect();
        if points.is_empty() {
            continue;
        }
        let (x0, x1) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (y0, y1) = points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let pad = ((y1 - y0) * 0.05).max(1e-6);
        let mut chart = ChartBuilder::on(area)
            .caption(*label, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1.max(x0 + 1.0), (y0 - pad)..(y1 + pad))
            .map_err(|e| draw_error(e.to_string()))?;
        chart
            .configure_mesh()
            .x_desc(x_column)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| draw_error(e.to_string()))?;
        chart.draw_series(LineSeries::new(points, &BLUE)).map_err(|e| draw_error(e.to_string()))?;
    }
    root.present().map_err(|e| draw_error(e.to_string()))
}

/// The learning curve of a training run.
pub fn learning_curve(run: &Path) -> Result<std::path::PathBuf, LocoError> {
    let out = run.join("learning_curve.png");
    plot_columns(
        &run.join(crate::train::METRICS),
        "samples",
        &[
            ("episode_return", "episode return"),
            ("vte_vx", "vx tracking error (m/s)"),
            ("fell", "share of episodes ending in a fall"),
            ("terrain_level", "mean terrain level"),
            ("reward_tracking_lin_vel", "linear tracking reward (per s)"),
            ("action_std", "action noise σ"),
        ],
        &out,
    )?;
    Ok(out)
}
