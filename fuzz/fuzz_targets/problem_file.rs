//! The problem-file parser and validator on arbitrary bytes: every input must give a
//! scenario or an error, never a panic; a scenario that validates must also build its
//! model and sampled plant without panicking.
//!
//! `cargo +nightly fuzz run problem_file fuzz/corpus/problem_file -- -max_total_time=60`
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use trajbench::problem::Problem;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(s) = Problem::from_toml(text, "fuzz input", Path::new("/nonexistent")) {
        // The [solver] table is checked when it becomes settings: a value or an error.
        let _ = trajbench::synthesis::settings_of(&s);
        // Keep the work per input small: only modest sizes are simulated.
        if s.nx() <= 60 && s.steps() <= 2_000 {
            if let Ok(fb) = s.feedback(None) {
                let _ = trajbench::objective::Objective::cost(&fb, &vec![0.0; trajbench::objective::Objective::dim(&fb)]);
            } else if let Ok(fb) = s.dynamics_feedback(None) {
                // A [dynamics] plant: the cost through its formulas under RK4.
                let _ = trajbench::objective::Objective::cost(&fb, &vec![0.0; trajbench::objective::Objective::dim(&fb)]);
            }
        }
    }
});
