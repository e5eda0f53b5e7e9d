use trajbench::objective::{Curvature, Objective};
use trajbench::problem::Problem;
use std::time::Instant;

fn dot(a: &[f64], b: &[f64]) -> f64 { a.iter().zip(b).map(|(x, y)| x * y).sum() }

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let s = Problem::load(&args[1]).unwrap();
    let fb = s.feedback(Some(0)).unwrap();
    let n = fb.dim();
    let mut p = if args.len() > 2 {
        let k = trajbench::problem::gain_file::read_matrix(std::path::Path::new(&args[2]), s.nu(), s.ny()).unwrap();
        fb.params(&k)
    } else { vec![0.0; n] };
    let t0 = Instant::now();
    let mut g = vec![0.0; n];
    let mut j = fb.cost_and_gradient(&p, &mut g);
    let g0 = dot(&g, &g).sqrt();
    let flat = trajbench::studies::certificate::flat_entries(&s, &fb, &fb.gain(&p));
    let live: Vec<usize> = (0..n).filter(|&i| !flat[i]).collect();
    let m = live.len();
    let mut radius = 0.1 * dot(&p, &p).sqrt().max(1.0);
    for it in 0..200 {
        // dense Hessian
        let mut h = nalgebra::DMatrix::<f64>::zeros(m, m);
        let mut e = vec![0.0; n];
        let mut hv = vec![0.0; n];
        for (c, &i) in live.iter().enumerate() {
            e[i] = 1.0;
            fb.hessian_product(&p, &e, &mut hv, Curvature::Exact).unwrap();
            e[i] = 0.0;
            for (r, &k) in live.iter().enumerate() { h[(r, c)] = hv[k]; }
        }
        let h = (&h + h.transpose()) * 0.5;
        let eig = h.clone().symmetric_eigen();
        let gl = nalgebra::DVector::from_iterator(m, live.iter().map(|&i| g[i]));
        let qg = eig.eigenvectors.transpose() * &gl;
        let lam = &eig.eigenvalues;
        let lmin = lam.iter().cloned().fold(f64::INFINITY, f64::min);
        let lmax = lam.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let step_norm = |mu: f64| -> f64 { (0..m).map(|k| (qg[k] / (lam[k] + mu)).powi(2)).sum::<f64>().sqrt() };
        let mut accepted = false;
        for _trial in 0..50 {
            // find mu >= max(0,-lmin) with |z| <= radius
            let lo0 = (-lmin).max(0.0);
            let mu = if lmin > 0.0 && step_norm(0.0) <= radius { 0.0 } else {
                let mut lo = lo0 * (1.0 + 1e-12) + 1e-300; let mut hi = lo0 + dot(&g,&g).sqrt()/radius + 1.0;
                if step_norm(lo) < radius { lo } else {
                    for _ in 0..200 { let mid = 0.5*(lo+hi); if step_norm(mid) > radius { lo = mid } else { hi = mid } }
                    hi }
            };
            let zq: Vec<f64> = (0..m).map(|k| -qg[k] / (lam[k] + mu)).collect();
            let zl = &eig.eigenvectors * nalgebra::DVector::from_vec(zq.clone());
            let pred = -(dot(gl.as_slice(), zl.as_slice()) + 0.5 * (0..m).map(|k| lam[k] * zq[k] * zq[k]).sum::<f64>());
            let mut p1 = p.clone();
            for (r, &i) in live.iter().enumerate() { p1[i] += zl[r]; }
            let mut g1 = vec![0.0; n];
            let j1 = fb.cost_and_gradient(&p1, &mut g1);
            let rho = (j - j1) / pred;
            let zn = zl.norm();
            if !(rho >= 0.25) { radius = 0.25 * zn } else if rho > 0.75 && mu > 0.0 { radius *= 2.0 }
            if rho > 1e-4 && j1 < j {
                p = p1; g = g1; j = j1; accepted = true;
                println!("{it} J {j:.12} |g| {:.3e} rel {:.3e} |z| {zn:.3e} mu {mu:.3e} lmin {lmin:.3e} lmax {lmax:.3e} rho {rho:.3} t {:.2}", dot(&g,&g).sqrt(), dot(&g,&g).sqrt()/g0, t0.elapsed().as_secs_f64());
                break;
            }
        }
        if !accepted { println!("stuck"); break; }
        if dot(&g,&g).sqrt() / g0 < 1e-10 { break; }
    }
}
