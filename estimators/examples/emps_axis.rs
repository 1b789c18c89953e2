//! The EMPS record (a real positioning axis, docs/method.md §4.1): identification with the
//! known drive gain, printed with σ, and its time.
//!
//! `cargo run --release -p flexlab-estimators --example emps_axis [path/to/DATA_EMPS.csv]`

use std::time::Instant;

use flexlab_estimators::axis_id::{
    force_error, identify_axis, AxisIdConfig, AxisIdentification, AxisRun, DriveTiming,
    FrictionChoice, FrictionEstimate,
};

/// The drive gain of the EMPS record (N/V), found by its authors in separate tests.
const GTAU: f64 = 35.15065188248547;

fn read(path: &str) -> Result<(Vec<f64>, Vec<f64>, f64), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{path}: {e}"))?;
    let (mut t, mut q, mut u) = (Vec::new(), Vec::new(), Vec::new());
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<f64> = line
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|e| format!("{path}:{}: {e}", i + 1))?;
        if f.len() < 4 {
            return Err(format!("{path}:{}: {} columns", i + 1, f.len()));
        }
        t.push(f[0]);
        q.push(f[1]);
        u.push(f[3]);
    }
    let ts = match (t.first(), t.last()) {
        (Some(a), Some(b)) if t.len() > 1 => (b - a) / (t.len() - 1) as f64,
        _ => return Err(format!("{path}: too few samples")),
    };
    Ok((q, u, ts))
}

fn show(e: &flexlab_estimators::axis_id::Estimate) -> String {
    format!(
        "{:10.4} ± {:.4}  (regression {:.4}, rest band {:.4}, kf {:.4})",
        e.value, e.sigma, e.sigma_regression, e.sigma_rest_band, e.sigma_kf
    )
}

fn print(id: &AxisIdentification) {
    println!("  mass         {} kg", show(&id.mass));
    match &id.friction {
        FrictionEstimate::Symmetric { coulomb, viscous } => {
            println!("  coulomb      {} N", show(coulomb));
            println!("  viscous      {} N·s/m", show(viscous));
        }
        FrictionEstimate::Asymmetric {
            coulomb_pos,
            coulomb_neg,
            viscous_pos,
            viscous_neg,
            level_pos,
            level_neg,
        } => {
            println!("  Fc+ + c      {} N", show(level_pos));
            println!("  Fc− − c      {} N", show(level_neg));
            println!("  coulomb +    {} N", show(coulomb_pos));
            println!("  coulomb −    {} N", show(coulomb_neg));
            println!("  viscous +    {} N·s/m", show(viscous_pos));
            println!("  viscous −    {} N·s/m", show(viscous_neg));
        }
    }
    println!("  offset       {} N", show(&id.offset));
    if let Some(t) = &id.test {
        println!(
            "  Wald W = {:.2} (χ²₂), p = {:.3e} at α = {}: {}",
            t.statistic,
            t.p_value,
            t.level,
            if t.asymmetric {
                "asymmetric"
            } else {
                "symmetric"
            }
        );
    }
    println!(
        "  cond {:.1}, residual {:.3} %, {} rows ({} at rest), {} at {} Hz, decimation {:?}, \
         rest band {:.2e} m/s",
        id.condition_number,
        id.residual_pct,
        id.samples,
        id.rest_rows,
        id.method,
        id.cutoff_hz,
        id.decimation,
        id.model.rest_velocity
    );
}

fn main() {
    let path = std::env::args().nth(1).unwrap_or_else(|| {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../shared/data/emps/DATA_EMPS.csv"
        )
        .to_string()
    });
    let (q, u, ts) = match read(&path) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let run = |name, q: &'static [f64], u: &'static [f64]| AxisRun {
        name,
        position: q,
        drive: u,
        timing: DriveTiming::HeldCommand,
        kf: GTAU,
        kf_sigma: 0.0,
        ts,
    };
    let q: &'static [f64] = Vec::leak(q);
    let u: &'static [f64] = Vec::leak(u);
    // EMPS's position loop: √(kp·kv·gtau/M) = 121 rad/s ≈ 19 Hz at 95 kg; 20 Hz stated.
    let base = AxisIdConfig::for_bandwidth(20.0);
    // Other corners for a sensitivity study: EMPS_CUTOFFS=20,40,80 (Hz).
    let cutoffs: Vec<f64> = std::env::var("EMPS_CUTOFFS")
        .ok()
        .map(|s| s.split(',').filter_map(|v| v.parse().ok()).collect())
        .unwrap_or_else(|| vec![base.cutoff_hz]);
    for fc in cutoffs {
        for friction in [
            FrictionChoice::Auto,
            FrictionChoice::Symmetric,
            FrictionChoice::Asymmetric,
        ] {
            let cfg = AxisIdConfig {
                cutoff_hz: fc,
                friction,
                ..base
            };
            let start = Instant::now();
            let id = identify_axis(&[run("DATA_EMPS", q, u)], &cfg);
            let elapsed = start.elapsed();
            match id {
                Ok(id) => {
                    println!(
                        "EMPS, {} samples, {friction:?}, in {:.1} ms",
                        q.len(),
                        elapsed.as_secs_f64() * 1e3
                    );
                    print(&id);
                    let h = q.len() / 2;
                    let first = identify_axis(&[run("first half", &q[..h], &u[..h])], &cfg);
                    if let Ok(first) = first {
                        let (pct, rows) =
                            force_error(&first.model, &run("second half", &q[h..], &u[h..]), &cfg)
                                .unwrap_or((f64::NAN, 0));
                        println!(
                            "  first half: residual {:.3} %, on the second half {:.3} % ({rows} rows)",
                            first.residual_pct, pct
                        );
                    }
                }
                Err(e) => println!("EMPS {friction:?}: {e}"),
            }
        }
    }
}
