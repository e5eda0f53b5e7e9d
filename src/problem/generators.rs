//! Start generators: points along a closed polygon, a formation moved and rotated.

use crate::model::centroid;

/// `count` robots evenly on a circle of `radius` about `center` (x, y), starting on the
/// +x axis; coordinates beyond the second are 0.
pub fn polygon(count: usize, radius: f64, center: &[f64], dim: usize) -> Vec<Vec<f64>> {
    (0..count)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / count as f64;
            let mut p = vec![0.0; dim];
            p[0] = center[0] + radius * a.cos();
            if dim > 1 {
                p[1] = center[1] + radius * a.sin();
            }
            p
        })
        .collect()
}

/// `count` robots in rows of `columns` at `spacing`, centred on `center`.
pub fn grid(count: usize, columns: usize, spacing: f64, center: &[f64], dim: usize) -> Vec<Vec<f64>> {
    let rows = count.div_ceil(columns);
    let (w, h) = ((columns.min(count) - 1) as f64 * spacing, (rows - 1) as f64 * spacing);
    (0..count)
        .map(|i| {
            let mut p = vec![0.0; dim];
            p[0] = center[0] - w / 2.0 + (i % columns) as f64 * spacing;
            if dim > 1 {
                p[1] = center[1] - h / 2.0 + (i / columns) as f64 * spacing;
            }
            p
        })
        .collect()
}

/// Every pair (i, j), i < j.
pub fn edges_all(count: usize) -> Vec<(usize, usize)> {
    (0..count).flat_map(|i| (i + 1..count).map(move |j| (i, j))).collect()
}

/// i to i + 1 and the last to the first (one edge for two robots).
pub fn edges_ring(count: usize) -> Vec<(usize, usize)> {
    let mut e: Vec<(usize, usize)> = (0..count).map(|i| (i.min((i + 1) % count), i.max((i + 1) % count))).collect();
    e.sort_unstable();
    e.dedup();
    e
}

/// Each robot joined to its `k` nearest others in `goal` (ties by index), deduplicated.
pub fn edges_nearest(goal: &[Vec<f64>], k: usize) -> Vec<(usize, usize)> {
    let d = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>();
    let mut e = Vec::new();
    for i in 0..goal.len() {
        let mut others: Vec<usize> = (0..goal.len()).filter(|&j| j != i).collect();
        others.sort_by(|&a, &b| d(&goal[i], &goal[a]).total_cmp(&d(&goal[i], &goal[b])).then(a.cmp(&b)));
        for &j in others.iter().take(k) {
            e.push((i.min(j), i.max(j)));
        }
    }
    e.sort_unstable();
    e.dedup();
    e
}

/// The decentralised structure: robot i's inputs see only its own and its neighbours'
/// states. Column-major `nu x nx` mask (true = free).
pub fn graph_mask(robots: usize, dim: usize, edges: &[(usize, usize)]) -> Vec<bool> {
    let (nu, nx) = (2 * dim * robots, 3 * dim * robots);
    let linked = |i: usize, j: usize| i == j || edges.contains(&(i.min(j), i.max(j)));
    (0..nu * nx)
        .map(|idx| linked((idx % nu) / (2 * dim), (idx / nu) / (3 * dim)))
        .collect()
}

/// How many points [`boundary_points`] gives (as a float, so that absurd spacings can be
/// refused before anything is allocated).
pub fn boundary_count(corners: &[Vec<f64>], spacing: f64) -> f64 {
    let m = corners.len();
    let perimeter: f64 = (0..m)
        .map(|i| {
            corners[i]
                .iter()
                .zip(&corners[(i + 1) % m])
                .map(|(x, y)| (y - x) * (y - x))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    (perimeter / spacing - 1e-9).ceil().max(0.0)
}

/// Points at arc length 0, spacing, 2 spacing, ... (< perimeter) along the closed
/// polygon through `corners`, starting at the first corner.
pub fn boundary_points(corners: &[Vec<f64>], spacing: f64) -> Vec<Vec<f64>> {
    let m = corners.len();
    let seg = |i: usize| -> (Vec<f64>, Vec<f64>, f64) {
        let (a, b) = (&corners[i], &corners[(i + 1) % m]);
        let len = a.iter().zip(b).map(|(x, y)| (y - x) * (y - x)).sum::<f64>().sqrt();
        (a.clone(), b.clone(), len)
    };
    let perimeter: f64 = (0..m).map(|i| seg(i).2).sum();
    let count = (perimeter / spacing - 1e-9).ceil().max(0.0) as usize;
    let mut out = Vec::with_capacity(count);
    for p in 0..count {
        let mut s = p as f64 * spacing;
        let mut i = 0;
        loop {
            let (a, b, len) = seg(i);
            if s < len || i == m - 1 {
                let t = if len > 0.0 { s / len } else { 0.0 };
                out.push(a.iter().zip(&b).map(|(x, y)| x + t * (y - x)).collect());
                break;
            }
            s -= len;
            i += 1;
        }
    }
    out
}

/// The formation `shape` rotated in the (first two coordinates') plane about its
/// centroid by `rotation` radians and moved so that its centroid is `target`.
pub fn place_formation(shape: &[Vec<f64>], rotation: f64, target: &[f64]) -> Vec<Vec<f64>> {
    let c = centroid(shape);
    let (s, co) = rotation.sin_cos();
    shape
        .iter()
        .map(|p| {
            let mut d: Vec<f64> = p.iter().zip(&c).map(|(a, b)| a - b).collect();
            if d.len() >= 2 && rotation != 0.0 {
                let (x, y) = (d[0], d[1]);
                d[0] = co * x - s * y;
                d[1] = s * x + co * y;
            }
            d.iter().zip(target).map(|(a, b)| a + b).collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_formations_and_graphs() {
        let p = polygon(4, 1.0, &[0.0, 2.0], 3);
        assert!((p[1][1] - 3.0).abs() < 1e-15 && p[1][0].abs() < 1e-15 && p[0][2] == 0.0);
        let g = grid(5, 2, 1.0, &[0.0, 0.0], 2);
        assert_eq!(g[0], vec![-0.5, -1.0]);
        assert_eq!(g[4], vec![-0.5, 1.0]);
        assert_eq!(edges_all(3), vec![(0, 1), (0, 2), (1, 2)]);
        assert_eq!(edges_ring(4), vec![(0, 1), (0, 3), (1, 2), (2, 3)]);
        assert_eq!(edges_ring(2), vec![(0, 1)]);
        // Nearest neighbours on a line: each robot's 1 nearest.
        let line: Vec<Vec<f64>> = [0.0, 1.0, 3.0].iter().map(|x| vec![*x, 0.0]).collect();
        assert_eq!(edges_nearest(&line, 1), vec![(0, 1), (1, 2)]);
        let m = graph_mask(3, 1, &[(0, 1)]);
        // input row 0 (robot 0), state column 3 (robot 1): linked; column 6 (robot 2): not.
        let at = |r: usize, c: usize| m[r + c * 6];
        assert!(at(0, 3) && !at(0, 6) && at(5, 8) && !at(5, 0));
    }

    #[test]
    fn rectangle_boundary_has_forty_points_at_half_spacing() {
        let corners = vec![vec![2.0, -2.0], vec![2.0, 4.0], vec![-2.0, 4.0], vec![-2.0, -2.0]];
        let pts = boundary_points(&corners, 0.5);
        assert_eq!(pts.len(), 40);
        assert_eq!(pts[0], vec![2.0, -2.0]);
        assert_eq!(pts[1], vec![2.0, -1.5]);
        assert_eq!(pts[12], vec![2.0, 4.0]);
        assert_eq!(pts[13], vec![1.5, 4.0]);
        assert_eq!(pts[20], vec![-2.0, 4.0]);
        assert_eq!(pts[39], vec![1.5, -2.0]);
    }

    #[test]
    fn placed_formation_keeps_shape_and_hits_target() {
        let tri = vec![vec![0.0, 2.0, 0.0], vec![0.0, 3.0, 0.0], vec![3f64.sqrt() / 2.0, 2.5, 0.0]];
        let placed = place_formation(&tri, std::f64::consts::FRAC_PI_2, &[0.0, 0.0, 0.0]);
        let c = centroid(&placed);
        assert!(c.iter().all(|v| v.abs() < 1e-15));
        let d = |p: &[Vec<f64>], i: usize, j: usize| p[i].iter().zip(&p[j]).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
        for (i, j) in [(0, 1), (0, 2), (1, 2)] {
            assert!((d(&placed, i, j) - d(&tri, i, j)).abs() < 1e-14);
        }
        // edge 0->1 points along +y in the goal; rotated by +pi/2 it points along -x.
        assert!((placed[1][0] - placed[0][0] + 1.0).abs() < 1e-15);
    }
}
