//! The `flexlab sim` table of a rigid axis (docs/method.md §10): the actuator's
//! identification, the LQR of its position, the state observer against the true mover, the
//! targets, and what does not apply.

use std::fmt::Write;

use flexlab_pipeline::rigid::RigidSimReport;

use crate::sim_table::ident_row;

/// The table `flexlab sim` prints for a rig without chain masses.
pub fn rigid_sim_report(r: &RigidSimReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "flexlab sim — rig `{}` (a rigid axis: no chain masses)\n",
        r.rig
    );
    let _ = writeln!(
        o,
        "Actuator identification (identified on {}; judged on the rig's truth)",
        r.actuator.identified_on.join(", ")
    );
    let _ = writeln!(
        o,
        "  {:<22} {:>14} {:>12} {:>14} {:>10}",
        "parameter", "estimate", "1-σ", "truth", "error %"
    );
    let _ = writeln!(
        o,
        "  two runs (calibration mass {} kg), condition number {:.1}:",
        r.actuator.calibration_mass, r.actuator.condition_number
    );
    for v in &r.actuator.two_runs {
        ident_row(&mut o, v);
    }
    for n in &r.actuator.notes {
        let _ = writeln!(o, "  note: {n}");
    }
    let _ = writeln!(
        o,
        "\nDesign: observer `{}` on [x0, v0]; LQR gain K = [{:.6e} A/m, {:.6e} A·s/m]",
        r.observer,
        r.lqr_gain.first().copied().unwrap_or(f64::NAN),
        r.lqr_gain.get(1).copied().unwrap_or(f64::NAN)
    );
    let _ = writeln!(
        o,
        "\nControl, the actuator to {} mm (figures on the true mover; judged on regulate, \
         regulate-finite)",
        1e3 * r.lqr.target
    );
    let _ = writeln!(
        o,
        "  {:<11} {:>10} {:>11} {:>13} {:>11} {:>13} {:>10} {:>6}",
        "law",
        "settle s",
        "overshoot %",
        "resid RMS µm",
        "offset µm",
        "resid p2p µm",
        "peak A",
        "sat"
    );
    for (name, m) in [("LQR", &r.lqr), ("LQR-finite", &r.lqr_finite)] {
        let settle = m
            .settling_time
            .map_or("never".to_string(), |s| format!("{s:.3}"));
        let _ = writeln!(
            o,
            "  {:<11} {:>10} {:>11.3} {:>13.3} {:>11.3} {:>13.3} {:>10.3} {:>6}",
            name,
            settle,
            m.overshoot_pct,
            1e6 * m.residual_rms,
            1e6 * m.residual_mean,
            1e6 * m.residual_p2p,
            m.peak_current,
            m.saturated_samples
        );
    }
    let e = &r.observer_errors;
    let _ = writeln!(
        o,
        "\nState observer on {} against the true mover (after {} s, {} samples): |x0 − x̂0| \
         max {:.3} µm, RMS {:.3} µm; |v0 − v̂0| max {:.3} mm/s, RMS {:.3} mm/s (peak speed \
         {:.4} m/s)",
        e.judged_on,
        e.convergence_time,
        e.samples,
        1e6 * e.max_position,
        1e6 * e.rms_position,
        1e3 * e.max_velocity,
        1e3 * e.rms_velocity,
        e.peak_velocity
    );
    let _ = writeln!(o, "\nTargets");
    for ch in &r.checks {
        let _ = writeln!(
            o,
            "  [{}] {:<55} {:>12.4} (target {})",
            if ch.pass { "pass" } else { "FAIL" },
            ch.name,
            ch.value,
            ch.target
        );
    }
    for what in &r.not_applicable {
        let _ = writeln!(o, "  does not apply: {what}");
    }
    o
}
