//! The full gradient of J_h against central finite differences: on the paper problems,
//! and on random small systems (random N, n, parameters, dense weights, masks, variants).

use trajbench::cost::{CostSum, CostTerm, EdgeLengthPenalty, Horizon, InputEffort, RigidityPenalty, StateError};
use trajbench::linalg::{gemm, ColMat, SymWeight};
use trajbench::model::{zoh, Formation, PlantStructure, Robot, Team, Variant};
use trajbench::objective::{gradient_check, FeedbackGain, Objective};
use trajbench::problem::Problem;
use trajbench::rollout::Rollout;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
    fn below(&mut self, n: usize) -> usize {
        ((self.next() + 1.0) * 0.5 * n as f64) as usize % n
    }
    fn spd(&mut self, n: usize, floor: f64) -> ColMat {
        let a = ColMat::from_fn(n, n, |_, _| self.next());
        let mut w = ColMat::zeros(n, n);
        gemm(w.view_mut(), false, a.view(), a.view().transpose(), 1.0 / n as f64);
        for i in 0..n {
            w.data[i + i * n] += floor;
        }
        w
    }
}

fn k_ref(rows: usize, cols: usize) -> ColMat {
    ColMat::from_fn(rows, cols, |a, b| 0.001 * (((7 * a + 3 * b) % 11) as f64 - 5.0))
}

#[test]
fn gradient_of_paper_problems_matches_central_differences() {
    for (file, start, stride) in [
        ("paper-table1.toml", Some(0), 1),
        ("paper-openloop.toml", None, 3),
        ("paper-fig1.toml", None, 5),
    ] {
        let s = Problem::load(format!("{}/problems/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let fb = s.feedback(start).unwrap();
        for gain in [ColMat::zeros(s.nu(), s.nx()), k_ref(s.nu(), s.nx())] {
            let p = fb.params(&gain);
            let idx: Vec<usize> = (0..fb.dim()).step_by(stride).collect();
            let c = gradient_check(&fb, &p, Some(&idx), 1e-5);
            assert!(c.normwise < 1e-6 && c.entrywise < 1e-6, "{file}: {c:?}");
        }
    }
}

#[test]
fn gradient_of_random_small_systems_matches_central_differences() {
    let mut rng = Lcg(2024);
    for case in 0..24 {
        let robots = 2 + rng.below(3);
        let dim = 1 + rng.below(3);
        let variant = if rng.next() > 0.0 { Variant::Paper } else { Variant::Derived };
        let mut team = Team::identical(robots, dim, 1.0, 1.0, 1.0, variant);
        for r in team.robots.iter_mut() {
            *r = Robot {
                mass: rng.spd(dim, 0.5).to_nalgebra(),
                damping: rng.spd(dim, 0.5).to_nalgebra(),
                stiffness: rng.spd(dim, 0.5).to_nalgebra(),
                grasp: (nalgebra::DMatrix::identity(dim, dim) + rng.spd(dim, 0.0).to_nalgebra() * 0.3),
            };
        }
        team.validate("random").unwrap();
        let layout = team.layout();
        let (nx, nu) = (layout.nx(), layout.nu());
        let goal: Vec<Vec<f64>> = (0..robots).map(|_| (0..dim).map(|_| rng.next()).collect()).collect();
        let mut edges: Vec<(usize, usize)> = (1..robots).map(|j| (0, j)).collect();
        if robots > 2 {
            edges.push((1, robots - 1));
        }
        let formation = Formation {
            edges: edges.clone(),
            goal: goal.clone(),
        };
        let xe = layout.rest_state(&goal);
        let mut costs = CostSum::new();
        costs
            .add_terminal(
                "terminal",
                1.0,
                StateError::new(SymWeight::from_matrix(rng.spd(nx, 0.0), false).unwrap(), xe.clone()),
            )
            .unwrap();
        let q: Vec<f64> = edges.iter().map(|_| 1.0 + 4.0 * rng.next().abs()).collect();
        costs
            .add_running("rigidity", 1.0, RigidityPenalty::new(layout, edges.clone(), q))
            .unwrap();
        costs
            .add_running(
                "input",
                0.7,
                InputEffort::new(SymWeight::from_matrix(rng.spd(nu, 0.1), true).unwrap()),
            )
            .unwrap();
        costs
            .add_running(
                "state",
                1.0,
                StateError::new(SymWeight::from_matrix(rng.spd(nx, 0.0), false).unwrap(), xe.clone()),
            )
            .unwrap();
        if case % 2 == 0 {
            let w = edges.iter().map(|_| 2.0).collect();
            costs
                .add_running("edge_length", 1.0, EdgeLengthPenalty::from_goal(layout, &formation, w))
                .unwrap();
        }
        let h = [0.05, 0.1][case % 2];
        let plant = zoh(&team.continuous().unwrap(), h);
        let rollout = Rollout::new(plant, xe, costs, 30);
        let starts: Vec<Vec<f64>> = (0..1 + rng.below(3))
            .map(|_| layout.rest_state(&goal.iter().map(|p| p.iter().map(|v| v + rng.next()).collect()).collect::<Vec<_>>()))
            .collect();
        let mask: Vec<bool> = (0..nx * nu).map(|_| case % 3 != 0 || rng.next() > -0.3).collect();
        // Every other case block by block (the plant as block-diagonal plus low rank).
        let rollout = if case % 2 == 1 {
            let st = PlantStructure::of(&team, &rollout.plant).unwrap();
            rollout.with_structure(st)
        } else {
            rollout
        };
        let fb = FeedbackGain::new(rollout, starts, Some(&mask), None).unwrap();
        assert_eq!(fb.structured(), case % 2 == 1);
        let p: Vec<f64> = (0..fb.dim()).map(|_| 0.2 * rng.next()).collect();
        assert!(fb.cost(&p).is_finite());
        let c = gradient_check(&fb, &p, None, 1e-5);
        assert!(
            c.normwise < 1e-6 && c.entrywise < 1e-6,
            "case {case} (N = {robots}, n = {dim}, {variant:?}): {c:?}"
        );
        // Masked entries stay fixed at zero in the gain.
        let g = fb.gain(&p);
        assert!(fb.respects_mask(&g));
    }
}

#[test]
fn zero_gain_cost_equals_its_closed_form() {
    // At K = 0 every start is an equilibrium at rest: e stays e_0, the rigidity and
    // input parts vanish and J = e0' S e0 + T e0' Q e0 exactly.
    for file in ["paper-table1.toml", "paper-fig1.toml", "paper-openloop.toml"] {
        let s = Problem::load(format!("{}/problems/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let fb = s.feedback(None).unwrap();
        let b = fb.breakdown(&ColMat::zeros(s.nu(), s.nx()));
        let xe = s.goal_state();
        let mut want = 0.0;
        for st in &s.starts {
            let e: Vec<f64> = st.iter().zip(&xe).map(|(a, b)| a - b).collect();
            want += s.weights.terminal.quad(&e) + s.horizon * s.weights.state.quad(&e);
        }
        want /= s.starts.len() as f64;
        assert!((b.total - want).abs() <= 1e-12 * want, "{file}: {} vs {want}", b.total);
        assert!(b.parts[1].abs() < 1e-20 && b.parts[2] == 0.0);
    }
}

#[test]
fn divergent_gain_gives_infinite_cost_with_a_flag_never_nan() {
    let s = Problem::load(format!("{}/problems/paper-openloop.toml", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let fb = s.feedback(None).unwrap();
    // A large positive-feedback gain destabilises the loop.
    let k = ColMat::from_fn(s.nu(), s.nx(), |i, j| if i % 6 == j % 9 { -1e3 } else { 0.0 });
    let b = fb.breakdown(&k);
    assert!(b.diverged() && b.total == f64::INFINITY);
    let mut g = vec![1.0; fb.dim()];
    let j = fb.cost_and_gradient(&fb.params(&k), &mut g);
    assert_eq!(j, f64::INFINITY);
    assert!(g.iter().all(|v| v.is_finite()));
}

#[test]
fn structured_evaluation_equals_the_dense_one() {
    // Ring teams with the graph mask: the block-by-block closed loop gives the dense
    // cost and gradient to round-off, for n = 1, 2, 3 and identical or distinct robots.
    for (robots, dim, distinct) in [(12, 2, false), (5, 2, true), (8, 3, false), (4, 3, true)] {
        let text = format!(
            "name = \"t\"\n[model]\nrobots = {robots}\ndim = {dim}\nmass = 1.0\ndamping = 3.4641016151377544\nstiffness = 3.0\n\
             [formation]\nedges = \"ring\"\ngoal = {{ shape = \"polygon\", radius = 1.0, center = [0.0, 0.0] }}\n\
             [[starts]]\nkind = \"centroids\"\ncentroids = [[1.0, -0.5], [0.2, 0.7]]\nrotation = 0.3\n\
             [cost]\nstate = 1.0\ninput = 1.0\nterminal = 1.0\nrigidity = 5.0\n[time]\nhorizon = 2.0\nstep = 0.01\n[synthesis]\nmask = \"graph\"\n"
        );
        let mut s = Problem::from_toml(&text, "test", std::path::Path::new(".")).unwrap();
        if distinct {
            let mut team = s.team.as_ref().unwrap().team.clone();
            team.robots[1].mass *= 1.6;
            team.robots[2].stiffness *= 0.7;
            s = s.with_team(team).unwrap();
        }
        let dense_rollout = s.rollout().unwrap();
        let structure = PlantStructure::of(&s.team.as_ref().unwrap().team, &dense_rollout.plant).unwrap();
        let starts: Vec<Vec<f64>> = s.starts.clone();
        let mask = s.synthesis.mask.clone().unwrap();
        let dense = FeedbackGain::new(dense_rollout.clone(), starts.clone(), Some(&mask), None).unwrap();
        let blocks = FeedbackGain::new(dense_rollout.with_structure(structure), starts, Some(&mask), None).unwrap();
        assert!(blocks.structured() && !dense.structured());
        let p: Vec<f64> = (0..dense.dim()).map(|i| 0.3 * (((i * 7919) % 17) as f64 / 8.0 - 1.0)).collect();
        let (mut g1, mut g2) = (vec![0.0; p.len()], vec![0.0; p.len()]);
        let (j1, j2) = (dense.cost_and_gradient(&p, &mut g1), blocks.cost_and_gradient(&p, &mut g2));
        assert!(((j1 - j2) / j1).abs() < 1e-12, "N = {robots}, n = {dim}: J {j1} vs {j2}");
        let scale = g1.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let off = g1.iter().zip(&g2).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(
            off < 1e-11 * scale,
            "N = {robots}, n = {dim}: gradient off by {off} (scale {scale})"
        );
        // The same parts, start by start.
        let (b1, b2) = (dense.breakdown(&dense.gain(&p)), blocks.breakdown(&blocks.gain(&p)));
        for (a, b) in b1.parts.iter().zip(&b2.parts) {
            assert!((a - b).abs() <= 1e-12 * a.abs().max(1e-12), "{a} vs {b}");
        }
        // A gain that blows the loop up: infinite on both paths, never NaN.
        let wild: Vec<f64> = p.iter().map(|v| -400.0 * v - 50.0).collect();
        let (a, b) = (dense.cost(&wild), blocks.cost(&wild));
        assert!(a == f64::INFINITY && b == f64::INFINITY, "N = {robots}: {a} vs {b}");
        assert!(blocks.breakdown(&blocks.gain(&wild)).diverged());
        // The scenario picks the block path by itself where it pays.
        assert_eq!(s.feedback(None).unwrap().structured(), robots >= 12, "N = {robots}");
    }
}

/// A time-varying running term written only through the public trait:
/// `(1 + k / 100) |u_k|^2` at grid point k. Its value depends on where a piece of the
/// grid starts (`Horizon::first`).
struct RampedInput;

impl RampedInput {
    fn ramp(k: usize) -> f64 {
        1.0 + k as f64 / 100.0
    }
}

impl CostTerm for RampedInput {
    /// The value at grid point 0.
    fn value(&self, _x: &[f64], u: &[f64]) -> f64 {
        u.iter().map(|v| v * v).sum()
    }

    fn value_and_gradient(&self, x: &[f64], u: &[f64], scale: f64, _gx: &mut [f64], gu: &mut [f64]) -> f64 {
        for (g, v) in gu.iter_mut().zip(u) {
            *g += scale * 2.0 * v;
        }
        self.value(x, u)
    }

    fn accumulate(&self, h: &Horizon<'_>, scale: f64, mut grad: Option<(&mut [f64], &mut [f64])>) -> f64 {
        let mut total = 0.0;
        for (k, (u, w)) in h.inputs.chunks_exact(h.nu).zip(h.weights).enumerate() {
            let ramp = Self::ramp(h.first + k);
            total += w * ramp * self.value(&[], u);
            if let Some((_, gu)) = grad.as_mut() {
                for (g, v) in gu[k * h.nu..(k + 1) * h.nu].iter_mut().zip(u) {
                    *g += scale * w * ramp * 2.0 * v;
                }
            }
        }
        total
    }
}

#[test]
fn horizons_cut_into_pieces_give_the_cost_and_gradient_of_one_pass() {
    // The closed-loop run takes the grid in pieces of PASS_CHUNK (and its cost pass in
    // pieces of COST_CHUNK). Horizons just under, at and past the piece boundaries give
    // the cost of one whole pass (the trajectory and `cost_of`, which do not cut), and a
    // gradient that matches central differences; with diagonal weights (terms that
    // overwrite the gradient buffers) and dense ones (buffers zeroed piece by piece), and
    // with a time-varying term that needs each piece's grid index.
    use trajbench::rollout::{COST_CHUNK, PASS_CHUNK};
    let mut rng = Lcg(77);
    let team = Team::identical(2, 2, 1.0, 1.5, 2.0, Variant::Paper);
    let layout = team.layout();
    let (nx, nu) = (layout.nx(), layout.nu());
    let goal = vec![vec![0.0, 1.0], vec![1.0, 1.0]];
    let xe = layout.rest_state(&goal);
    let plant = zoh(&team.continuous().unwrap(), 0.05);
    for (steps, dense) in [
        (PASS_CHUNK - 1, false),
        (PASS_CHUNK, true),
        (PASS_CHUNK + 1, false),
        (2 * PASS_CHUNK + COST_CHUNK + 3, true),
    ] {
        let weight = |n: usize, rng: &mut Lcg| {
            if dense {
                SymWeight::from_matrix(rng.spd(n, 0.2), false).unwrap()
            } else {
                SymWeight::Diagonal((0..n).map(|i| 0.5 + 0.1 * i as f64).collect())
            }
        };
        let mut costs = CostSum::new();
        costs
            .add_terminal("terminal", 1.0, StateError::new(weight(nx, &mut rng), xe.clone()))
            .unwrap();
        costs
            .add_running("rigidity", 2.0, RigidityPenalty::new(layout, vec![(0, 1)], vec![3.0]))
            .unwrap();
        costs.add_running("input", 1.0, InputEffort::new(weight(nu, &mut rng))).unwrap();
        costs
            .add_running("state", 1.0, StateError::new(weight(nx, &mut rng), xe.clone()))
            .unwrap();
        costs.add_running("ramped input", 0.5, RampedInput).unwrap();
        let rollout = Rollout::new(plant.clone(), xe.clone(), costs, steps);
        let x0 = layout.rest_state(&[vec![0.5, -0.5], vec![1.5, 0.2]]);
        let fb = FeedbackGain::new(rollout.clone(), vec![x0.clone()], None, None).unwrap();
        let p: Vec<f64> = (0..fb.dim()).map(|_| 0.1 * rng.next()).collect();
        let gain = fb.gain(&p);
        let whole = rollout.cost_of(&rollout.trajectory(&gain, &x0));
        let cut = fb.breakdown(&gain);
        assert!(
            (cut.total - whole.total).abs() <= 1e-12 * whole.total,
            "{steps} steps: {} vs {}",
            cut.total,
            whole.total
        );
        for (a, b) in cut.parts.iter().zip(&whole.parts) {
            assert!(
                (a - b).abs() <= 1e-12 * whole.total,
                "{steps} steps: parts {:?} vs {:?}",
                cut.parts,
                whole.parts
            );
        }
        let c = gradient_check(&fb, &p, None, 1e-5);
        assert!(c.normwise < 1e-6 && c.entrywise < 1e-6, "{steps} steps: {c:?}");
    }

    // A loop that leaves the bound in a later piece reports the first step that does.
    let plant = trajbench::model::Discrete {
        ad: ColMat::from_fn(2, 2, |i, j| [[1.2, 0.0], [0.1, 0.5]][i][j]),
        bd: ColMat::from_fn(2, 1, |i, _| [0.0, 1.0][i]),
        step: 0.01,
    };
    let mut costs = CostSum::new();
    costs
        .add_running("state", 1.0, StateError::new(SymWeight::Diagonal(vec![1.0, 1.0]), vec![0.0; 2]))
        .unwrap();
    let rollout = Rollout::new(plant, vec![0.0; 2], costs, 3 * PASS_CHUNK);
    let zero = ColMat::zeros(1, 2);
    let states = rollout.trajectory(&zero, &[1.0, 0.0]).states;
    let bound = trajbench::rollout::DIVERGENCE_FACTOR;
    let want = states.data.chunks_exact(2).position(|c| c.iter().any(|v| v.abs() > bound));
    assert!(want.is_some_and(|k| k > PASS_CHUNK), "{want:?}");
    let mut ws = rollout.workspace();
    rollout.load_gain(&zero, &mut ws);
    let ev = rollout.run(&zero, &[1.0, 0.0], &mut ws, None);
    assert_eq!(ev.diverged_at, want);
    assert_eq!(ev.total, f64::INFINITY);
}

/// TOML rows of a column-major matrix.
fn toml_rows(m: &ColMat) -> String {
    let rows: Vec<String> = (0..m.rows)
        .map(|i| {
            format!(
                "[{}]",
                (0..m.cols).map(|j| format!("{:?}", m.get(i, j))).collect::<Vec<_>>().join(", ")
            )
        })
        .collect();
    format!("[{}]", rows.join(", "))
}

/// A random plant problem: continuous or discrete, state or output feedback, with or
/// without cross weight and equilibrium, 1-3 starts, a random mask written beside it.
fn random_lti(rng: &mut Lcg, seed: usize, dir: &std::path::Path) -> (Problem, bool) {
    let nx = 2 + rng.below(11);
    let nu = 1 + rng.below(3);
    let output = !seed.is_multiple_of(3);
    let ny = if output { 1 + rng.below(nx) } else { nx };
    let discrete = seed % 4 == 3;
    let m = ColMat::from_fn(nx, nx, |_, _| rng.next());
    let shift = m
        .to_nalgebra()
        .complex_eigenvalues()
        .iter()
        .map(|z| z.re)
        .fold(f64::NEG_INFINITY, f64::max)
        + 0.5;
    let a = if discrete {
        ColMat::from_fn(nx, nx, |i, j| 0.3 * m.get(i, j) / nx as f64 + if i == j { 0.6 } else { 0.0 })
    } else {
        ColMat::from_fn(nx, nx, |i, j| m.get(i, j) - if i == j { shift } else { 0.0 })
    };
    let b = ColMat::from_fn(nx, nu, |_, _| rng.next());
    let joint = rng.spd(nx + nu, 0.2);
    let block = |r0: usize, c0: usize, r: usize, c: usize| ColMat::from_fn(r, c, |i, j| joint.get(r0 + i, c0 + j));
    let (q, r, n) = (block(0, 0, nx, nx), block(nx, nx, nu, nu), block(0, nx, nx, nu));
    let mut text = format!("name = \"random{seed}\"\n[plant]\n");
    let (ka, kb) = if discrete { ("ad", "bd") } else { ("a", "b") };
    text += &format!("{ka} = {}\n{kb} = {}\n", toml_rows(&a), toml_rows(&b));
    if output {
        text += &format!("c = {}\n", toml_rows(&ColMat::from_fn(ny, nx, |_, _| rng.next())));
    }
    let mut x_e = vec![0.0; nx];
    if seed % 2 == 1 {
        // x_e from u_e: A x_e = -B u_e (continuous), (I - Ad) x_e = Bd u_e (discrete).
        let u_e: Vec<f64> = (0..nu).map(|_| rng.next()).collect();
        let bu = b.to_nalgebra() * nalgebra::DVector::from_vec(u_e.clone());
        let lhs = if discrete {
            nalgebra::DMatrix::identity(nx, nx) - a.to_nalgebra()
        } else {
            -a.to_nalgebra()
        };
        x_e = lhs.lu().solve(&bu).unwrap().as_slice().to_vec();
        text += &format!("x_e = {:?}\nu_e = {:?}\n", x_e, u_e);
    }
    let starts = 1 + rng.below(3);
    let states: Vec<Vec<f64>> = (0..starts).map(|_| x_e.iter().map(|v| v + rng.next()).collect()).collect();
    text += &format!("[[starts]]\nkind = \"states\"\nstates = {states:?}\n");
    text += &format!(
        "[cost]\nstate = {}\ninput = {}\nterminal = {}\n",
        toml_rows(&q),
        toml_rows(&r),
        toml_rows(&rng.spd(nx, 0.0))
    );
    let cross = seed % 3 != 2;
    if cross {
        text += &format!("cross = {}\n", toml_rows(&n));
    }
    text += "[time]\nhorizon = 1.0\nstep = 0.02\n";
    let masked = seed.is_multiple_of(2);
    if masked {
        let mask = ColMat::from_fn(nu, ny, |i, j| if (i + j) % 3 == 0 || rng.next() > 0.2 { 1.0 } else { 0.0 });
        let path = dir.join(format!("random{seed}-mask.csv"));
        trajbench::problem::gain_file::write_matrix(&path, &mask).unwrap();
        text += &format!("[synthesis]\nmask = \"random{seed}-mask.csv\"\n");
    }
    (Problem::from_toml(&text, &format!("random{seed}"), dir).unwrap(), !discrete)
}

/// J_h and J_inf gradients of random plants (random nx <= 12, nu, ny, masks; output
/// feedback, cross weights, equilibria; continuous and discrete) against central
/// differences to 1e-6.
#[test]
fn lti_gradients_match_central_differences() {
    let dir = std::env::temp_dir().join(format!("trajbench-lti-fd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = Lcg(99);
    let mut infinite_checked = 0;
    for seed in 0..12 {
        let (p, continuous) = random_lti(&mut rng, seed, &dir);
        let fb = p.feedback(None).unwrap();
        let k: Vec<f64> = (0..fb.dim()).map(|_| 0.1 * rng.next()).collect();
        let c = gradient_check(&fb, &k, None, 1e-5);
        assert!(
            c.normwise < 1e-6 && c.entrywise < 1e-6,
            "J_h of random{seed} ({}): {c:?}",
            p.describe()
        );
        if continuous {
            let ih = p.infinite_horizon(None).unwrap();
            let gain = fb.gain(&k);
            if ih.evaluate(&gain, None).unwrap().unstable() {
                continue;
            }
            let c = gradient_check(&ih, &ih.params(&gain), None, 1e-5);
            assert!(
                c.normwise < 1e-6 && c.entrywise < 1e-6,
                "J_inf of random{seed} ({}): {c:?}",
                p.describe()
            );
            infinite_checked += 1;
        }
    }
    assert!(infinite_checked >= 5, "only {infinite_checked} J_inf gradients checked");
    let _ = std::fs::remove_dir_all(&dir);
}

/// J_inf Hessian-vector products of random continuous plants (output feedback, masks,
/// cross weights, equilibria) against central differences of its gradient, and its
/// Gauss-Newton model symmetric positive semidefinite (`check_hessian`).
#[test]
fn infinite_horizon_hessian_products_match_central_differences_of_the_gradient() {
    let dir = std::env::temp_dir().join(format!("trajbench-inf-hvp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = Lcg(2027);
    let mut checked = 0;
    for seed in 0..24 {
        let (p, continuous) = random_lti(&mut rng, seed, &dir);
        if !continuous {
            continue;
        }
        let ih = p.infinite_horizon(None).unwrap();
        let k: Vec<f64> = (0..ih.dim()).map(|_| 0.1 * rng.next()).collect();
        if ih.evaluate(&ih.gain(&k), None).unwrap().unstable() {
            // Unstable: no Hessian, said in one line.
            let mut hv = vec![0.0; k.len()];
            let e = ih
                .hessian_product(&k, &k, &mut hv, trajbench::objective::Curvature::Exact)
                .unwrap_err();
            assert!(e.to_string().contains("not Hurwitz"), "{e}");
            continue;
        }
        let v: Vec<f64> = (0..ih.dim()).map(|_| rng.next()).collect();
        check_hessian(&ih, &k, &v, &format!("J_inf of random{seed} ({})", p.describe()));
        // What the products keep of their gain: a product at another gain (0.9 K, also
        // stabilising here or skipped) is recomputed, and the kept one has the bits of a
        // fresh objective's.
        use trajbench::objective::Curvature::Exact;
        let fresh = |at: &[f64]| {
            let mut out = vec![0.0; at.len()];
            p.infinite_horizon(None)
                .unwrap()
                .hessian_product(at, &v, &mut out, Exact)
                .map(|_| out)
        };
        let mut kept = vec![0.0; k.len()];
        let other: Vec<f64> = k.iter().map(|x| 0.9 * x).collect();
        if ih.hessian_product(&other, &v, &mut kept, Exact).is_ok() {
            assert_eq!(kept, fresh(&other).unwrap(), "random{seed}: J_inf product at another gain");
            ih.hessian_product(&k, &v, &mut kept, Exact).unwrap();
            assert_eq!(kept, fresh(&k).unwrap(), "random{seed}: J_inf product back at K");
        }
        checked += 1;
    }
    assert!(checked >= 6, "only {checked} J_inf products checked");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Gauss-Newton model of J_inf is its exact Hessian at the LQR gain of state
/// feedback (`E = R K - B'P - N' = 0` there), and away from it differs; from a
/// stabilising gain, gauss-newton is Kleinman's iteration and reaches the LQR gain of
/// the continuous Riccati equation in a handful of iterations (quadratic convergence),
/// newton-tr too.
#[test]
fn gauss_newton_on_j_inf_is_kleinman_iteration_to_the_lqr_gain() {
    use trajbench::objective::Curvature;
    use trajbench::solvers::{minimize, Method, Settings, StopRule};
    let text = "name = \"kleinman\"\n[plant]\na = [[0.0, 1.0, 0.0], [-2.0, -0.3, 1.0], [0.5, 0.0, -1.0]]\n\
b = [[0.0, 1.0], [1.0, 0.0], [0.3, 0.2]]\n[[starts]]\nkind = \"columns\"\n\
matrix = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n[cost]\nstate = [1.0, 2.0, 0.5]\ninput = [0.7, 1.3]\n\
cross = [[0.1, 0.0], [0.0, -0.2], [0.05, 0.1]]\n[time]\nhorizon = \"infinite\"\nstep = 0.01\n";
    let s = Problem::from_toml(text, "kleinman", std::path::Path::new(".")).unwrap();
    let ih = s.infinite_horizon(None).unwrap();
    let c = s.plant.continuous().unwrap();
    let w = &s.weights;
    let (q, r, n) = (
        w.state.to_dense().to_nalgebra(),
        w.input.to_dense().to_nalgebra(),
        w.cross.as_ref().unwrap().to_nalgebra(),
    );
    let (_, k_lqr) = trajbench::model::care(&c.a, &c.b, &q, &r, Some(&n)).unwrap();
    let lqr = ih.params(&ColMat::from_nalgebra(&k_lqr));
    let dim = lqr.len();
    let mut g = vec![0.0; dim];
    let j_lqr = ih.cost_and_gradient(&lqr, &mut g);
    assert!(g.iter().all(|x| x.abs() < 1e-10 * j_lqr), "gradient at the LQR gain: {g:?}");
    let v: Vec<f64> = (0..dim).map(|i| ((i * 5 % 7) as f64 - 3.0) / 3.0).collect();
    let (mut exact, mut gn) = (vec![0.0; dim], vec![0.0; dim]);
    ih.hessian_product(&lqr, &v, &mut exact, Curvature::Exact).unwrap();
    ih.hessian_product(&lqr, &v, &mut gn, Curvature::GaussNewton).unwrap();
    let scale = exact.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(
        exact.iter().zip(&gn).all(|(a, b)| (a - b).abs() <= 1e-9 * scale),
        "{exact:?} vs {gn:?}"
    );
    let zero = vec![0.0; dim];
    ih.hessian_product(&zero, &v, &mut exact, Curvature::Exact).unwrap();
    ih.hessian_product(&zero, &v, &mut gn, Curvature::GaussNewton).unwrap();
    assert!(
        exact.iter().zip(&gn).any(|(a, b)| (a - b).abs() > 1e-3 * scale),
        "exact = Gauss-Newton at K = 0"
    );
    // A is Hurwitz, so K = 0 stabilises.
    let st = Settings::new(StopRule::Rel, 1e-300)
        .unwrap()
        .with_gradient_tolerance(1e-12)
        .unwrap()
        .with_max_iter(200)
        .unwrap();
    for (method, at_most) in [(Method::GaussNewton, 10), (Method::NewtonTr, 15)] {
        let out = minimize(&ih, method, zero.clone(), &st, &mut |_| {}).unwrap();
        let err = out.params.iter().zip(&lqr).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            err <= 1e-8 * lqr.iter().fold(0.0f64, |m, x| m.max(x.abs())) && out.iterations <= at_most,
            "{method:?}: {} iterations, K - K_lqr {err:.3e}, J {} vs {j_lqr}",
            out.iterations,
            out.cost
        );
    }
}

/// The LQ cost by doubling equals the rollout's J_h and gradient on random plants (any
/// number of steps: odd, even, powers of two), and its gradient central differences.
#[test]
fn lq_doubling_equals_the_rollout() {
    let dir = std::env::temp_dir().join(format!("trajbench-lq-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = Lcg(7);
    for seed in 0..8 {
        let (p, _) = random_lti(&mut rng, seed, &dir);
        let steps = [1.0, 0.02, 0.04, 0.25][seed % 4];
        let p = p.with_step(steps).unwrap();
        let dense = p.dense_feedback(None).unwrap();
        let lq = p.dense_feedback(None).unwrap().with_lq(p.lq_horizon(None).unwrap().unwrap());
        assert!(lq.doubling() && !dense.doubling());
        let k: Vec<f64> = (0..dense.dim()).map(|_| 0.1 * rng.next()).collect();
        let (mut g1, mut g2) = (vec![0.0; k.len()], vec![0.0; k.len()]);
        let (j1, j2) = (dense.cost_and_gradient(&k, &mut g1), lq.cost_and_gradient(&k, &mut g2));
        assert!(
            ((j1 - j2) / j1).abs() < 1e-11,
            "random{seed}, {} steps: rollout {j1} vs doubling {j2}",
            p.steps()
        );
        let scale = g1.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in g1.iter().zip(&g2) {
            assert!((a - b).abs() <= 1e-10 * scale, "random{seed}: gradient {a} vs {b}");
        }
        let c = gradient_check(&lq, &k, None, 1e-5);
        assert!(c.normwise < 1e-6, "random{seed}: {c:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `H v` against central differences of the exact gradient, `(g(p + t v) - g(p - t v)) /
/// 2t`, to 1e-6 of the largest entry; and the Gauss-Newton product is symmetric positive
/// semidefinite (`u' G v = v' G u`, `v' G v >= 0`).
fn check_hessian<O: Objective + ?Sized>(fb: &O, p: &[f64], v: &[f64], what: &str) {
    use trajbench::objective::Curvature;
    let n = p.len();
    let mut hv = vec![0.0; n];
    let j = fb.hessian_product(p, v, &mut hv, Curvature::Exact).unwrap();
    assert!((j - fb.cost(p)).abs() <= 1e-12 * j.abs(), "{what}: cost of the Hessian pass");
    let scale = hv.iter().fold(1e-300f64, |m, x| m.max(x.abs()));
    let err = trajbench::objective::hessian_check(fb, p, v).unwrap();
    assert!(err < 1e-6, "{what}: H v vs central differences, relative error {err:e}");
    let u: Vec<f64> = (0..n).map(|i| ((i * 7 % 5) as f64 - 2.0) * 0.3).collect();
    let (mut gu, mut gv) = (vec![0.0; n], vec![0.0; n]);
    fb.hessian_product(p, &u, &mut gu, Curvature::GaussNewton).unwrap();
    fb.hessian_product(p, v, &mut gv, Curvature::GaussNewton).unwrap();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let (a, b) = (dot(&u, &gv), dot(v, &gu));
    assert!(
        (a - b).abs() <= 1e-10 * (a.abs() + b.abs()).max(1e-300),
        "{what}: Gauss-Newton not symmetric: {a} vs {b}"
    );
    assert!(dot(v, &gv) >= -1e-12 * dot(v, v) * scale, "{what}: Gauss-Newton curvature negative");
}

/// Hessian-vector products of J_h on random plants (output feedback, masks, cross
/// weights, equilibria, several starts, discrete plants) and on the paper's problems.
#[test]
fn hessian_vector_products_match_central_differences_of_the_gradient() {
    let dir = std::env::temp_dir().join(format!("trajbench-hvp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = Lcg(4242);
    for seed in 0..12 {
        let (p, _) = random_lti(&mut rng, seed, &dir);
        let fb = p.dense_feedback(None).unwrap();
        let k: Vec<f64> = (0..fb.dim()).map(|_| 0.1 * rng.next()).collect();
        let v: Vec<f64> = (0..fb.dim()).map(|_| rng.next()).collect();
        check_hessian(&fb, &k, &v, &format!("random{seed} ({})", p.describe()));
        // Without the cache of base passes (start by start) the product is the same.
        let uncached = p.dense_feedback(None).unwrap().with_hessian_cache_limit(0.0);
        let (mut a, mut b) = (vec![0.0; k.len()], vec![0.0; k.len()]);
        fb.hessian_product(&k, &v, &mut a, trajbench::objective::Curvature::Exact).unwrap();
        uncached
            .hessian_product(&k, &v, &mut b, trajbench::objective::Curvature::Exact)
            .unwrap();
        assert!(
            a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 1e-12 * x.abs().max(1e-300)),
            "random{seed}: cached vs start by start"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    for (file, start) in [
        ("paper-table1.toml", Some(0)),
        ("paper-openloop.toml", None),
        ("paper-fig1.toml", None),
    ] {
        let s = Problem::load(format!("{}/problems/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let fb = s.feedback(start).unwrap();
        let k = fb.params(&k_ref(s.nu(), s.nx()));
        let v: Vec<f64> = (0..fb.dim()).map(|_| rng.next()).collect();
        check_hessian(&fb, &k, &v, file);
    }
}

/// `2 Jr' Jr v` with the residual Jacobian `Jr` of `residuals` at `p` formed explicitly
/// by central differences (step 1e-6).
fn explicit_gauss_newton(residuals: &dyn Fn(&[f64]) -> Vec<f64>, p: &[f64], v: &[f64]) -> Vec<f64> {
    let eps = 1e-6;
    let cols: Vec<Vec<f64>> = (0..p.len())
        .map(|i| {
            let (mut a, mut b) = (p.to_vec(), p.to_vec());
            a[i] += eps;
            b[i] -= eps;
            residuals(&a)
                .iter()
                .zip(residuals(&b))
                .map(|(x, y)| (x - y) / (2.0 * eps))
                .collect()
        })
        .collect();
    let jv: Vec<f64> = (0..cols[0].len())
        .map(|row| cols.iter().zip(v).map(|(c, vi)| c[row] * vi).sum())
        .collect();
    cols.iter()
        .map(|c| 2.0 * c.iter().zip(&jv).map(|(a, b)| a * b).sum::<f64>())
        .collect()
}

/// The Gauss-Newton product equals `2 Jr' Jr v` with the residual Jacobian `Jr` formed
/// explicitly (central differences of the residuals `r_k = sqrt(c_k) Q^(1/2) e_k`,
/// `sqrt(c_k) R^(1/2) v_k`, `S^(1/2) e_N`) on a small plant with diagonal weights.
#[test]
fn gauss_newton_product_equals_explicit_jacobian_product() {
    use trajbench::objective::Curvature;
    let text = "name = \"gn\"\n[plant]\na = [[0.0, 1.0, 0.0], [-2.0, -0.3, 1.0], [0.5, 0.0, -1.0]]\nb = [[0.0, 1.0], [1.0, 0.0], [0.3, 0.2]]\n\
[[starts]]\nkind = \"states\"\nstates = [[1.0, -0.5, 0.3], [0.2, 0.4, -1.0]]\n[cost]\nstate = [1.0, 2.0, 0.5]\ninput = [0.7, 1.3]\nterminal = [0.4, 0.1, 0.9]\n[time]\nhorizon = 0.5\nstep = 0.05\n";
    let s = Problem::from_toml(text, "gn", std::path::Path::new(".")).unwrap();
    let fb = s.dense_feedback(None).unwrap();
    let (q, r, t): ([f64; 3], [f64; 2], [f64; 3]) = ([1.0, 2.0, 0.5], [0.7, 1.3], [0.4, 0.1, 0.9]);
    let h = 0.05;
    let residuals = |p: &[f64]| -> Vec<f64> {
        let gain = fb.gain(p);
        let mut out = Vec::new();
        for traj in fb.trajectories(&gain) {
            let m = traj.states.cols;
            for k in 0..m {
                let c = if k == 0 || k == m - 1 { 0.5 * h } else { h };
                let w = (c / fb.starts().len() as f64).sqrt();
                (0..3).for_each(|i| out.push(w * q[i].sqrt() * traj.states.get(i, k)));
                (0..2).for_each(|i| out.push(w * r[i].sqrt() * traj.inputs.get(i, k)));
            }
            let w = (1.0 / fb.starts().len() as f64).sqrt();
            (0..3).for_each(|i| out.push(w * t[i].sqrt() * traj.states.get(i, m - 1)));
        }
        out
    };
    let p: Vec<f64> = (0..fb.dim()).map(|i| 0.2 * ((i % 4) as f64 - 1.5)).collect();
    let j: f64 = residuals(&p).iter().map(|x| x * x).sum();
    assert!(
        (j - fb.cost(&p)).abs() < 1e-12 * j,
        "residuals do not reproduce J: {j} vs {}",
        fb.cost(&p)
    );
    let v: Vec<f64> = (0..fb.dim()).map(|i| ((i * 5 % 7) as f64 - 3.0) / 3.0).collect();
    let want = explicit_gauss_newton(&residuals, &p, &v);
    let mut got = vec![0.0; fb.dim()];
    fb.hessian_product(&p, &v, &mut got, Curvature::GaussNewton).unwrap();
    let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    for (a, b) in got.iter().zip(&want) {
        assert!((a - b).abs() <= 1e-7 * scale, "Gauss-Newton {a} vs explicit {b}");
    }
    let mut exact = vec![0.0; fb.dim()];
    fb.hessian_product(&p, &v, &mut exact, Curvature::Exact).unwrap();
    assert!(
        exact.iter().zip(&got).any(|(a, b)| (a - b).abs() > 1e-3 * scale),
        "exact = Gauss-Newton: the test sees no difference"
    );
}

/// Open-loop Hessian-vector products (with respect to the input sequence) against
/// central differences of the adjoint gradient, on random plants (cross weights,
/// equilibria, discrete plants) and on the paper's team problems (rigidity terms), in
/// the inputs and in Riccati coordinates.
#[test]
fn open_loop_hessian_products_match_central_differences_of_the_gradient() {
    let dir = std::env::temp_dir().join(format!("trajbench-ol-hvp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut rng = Lcg(99);
    for seed in 0..8 {
        let (p, _) = random_lti(&mut rng, seed, &dir);
        let ol = p.open_loop(0).unwrap();
        let u: Vec<f64> = (0..ol.dim()).map(|_| 0.3 * rng.next()).collect();
        let v: Vec<f64> = (0..ol.dim()).map(|_| rng.next()).collect();
        check_hessian(&ol, &u, &v, &format!("open loop random{seed} ({})", p.describe()));
    }
    let _ = std::fs::remove_dir_all(&dir);
    for file in ["paper-table1.toml", "paper-openloop.toml"] {
        let s = Problem::load(format!("{}/problems/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap();
        let ol = s.open_loop(0).unwrap();
        let u: Vec<f64> = (0..ol.dim()).map(|_| 0.5 * rng.next()).collect();
        let v: Vec<f64> = (0..ol.dim()).map(|_| rng.next()).collect();
        check_hessian(&ol, &u, &v, &format!("open loop {file}"));
        let riccati = s.open_loop(0).unwrap().with_riccati_coordinates(s.riccati_coordinates().unwrap());
        check_hessian(&riccati, &u, &v, &format!("open loop {file}, Riccati coordinates"));
    }
}

/// The open-loop Gauss-Newton product equals `2 Jr' Jr v` with the residual Jacobian
/// formed explicitly (central differences of the residuals of the simulated inputs).
#[test]
fn open_loop_gauss_newton_product_equals_explicit_jacobian_product() {
    use trajbench::objective::Curvature;
    let text = "name = \"gn\"\n[plant]\na = [[0.0, 1.0, 0.0], [-2.0, -0.3, 1.0], [0.5, 0.0, -1.0]]\nb = [[0.0, 1.0], [1.0, 0.0], [0.3, 0.2]]\n\
[[starts]]\nkind = \"states\"\nstates = [[1.0, -0.5, 0.3]]\n[cost]\nstate = [1.0, 2.0, 0.5]\ninput = [0.7, 1.3]\nterminal = [0.4, 0.1, 0.9]\n[time]\nhorizon = 0.5\nstep = 0.05\n";
    let s = Problem::from_toml(text, "gn", std::path::Path::new(".")).unwrap();
    let ol = s.open_loop(0).unwrap();
    let (q, r, t): ([f64; 3], [f64; 2], [f64; 3]) = ([1.0, 2.0, 0.5], [0.7, 1.3], [0.4, 0.1, 0.9]);
    let h = 0.05;
    let residuals = |p: &[f64]| -> Vec<f64> {
        let sol = ol.solution(p);
        let m = sol.states.cols;
        let mut out = Vec::new();
        for k in 0..m {
            let c: f64 = if k == 0 || k == m - 1 { 0.5 * h } else { h };
            (0..3).for_each(|i| out.push(c.sqrt() * q[i].sqrt() * sol.states.get(i, k)));
            (0..2).for_each(|i| out.push(c.sqrt() * r[i].sqrt() * sol.inputs.get(i, k)));
        }
        (0..3).for_each(|i| out.push(t[i].sqrt() * sol.states.get(i, m - 1)));
        out
    };
    let p: Vec<f64> = (0..ol.dim()).map(|i| 0.2 * ((i % 4) as f64 - 1.5)).collect();
    let j: f64 = residuals(&p).iter().map(|x| x * x).sum();
    assert!(
        (j - ol.cost(&p)).abs() < 1e-12 * j,
        "residuals do not reproduce J: {j} vs {}",
        ol.cost(&p)
    );
    let v: Vec<f64> = (0..ol.dim()).map(|i| ((i * 5 % 7) as f64 - 3.0) / 3.0).collect();
    let want = explicit_gauss_newton(&residuals, &p, &v);
    let mut got = vec![0.0; ol.dim()];
    ol.hessian_product(&p, &v, &mut got, Curvature::GaussNewton).unwrap();
    let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    for (a, b) in got.iter().zip(&want) {
        assert!((a - b).abs() <= 1e-7 * scale, "Gauss-Newton {a} vs explicit {b}");
    }
    // A quadratic cost in linear dynamics: the exact Hessian is the Gauss-Newton one.
    let mut exact = vec![0.0; ol.dim()];
    ol.hessian_product(&p, &v, &mut exact, Curvature::Exact).unwrap();
    for (a, b) in exact.iter().zip(&got) {
        assert!((a - b).abs() <= 1e-12 * scale, "exact {a} vs Gauss-Newton {b} on a quadratic cost");
    }
}

/// The passes in blocks of time (plants of 64 states and more) equal the sequential
/// chains to round-off: cost, parts, gradient, with a tail past the last whole block,
/// an equilibrium and dense weights; their gradient matches central differences; a
/// diverging loop reports the sequential chain's step.
#[test]
fn blocked_passes_equal_the_sequential_chains() {
    use trajbench::rollout::{blocked_eligible, BLOCK, BLOCKED_MIN_STATES};
    let mut rng = Lcg(77);
    let (nx, nu) = (BLOCKED_MIN_STATES + 8, 5);
    let steps = (4 * nx).div_ceil(BLOCK) * BLOCK + 7;
    assert!(blocked_eligible(nx, steps) && !blocked_eligible(nx - 9, steps) && !blocked_eligible(nx, 3 * nx));
    let m = ColMat::from_fn(nx, nx, |_, _| rng.next());
    let plant = trajbench::model::Discrete {
        ad: ColMat::from_fn(nx, nx, |i, j| {
            0.3 * m.get(i, j) / (nx as f64).sqrt() + if i == j { 0.7 } else { 0.0 }
        }),
        bd: ColMat::from_fn(nx, nu, |_, _| 0.1 * rng.next()),
        step: 0.01,
    };
    let xe: Vec<f64> = (0..nx).map(|_| rng.next()).collect();
    let mut costs = CostSum::new();
    costs
        .add_running(
            "state",
            1.0,
            StateError::new(SymWeight::from_matrix(rng.spd(nx, 0.2), false).unwrap(), xe.clone()),
        )
        .unwrap();
    costs
        .add_running(
            "input",
            1.0,
            InputEffort::new(SymWeight::from_matrix(rng.spd(nu, 0.2), false).unwrap()),
        )
        .unwrap();
    costs
        .add_terminal("terminal", 1.0, StateError::new(SymWeight::Diagonal(vec![2.0; nx]), xe.clone()))
        .unwrap();
    let rollout = Rollout::new(plant, xe.clone(), costs, steps);
    let x0: Vec<f64> = xe.iter().map(|v| v + rng.next()).collect();
    let gain = ColMat::from_fn(nu, nx, |_, _| 0.05 * rng.next());
    let (mut blocked, mut sequential) = (rollout.workspace(), rollout.workspace().without_blocks());
    rollout.load_gain(&gain, &mut blocked);
    rollout.load_gain(&gain, &mut sequential);
    assert!(blocked.blocked() && !sequential.blocked());
    let (mut gb, mut gs) = (ColMat::zeros(nu, nx), ColMat::zeros(nu, nx));
    let eb = rollout.run(&gain, &x0, &mut blocked, Some((&mut gb, 1.0)));
    let es = rollout.run(&gain, &x0, &mut sequential, Some((&mut gs, 1.0)));
    assert!((eb.total - es.total).abs() <= 1e-12 * es.total, "{} vs {}", eb.total, es.total);
    for (a, b) in eb.parts.iter().zip(&es.parts) {
        assert!((a - b).abs() <= 1e-12 * es.total, "parts {:?} vs {:?}", eb.parts, es.parts);
    }
    let scale = gs.max_abs();
    assert!(scale > 0.0);
    for (a, b) in gb.data.iter().zip(&gs.data) {
        assert!((a - b).abs() <= 1e-11 * scale, "gradient {a} vs {b}");
    }

    let fb = FeedbackGain::new(rollout.clone(), vec![x0.clone()], None, None).unwrap();
    let p = fb.params(&gain);
    let idx: Vec<usize> = (0..fb.dim()).step_by(7).collect();
    let c = gradient_check(&fb, &p, Some(&idx), 1e-5);
    assert!(c.normwise < 1e-6 && c.entrywise < 1e-6, "blocked: {c:?}");

    // An unstable loop: the first step past the bound is the sequential chain's.
    let grow = ColMat::from_fn(nu, nx, |_, _| 0.0);
    let mut unstable = rollout.clone();
    for i in 0..nx {
        unstable.plant.ad.data[i + i * nx] += 1.5;
    }
    let (mut blocked, mut sequential) = (unstable.workspace(), unstable.workspace().without_blocks());
    unstable.load_gain(&grow, &mut blocked);
    unstable.load_gain(&grow, &mut sequential);
    let (eb, es) = (
        unstable.run(&grow, &x0, &mut blocked, None),
        unstable.run(&grow, &x0, &mut sequential, None),
    );
    assert!(es.diverged_at.is_some());
    assert_eq!(eb.diverged_at, es.diverged_at);
    assert_eq!(eb.total, f64::INFINITY);
}
