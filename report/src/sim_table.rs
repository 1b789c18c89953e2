//! The plain-text tables of `flexlab sim` ([`sim_report`]) and `flexlab design`
//! ([`design_summary`]) for the terminal; `--json` prints the same reports as JSON instead.

use std::fmt::Write;

use flexlab_pipeline::design::DesignReport;
use flexlab_pipeline::metrics::Identified;
use flexlab_pipeline::sim::SimReport;
use flexlab_pipeline::targets::TARGETS;

pub(crate) fn ident_row(out: &mut String, v: &Identified) {
    // A zero truth has no relative error: the absolute one, marked.
    let error = if v.absolute {
        format!("{:+.3e} abs", v.error)
    } else {
        format!("{:+.4}", v.error_pct)
    };
    let _ = writeln!(
        out,
        "  {:<22} {:>14.6e} {:>12.3e} {:>14.6e} {:>10}",
        v.name, v.value, v.sigma, v.truth, error
    );
}

/// The `flexlab sim` table: the sessions, then one block per step of the method.
pub fn sim_report(r: &SimReport) -> String {
    let mut o = String::new();
    sessions_and_actuator(&mut o, r);
    chain(&mut o, r);
    observers(&mut o, r);
    tuning(&mut o, r);
    control(&mut o, r);
    targets(&mut o, r);
    o
}

/// The sessions each step used, and the actuator identification against the rig's truth.
fn sessions_and_actuator(o: &mut String, r: &SimReport) {
    let _ = writeln!(o, "flexlab sim — rig `{}` ({} chain masses)\n", r.rig, r.n);
    let _ = writeln!(o, "Sessions");
    let _ = writeln!(o, "  identified on: {}", r.identified_on.join(", "));
    let _ = writeln!(
        o,
        "  observers judged on: {} (out of sample); control judged on: {}\n",
        r.validated_on,
        r.control.judged_on.join(", ")
    );
    let _ = writeln!(
        o,
        "Actuator identification (chain detached; identified on {}; judged on the rig's truth)",
        r.actuator.identified_on.join(", ")
    );
    let _ = writeln!(
        o,
        "  {:<22} {:>14} {:>12} {:>14} {:>10}",
        "parameter", "estimate", "1-σ", "truth", "error %"
    );
    ident_row(o, &r.actuator.one_run_kf_over_mass);
    let _ = writeln!(o, "  note: {}", r.actuator.one_run_note);
    let _ = writeln!(
        o,
        "  two runs (calibration mass {} kg), condition number {:.1}:",
        r.actuator.calibration_mass, r.actuator.condition_number
    );
    for v in &r.actuator.two_runs {
        ident_row(o, v);
    }
    for n in &r.actuator.notes {
        let _ = writeln!(o, "  note: {n}");
    }
}

/// Chain identification: the paper's rigid-move estimate and the output-error fit.
fn chain(o: &mut String, r: &SimReport) {
    let p = &r.chain.paper;
    let _ = writeln!(o, "\nChain identification");
    let _ = writeln!(
        o,
        "  paper rigid-move estimate: k = {:.3} N/m ({:.3} × true k0; centre-of-mass factor \
         with perfect signals {:.4}), b = {:.4} N·s/m, cond {:.1}, peak force {:.4} N",
        p.k, p.k_over_true_k0, p.com_factor, p.b, p.condition_number, p.peak_force
    );
    let _ = writeln!(
        o,
        "  output-error fit (relative residual {:.3}):",
        r.chain.fit_relative_residual
    );
    for l in &r.chain.fit {
        ident_row(o, &l.stiffness);
        ident_row(o, &l.damping);
    }
    for n in &r.chain.notes {
        let _ = writeln!(o, "  note: {n}");
    }
}

/// Observer validation: every variant's errors on the validation run, against the observer targets.
fn observers(o: &mut String, r: &SimReport) {
    let _ = writeln!(
        o,
        "\nObserver validation on `{}` (parameters identified on {}; errors after {} s, % of \
         the {} mm step)",
        r.validated_on,
        r.identified_on.join(", "),
        r.observers
            .first()
            .map_or(0.0, |x| x.errors.convergence_time),
        r.observers.first().map_or(0.0, |x| 1e3 * x.errors.step)
    );
    let _ = writeln!(
        o,
        "  {:<11} {:>4} {:>9} {:>9} {:>10} {:>10} {:>8} {:>9}",
        "variant", "mass", "max x %", "rms x %", "max v %*", "rms v %*", "ρ", "τ_slow s"
    );
    for ob in &r.observers {
        for m in &ob.errors.masses {
            let _ = writeln!(
                o,
                "  {:<11} {:>4} {:>9.3} {:>9.3} {:>10.2} {:>10.2} {:>8.5} {:>9.3}",
                ob.variant.to_string(),
                m.mass,
                m.max_position_pct,
                m.rms_position_pct,
                m.max_velocity_pct,
                m.rms_velocity_pct,
                ob.spectral_radius,
                ob.slowest_time_constant
            );
        }
    }
    let _ = writeln!(
        o,
        "  * velocity errors: % of the mass's peak speed over the whole run (during the motion)"
    );
    // Every variant against the observer targets (the checks judge only the one used).
    for ob in &r.observers {
        let (max, rms) = (ob.errors.worst_max_pct(), ob.errors.worst_rms_pct());
        let (max_target, rms_target) = (
            &TARGETS.observer_max_error_pct,
            &TARGETS.observer_rms_error_pct,
        );
        let meets = max_target.met(max) && rms_target.met(rms);
        let _ = writeln!(
            o,
            "  {:<11} on {}: worst max {:.4} %, worst RMS {:.4} % — {} the targets ({}, {})",
            ob.variant.to_string(),
            ob.judged_on,
            max,
            rms,
            if meets { "meets" } else { "MISSES" },
            max_target.text(),
            rms_target.text()
        );
    }
    // The reaction force: the state observer's, judged; the reaction-force observer's, as
    // context (docs/method.md §9).
    let force_target = &TARGETS.observer_reaction_force_error_pct;
    for ob in &r.observers {
        let Some(f) = &ob.reaction_force else {
            continue;
        };
        let (so, rfob) = (&f.state_observer, &f.rfob);
        let _ = writeln!(
            o,
            "  {:<11} reaction force on {} against the rig's true force (RMS {:.2} mN), after {} \
             s: state observer k̂0·(x̂0 − x̂1) + b̂0·(v̂0 − v̂1) RMS error {:.2} mN = {:.2} % — {} \
             {} %; RFOB f̂ {:.2} mN = {:.1} % (context: the low-frequency force, DOB-style, no \
             target)",
            ob.variant.to_string(),
            ob.judged_on,
            1e3 * so.rms_reference,
            f.convergence_time,
            1e3 * so.rms_error,
            so.rms_error_pct,
            if force_target.met(so.rms_error_pct) {
                "meets"
            } else {
                "MISSES"
            },
            force_target.text(),
            1e3 * rfob.rms_error,
            rfob.rms_error_pct
        );
    }
    for ob in &r.observers_default_noise {
        let _ = writeln!(
            o,
            "  {:<11} default noise (untuned), on {}: worst max {:.4} %, worst RMS {:.4} %",
            ob.variant.to_string(),
            ob.judged_on,
            ob.errors.worst_max_pct(),
            ob.errors.worst_rms_pct()
        );
    }
}

/// The observer noise tuned on the excitation run (docs/method.md §7.1).
fn tuning(o: &mut String, r: &SimReport) {
    let t = &r.tuning;
    let _ = writeln!(
        o,
        "\nObserver noise tuned on `{}` (innovation NLL over a log grid, docs/method.md §7.1; \
         the validation run is not used)",
        t.tuned_on
    );
    let _ = writeln!(
        o,
        "  {:<11} {:>11} {:>11} {:>11} {:>11} {:>10} {:>10} {:>7} {:>10}",
        "variant", "σ_F N", "σ_A N", "σ_r N", "σ_x m", "NLL", "enc NLL", "NIS", "ν_f rms N"
    );
    for v in &t.variants {
        let n = &v.noise;
        let _ = writeln!(
            o,
            "  {:<11} {:>11.3e} {:>11.3e} {:>11.3e} {:>11.3e} {:>10.4} {:>10.4} {:>7.3} {:>10.3e}",
            v.variant.to_string(),
            n.process_force_std,
            n.actuator_force_std,
            n.reaction_std,
            n.position_std,
            v.score.nll,
            v.score.encoder_nll,
            v.score.nis,
            v.score.reaction_innovation_rms
        );
        if let Some(d) = &v.default_score {
            let _ = writeln!(
                o,
                "  {:<11} default noise: NLL {:.4}, encoder NLL {:.4}, NIS {:.3} ({} candidates, \
                 {} failed; tuned {})",
                "",
                d.nll,
                d.encoder_nll,
                d.nis,
                v.candidates,
                v.failed,
                if v.tuned.is_empty() {
                    "nothing: no free noise parameter, the defaults".to_string()
                } else {
                    v.tuned.join(", ")
                }
            );
        }
    }
    let _ = writeln!(o, "  used online: {}", t.reason);
}

/// Control: LQR, finite-horizon LQR and PID on the true states (docs/method.md §8).
fn control(o: &mut String, r: &SimReport) {
    let c = &r.control;
    let _ = writeln!(
        o,
        "\nControl, last mass to {} mm (observer {}; figures on true states; judged on {})",
        1e3 * c.lqr.target,
        c.observer,
        c.judged_on.join(", ")
    );
    let _ = writeln!(
        o,
        "  {:<11} {:>10} {:>11} {:>13} {:>13} {:>12} {:>10} {:>6}",
        "law",
        "settle s",
        "overshoot %",
        "resid RMS µm",
        "resid p2p µm",
        "energy J",
        "peak A",
        "sat"
    );
    let mut rows = vec![
        ("LQR", &c.lqr),
        ("LQR-finite", &c.lqr_finite),
        ("PID tuned", &c.pid),
    ];
    for (name, m) in [
        ("PID untuned", &c.pid_untuned),
        ("PID + ZV", &c.pid_zv),
        ("PID + ZVD", &c.pid_zvd),
    ] {
        if let Some(m) = m {
            rows.push((name, m));
        }
    }
    for (name, m) in rows {
        let settle = m
            .settling_time
            .map_or("never".to_string(), |s| format!("{s:.3}"));
        let _ = writeln!(
            o,
            "  {:<11} {:>10} {:>11.3} {:>13.3} {:>13.3} {:>12.3e} {:>10.3} {:>6}",
            name,
            settle,
            m.overshoot_pct,
            1e6 * m.residual_rms,
            1e6 * m.residual_p2p,
            m.final_energy,
            m.peak_current,
            m.saturated_samples
        );
    }
    let g = &c.pid_gains;
    let _ = writeln!(
        o,
        "  PID tuned on the identified model (method §8, \"Baselines\"): kp {:.4}, ki {:.4}, kd {:.4}{}",
        g.kp,
        g.ki,
        g.kd,
        g.derivative_corner
            .map_or(String::new(), |c| format!(", derivative filter {c} rad/s"))
    );
    if let Some(g) = &c.pid_untuned_gains {
        let _ = writeln!(
            o,
            "  PID untuned (hand-set gains): kp {}, ki {}, kd {}",
            g.kp, g.ki, g.kd
        );
    }
    let _ = writeln!(
        o,
        "  PID / LQR residual vibration: {:.1}× tuned{}",
        c.vibration_ratio,
        c.vibration_ratio_untuned
            .map_or(String::new(), |r| format!(", {r:.1}× untuned"))
    );
    if let Some((name, ratio)) = &c.best_baseline {
        let _ = writeln!(
            o,
            "  best baseline by residual vibration: {name}, {ratio:.2}× the LQR's (context, no \
             target)"
        );
    }
    if let Some(q) = &c.quiet {
        let shaped: Vec<String> = q
            .ratios()
            .iter()
            .map(|(name, r)| format!(", {name} {r:.2}× the PID's"))
            .collect();
        let _ = writeln!(
            o,
            "  on the rig's noise-free twin (no current noise, encoder q = {:.0e} m; method §9): \
             PID vibration {:.4} µm{} (context: the set-point's ringing without the sensors' \
             floor)",
            q.encoder_resolution,
            1e6 * q.pid.vibration_rms,
            shaped.concat()
        );
    }
}

/// Every check against its target.
fn targets(o: &mut String, r: &SimReport) {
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
}

/// A short human summary of `flexlab design` (the matrices are in `--json`).
pub fn design_summary(d: &DesignReport) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "state: [{}]", d.state.join(", "));
    let _ = writeln!(o, "LQR gain K: {:?}", d.lqr_gain);
    let _ = writeln!(
        o,
        "DARE relative residual {:.2e}; closed-loop spectral radius {:.6}",
        d.lqr_relative_residual, d.lqr_spectral_radius
    );
    let _ = writeln!(
        o,
        "observer `{}` outputs [{}]; error spectral radius {:.6}, slowest time constant {:.3} s",
        d.observer_variant,
        d.observer_outputs.join(", "),
        d.observer_spectral_radius,
        d.observer_slowest_time_constant
    );
    if d.state.len() == 2 {
        rigid_axis_lines(&mut o, d);
    }
    let _ = writeln!(
        o,
        "(use --json for Φ, Γ, Q, R, H, K, L and every eigenvalue)"
    );
    o
}

/// A rigid axis's design (docs/method.md §10): the law as forces, its closed-loop poles as
/// continuous rates `ln(z)/Ts`, and what does not apply.
fn rigid_axis_lines(o: &mut String, d: &DesignReport) {
    let kf = d.params.actuator.kf;
    let _ = writeln!(
        o,
        "rigid axis (no chain): u = −K·([x0, v0] − [r, 0]) on mass {:.6e} kg, kf {:.6e}; as \
         forces kf·K = [{:.6e} N/m, {:.6e} N·s/m]",
        d.params.actuator.mass,
        kf,
        kf * d.lqr_gain.first().copied().unwrap_or(f64::NAN),
        kf * d.lqr_gain.get(1).copied().unwrap_or(f64::NAN)
    );
    let ts = d.params.ts;
    let poles: Vec<String> = d
        .lqr_closed_loop_eigenvalues
        .iter()
        .map(|[re, im]| {
            let z = num_complex_ln(*re, *im);
            if z.1.abs() < 1e-12 {
                format!("{:.4}", z.0 / ts)
            } else {
                format!("{:.4} ± {:.4}j", z.0 / ts, (z.1 / ts).abs())
            }
        })
        .collect();
    let _ = writeln!(
        o,
        "closed-loop poles ln(z)/Ts: [{}] rad/s",
        poles.join(", ")
    );
    let _ = writeln!(
        o,
        "does not apply: the reaction-force observer's link force, the chain estimates and the \
         vibration figures (no chain); the observer is `encoder` on [x0, v0]"
    );
}

/// `ln z` of `z = re + j·im` as `(ln|z|, arg z)`.
fn num_complex_ln(re: f64, im: f64) -> (f64, f64) {
    (re.hypot(im).ln(), im.atan2(re))
}
