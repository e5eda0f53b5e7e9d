//! Start generators: points along a closed polygon, a formation moved and rotated.

use crate::model::centroid;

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
