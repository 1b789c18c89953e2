//! `flexlab identify SESSION…`: actuator and chain identification from the logs of the
//! identification experiments (`actuator`, `actuator --cal-mass`, `excite`, optionally
//! `rigid-move`); then the observer noise of every variant tuned on the `excite` session
//! and the online variant chosen there (docs/method.md §7.1; `--no-tune-noise` keeps the
//! defaults, as the reference datasets do); writes `params.toml` (the pipeline parameters, exact f64) and prints the
//! values with their uncertainties and condition numbers. Refuses what the data cannot
//! determine (exit status 2, with the reason), and an `-o` file that exists unless
//! `--force`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;

use crate::args::{Force, Json};
use flexlab_estimators::axis_id::{FrictionChoice, FrictionEstimate};
use flexlab_pipeline::identify::{AxisOptions, Identification};
use flexlab_replay::identify::{params_toml, SessionIdentifyError};
use flexlab_report::identify::{identify_and_tune, IdentifyError};

#[derive(Debug, Args)]
pub struct IdentifyCmd {
    /// Session files of the identification experiments (or quoted glob patterns).
    #[arg(required = true, value_name = "SESSION")]
    files: Vec<PathBuf>,
    /// Where to write the parameters.
    #[arg(long, short, default_value = "params.toml", value_name = "FILE")]
    out: PathBuf,
    #[command(flatten)]
    force: Force,
    #[command(flatten)]
    json: Json,
    /// Keep the default observer noise and variant instead of tuning the noise of every
    /// variant on the `excite` session and using the variant that predicts the encoder best
    /// there (docs/method.md §7.1).
    #[arg(long)]
    no_tune_noise: bool,
    /// Sessions of the same rig NOT used to identify: the identified actuator's predicted
    /// force is judged on each, `100·‖F − F̂‖/‖F‖` (docs/method.md §4.1). One of the
    /// identification sessions is refused.
    #[arg(long, num_args = 1.., value_name = "SESSION")]
    validate: Vec<PathBuf>,
    /// With a known force constant (the rig file's `kf_sigma`): the friction law, chosen
    /// by a Wald test at 1 % (`auto`) or forced; overrides the rig file's `friction`
    /// (default: the rig file's, else `auto`).
    #[arg(long, value_parser = ["auto", "symmetric", "asymmetric"])]
    friction: Option<String>,
    /// With a known force constant: the zero-phase low-pass corner (Hz) of the inverse
    /// dynamics (default: five times the rig's `g_dist`, at most a fifth of Nyquist).
    #[arg(long, value_name = "HZ")]
    cutoff: Option<f64>,
}

/// The known-`kf` identification's settings from the flags.
fn axis_options(cmd: &IdentifyCmd) -> anyhow::Result<AxisOptions> {
    let friction = cmd
        .friction
        .as_deref()
        .map(str::parse::<FrictionChoice>)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--{e}"))?;
    if let Some(c) = cmd.cutoff {
        if !(c.is_finite() && c > 0.0) {
            anyhow::bail!("--cutoff {c}: a corner frequency must be finite and > 0 Hz");
        }
    }
    Ok(AxisOptions {
        friction,
        cutoff_hz: cmd.cutoff,
    })
}

/// The known-`kf` actuator fit's figures, each with its σ.
fn print_axis(id: &Identification) {
    let Some(a) = &id.axis else { return };
    let e =
        |x: &flexlab_estimators::axis_id::Estimate| format!("{:.6e} ± {:.2e}", x.value, x.sigma);
    match &a.friction {
        FrictionEstimate::Symmetric { coulomb, viscous } => {
            println!(
                "friction (symmetric): coulomb {} N, viscous {} N·s/m",
                e(coulomb),
                e(viscous)
            );
        }
        FrictionEstimate::Asymmetric {
            coulomb_pos,
            coulomb_neg,
            viscous_pos,
            viscous_neg,
            level_pos,
            level_neg,
        } => {
            println!(
                "friction (asymmetric): coulomb_pos {} N, coulomb_neg {} N, viscous_pos {} \
                 N·s/m, viscous_neg {} N·s/m; levels F_c+ + c = {} N, F_c− − c = {} N",
                e(coulomb_pos),
                e(coulomb_neg),
                e(viscous_pos),
                e(viscous_neg),
                e(level_pos),
                e(level_neg)
            );
        }
    }
    println!(
        "offset {} N; relative residual {:.2} % over {} rows ({}, {:.1} Hz)",
        e(&a.offset),
        a.residual_pct,
        a.samples,
        a.method,
        a.cutoff_hz
    );
}

pub fn run(cmd: IdentifyCmd) -> anyhow::Result<ExitCode> {
    crate::files::check_output(&cmd.out, cmd.force.force, "--out")?;
    let files = crate::files::expand(&cmd.files)?;
    let validate = crate::files::expand(&cmd.validate)?;
    let tune = !cmd.no_tune_noise;
    let (id, skipped) = match identify_and_tune(&files, &validate, &axis_options(&cmd)?, tune) {
        Ok(f) => f,
        Err(IdentifyError::Sessions(
            e @ (SessionIdentifyError::NoRuns
            | SessionIdentifyError::Undetermined(_)
            | SessionIdentifyError::ValidatedInSample { .. }),
        )) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(2));
        }
        Err(e) => return Err(e.into()),
    };
    for (file, name) in &skipped {
        eprintln!(
            "warning: {file}: experiment `{name}` is not an identification experiment; skipped"
        );
    }
    let tuning = &id.observer_tuning;
    let names: Vec<String> = files.iter().map(|f| f.display().to_string()).collect();
    let text = params_toml(&id, &names).context("serialising the parameters")?;
    crate::files::write_whole(&cmd.out, text.as_bytes())?;
    if cmd.json.json {
        println!("{}", serde_json::to_string_pretty(&id)?);
    } else {
        println!(
            "actuator: mass {:.6e} ± {:.2e} kg, kf {:.6e} ± {:.2e} N/A (condition number {:.1})",
            id.mass.value, id.mass.sigma, id.kf.value, id.kf.sigma, id.actuator_condition_number
        );
        print_axis(&id);
        for v in &id.validation {
            println!(
                "validation on {}: predicted force error {:.2} % over {} rows",
                v.run, v.force_error_pct, v.rows
            );
        }
        // Links numbered as docs/method.md §1 and the report number them: link j (k_j,
        // b_j) joins mass j to mass j+1, mass 0 the mover.
        for (j, (k, b)) in id.stiffness.iter().zip(&id.damping).enumerate() {
            println!(
                "link {j}: k{j} = {:.5e} ± {:.1e} N/m, b{j} = {:.4e} ± {:.1e} N·s/m",
                k.value, k.sigma, b.value, b.sigma
            );
        }
        if let Some((k, b, c)) = id.paper_estimate {
            println!("paper rigid-move estimate: k = {k:.4} N/m, b = {b:.4} N·s/m (cond {c:.1})");
        }
        for n in &id.notes {
            println!("note: {n}");
        }
        match tuning {
            Some(t) => {
                for v in &t.variants {
                    let n = &v.noise;
                    println!(
                        "observer noise ({}, tuned on {}): process_force_std {:.3e} N, \
                         actuator_force_std {:.3e} N, reaction_std {:.3e} N (innovation NLL \
                         {:.4}, encoder NLL {:.4} nats/sample)",
                        v.variant,
                        t.tuned_on,
                        n.process_force_std,
                        n.actuator_force_std,
                        n.reaction_std,
                        v.score.nll,
                        v.score.encoder_nll
                    );
                }
                println!("observer used online: {}", t.reason);
                if let (Some(s), Some(tol)) = (t.current_noise_std, t.command_input_tolerance) {
                    println!(
                        "current sensor noise {s:.3e} A RMS on {} (third differences): the observer takes the command where the measured current is within {tol:.3e} A of it (method §7)",
                        t.tuned_on
                    );
                }
            }
            None if cmd.no_tune_noise => {
                println!("observer noise: defaults (--no-tune-noise)")
            }
            None => println!("observer noise: defaults (no `excite` session to tune on)"),
        }
        println!("wrote {}", cmd.out.display());
    }
    Ok(ExitCode::SUCCESS)
}
