//! One finished design as a row of `runs.csv`: written as soon as the design ends, read
//! back to resume a sweep or merge shards, and summarised into Table I.

use super::Design;
use crate::problem::{fnv1a, Problem};
use crate::solvers::{Method, Settings};

/// A design's outcome in the form `runs.csv` stores it.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRecord {
    /// Identifies the design across runs: problem fingerprint, start, method, settings.
    pub key: String,
    pub start: usize,
    pub centroid: (f64, f64),
    pub method: Method,
    /// `None` when the design failed (see `error`).
    pub cost: Option<f64>,
    pub parts: Vec<f64>,
    pub iterations: u64,
    pub evaluations: u64,
    pub diverged_trials: u64,
    pub resets: u64,
    pub seconds: f64,
    pub termination: String,
    pub gradient_norm: f64,
    /// `gradient_norm` over the design's first gradient norm (NaN when not certified).
    pub relative_gradient: f64,
    /// The certificate's verdict ([`super::certificate::Verdict`], the Hessian formed
    /// only for a stationary design), `not certified: why`, or empty for a failed design.
    pub verdict: String,
    pub excited_abscissa: f64,
    pub excited_radius: f64,
    pub error: String,
}

/// The key of design (start, method) of `scenario` under `settings`.
pub fn design_key(scenario: &Problem, start: usize, method: Method, settings: &Settings) -> String {
    let problem = format!("{:016x}{:?}", scenario.fingerprint(), scenario.starts[start]);
    format!("{:016x}-{start}-{method}-{}", fnv1a(problem.as_bytes()), settings_key(settings))
}

/// The hash of everything in `settings` that changes a design (the last part of a
/// [`design_key`]; a sweep folder's identity).
pub fn settings_key(settings: &Settings) -> String {
    let st = format!(
        "{:?}{}{}{}{}{:?}{:?}{:?}{:?}{:?}{:?}{:?}",
        settings.rule(),
        settings.tolerance(),
        settings.gradient_tolerance(),
        settings.max_iter(),
        settings.memory(),
        settings.line_search(),
        settings.wolfe(),
        settings.barzilai_borwein(),
        settings.bfgs(),
        settings.newton_tr(),
        settings.gauss_newton(),
        settings.time_limit()
    );
    // The linear scale (the default) adds nothing, so the keys of designs made before
    // the scale existed stay theirs.
    let st = match settings.scale() {
        crate::solvers::CostScale::Linear => st,
        scale => format!("{st}{scale:?}"),
    };
    format!("{:016x}", fnv1a(st.as_bytes()))
}

/// The checksum of a row's other fields (FNV-1a of the fields joined by the unit
/// separator), so that a torn, corrupted or edited row is detected.
fn checksum(fields: &[impl AsRef<str>]) -> String {
    let joined: Vec<&str> = fields.iter().map(AsRef::as_ref).collect();
    format!("{:016x}", fnv1a(joined.join("\u{1f}").as_bytes()))
}

fn num(x: f64) -> String {
    if x.is_finite() {
        format!("{x:?}")
    } else {
        String::new()
    }
}

impl RunRecord {
    /// The record of a design (or of its failure).
    pub fn new(key: String, scenario: &Problem, start: usize, method: Method, design: &Result<Design, String>) -> Self {
        // A team start's centroid; other plants have none (empty fields).
        let centroid = match &scenario.team {
            Some(t) => {
                let c = t.starts[start].centroid();
                (c[0], c.get(1).copied().unwrap_or(0.0))
            }
            None => (f64::NAN, f64::NAN),
        };
        let mut r = RunRecord {
            key,
            start,
            centroid,
            method,
            cost: None,
            parts: Vec::new(),
            iterations: 0,
            evaluations: 0,
            diverged_trials: 0,
            resets: 0,
            seconds: 0.0,
            termination: String::new(),
            gradient_norm: f64::NAN,
            relative_gradient: f64::NAN,
            verdict: String::new(),
            excited_abscissa: f64::NAN,
            excited_radius: f64::NAN,
            error: String::new(),
        };
        match design {
            Ok(d) => {
                let o = &d.outcome;
                match &d.infinite {
                    // An infinite-horizon problem's design cost: J_inf (+inf when no
                    // stabilising gain was found), without parts.
                    Some(e) if scenario.infinite => r.cost = Some(e.total),
                    _ => {
                        r.cost = Some(d.breakdown.total);
                        r.parts = d.breakdown.parts.clone();
                    }
                }
                r.iterations = o.iterations;
                r.evaluations = o.cost_evaluations;
                r.diverged_trials = o.diverged_trials;
                r.resets = o.resets;
                r.seconds = o.seconds;
                r.termination = o.termination.name().to_string();
                r.gradient_norm = o.gradient_norm;
                r.excited_abscissa = d.closed_loop.abscissa_excited;
                r.excited_radius = d.closed_loop.radius_excited;
            }
            Err(e) => r.error = e.clone(),
        }
        r
    }

    /// Records the design's certificate (or why it has none).
    pub fn certified(mut self, certificate: &crate::error::Result<super::certificate::Certificate>) -> Self {
        if self.cost.is_some() {
            match certificate {
                Ok(c) => {
                    self.relative_gradient = c.relative_gradient;
                    self.verdict = c.verdict.to_string();
                }
                Err(e) => self.verdict = format!("not certified: {e}"),
            }
        }
        self
    }

    /// A design that ended on its own (not failed, not interrupted) with its verdict
    /// (not one stopped by the sweep's stop token): a resumed sweep keeps it.
    pub fn finished(&self) -> bool {
        self.error.is_empty()
            && self.cost.is_some()
            && self.termination != "interrupted"
            && !self.verdict.contains(super::certificate::INTERRUPTED)
    }

    /// The header of `runs.csv` for cost parts `parts`.
    pub fn header(parts: &[String]) -> Vec<String> {
        let mut h: Vec<String> = ["start", "centroid_x", "centroid_y", "method", "J"].map(String::from).to_vec();
        h.extend(parts.iter().cloned());
        h.extend(
            [
                "iterations",
                "evaluations",
                "diverged_trials",
                "resets",
                "seconds",
                "termination",
                "gradient_norm",
                "relative_gradient",
                "verdict",
                "excited_abscissa",
                "excited_radius",
                "error",
                "key",
                "checksum",
            ]
            .map(String::from),
        );
        h
    }

    /// The CSV fields, in [`RunRecord::header`] order (`nparts` cost parts).
    pub fn fields(&self, nparts: usize) -> Vec<String> {
        let mut f = vec![
            self.start.to_string(),
            num(self.centroid.0),
            num(self.centroid.1),
            self.method.to_string(),
        ];
        f.push(self.cost.map_or(String::new(), num));
        f.extend((0..nparts).map(|i| self.parts.get(i).map_or(String::new(), |v| num(*v))));
        let failed = self.cost.is_none();
        let int = |v: u64| if failed { String::new() } else { v.to_string() };
        f.extend([
            int(self.iterations),
            int(self.evaluations),
            int(self.diverged_trials),
            int(self.resets),
            if failed { String::new() } else { format!("{:.6}", self.seconds) },
            self.termination.clone(),
            num(self.gradient_norm),
            num(self.relative_gradient),
            self.verdict.clone(),
            num(self.excited_abscissa),
            num(self.excited_radius),
            self.error.clone(),
            self.key.clone(),
        ]);
        let sum = checksum(&f);
        f.push(sum);
        f
    }

    /// Parses one row written by [`RunRecord::fields`], its checksum checked; the message
    /// says what is wrong.
    pub fn parse(fields: &[&str], nparts: usize) -> Result<Self, String> {
        let want = 5 + nparts + 14;
        if fields.len() != want {
            return Err(format!("expected {want} fields, found {}", fields.len()));
        }
        if checksum(&fields[..want - 1]) != fields[want - 1] {
            return Err(format!(
                "start {}, {}: the row does not match its checksum (torn, corrupted or edited)",
                fields[0], fields[3]
            ));
        }
        let f = |i: usize, name: &str| -> Result<f64, String> {
            if fields[i].is_empty() {
                return Ok(f64::NAN);
            }
            fields[i]
                .parse::<f64>()
                .map_err(|_| format!("{name}: `{}` is not a number", fields[i]))
        };
        let u = |i: usize, name: &str| -> Result<u64, String> {
            if fields[i].is_empty() {
                return Ok(0);
            }
            fields[i]
                .parse::<u64>()
                .map_err(|_| format!("{name}: `{}` is not a count", fields[i]))
        };
        let start = fields[0]
            .parse::<usize>()
            .map_err(|_| format!("start: `{}` is not an index", fields[0]))?;
        let method: Method = fields[3].parse().map_err(|m: String| format!("method: {m}"))?;
        let cost = f(4, "J")?;
        let o = 5 + nparts;
        let key = fields[o + 12].to_string();
        if key.is_empty() {
            return Err("key: empty".into());
        }
        Ok(RunRecord {
            key,
            start,
            centroid: (f(1, "centroid_x")?, f(2, "centroid_y")?),
            method,
            cost: (!cost.is_nan()).then_some(cost),
            parts: (5..o).map(|i| f(i, "cost part")).collect::<Result<_, _>>()?,
            iterations: u(o, "iterations")?,
            evaluations: u(o + 1, "evaluations")?,
            diverged_trials: u(o + 2, "diverged_trials")?,
            resets: u(o + 3, "resets")?,
            seconds: f(o + 4, "seconds")?,
            termination: fields[o + 5].to_string(),
            gradient_norm: f(o + 6, "gradient_norm")?,
            relative_gradient: f(o + 7, "relative_gradient")?,
            verdict: fields[o + 8].to_string(),
            excited_abscissa: f(o + 9, "excited_abscissa")?,
            excited_radius: f(o + 10, "excited_radius")?,
            error: fields[o + 11].to_string(),
        })
    }
}

/// Writes records as CSV bytes (header first), in the given order.
pub fn records_csv(parts: &[String], records: &[RunRecord]) -> crate::error::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(RunRecord::header(parts))?;
    for r in records {
        w.write_record(r.fields(parts.len()))?;
    }
    w.into_inner().map_err(|e| crate::Error::Solver(format!("csv buffer: {e}")))
}

/// Reads `runs.csv` text: the records that parse, and (line, reason) for those that do not.
pub fn read_records(text: &str, parts: &[String]) -> (Vec<RunRecord>, Vec<(usize, String)>) {
    let mut good = Vec::new();
    let mut bad = Vec::new();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(text.as_bytes());
    let header_ok = reader
        .headers()
        .map(|h| h.iter().map(String::from).collect::<Vec<_>>() == RunRecord::header(parts))
        .unwrap_or(false);
    if !header_ok {
        bad.push((1, "the header does not match this problem's runs.csv columns".to_string()));
        return (good, bad);
    }
    for (i, rec) in reader.records().enumerate() {
        let line = i + 2;
        match rec {
            Ok(r) => match RunRecord::parse(&r.iter().collect::<Vec<_>>(), parts.len()) {
                Ok(x) => good.push(x),
                Err(e) => bad.push((line, e)),
            },
            Err(e) => bad.push((line, e.to_string())),
        }
    }
    // A line cut short by a crash is caught above (wrong field count); if the text does not
    // end with a newline the last row may still parse while cut inside its key: drop it.
    if !text.ends_with('\n') {
        if let Some(last) = good.pop() {
            bad.push((
                good.len() + bad.len() + 2,
                format!("row for start {} {} has no line end (cut short)", last.start, last.method),
            ));
        }
    }
    (good, bad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_bad_rows_are_reported() {
        let r = RunRecord {
            key: "k1".into(),
            start: 3,
            centroid: (2.0, -1.5),
            method: Method::Bfgs,
            cost: Some(12.5),
            parts: vec![1.0, 2.0, 3.0, 6.5],
            iterations: 7,
            evaluations: 9,
            diverged_trials: 0,
            resets: 1,
            seconds: 0.25,
            termination: "cost_change".into(),
            gradient_norm: 0.5,
            relative_gradient: 2e-7,
            verdict: "saddle".into(),
            excited_abscissa: -1e-3,
            excited_radius: 0.99,
            error: String::new(),
        };
        let parts: Vec<String> = ["terminal", "rigidity", "input", "state"].map(String::from).to_vec();
        let text = String::from_utf8(records_csv(&parts, std::slice::from_ref(&r)).unwrap()).unwrap();
        let (good, bad) = read_records(&text, &parts);
        assert_eq!((good, bad), (vec![r.clone()], vec![]));
        let cut = &text[..text.len() - 4];
        let (good, bad) = read_records(cut, &parts);
        assert!(good.is_empty() && bad.len() == 1, "{bad:?}");
        let garbage = format!("{text}1,2,3\n");
        let (good, bad) = read_records(&garbage, &parts);
        assert_eq!(good.len(), 1);
        assert!(bad[0].1.contains("expected 23 fields"), "{bad:?}");
        // A plausible edit of one value: the field count is right, the checksum is not.
        let edited = text.replacen("12.5", "1.0", 1);
        let (good, bad) = read_records(&edited, &parts);
        assert!(good.is_empty(), "{good:?}");
        assert!(bad[0].1.contains("start 3, bfgs: the row does not match its checksum"), "{bad:?}");
        assert!(r.finished());
        assert!(!RunRecord {
            termination: "interrupted".into(),
            ..r.clone()
        }
        .finished());
        // A design whose verdict a Ctrl-C stopped is run again; one with a verdict error
        // of another kind (a cost that is not finite) is kept.
        let stopped = r
            .clone()
            .certified(&Err(crate::error::Error::Solver(super::super::certificate::INTERRUPTED.into())));
        assert!(stopped.verdict.starts_with("not certified: ") && !stopped.finished());
        assert!(r
            .certified(&Err(crate::error::Error::Solver("the cost is not finite".into())))
            .finished());
    }
}
