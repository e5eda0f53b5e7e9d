//! Where each robot's position and velocity sit in the stacked state, and the formation
//! graph.

/// Index arithmetic for the stacked state `x = [x_1; ...; x_N]`, `x_i = [xi_d; xi; dxi]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateLayout {
    pub robots: usize,
    pub dim: usize,
}

impl StateLayout {
    /// Number of states, 3nN.
    pub fn nx(&self) -> usize {
        3 * self.dim * self.robots
    }
    /// Number of inputs, 2nN.
    pub fn nu(&self) -> usize {
        2 * self.dim * self.robots
    }
    /// First index of robot i's desired position.
    pub fn desired(&self, i: usize) -> usize {
        3 * self.dim * i
    }
    /// First index of robot i's position.
    pub fn position(&self, i: usize) -> usize {
        3 * self.dim * i + self.dim
    }
    /// First index of robot i's velocity.
    pub fn velocity(&self, i: usize) -> usize {
        3 * self.dim * i + 2 * self.dim
    }
    /// The state with every robot at rest at `positions[i]`, desired = actual (spec §2).
    pub fn rest_state(&self, positions: &[Vec<f64>]) -> Vec<f64> {
        let mut x = vec![0.0; self.nx()];
        for (i, p) in positions.iter().enumerate() {
            let (d, q) = (self.desired(i), self.position(i));
            x[d..d + self.dim].copy_from_slice(p);
            x[q..q + self.dim].copy_from_slice(p);
        }
        x
    }
    /// Robot i's position in state x.
    pub fn position_of<'a>(&self, x: &'a [f64], i: usize) -> &'a [f64] {
        &x[self.position(i)..self.position(i) + self.dim]
    }
}

/// The formation: edges (0-based robot pairs, i < j) and the goal positions.
#[derive(Clone, Debug, PartialEq)]
pub struct Formation {
    pub edges: Vec<(usize, usize)>,
    pub goal: Vec<Vec<f64>>,
}

impl Formation {
    /// Squared length of each edge in the goal formation.
    pub fn goal_lengths_squared(&self) -> Vec<f64> {
        self.edges
            .iter()
            .map(|&(i, j)| self.goal[i].iter().zip(&self.goal[j]).map(|(a, b)| (a - b) * (a - b)).sum())
            .collect()
    }

    /// Centroid of the goal formation.
    pub fn goal_centroid(&self) -> Vec<f64> {
        centroid(&self.goal)
    }
}

/// Mean of a set of points.
pub fn centroid(points: &[Vec<f64>]) -> Vec<f64> {
    let n = points.first().map_or(0, |p| p.len());
    let mut c = vec![0.0; n];
    for p in points {
        for (ci, pi) in c.iter_mut().zip(p) {
            *ci += pi;
        }
    }
    c.iter_mut().for_each(|v| *v /= points.len() as f64);
    c
}
