//! The turn on the spot before navigating that finds the graph's first view.

use image::RgbImage;

use crate::topological::TopologicalGraph;

const THUMBNAIL: u32 = 32;

fn thumbnail(image: &RgbImage) -> Vec<f32> {
    let grey = image::imageops::grayscale(image);
    image::imageops::resize(&grey, THUMBNAIL, THUMBNAIL, image::imageops::FilterType::Triangle)
        .pixels()
        .map(|p| f32::from(p[0]) / 255.0)
        .collect()
}

fn difference(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>() / a.len() as f32
}

/// NoMaD's graph starts where the robot does, but the robot may face any way, and a sub-goal
/// behind it is one its waypoints cannot find. Before navigating, the robot turns on the spot
/// once and then faces the heading whose view differed least from the graph's first node
/// (mean squared difference of 32 × 32 grey thumbnails), interpolated between the headings it
/// saw: that heading, not the one the robot stops at, fixes the odometry's frame
/// (`TopologicalNavigator::face_start`).
pub struct LookAround {
    first_node: Vec<f32>,
    /// Each heading seen (rad, unwrapped along the turn) and how its view differed.
    seen: Vec<(f64, f32)>,
    last_yaw: Option<f64>,
    facing: Option<f64>,
    done: bool,
}

/// How closely the robot must face the chosen heading before it navigates (rad).
const FACING_TOLERANCE: f64 = 0.2;

impl LookAround {
    pub fn new(graph: &TopologicalGraph) -> Self {
        Self { first_node: thumbnail(&graph.images[0]), seen: Vec::new(), last_yaw: None, facing: None, done: false }
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    /// The heading chosen to navigate from, once the turn is over.
    pub fn chosen_heading(&self) -> Option<f64> {
        self.facing
    }

    /// The heading of the least misfit, refined by a parabola through it and the headings
    /// seen on either side: a plan every 0.24 s of a turn at up to 1 rad/s sees headings a
    /// quarter radian apart, and a robot that starts navigating that far off the first node's
    /// heading walks its whole route at that angle to the odometry's idea of it.
    fn best_heading(&self) -> f64 {
        let best = (0..self.seen.len()).min_by(|&a, &b| self.seen[a].1.total_cmp(&self.seen[b].1)).unwrap_or(0);
        let (h, m) = self.seen[best];
        match (best.checked_sub(1).and_then(|i| self.seen.get(i)), self.seen.get(best + 1)) {
            (Some(&(h0, m0)), Some(&(h2, m2))) => {
                let (m0, m, m2) = (f64::from(m0), f64::from(m), f64::from(m2));
                // Heading steps differ along the turn: fit the parabola through the three points.
                let (d0, d2) = (h0 - h, h2 - h);
                let denominator = d0 * d2 * (d0 - d2);
                if denominator.abs() < 1e-9 {
                    return h;
                }
                let a = (d2 * (m0 - m) - d0 * (m2 - m)) / denominator;
                let b = (d0 * d0 * (m2 - m) - d2 * d2 * (m0 - m)) / denominator;
                if a > 0.0 { h + (-b / (2.0 * a)).clamp(d0.min(d2), d0.max(d2)) } else { h }
            }
            _ => h,
        }
    }

    /// The heading the robot, now facing `yaw` and seeing `frame`, should turn toward (on the
    /// spot), or `None` once it faces the chosen one.
    pub fn heading(&mut self, frame: &RgbImage, yaw: f64) -> Option<f64> {
        let wrap = |a: f64| a.sin().atan2(a.cos());
        if self.done {
            return None;
        }
        if let Some(target) = self.facing {
            self.done = wrap(target - yaw).abs() < FACING_TOLERANCE;
            return (!self.done).then_some(target);
        }
        let unwrapped = self.last_yaw.map_or(yaw, |last| self.seen.last().map_or(yaw, |s| s.0) + wrap(yaw - last));
        self.last_yaw = Some(yaw);
        self.seen.push((unwrapped, difference(&thumbnail(frame), &self.first_node)));
        if (unwrapped - self.seen[0].0).abs() >= std::f64::consts::TAU {
            self.facing = Some(wrap(self.best_heading()));
            return self.heading(frame, yaw);
        }
        Some(yaw + std::f64::consts::FRAC_PI_2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn looking_around_turns_once_then_faces_the_view_most_like_the_first_node() {
        // The view at heading h is a grey level that follows h; the first node was seen at 2 rad.
        let view = |h: f64| {
            let level = (h.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * 250.0) as u8;
            RgbImage::from_pixel(8, 8, image::Rgb([level; 3]))
        };
        let graph = TopologicalGraph::from_traversal(&[view(2.0), view(0.0)], &[[0.0, 0.0], [1.0, 0.0]], 1);
        let mut look = LookAround::new(&graph);
        // Headings 0.3 rad apart, none of them the first node's: 1.92 and 2.22 are the nearest.
        let mut yaw = 0.42;
        let mut turns = 0;
        // Turning left on the spot, 0.3 rad per plan, until it has turned once.
        while let Some(target) = look.heading(&view(yaw), yaw) {
            if (target - (yaw + std::f64::consts::FRAC_PI_2)).abs() > 1e-9 {
                // Facing the heading between the two nearest that fits the first node best.
                assert!((target - 2.0).abs() <= 0.05 && turns >= 21, "{target} after {turns} plans");
                assert_eq!(look.chosen_heading(), Some(target));
                // It stops within the tolerance, not on the heading.
                yaw = target + 0.15;
                continue;
            }
            yaw += 0.3;
            turns += 1;
            assert!(turns < 30, "still turning after {yaw} rad");
        }
        assert!(look.is_done() && look.heading(&view(yaw), yaw).is_none(), "done for good");
    }
}
