//! One design and one open-loop result as JSON objects (the `summary.json` of
//! `synthesize` and `openloop`, and the Python package's summaries): rendering only.

use crate::baseline::OpenLoopResult;
use crate::objective::rounding::ROUNDING_WARNING;
use crate::problem::Problem;
use crate::synthesis::{Design, Starts};

/// A JSON number, or `null` for a non-finite value.
pub fn json_num(x: f64) -> serde_json::Value {
    serde_json::Number::from_f64(x).map_or(serde_json::Value::Null, serde_json::Value::Number)
}

/// The settings of a run: its stopping tests and, under `solver`, every constant in the
/// form of the problem file's `[solver]` table (so that it can be pasted back as one).
pub fn settings_json(st: &crate::solvers::Settings) -> serde_json::Value {
    let (bb, tr, gn) = (st.barzilai_borwein(), st.newton_tr(), st.gauss_newton());
    serde_json::json!({
        "rule": st.rule().name(),
        "tolerance": json_num(st.tolerance()),
        "gradient_tolerance": json_num(st.gradient_tolerance()),
        "max_iter": st.max_iter(),
        "time_limit": st.time_limit().map(json_num),
        "solver": {
            "memory": st.memory(),
            "line_search": st.line_search().name(),
            "scale": st.scale().name(),
            "wolfe": [json_num(st.wolfe().0), json_num(st.wolfe().1)],
            "bb": {
                "first_step": json_num(bb.first_step()),
                "memory": bb.memory(),
                "acceptance": [json_num(bb.acceptance().0), json_num(bb.acceptance().1)],
                "bounds": [json_num(bb.bounds().0), json_num(bb.bounds().1)],
            },
            "bfgs": {"first_step": json_num(st.bfgs().first_step())},
            "newton_tr": {
                "first_radius": json_num(tr.first_radius()),
                "max_cg": tr.max_cg(),
                "correction": tr.correction(),
                "product_memory": tr.product_memory(),
            },
            "gauss_newton": {"max_cg": gn.max_cg(), "correction": gn.correction()},
        },
    })
}

/// The facts of a design: method, starts, J and its parts, how far rounding moves J
/// (with its warning), J_inf, warm-up, counts, termination, closed-loop facts and the
/// held-out cost.
pub fn design_json(s: &Problem, d: &Design) -> serde_json::Value {
    let o = &d.outcome;
    let mut m = serde_json::Map::new();
    m.insert("problem".into(), s.name.clone().into());
    m.insert("method".into(), o.method.name().into());
    m.insert(
        "start".into(),
        match d.starts {
            Starts::All => "all".into(),
            Starts::One(i) => i.into(),
        },
    );
    m.insert("J".into(), json_num(d.breakdown.total));
    for (n, v) in d.part_names.iter().zip(&d.breakdown.parts) {
        m.insert(n.clone(), json_num(*v));
    }
    m.insert("rounding_sensitivity".into(), json_num(d.rounding));
    if let Some(w) = design_rounding_warning(d.rounding) {
        m.insert("warning".into(), w.into());
    }
    m.insert("design_cost".into(), d.cost.name().into());
    if let Some(e) = &d.infinite {
        m.insert("J_inf".into(), json_num(e.total));
        m.insert("stabilising".into(), (!e.unstable()).into());
    }
    if let Some(w) = &d.warmup {
        m.insert(
            "warmup".into(),
            serde_json::json!({"iterations": w.iterations, "J": json_num(w.cost), "termination": w.termination.name(), "seconds": json_num(w.seconds)}),
        );
    }
    m.insert("iterations".into(), o.iterations.into());
    m.insert("cost_evaluations".into(), o.cost_evaluations.into());
    m.insert("gradient_evaluations".into(), o.gradient_evaluations.into());
    m.insert("hessian_products".into(), o.hessian_products.into());
    m.insert("diverged_trials".into(), o.diverged_trials.into());
    m.insert("resets".into(), o.resets.into());
    m.insert("seconds".into(), json_num(o.seconds));
    m.insert("termination".into(), o.termination.name().into());
    m.insert("termination_detail".into(), o.termination.to_string().into());
    m.insert("gradient_norm".into(), json_num(o.gradient_norm));
    m.insert("returned_iteration".into(), o.returned_iteration.into());
    if o.returned_iteration != o.iterations {
        // A nonmonotone run: the best iterate is returned, the last one was worse.
        m.insert("last".into(), serde_json::json!({"iteration": o.last.0, "J": json_num(o.last.1)}));
    }
    let cl = &d.closed_loop;
    m.insert(
        "closed_loop".into(),
        serde_json::json!({
            "continuous_abscissa": json_num(cl.abscissa),
            "discrete_radius": json_num(cl.radius),
            "excited_continuous_abscissa": json_num(cl.abscissa_excited),
            "excited_discrete_radius": json_num(cl.radius_excited),
            "excited_states": cl.excited.len(),
            "coupling": json_num(cl.coupling),
        }),
    );
    if let Some(h) = &d.holdout {
        let per: Vec<serde_json::Value> = h
            .starts
            .iter()
            .enumerate()
            .map(|(i, e)| serde_json::json!({"index": i, "J": json_num(e.total)}))
            .collect();
        m.insert("holdout".into(), serde_json::json!({"J": json_num(h.total), "starts": per}));
    }
    serde_json::Value::Object(m)
}

/// The warning of an open-loop cost whose [`OpenLoopResult::rounding`] is above
/// [`ROUNDING_WARNING`] (`None` below it): one line, for the table, `summary.json` and the
/// comparison.
pub fn rounding_warning(rho: f64) -> Option<String> {
    (rho > ROUNDING_WARNING).then(|| {
        format!(
            "this open-loop cost {}: moving the inputs and the start by one rounding unit changes it by {rho:.1e} \
             relative (the plant amplifies rounding over the horizon); the time-varying feedback (ddp) or a static gain \
             is the honest figure here",
            reproducible(rho)
        )
    })
}

/// The warning of a static design whose [`Design::rounding`] is above
/// [`ROUNDING_WARNING`] (`None` below it).
pub fn design_rounding_warning(rho: f64) -> Option<String> {
    (rho > ROUNDING_WARNING).then(|| {
        format!(
            "this design's cost {}: moving the gain and the starts by one rounding unit changes it by {rho:.1e} \
             relative (a closed-loop mode that the starts barely excite grows over the horizon: see max Re eig(A-BK) of \
             every state)",
            reproducible(rho)
        )
    })
}

/// "is reproducible to about d significant digits only" for `rho` = 10^-d.
fn reproducible(rho: f64) -> String {
    match (-rho.log10()).floor() {
        d if d >= 1.0 => format!("is reproducible to about {d} significant digits only"),
        _ => "is not reproducible in any digit".to_string(),
    }
}

/// The facts of an open-loop result: J and its parts, counts, termination, the
/// largest violation of the dynamics and how far rounding moves J (with its warning).
pub fn open_loop_json(s: &Problem, r: &OpenLoopResult) -> serde_json::Value {
    let mut m = serde_json::Map::new();
    m.insert("problem".into(), s.name.clone().into());
    m.insert("method".into(), r.method.name().into());
    m.insert("J".into(), json_num(r.cost));
    for (n, v) in s.costs().names().iter().zip(&r.parts) {
        m.insert(n.clone(), json_num(*v));
    }
    m.insert("iterations".into(), r.iterations.into());
    m.insert("evaluations".into(), r.evaluations.into());
    m.insert("seconds".into(), json_num(r.seconds));
    m.insert("termination".into(), r.termination.clone().into());
    m.insert("max_dynamics_violation".into(), json_num(r.max_dynamics_violation));
    m.insert("rounding_sensitivity".into(), json_num(r.rounding));
    if let Some(w) = rounding_warning(r.rounding) {
        m.insert("warning".into(), w.into());
    }
    if let Some(p) = &r.policy {
        m.insert(
            "time_varying_feedback".into(),
            serde_json::json!({
                "law": "u_k = ubar_k - K_k (x_k - xbar_k), ubar = inputs.csv, xbar = trajectory.csv (DDP's own last trajectory)",
                "J": json_num(r.log.last().map_or(f64::NAN, |l| l.1)),
                "gains": "gains.csv (one row per grid point: t, then K_k row by row, k_i_j = gain of input i on state j)",
                "computed": p.origin,
            }),
        );
    }
    serde_json::Value::Object(m)
}
