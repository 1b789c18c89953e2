//! PNG plots of a replay, in the spirit of the paper's Figs. 6–9, drawn with `plotters`'
//! bitmap backend and an embedded font (Ubuntu Light from `epaint_default_fonts`, through
//! plotters' `ab_glyph` feature: no system font is needed).
//!
//! Memory is bounded: every series is min/max-decimated while streaming into at most
//! [`PlotOptions::buckets`] buckets (each keeps its minimum and maximum with their times;
//! when the buckets fill up, neighbours are merged and the bucket width doubles), so the
//! drawn envelope keeps every peak whatever the length of the replay.
//!
//! Files, in `dir`: `{prefix}_mass{j}.png` for `j = 1..=n` (position estimate against the
//! truth, and the error truth − estimate, in mm), `{prefix}_actuator.png` (current and
//! command in A; encoder position and its estimate in mm) and `{prefix}_force.png`
//! (reaction-force and disturbance estimates in N). See [`plot_files`].

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{check_row, ColumnSet, ExportError, Row, RowSink};

/// What the plots look like.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotOptions {
    /// Most decimation buckets per series (each draws as up to two points): ≥ 2.
    pub buckets: usize,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Put in front of every plot's title (e.g. the session name); may be empty.
    pub title: String,
}

impl Default for PlotOptions {
    fn default() -> Self {
        Self {
            buckets: 2000,
            width: 1600,
            height: 1000,
            title: String::new(),
        }
    }
}

/// The files [`plot_writer`] writes for `columns`, in the order it writes them.
pub fn plot_files(dir: impl AsRef<Path>, prefix: &str, columns: &ColumnSet) -> Vec<PathBuf> {
    let dir = dir.as_ref();
    let mut files: Vec<PathBuf> = (1..=columns.n)
        .map(|j| dir.join(format!("{prefix}_mass{j}.png")))
        .collect();
    files.push(dir.join(format!("{prefix}_actuator.png")));
    files.push(dir.join(format!("{prefix}_force.png")));
    files
}

/// Minimum and maximum of a run of samples, with their times.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Bucket {
    tmin: f64,
    vmin: f64,
    tmax: f64,
    vmax: f64,
}

impl Bucket {
    fn point(t: f64, v: f64) -> Self {
        Self {
            tmin: t,
            vmin: v,
            tmax: t,
            vmax: v,
        }
    }

    fn merge(self, o: Self) -> Self {
        let (tmin, vmin) = if o.vmin < self.vmin {
            (o.tmin, o.vmin)
        } else {
            (self.tmin, self.vmin)
        };
        let (tmax, vmax) = if o.vmax > self.vmax {
            (o.tmax, o.vmax)
        } else {
            (self.tmax, self.vmax)
        };
        Self {
            tmin,
            vmin,
            tmax,
            vmax,
        }
    }
}

fn merge_opt(a: Option<Bucket>, b: Option<Bucket>) -> Option<Bucket> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.merge(b)),
        (a, None) => a,
        (None, b) => b,
    }
}

/// Streaming min/max decimation of several series sampled together.
#[derive(Debug, Clone)]
struct Decimator {
    cap: usize,
    per_bucket: u64,
    filled: u64,
    current: Vec<Option<Bucket>>,
    done: Vec<Vec<Option<Bucket>>>,
    t_first: Option<f64>,
    t_last: f64,
}

impl Decimator {
    fn new(series: usize, buckets: usize) -> Self {
        let cap = buckets.max(2) & !1;
        Self {
            cap,
            per_bucket: 1,
            filled: 0,
            current: vec![None; series],
            done: (0..series).map(|_| Vec::with_capacity(cap)).collect(),
            t_first: None,
            t_last: 0.0,
        }
    }

    /// One sample of every series (non-finite values are skipped).
    fn push(&mut self, t: f64, values: &[f64]) {
        if t.is_finite() {
            self.t_first.get_or_insert(t);
            self.t_last = t;
        }
        for (cur, &v) in self.current.iter_mut().zip(values) {
            if v.is_finite() && t.is_finite() {
                let p = Bucket::point(t, v);
                *cur = Some(cur.map_or(p, |b| b.merge(p)));
            }
        }
        self.filled += 1;
        if self.filled == self.per_bucket {
            self.close_bucket();
            if self.done.first().map_or(0, Vec::len) >= self.cap {
                for d in &mut self.done {
                    let half = d.len() / 2;
                    for i in 0..half {
                        d[i] = merge_opt(d[2 * i], d[2 * i + 1]);
                    }
                    d.truncate(half);
                }
                self.per_bucket *= 2;
            }
        }
    }

    fn close_bucket(&mut self) {
        for (d, c) in self.done.iter_mut().zip(self.current.iter_mut()) {
            d.push(c.take());
        }
        self.filled = 0;
    }

    /// Close the partial last bucket.
    fn finish(&mut self) {
        if self.filled > 0 {
            self.close_bucket();
        }
    }

    /// The decimated series as polylines (split where a bucket had no finite value).
    fn polylines(&self, series: usize) -> Vec<Vec<(f64, f64)>> {
        let mut lines = Vec::new();
        let mut line = Vec::new();
        for b in &self.done[series] {
            match b {
                Some(b) => {
                    if b.tmin <= b.tmax {
                        line.push((b.tmin, b.vmin));
                        if b.tmax > b.tmin || b.vmax != b.vmin {
                            line.push((b.tmax, b.vmax));
                        }
                    } else {
                        line.push((b.tmax, b.vmax));
                        line.push((b.tmin, b.vmin));
                    }
                }
                None => {
                    if !line.is_empty() {
                        lines.push(std::mem::take(&mut line));
                    }
                }
            }
        }
        if !line.is_empty() {
            lines.push(line);
        }
        lines
    }

    fn time_range(&self) -> (f64, f64) {
        match self.t_first {
            Some(a) if self.t_last > a => (a, self.t_last),
            Some(a) => (a - 0.5, a + 0.5),
            None => (0.0, 1.0),
        }
    }
}

/// Series indices in the decimator.
const CURRENT: usize = 0;
const COMMAND: usize = 1;
const POSITION: usize = 2;
const X0_HAT: usize = 3;
const REACTION: usize = 4;
const DISTURBANCE: usize = 5;
const FIXED: usize = 6;
/// Per chain mass `j ≥ 1`: estimate, truth, error.
fn mass_series(j: usize) -> [usize; 3] {
    let b = FIXED + 3 * (j - 1);
    [b, b + 1, b + 2]
}

/// Metres to millimetres in the plots.
const MM: f64 = 1e3;

struct PlotSink {
    dir: PathBuf,
    prefix: String,
    columns: ColumnSet,
    options: PlotOptions,
    decimator: Decimator,
    values: Vec<f64>,
}

const FONT: &str = "sans-serif";

/// Register the embedded font with plotters once per process.
fn register_font() -> Result<(), String> {
    static DONE: OnceLock<Result<(), String>> = OnceLock::new();
    DONE.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT)
            .map_err(|_| "the embedded font did not load".to_string())
    })
    .clone()
}

/// A curve on a panel.
struct Curve<'a> {
    label: &'a str,
    color: RGBColor,
    lines: Vec<Vec<(f64, f64)>>,
    /// Some value was beyond ±[`CLIP`] and drawn at the limit.
    clipped: bool,
}

/// Values beyond ±`CLIP` (plot units) are drawn at the limit (and the panel title says
/// so): plotters' axis ticks cannot span ranges near `f64::MAX`.
const CLIP: f64 = 1e12;

/// The y range of the curves, padded; symmetric around a constant.
fn y_range(curves: &[Curve<'_>]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, v) in curves.iter().flat_map(|c| c.lines.iter().flatten()) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if !lo.is_finite() || !hi.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    if span <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        return (lo - pad, hi + pad);
    }
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// A tick label: 6 significant digits, scientific outside 1e-3..1e5.
fn tick_label(v: f64) -> String {
    // Tick positions are computed in floating point: a tick meant to be 0 can land at
    // ±1e-17. No plotted quantity (mm, µm, N, A, s) has meaningful ticks that small.
    let v = if v.abs() < 1e-12 { 0.0 } else { v };
    if v == 0.0 || !v.is_finite() {
        return format!("{}", if v == 0.0 { 0.0 } else { v });
    }
    let rounded: f64 = format!("{v:.5e}").parse().unwrap_or(v);
    if (1e-3..1e5).contains(&rounded.abs()) {
        format!("{rounded}")
    } else {
        format!("{rounded:e}")
    }
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    t_range: (f64, f64),
    curves: &[Curve<'_>],
) -> Result<(), String> {
    let (y0, y1) = y_range(curves);
    let title = if curves.iter().any(|c| c.clipped) {
        format!("{title} [values beyond ±{CLIP:e} clipped]")
    } else {
        title.to_string()
    };
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 26))
        .margin(12)
        .x_label_area_size(50)
        .y_label_area_size(90)
        .build_cartesian_2d(t_range.0..t_range.1, y0..y1)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
        .label_style((FONT, 18))
        .axis_desc_style((FONT, 20))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| e.to_string())?;
    for c in curves {
        // One pixel wide: plotters joins wider polylines with unbounded miters, which
        // draws spikes at the sharp turns of a min/max envelope.
        let style = c.color.stroke_width(1);
        let legend = c.color.stroke_width(3);
        chart
            .draw_series(c.lines.iter().map(|l| PathElement::new(l.clone(), style)))
            .map_err(|e| e.to_string())?
            .label(c.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], legend));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FONT, 18))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(())
}

const BLUE_EST: RGBColor = RGBColor(31, 119, 180);
const BLACK_TRUTH: RGBColor = RGBColor(20, 20, 20);
const RED_ERR: RGBColor = RGBColor(214, 39, 40);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREEN: RGBColor = RGBColor(44, 160, 44);

impl PlotSink {
    fn title(&self, what: &str) -> String {
        if self.options.title.is_empty() {
            what.to_string()
        } else {
            format!("{}: {what}", self.options.title)
        }
    }

    fn curve<'a>(&self, label: &'a str, color: RGBColor, series: usize) -> Curve<'a> {
        let mut lines = self.decimator.polylines(series);
        let mut clipped = false;
        for (_, v) in lines.iter_mut().flatten() {
            if v.abs() > CLIP {
                *v = v.clamp(-CLIP, CLIP);
                clipped = true;
            }
        }
        Curve {
            label,
            color,
            lines,
            clipped,
        }
    }

    /// Draw one file with one panel per entry of `panels`: (title, y label, curves).
    fn draw_file(
        &self,
        path: &Path,
        panels: &[(String, &str, Vec<Curve<'_>>)],
    ) -> Result<(), ExportError> {
        let err = |message: String| ExportError::Plot {
            path: path.to_path_buf(),
            message,
        };
        let t_range = self.decimator.time_range();
        let root =
            BitMapBackend::new(path, (self.options.width, self.options.height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let areas = root.split_evenly((panels.len().max(1), 1));
        for (area, (title, y_desc, curves)) in areas.iter().zip(panels) {
            draw_panel(area, title, ("time (s)", y_desc), t_range, curves).map_err(err)?;
        }
        root.present().map_err(|e| err(e.to_string()))
    }
}

impl RowSink for PlotSink {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        check_row(&self.dir, &self.columns, row)?;
        let v = &mut self.values;
        v[CURRENT] = row.current;
        v[COMMAND] = row.command;
        v[POSITION] = MM * row.position;
        v[X0_HAT] = MM * row.estimate[0];
        v[REACTION] = row.reaction_force;
        v[DISTURBANCE] = row.disturbance;
        for j in 1..=self.columns.n {
            let [e, t, r] = mass_series(j);
            let est = row.estimate[j];
            v[e] = MM * est;
            match row.aux.filter(|_| self.columns.has_aux) {
                Some(aux) => {
                    v[t] = MM * aux[j - 1];
                    v[r] = MM * (aux[j - 1] - est);
                }
                None => {
                    v[t] = f64::NAN;
                    v[r] = f64::NAN;
                }
            }
        }
        self.decimator.push(row.time_s, &self.values);
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        self.decimator.finish();
        let files = plot_files(&self.dir, &self.prefix, &self.columns);
        for j in 1..=self.columns.n {
            let [e, t, r] = mass_series(j);
            let mut top = vec![self.curve("estimate", BLUE_EST, e)];
            let mut panels = Vec::new();
            if self.columns.has_aux {
                top.insert(0, self.curve("truth (encoder)", BLACK_TRUTH, t));
                panels.push((
                    self.title(&format!("mass {j}: position, estimate vs truth")),
                    "position (mm)",
                    top,
                ));
                panels.push((
                    self.title(&format!("mass {j}: position error (truth - estimate)")),
                    "error (mm)",
                    vec![self.curve("error", RED_ERR, r)],
                ));
            } else {
                panels.push((
                    self.title(&format!("mass {j}: position estimate")),
                    "position (mm)",
                    top,
                ));
            }
            self.draw_file(&files[j - 1], &panels)?;
        }
        let actuator = vec![
            (
                self.title("actuator: current and command"),
                "current (A)",
                vec![
                    self.curve("measured current", BLACK_TRUTH, CURRENT),
                    self.curve("command", ORANGE, COMMAND),
                ],
            ),
            (
                self.title("actuator: position"),
                "position (mm)",
                vec![
                    self.curve("encoder", BLACK_TRUTH, POSITION),
                    self.curve("estimate x0", BLUE_EST, X0_HAT),
                ],
            ),
        ];
        self.draw_file(&files[self.columns.n], &actuator)?;
        let force = vec![(
            self.title("reaction-force and disturbance estimates"),
            "force (N)",
            vec![
                self.curve("reaction force estimate", BLUE_EST, REACTION),
                self.curve("disturbance estimate", GREEN, DISTURBANCE),
            ],
        )];
        self.draw_file(&files[self.columns.n + 1], &force)
    }
}

/// The colours of [`Series::color`], in order: blue, black, red, orange, green, purple.
const PALETTE: [RGBColor; 6] = [
    BLUE_EST,
    BLACK_TRUTH,
    RED_ERR,
    ORANGE,
    GREEN,
    RGBColor(148, 103, 189),
];

/// One curve of a [`Panel`].
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Index into the palette (blue, black, red, orange, green, purple; wraps).
    pub color: usize,
    /// `(x, y)` points; non-finite `y` splits the line.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series from its label, colour and points.
    pub fn new(label: impl Into<String>, color: usize, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            color,
            points,
        }
    }
}

/// One panel of a chart: title, axis labels with units, curves.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Title.
    pub title: String,
    /// x-axis label with its unit.
    pub x_label: String,
    /// y-axis label with its unit.
    pub y_label: String,
    /// Curves.
    pub series: Vec<Series>,
}

/// Draw `panels` stacked into one PNG of `width`×`height` at `path` (the report's
/// identification fits and control responses; the same look as the replay plots).
pub fn chart_png(
    path: impl AsRef<Path>,
    (width, height): (u32, u32),
    panels: &[Panel],
) -> Result<(), ExportError> {
    let path = path.as_ref();
    let err = |message: String| ExportError::Plot {
        path: path.to_path_buf(),
        message,
    };
    register_font().map_err(err)?;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (area, p) in areas.iter().zip(panels) {
        let curves: Vec<Curve<'_>> = p
            .series
            .iter()
            .map(|s| {
                let mut lines = vec![Vec::new()];
                let mut clipped = false;
                for &(x, y) in &s.points {
                    if x.is_finite() && y.is_finite() {
                        clipped |= y.abs() > CLIP;
                        if let Some(l) = lines.last_mut() {
                            l.push((x, y.clamp(-CLIP, CLIP)));
                        }
                    } else if lines.last().is_some_and(|l| !l.is_empty()) {
                        lines.push(Vec::new());
                    }
                }
                lines.retain(|l| !l.is_empty());
                Curve {
                    label: &s.label,
                    color: PALETTE[s.color % PALETTE.len()],
                    lines,
                    clipped,
                }
            })
            .collect();
        let (mut x0, mut x1) = (f64::INFINITY, f64::NEG_INFINITY);
        for (x, _) in curves.iter().flat_map(|c| c.lines.iter().flatten()) {
            x0 = x0.min(*x);
            x1 = x1.max(*x);
        }
        if !(x0.is_finite() && x1 > x0) {
            (x0, x1) = (0.0, 1.0);
        }
        draw_panel(
            area,
            &p.title,
            (p.x_label.as_str(), p.y_label.as_str()),
            (x0, x1),
            &curves,
        )
        .map_err(err)?;
    }
    root.present().map_err(|e| err(e.to_string()))
}

/// PNG plots of the replay in `dir` (created if missing), file names starting with
/// `prefix` (see [`plot_files`]); drawn at [`RowSink::finish`].
pub fn plot_writer(
    dir: impl AsRef<Path>,
    prefix: &str,
    columns: &ColumnSet,
    options: PlotOptions,
) -> Result<Box<dyn RowSink>, ExportError> {
    let dir = dir.as_ref().to_path_buf();
    std::fs::create_dir_all(&dir).map_err(|source| ExportError::Io {
        path: dir.clone(),
        source,
    })?;
    register_font().map_err(|message| ExportError::Plot {
        path: dir.clone(),
        message,
    })?;
    let series = FIXED + 3 * columns.n;
    Ok(Box::new(PlotSink {
        decimator: Decimator::new(series, options.buckets),
        dir,
        prefix: prefix.to_string(),
        columns: *columns,
        options,
        values: vec![0.0; series],
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_is_bounded_and_keeps_the_extremes() {
        let mut d = Decimator::new(1, 100);
        let n = 1_000_003u64;
        for k in 0..n {
            let t = k as f64;
            let v = if k == 777_777 {
                10.0
            } else if k == 12_345 {
                -10.0
            } else {
                (t * 1e-4).sin()
            };
            d.push(t, &[v]);
        }
        d.finish();
        let buckets = &d.done[0];
        assert!(
            buckets.len() <= 101 && buckets.len() >= 50,
            "{}",
            buckets.len()
        );
        let pts: Vec<_> = d.polylines(0).into_iter().flatten().collect();
        assert!(pts.contains(&(777_777.0, 10.0)));
        assert!(pts.contains(&(12_345.0, -10.0)));
        // Points are in time order.
        assert!(pts.windows(2).all(|w| w[0].0 <= w[1].0));
        assert_eq!(d.time_range(), (0.0, (n - 1) as f64));
    }

    #[test]
    fn non_finite_values_split_the_line() {
        let mut d = Decimator::new(1, 8);
        for k in 0..6 {
            let v = if k == 3 { f64::NAN } else { k as f64 };
            d.push(k as f64, &[v]);
        }
        d.finish();
        assert_eq!(d.polylines(0).len(), 2);
    }
}
