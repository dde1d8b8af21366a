//! The building's occupancy grid: for start sampling, reachability, expert paths and stuck
//! detection.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

use crate::layout::Building;

#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    /// Cell size (m).
    pub resolution: f64,
    /// The corner of cell 0 (m): the building's lowest x and y.
    pub origin: [f64; 2],
    pub cols: usize,
    pub rows: usize,
    /// Row-major, row 0 at the origin's y.
    pub occupied: Vec<bool>,
}

/// The heights (m) where geometry stands in the robot's way: from just above the floor (a
/// threshold or a floor's visual layer is walked over) to above the tallest body the morphology
/// ranges allow (legs of 0.85 m at most). A ceiling, a beam or a lamp above it is no obstacle.
pub const OBSTACLE_SLAB_M: [f64; 2] = [0.05, 1.0];

/// The clearance (m) evaluations plan with and keep starts and goals by: the obstacles grown by
/// it leave the free space a body of the sampled ranges fits in.
pub const ROBOT_CLEARANCE_M: f64 = 0.4;

/// 8-connected moves and their lengths in cells.
const MOVES: [(isize, isize, f64); 8] = [
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, std::f64::consts::SQRT_2),
    (1, -1, std::f64::consts::SQRT_2),
    (-1, 1, std::f64::consts::SQRT_2),
    (-1, -1, std::f64::consts::SQRT_2),
];

impl OccupancyGrid {
    /// Every cell whose centre lies inside the footprint of a solid reaching into
    /// `OBSTACLE_SLAB_M` (a wall, a piece of furniture) or off the floor.
    pub fn new(building: &Building, resolution: f64) -> Self {
        let [ox, oy, x1, y1] = building.extent();
        let cols = ((x1 - ox) / resolution).ceil() as usize;
        let rows = ((y1 - oy) / resolution).ceil() as usize;
        let mut grid = Self { resolution, origin: [ox, oy], cols, rows, occupied: vec![false; cols * rows] };
        for cell in 0..grid.occupied.len() {
            let [x, y] = grid.centre(cell);
            grid.occupied[cell] = !building.on_floor(x, y);
        }
        // The cells whose centres ((i + ½) · resolution past the origin) lie inside [lo, hi].
        let span = |lo: f64, hi: f64, n: usize| {
            let first = (lo / resolution - 0.5).ceil().max(0.0) as usize;
            let last = ((hi / resolution - 0.5).floor() + 1.0).clamp(0.0, n as f64) as usize;
            first..last.max(first)
        };
        let [bottom, top] = OBSTACLE_SLAB_M;
        for solid in &building.solids {
            let [x0, y0, z0, x1, y1, z1] = solid.bounds();
            if z1 <= bottom || z0 >= top {
                continue;
            }
            for r in span(y0 - oy, y1 - oy, rows) {
                for c in span(x0 - ox, x1 - ox, cols) {
                    grid.occupied[r * cols + c] = true;
                }
            }
        }
        grid
    }

    /// The cell holding a point, if it is inside the grid.
    pub fn cell(&self, x: f64, y: f64) -> Option<usize> {
        let (c, r) =
            (((x - self.origin[0]) / self.resolution).floor(), ((y - self.origin[1]) / self.resolution).floor());
        if c < 0.0 || r < 0.0 || c as usize >= self.cols || r as usize >= self.rows {
            return None;
        }
        Some(r as usize * self.cols + c as usize)
    }

    pub fn centre(&self, cell: usize) -> [f64; 2] {
        [
            self.origin[0] + ((cell % self.cols) as f64 + 0.5) * self.resolution,
            self.origin[1] + ((cell / self.cols) as f64 + 0.5) * self.resolution,
        ]
    }

    pub fn is_free(&self, x: f64, y: f64) -> bool {
        self.cell(x, y).is_some_and(|c| !self.occupied[c])
    }

    /// The grid with every obstacle grown by `radius` (m): free cells are where a body of that
    /// radius fits.
    pub fn inflated(&self, radius: f64) -> Self {
        let reach = (radius / self.resolution).ceil() as isize;
        let mut occupied = self.occupied.clone();
        for (cell, _) in self.occupied.iter().enumerate().filter(|(_, o)| **o) {
            let (c, r) = ((cell % self.cols) as isize, (cell / self.cols) as isize);
            for dr in -reach..=reach {
                for dc in -reach..=reach {
                    if dr * dr + dc * dc > reach * reach {
                        continue;
                    }
                    let (rr, cc) = (r + dr, c + dc);
                    if rr >= 0 && cc >= 0 && (rr as usize) < self.rows && (cc as usize) < self.cols {
                        occupied[rr as usize * self.cols + cc as usize] = true;
                    }
                }
            }
        }
        Self { occupied, ..self.clone() }
    }

    /// Path lengths (m) from a point to every free cell (8-connected, Dijkstra); `INFINITY`
    /// where unreachable.
    pub fn distances_from(&self, x: f64, y: f64) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; self.occupied.len()];
        let Some(start) = self.cell(x, y).filter(|&c| !self.occupied[c]) else { return dist };
        dist[start] = 0.0;
        // Label-correcting: a cell goes back on the queue whenever a shorter way to it is found.
        let mut queue: VecDeque<usize> = VecDeque::from([start]);
        while let Some(cell) = queue.pop_front() {
            for (next, length) in self.moves(cell) {
                let d = dist[cell] + length;
                if d + 1e-9 < dist[next] {
                    dist[next] = d;
                    queue.push_back(next);
                }
            }
        }
        dist
    }

    /// The free cells one move from `cell` and the moves' lengths (m): 8-connected, and no
    /// corner cutting (a diagonal needs both sides free).
    fn moves(&self, cell: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (c, r) = ((cell % self.cols) as isize, (cell / self.cols) as isize);
        MOVES.iter().filter_map(move |&(dc, dr, len)| {
            let (cc, rr) = (c + dc, r + dr);
            if cc < 0 || rr < 0 || cc as usize >= self.cols || rr as usize >= self.rows {
                return None;
            }
            let next = rr as usize * self.cols + cc as usize;
            let blocked = self.occupied[next]
                || (dc != 0
                    && dr != 0
                    && (self.occupied[r as usize * self.cols + cc as usize]
                        || self.occupied[rr as usize * self.cols + c as usize]));
            (!blocked).then_some((next, len * self.resolution))
        })
    }

    /// The free cell nearest to a point, within `reach` (m): a robot that has drifted into an
    /// inflated obstacle's margin still gets a path from where it can step back to.
    pub fn nearest_free(&self, x: f64, y: f64, reach: f64) -> Option<usize> {
        let cell = self.cell(x, y)?;
        if !self.occupied[cell] {
            return Some(cell);
        }
        let (c, r) = ((cell % self.cols) as isize, (cell / self.cols) as isize);
        let n = (reach / self.resolution).ceil() as isize;
        let mut best: Option<(isize, usize)> = None;
        for dr in -n..=n {
            for dc in -n..=n {
                let (rr, cc) = (r + dr, c + dc);
                if rr < 0 || cc < 0 || rr as usize >= self.rows || cc as usize >= self.cols {
                    continue;
                }
                let candidate = rr as usize * self.cols + cc as usize;
                let d = dr * dr + dc * dc;
                if !self.occupied[candidate] && d <= n * n && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, candidate));
                }
            }
        }
        best.map(|(_, cell)| cell)
    }

    /// The point of an occupied cell nearest `point` within `reach` (m), each cell taken as its
    /// square: straight across from `point` on a wall's face, on the corner past a wall's end.
    /// What a body sliding along an obstacle pushes against.
    pub fn nearest_occupied_point(&self, point: [f64; 2], reach: f64) -> Option<[f64; 2]> {
        let res = self.resolution;
        let [ox, oy] = self.origin;
        let window = |centre: f64, n: usize| {
            let lo = ((centre - reach) / res).floor().max(0.0) as usize;
            let hi = (((centre + reach) / res).ceil().max(0.0) as usize).min(n);
            lo..hi
        };
        let mut nearest: Option<(f64, [f64; 2])> = None;
        for r in window(point[1] - oy, self.rows) {
            for c in window(point[0] - ox, self.cols).filter(|&c| self.occupied[r * self.cols + c]) {
                let (x0, y0) = (ox + c as f64 * res, oy + r as f64 * res);
                let on_square = [point[0].clamp(x0, x0 + res), point[1].clamp(y0, y0 + res)];
                let distance = (point[0] - on_square[0]).hypot(point[1] - on_square[1]);
                if distance <= reach && nearest.is_none_or(|(d, _)| distance < d) {
                    nearest = Some((distance, on_square));
                }
            }
        }
        nearest.map(|(_, p)| p)
    }

    /// A shortest free path (cell centres, m) between two points, if there is one; an end in an
    /// obstacle's margin starts from the nearest free cell within half a metre.
    pub fn path(&self, from: [f64; 2], to: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        let goal = self.centre(self.nearest_free(to[0], to[1], 0.5)?);
        let dist = self.distances_from(goal[0], goal[1]);
        self.descend(&dist, self.nearest_free(from[0], from[1], 0.5)?, |_, _, length| length)
    }

    /// The cells from `cell` down a cost-to-go field to where it is 0, each step to the
    /// neighbour whose cost plus the move's (`step(from, to, length)`) is least.
    fn descend(&self, cost: &[f64], mut cell: usize, step: impl Fn(usize, usize, f64) -> f64) -> Option<Vec<[f64; 2]>> {
        if !cost[cell].is_finite() {
            return None;
        }
        let mut path = vec![self.centre(cell)];
        while cost[cell] > 0.0 {
            let (next, via) = self
                .moves(cell)
                .map(|(next, length)| (next, cost[next] + step(cell, next, length)))
                .min_by(|a, b| a.1.total_cmp(&b.1))?;
            if cost[next] >= cost[cell] || !via.is_finite() {
                return None;
            }
            cell = next;
            path.push(self.centre(cell));
        }
        Some(path)
    }
}

/// Within this distance of an obstacle (m, beyond the grid's own inflation) a centred path pays
/// extra for every metre, so it keeps to the middle of a corridor and rounds corners wide
/// where there is room, and still squeezes through a narrow door where there is none.
pub const PREFERRED_CLEARANCE_M: f64 = 0.5;
/// What a metre at an obstacle's edge costs a centred path on top of its length: 3 m.
const CROWDING_COST: f64 = 2.0;

/// Each free cell's distance to the nearest occupied cell or the grid's edge (m): where a
/// careful route goes.
#[derive(Clone, Debug)]
pub struct ClearanceMap<'a> {
    pub grid: &'a OccupancyGrid,
    metres: Vec<f64>,
}

impl<'a> ClearanceMap<'a> {
    /// A two-pass chamfer distance transform (steps of one cell and √2 cells), within 8 % of
    /// the Euclidean distance: enough to rank routes, and linear in the grid's size, where the
    /// expert recomputes it for every episode.
    pub fn new(grid: &'a OccupancyGrid) -> Self {
        let (cols, rows, res) = (grid.cols, grid.rows, grid.resolution);
        let mut d: Vec<f64> = grid.occupied.iter().map(|&o| if o { 0.0 } else { f64::INFINITY }).collect();
        let diagonal = std::f64::consts::SQRT_2 * res;
        // Outside the grid counts as occupied: a cell on the edge is half a cell from it.
        for r in 0..rows {
            for c in 0..cols {
                if r == 0 || c == 0 || r + 1 == rows || c + 1 == cols {
                    let i = r * cols + c;
                    d[i] = d[i].min(0.5 * res);
                }
            }
        }
        let relax = |d: &mut Vec<f64>, r: usize, c: usize, neighbours: &[(isize, isize, f64)]| {
            let i = r * cols + c;
            for &(dr, dc, w) in neighbours {
                let (rr, cc) = (r as isize + dr, c as isize + dc);
                if rr >= 0 && cc >= 0 && (rr as usize) < rows && (cc as usize) < cols {
                    let j = rr as usize * cols + cc as usize;
                    d[i] = d[i].min(d[j] + w);
                }
            }
        };
        let before = [(0, -1, res), (-1, -1, diagonal), (-1, 0, res), (-1, 1, diagonal)];
        let after = [(0, 1, res), (1, 1, diagonal), (1, 0, res), (1, -1, diagonal)];
        for r in 0..rows {
            for c in 0..cols {
                relax(&mut d, r, c, &before);
            }
        }
        for r in (0..rows).rev() {
            for c in (0..cols).rev() {
                relax(&mut d, r, c, &after);
            }
        }
        Self { grid, metres: d }
    }

    /// The clearance at a point (m); 0 off the grid.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        self.grid.cell(x, y).map_or(0.0, |c| self.metres[c])
    }

    /// What a metre costs at this cell: 1 in the open, up to 1 + [`CROWDING_COST`] at an
    /// obstacle's edge.
    fn crowding(&self, cell: usize) -> f64 {
        1.0 + CROWDING_COST * (1.0 - self.metres[cell] / PREFERRED_CLEARANCE_M).max(0.0).powi(2)
    }

    /// A free path (cell centres, m) between two points that keeps away from obstacles where
    /// it can: the cheapest under [`Self::crowding`] (Dijkstra from the goal). Ends in an
    /// obstacle's margin start from the nearest free cell within half a metre, as
    /// [`OccupancyGrid::path`]'s do.
    pub fn centred_path(&self, from: [f64; 2], to: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        let grid = self.grid;
        let goal = grid.nearest_free(to[0], to[1], 0.5)?;
        let start = grid.nearest_free(from[0], from[1], 0.5)?;
        let step = |a: usize, b: usize, length: f64| 0.5 * length * (self.crowding(a) + self.crowding(b));
        let mut cost = vec![f64::INFINITY; grid.occupied.len()];
        cost[goal] = 0.0;
        // Costs are positive, so ordering their bits as integers orders them as numbers.
        let mut heap = BinaryHeap::from([Reverse((0u64, goal))]);
        while let Some(Reverse((bits, cell))) = heap.pop() {
            let here = f64::from_bits(bits);
            if here > cost[cell] {
                continue;
            }
            if cell == start {
                break;
            }
            for (next, length) in grid.moves(cell) {
                let c = here + step(cell, next, length);
                if c < cost[next] {
                    cost[next] = c;
                    heap.push(Reverse((c.to_bits(), next)));
                }
            }
        }
        grid.descend(&cost, start, step)
    }
}

impl OccupancyGrid {
    /// The free cells connected to `anchor` (m): where episodes may start, so that every goal in
    /// the same component is reachable from every start.
    pub fn connected_cells(&self, anchor: [f64; 2]) -> Vec<usize> {
        let dist = self.distances_from(anchor[0], anchor[1]);
        (0..dist.len()).filter(|&c| dist[c].is_finite()).collect()
    }
}
