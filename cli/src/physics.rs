//! `flexlab sim --physics-study`: the method on the rig without and with each `[physics]`
//! option (docs/method.md §1, "Physics the model does not have"), as the Markdown of
//! docs/physics.md ([`flexlab_pipeline::physics`] computes it; this prints it).

use std::process::ExitCode;
use std::time::{Instant, SystemTime};

use anyhow::Context;

use crate::SimArgs;

/// Seeds of the study when `--seeds` is not given.
const DEFAULT_SEEDS: u64 = 3;

pub(crate) fn run(args: SimArgs) -> anyhow::Result<ExitCode> {
    let cfg = args.rig.load()?;
    cfg.simulator("flexlab sim --physics-study")?;
    let n = args.seeds.unwrap_or(DEFAULT_SEEDS);
    let seeds: Vec<u64> = (0..n).map(|i| args.first_seed.saturating_add(i)).collect();
    let t0 = Instant::now();
    let study = flexlab_pipeline::physics::physics_study(&cfg, &seeds, |option, level| {
        eprintln!("[{:>6.1} s] {option}: {level}", t0.elapsed().as_secs_f64());
    });
    if args.json.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&study).context("the study as JSON")?
        );
    } else {
        let rig = match &args.rig.rig {
            Some(path) => format!("--rig {}", path.display()),
            None => format!("--preset {}", args.rig.preset),
        };
        let first = if args.first_seed == 1 {
            String::new()
        } else {
            format!(" --first-seed {}", args.first_seed)
        };
        let preamble = format!(
            "Regenerate (the hand-written \"Reading\" section at the end is not part of the \
             output: keep it):\n\n```sh\ncargo run -- sim --physics-study {rig} --seeds {n}{first} \
             > docs/physics.md\n```\n\nGenerated {} on {}/{} ({} CPUs), flexlab {} ({} \
             profile), in {:.0} s.\n",
            humantime::format_rfc3339_seconds(SystemTime::now()),
            std::env::consts::OS,
            std::env::consts::ARCH,
            std::thread::available_parallelism().map_or(1, |p| p.get()),
            env!("CARGO_PKG_VERSION"),
            if cfg!(debug_assertions) {
                "dev"
            } else {
                "release"
            },
            t0.elapsed().as_secs_f64()
        );
        print!("{}", study.markdown(&preamble));
    }
    let missed = study.misses().len();
    if args.check && missed > 0 {
        eprintln!("{missed} level(s) missed a target on some seed");
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}
