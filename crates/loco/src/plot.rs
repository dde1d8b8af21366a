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
/// columns drawn in it (the first in blue, the second in red, the third in green), each panel
/// scaled to its own values.
pub fn plot_columns(csv: &Path, x_column: &str, panels: &[(&str, &[&str])], out: &Path) -> Result<(), LocoError> {
    plot_columns_in(csv, x_column, panels, None, out)
}

/// [`plot_columns`] with every panel's y axis over `y_range` where one is given (rates on 0–1,
/// so that panels compare at a glance).
pub fn plot_columns_in(
    csv: &Path,
    x_column: &str,
    panels: &[(&str, &[&str])],
    y_range: Option<(f64, f64)>,
    out: &Path,
) -> Result<(), LocoError> {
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
        let (y0, y1) = y_range.unwrap_or_else(|| {
            all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)))
        });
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
            .x_label_formatter(&|x| short_number(*x))
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| draw_error(e.to_string()))?;
        for (points, color) in series.into_iter().zip([BLUE, RED, GREEN]) {
            chart.draw_series(LineSeries::new(points, &color)).map_err(|e| draw_error(e.to_string()))?;
        }
    }
    root.present().map_err(|e| draw_error(e.to_string()))
}

/// An x-axis label short enough not to run into its neighbours: 2500000 as "2.5M", 0.15000000000000002
/// as "0.15".
fn short_number(x: f64) -> String {
    match x.abs() {
        a if a >= 1e6 => format!("{:.1}M", x / 1e6),
        a if a >= 1e4 => format!("{:.0}k", x / 1e3),
        _ => {
            let fixed = format!("{x:.3}");
            fixed.trim_end_matches('0').trim_end_matches('.').to_string()
        }
    }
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

/// A step sweep ([`crate::eval::step_sweep`]) as a CSV of one row per height (each robot's
/// success, no-fall and untouched success rates) and a PNG beside it with a panel per robot.
pub fn step_sweep(results: &[crate::eval::EvalResult], csv: &Path, png: &Path) -> Result<(), LocoError> {
    let points = results
        .iter()
        .map(|r| {
            let spec: quadnav_terrain::TerrainSpec =
                r.terrain.parse().map_err(|e: quadnav_terrain::UnknownTerrain| {
                    LocoError::Invalid(format!("a step sweep's terrain: {e}"))
                })?;
            // Rounded to the millimetre, so one height read back from each robot's row is one key.
            Ok(((1000.0 * quadnav_terrain::tile::step_height(spec.difficulty)).round() as i64, r))
        })
        .collect::<Result<Vec<_>, LocoError>>()?;
    let mut robots: Vec<&str> = Vec::new();
    for (_, r) in &points {
        if !robots.contains(&r.robot.as_str()) {
            robots.push(&r.robot);
        }
    }
    let mut heights: Vec<i64> = points.iter().map(|(h, _)| *h).collect();
    heights.sort_unstable();
    heights.dedup();
    // A file's robot is named by its file name: a path's separators would read as columns.
    let label = |robot: &str| Path::new(robot).file_stem().map_or(robot.to_string(), |s| s.to_string_lossy().into());
    let mut text = String::from("step_height_m");
    for robot in &robots {
        text += &format!(",{0} success,{0} no fall,{0} trunk never touching", label(robot));
    }
    for &h in &heights {
        text += &format!("\n{:.3}", h as f64 / 1000.0);
        for robot in &robots {
            match points.iter().find(|(ph, r)| *ph == h && r.robot == *robot) {
                Some((_, r)) => {
                    text += &format!(",{:.4},{:.4},{:.4}", r.success_rate, r.no_fall_rate, r.untouched_success_rate)
                }
                None => text += ",,,",
            }
        }
    }
    text.push('\n');
    std::fs::write(csv, text).map_err(|e| LocoError::Io(csv.display().to_string(), e.to_string()))?;
    let titles: Vec<(String, [String; 3])> = robots
        .iter()
        .map(|r| {
            let l = label(r);
            (
                format!("{l}: success (blue), no fall (red), untouched (green)"),
                [format!("{l} success"), format!("{l} no fall"), format!("{l} trunk never touching")],
            )
        })
        .collect();
    let columns: Vec<Vec<&str>> = titles.iter().map(|(_, c)| c.iter().map(String::as_str).collect()).collect();
    let panels: Vec<(&str, &[&str])> = titles.iter().zip(&columns).map(|((t, _), c)| (t.as_str(), &c[..])).collect();
    plot_columns_in(csv, "step_height_m", &panels, Some((0.0, 1.0)), png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_axis_numbers_are_shortened() {
        assert_eq!(short_number(2_500_000.0), "2.5M");
        assert_eq!(short_number(40_000.0), "40k");
        assert_eq!(short_number(0.25), "0.25");
        assert_eq!(short_number(0.15000000000000002), "0.15");
        assert_eq!(short_number(3.0), "3");
    }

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

    #[test]
    fn a_step_sweep_is_a_row_per_height_and_a_panel_per_robot() {
        let dir = std::env::temp_dir().join(format!("quadnav-sweep-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let result = |robot: &str, height: f64, success: f64| crate::eval::EvalResult {
            robot: robot.into(),
            terrain: format!("stairs_up:{height}m"),
            episodes: 10,
            success_rate: success,
            no_fall_rate: 1.0,
            untouched_success_rate: success / 2.0,
            trunk_contact_rate: 0.0,
            trunk_contact_s_traversed: 0.0,
            vte: crate::eval::Vte { vx: 0.0, vy: 0.0, wz: 0.0 },
            diverged: 0,
            bad_actions: 0,
            seconds: 0.0,
        };
        let results = [
            result("go2", 0.1, 0.9),
            result("go2", 0.2, 0.5),
            result("robots/my_dog.xml", 0.2, 0.25),
            result("robots/my_dog.xml", 0.1, 0.75),
        ];
        let (csv, png) = (dir.join("steps.csv"), dir.join("steps.png"));
        step_sweep(&results, &csv, &png).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "step_height_m,go2 success,go2 no fall,go2 trunk never touching,my_dog success,my_dog no fall,my_dog trunk never touching"
        );
        assert_eq!(lines[1], "0.100,0.9000,1.0000,0.4500,0.7500,1.0000,0.3750");
        assert_eq!(lines[2], "0.200,0.5000,1.0000,0.2500,0.2500,1.0000,0.1250");
        assert_eq!(lines.len(), 3);
        let image = image::open(&png).unwrap().to_rgb8();
        for colour in [[0, 0, 255], [255, 0, 0], [0, 255, 0]] {
            assert!(image.pixels().any(|p| p.0 == colour), "no line in {colour:?}");
        }
    }
}
