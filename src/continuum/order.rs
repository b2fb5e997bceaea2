//! Keeping a large swarm's agents stored in grid-cell order: a stable counting sort by cell,
//! run every few ticks, so that the deposit and the gathers walk the grid fields in memory
//! order instead of jumping across them for every agent. Agents keep their identity: the
//! order records which agent sits in each storage slot.

use super::density::{node_units, wrap_index};
use super::grid::Grid;

/// Swarms at or above this size are kept sorted by cell (below it the grid fields stay in
/// cache anyway and the sort would not pay for itself).
pub const SORT_MIN_AGENTS: usize = 32_768;

/// Ticks between re-sorts: agents move a fraction of a cell per tick, so the order decays
/// slowly and an O(N) sort every few ticks keeps accesses local.
pub const SORT_EVERY: u32 = 8;

/// The storage order of a swarm sorted by cell, with its scratch (allocation-free after
/// construction).
#[derive(Debug, Clone)]
pub struct CellOrder {
    grid: Grid,
    every: u32,
    since: u32,
    /// Agent id held in each storage slot.
    ids: Vec<u32>,
    keys: Vec<u32>,
    starts: Vec<u32>,
    spare_positions: Vec<f64>,
    spare_ids: Vec<u32>,
}

impl CellOrder {
    /// Plans the order for `agents` agents on `grid`, re-sorting every `every` ticks
    /// (at least 1). Slots start in id order.
    pub fn new(grid: Grid, agents: usize, every: u32) -> Self {
        Self {
            grid,
            every: every.max(1),
            since: u32::MAX,
            ids: (0..agents as u32).collect(),
            keys: vec![0; agents],
            starts: vec![0; grid.len() + 1],
            spare_positions: vec![0.0; agents * grid.dim()],
            spare_ids: vec![0; agents],
        }
    }

    /// Agent id of each storage slot.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// Flat index of the grid cell whose lower corner node is the floor of `p` in node units.
    #[inline]
    fn cell(grid: &Grid, p: &[f64]) -> usize {
        let m = grid.mesh();
        let mut flat = 0usize;
        for x in p {
            let i = wrap_index(node_units(*x, m).floor() as i64, m as i64);
            flat = flat * m + i;
        }
        flat
    }

    /// Re-sorts `positions` (flat, stride d, in storage order) by cell when due; returns
    /// whether it did. The sort is stable, so the result depends only on the positions.
    pub fn maybe_sort(&mut self, positions: &mut Vec<f64>) -> bool {
        if self.since < self.every - 1 {
            self.since += 1;
            return false;
        }
        self.since = 0;
        self.sort(positions);
        true
    }

    /// Sorts `positions` (and the slot ids with them) by cell now.
    pub fn sort(&mut self, positions: &mut Vec<f64>) {
        let d = self.grid.dim();
        self.starts.fill(0);
        for (k, p) in self.keys.iter_mut().zip(positions.chunks_exact(d)) {
            *k = Self::cell(&self.grid, p) as u32;
            self.starts[*k as usize + 1] += 1;
        }
        for c in 1..self.starts.len() {
            self.starts[c] += self.starts[c - 1];
        }
        for (slot, (k, p)) in self.keys.iter().zip(positions.chunks_exact(d)).enumerate() {
            let dst = self.starts[*k as usize] as usize;
            self.starts[*k as usize] += 1;
            for a in 0..d {
                self.spare_positions[dst * d + a] = p[a];
            }
            self.spare_ids[dst] = self.ids[slot];
        }
        std::mem::swap(positions, &mut self.spare_positions);
        std::mem::swap(&mut self.ids, &mut self.spare_ids);
    }

    /// Writes the slot-ordered `values` (stride d) into `out` in agent-id order.
    pub fn to_id_order(&self, values: &[f64], out: &mut [f64]) {
        let d = self.grid.dim();
        for (v, id) in values.chunks_exact(d).zip(&self.ids) {
            let i = *id as usize;
            for a in 0..d {
                out[i * d + a] = v[a];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn sorting_orders_slots_by_cell_and_keeps_every_agent() {
        for dim in 1..=3 {
            let grid = Grid::new(dim, 16);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let n = 1000;
            let pi = std::f64::consts::PI;
            let original: Vec<f64> = (0..n * dim).map(|_| rng.gen_range(-pi..pi)).collect();
            let mut pos = original.clone();
            let mut order = CellOrder::new(grid, n, 4);
            assert!(order.maybe_sort(&mut pos));
            let cells: Vec<usize> = pos
                .chunks_exact(dim)
                .map(|p| CellOrder::cell(&grid, p))
                .collect();
            assert!(
                cells.windows(2).all(|w| w[0] <= w[1]),
                "dim {dim}: not sorted"
            );
            let mut back = vec![0.0; n * dim];
            order.to_id_order(&pos, &mut back);
            assert_eq!(back, original, "dim {dim}: agents lost or moved");
            // stable: agents in one cell keep their id order
            for (w, c) in order.ids().windows(2).zip(cells.windows(2)) {
                if c[0] == c[1] {
                    assert!(w[0] < w[1]);
                }
            }
            // not due again for 3 ticks
            assert!(!order.maybe_sort(&mut pos));
            assert!(!order.maybe_sort(&mut pos));
            assert!(!order.maybe_sort(&mut pos));
            assert!(order.maybe_sort(&mut pos));
        }
    }
}
