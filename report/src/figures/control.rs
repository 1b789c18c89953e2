//! The closed-loop figures: the last mass's response under sensorless LQR and PID with
//! their commands, the residual vibration of both on one log axis, and the set-point
//! sequence. Drawn from the closed-loop sessions the demo recorded, read through the
//! recorder at the paths the demo's runs name: the auxiliary encoders (ground truth the
//! controllers never read), the logged commands and set-points.

use std::path::Path;

use flexlab_export::{chart_png, Panel, Series};
use flexlab_model::RigConfig;
use flexlab_recorder::read_session;
use flexlab_schemas::{AuxEncoders, ControllerEstimate, CurrentCommand};

use super::{envelope, figure, scaled, Samples, WIDE};
use crate::content::{Figure, Section};
use crate::error::{other, Context, Result};
use crate::text::subscript;

/// The closed-loop sessions the figures show, by path.
#[derive(Debug, Clone)]
pub struct ControlLogs<'a> {
    /// Regulation under sensorless LQR.
    pub lqr: &'a Path,
    /// Regulation under the tuned PID baseline.
    pub pid: &'a Path,
    /// Every baseline's regulation, named as its session (`pid` first), for the
    /// comparison figure.
    pub baselines: Vec<(&'a str, &'a Path)>,
    /// The set-point sequence under sensorless LQR.
    pub track: &'a Path,
}

/// A session's last-mass position (m), commands (A) and logged set-points (m).
struct Response {
    tip: Samples,
    command: Samples,
    target: Samples,
}

/// Read the response of the session at `path` (the recorder's decoded messages).
fn response(path: &Path, ts: f64) -> Result<Response> {
    let s = read_session(path).context(|| format!("reading {}", path.display()))?;
    let tip = s
        .decode_all::<AuxEncoders>()
        .map_err(other)?
        .into_iter()
        .filter_map(|m| {
            m.positions
                .last()
                .map(|&x| (m.index, 1, m.index as f64 * ts, x))
        })
        .collect();
    let command = s
        .decode_all::<CurrentCommand>()
        .map_err(other)?
        .into_iter()
        .map(|m| (m.index, 1, m.index as f64 * ts, m.current()))
        .collect();
    let target = s
        .decode_all::<ControllerEstimate>()
        .map_err(other)?
        .into_iter()
        .filter_map(|m| m.target.map(|r| (m.index, 1, m.index as f64 * ts, r)))
        .collect();
    Ok(Response {
        tip,
        command,
        target,
    })
}

/// Draw the closed-loop figures into `plots`; their figures link them relative to `out`.
pub fn control_figures(
    cfg: &RigConfig,
    logs: &ControlLogs<'_>,
    plots: &Path,
    out: &Path,
) -> Result<Vec<Figure>> {
    let lqr = response(logs.lqr, cfg.ts)?;
    let pid = response(logs.pid, cfg.ts)?;
    let track = response(logs.track, cfg.ts)?;
    let baselines = logs
        .baselines
        .iter()
        .map(|(name, path)| Ok((*name, response(path, cfg.ts)?)))
        .collect::<Result<Vec<_>>>()?;
    Ok(vec![
        lqr_vs_pid(cfg, &lqr, &baselines, plots, out)?,
        residual(cfg, &lqr, &pid, plots, out)?,
        set_points(cfg, &track, plots, out)?,
    ])
}

/// The last mass under LQR and every baseline, and their commands (the paper's Fig. 4,
/// with every baseline on the same axes).
fn lqr_vs_pid(
    cfg: &RigConfig,
    lqr: &Response,
    baselines: &[(&str, Response)],
    plots: &Path,
    out: &Path,
) -> Result<Figure> {
    let r = cfg.target;
    let path = plots.join("control_lqr_vs_pid.png");
    let last = cfg.n();
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                format!(
                    "last mass x{} to {} mm: sensorless LQR vs the baselines (auxiliary encoder)",
                    subscript(last),
                    1e3 * r
                ),
                "time (s)",
                "position (mm)",
                std::iter::once(Series::from_samples("target", 1, &mm(&lqr.target)).as_band())
                    .chain(std::iter::once(Series::from_samples(
                        "sensorless LQR",
                        0,
                        &mm(&lqr.tip),
                    )))
                    .chain(
                        baselines
                            .iter()
                            .enumerate()
                            .map(|(i, (name, b))| Series::from_samples(*name, 3 + i, &mm(&b.tip))),
                    )
                    .collect(),
            ),
            Panel::new(
                "motor current commands",
                "time (s)",
                "current (A)",
                std::iter::once(Series::from_samples("sensorless LQR", 0, &lqr.command))
                    .chain(
                        baselines
                            .iter()
                            .enumerate()
                            .map(|(i, (name, b))| Series::from_samples(*name, 3 + i, &b.command)),
                    )
                    .collect(),
            ),
        ],
    )
    .map_err(other)?;
    Ok(figure(
        Section::Control,
        "LQR vs the baselines",
        &path,
        out,
        "The last mass, measured by its auxiliary encoder (ground truth the controllers never \
         read), and the commanded currents: sensorless LQR and every baseline (the PID tuned on \
         the identified model, alone and behind its ZV and ZVD set-point shapers, and the PID's \
         hand-set gains), on the same axes."
            .into(),
    ))
}

/// Millimetres from metres.
fn mm(v: &Samples) -> Samples {
    scaled(v, |x| 1e3 * x)
}

/// |x_n − r| over the last second, and its envelope over ±50 ms, on one log axis.
fn residual(
    cfg: &RigConfig,
    lqr: &Response,
    pid: &Response,
    plots: &Path,
    out: &Path,
) -> Result<Figure> {
    let (r, ts, last) = (cfg.target, cfg.ts, cfg.n());
    let last_second = |v: &Samples| -> Samples {
        let t_end = v.last().map_or(0.0, |p| p.2);
        v.iter()
            .filter(|p| p.2 > t_end - 1.0)
            .map(|&(k, s, t, x)| (k, s, t, 1e6 * (x - r)))
            .collect()
    };
    let half = (0.05 / ts).round() as usize;
    let floor = 0.5e6 * cfg.encoder_resolution;
    let (pid_last, lqr_last) = (last_second(&pid.tip), last_second(&lqr.tip));
    let abs_floor = |v: &Samples| scaled(v, |x| x.abs().max(floor));
    let path = plots.join("control_residual.png");
    let span = |v: &Samples| {
        (
            v.first().map_or(0.0, |p| p.2),
            v.last().map_or(1.0, |p| p.2),
        )
    };
    let (t0, t1) = span(&lqr_last);
    chart_png(
        &path,
        WIDE,
        &[Panel::new(
            format!(
                "residual vibration over the last second, |x{} − r|: PID and sensorless LQR",
                subscript(last)
            ),
            "time (s)",
            "|x − r| (µm, log)",
            vec![
                Series::from_samples("PID |x − r|", 3, &abs_floor(&pid_last)).as_band(),
                Series::from_samples(
                    "PID envelope (±50 ms)",
                    3,
                    &envelope(&pid_last, half, floor),
                ),
                Series::from_samples("LQR |x − r|", 0, &abs_floor(&lqr_last)).as_band(),
                Series::from_samples(
                    "LQR envelope (±50 ms)",
                    0,
                    &envelope(&lqr_last, half, floor),
                ),
                Series::new(
                    format!("encoder resolution ({} µm)", 1e6 * cfg.encoder_resolution),
                    1,
                    vec![(t0, 2.0 * floor), (t1, 2.0 * floor)],
                ),
            ],
        )
        .log()],
    )
    .map_err(other)?;
    Ok(figure(
        Section::Control,
        "Residual vibration",
        &path,
        out,
        format!(
            "The last mass's distance from the target over the last second of each run, PID and \
             sensorless LQR on one logarithmic axis (µm): the light bands are |x{n} − r| sample \
             by sample, the lines their envelope over ±50 ms. Values below half the encoder's \
             resolution are drawn at it.",
            n = subscript(last)
        ),
    ))
}

/// The set-point sequence: the last mass against the logged set-points, and the command.
fn set_points(cfg: &RigConfig, trk: &Response, plots: &Path, out: &Path) -> Result<Figure> {
    let last = cfg.n();
    let path = plots.join("control_track.png");
    chart_png(
        &path,
        WIDE,
        &[
            Panel::new(
                "set-point sequence (sensorless LQR): last mass",
                "time (s)",
                "position (mm)",
                vec![
                    Series::from_samples("set-point (logged)", 1, &mm(&trk.target)).as_band(),
                    Series::from_samples(
                        format!("x{} (auxiliary encoder)", subscript(last)),
                        0,
                        &mm(&trk.tip),
                    ),
                ],
            ),
            Panel::new(
                "motor current command",
                "time (s)",
                "current (A)",
                vec![Series::from_samples("command", 0, &trk.command)],
            ),
        ],
    )
    .map_err(other)?;
    Ok(figure(
        Section::Track,
        "Set-point sequence",
        &path,
        out,
        "Sensorless LQR to the target, then to half of it from 1.5 s (the set-point the \
         controller logged with every estimate)."
            .into(),
    ))
}
