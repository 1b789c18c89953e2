//! PNG plots of a replay, in the spirit of the paper's Figs. 6–9, drawn with `plotters`'
//! bitmap backend and an embedded font (Ubuntu Light from `epaint_default_fonts`, through
//! plotters' `ab_glyph` feature: no system font is needed).
//!
//! Memory is bounded: every series is min/max-decimated while streaming into at most
//! [`PlotOptions::buckets`] buckets (each keeps its minimum and maximum with their times;
//! when the buckets fill up, neighbours are merged and the bucket width doubles), so the
//! drawn envelope keeps every peak whatever the length of the replay. At drawing, each
//! polyline is reduced once more to at most four points per pixel column
//! ([`decimate_per_column`]).
//!
//! A line never bridges missing data: a sample whose index does not follow the previous
//! one, or which begins a new segment (a gap, a rig restart), starts a new polyline
//! ([`split_at_gaps`] for whole series; the streaming decimator does the same).
//!
//! Ground truth is drawn as a wide, light band underneath and the estimate as a thin dark
//! line on top, so both stay visible where they agree; the legend shows both. Errors are
//! in µm (positions), mm/s (velocities) and mN (forces).
//!
//! Every text drawn is in glyphs the embedded font has (`x0_hat`, `f_hat`: no combining
//! accents, no subscripts); each panel's legend has its own strip between the title and
//! the plotting area, so it never covers a trace.
//!
//! Files, in `dir`: `{prefix}_mass{j}.png` for `j = 1..=n` (position estimate against the
//! truth in mm with the set-point when the replay had a control law, and the error
//! truth − estimate in µm), `{prefix}_velocity{j}.png` (velocity
//! estimate against the reference velocity from the encoders, and the error, mm/s),
//! `{prefix}_actuator.png` (current, logged and replayed command in A; encoder position
//! and its estimate in mm) and `{prefix}_force.png` (reaction-force estimate against the reference from the
//! encoders and the first link, its error in mN, and the disturbance estimate). See
//! [`plot_files`].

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
    files.extend((1..=columns.n).map(|j| dir.join(format!("{prefix}_velocity{j}.png"))));
    files.push(dir.join(format!("{prefix}_actuator.png")));
    files.push(dir.join(format!("{prefix}_force.png")));
    files
}

/// Split a series of samples `(index, segment, x, y)` into polylines: a new one begins
/// where the index does not follow the previous sample's (a gap), where the segment
/// changes (a restart, even with the numbering going on), and around a non-finite `x` or
/// `y` (left out).
pub fn split_at_gaps(samples: &[(u64, u64, f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut lines: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut line = Vec::new();
    let mut prev: Option<(u64, u64)> = None;
    for &(index, segment, x, y) in samples {
        let follows = prev.is_some_and(|(i, s)| s == segment && i.checked_add(1) == Some(index));
        prev = Some((index, segment));
        let finite = x.is_finite() && y.is_finite();
        // A gap, a new segment or a missing value ends the line drawn so far.
        let continues = follows && finite;
        if !continues && !line.is_empty() {
            lines.push(std::mem::take(&mut line));
        }
        if finite {
            line.push((x, y));
        }
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// Reduce a polyline in pixel coordinates to at most four points per pixel column (the
/// first, the lowest and the highest in the order they occur, and the last): what a
/// 1-px line can show of the column.
pub fn decimate_per_column(line: &[(i32, i32)]) -> Vec<(i32, i32)> {
    let mut out = Vec::with_capacity(line.len().min(4096));
    let mut i = 0;
    while i < line.len() {
        let x = line[i].0;
        let mut j = i;
        let (mut lo, mut hi) = (i, i);
        while j < line.len() && line[j].0 == x {
            if line[j].1 < line[lo].1 {
                lo = j;
            }
            if line[j].1 > line[hi].1 {
                hi = j;
            }
            j += 1;
        }
        let last = j - 1;
        let mut picks = [i, lo.min(hi), lo.max(hi), last];
        picks.sort_unstable();
        let mut prev = usize::MAX;
        for k in picks {
            if k != prev {
                out.push(line[k]);
                prev = k;
            }
        }
        i = j;
    }
    out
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

/// Where a closed bucket stands against the gaps in the data.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct Joint {
    /// The bucket's first sample does not follow the previous bucket's last.
    break_before: bool,
    /// Two buckets with a gap between them were merged into this one: it is drawn on its
    /// own, joined to neither neighbour.
    straddles: bool,
}

/// Streaming min/max decimation of several series sampled together.
#[derive(Debug, Clone)]
struct Decimator {
    cap: usize,
    per_bucket: u64,
    filled: u64,
    current: Vec<Option<Bucket>>,
    current_break: bool,
    done: Vec<Vec<Option<Bucket>>>,
    joints: Vec<Joint>,
    t_first: Option<f64>,
    t_last: f64,
    last: Option<(u64, u64)>,
}

impl Decimator {
    fn new(series: usize, buckets: usize) -> Self {
        let cap = buckets.max(2) & !1;
        Self {
            cap,
            per_bucket: 1,
            filled: 0,
            current: vec![None; series],
            current_break: false,
            done: (0..series).map(|_| Vec::with_capacity(cap)).collect(),
            joints: Vec::with_capacity(cap),
            t_first: None,
            t_last: 0.0,
            last: None,
        }
    }

    /// One sample of every series (non-finite values are skipped), with its index and
    /// segment: a sample that does not follow the previous one begins a new polyline.
    fn push(&mut self, index: u64, segment: u64, t: f64, values: &[f64]) {
        let follows = self
            .last
            .is_some_and(|(i, s)| s == segment && i.checked_add(1) == Some(index));
        if self.last.is_some() && !follows {
            if self.filled > 0 {
                self.close_bucket();
            }
            self.current_break = true;
        }
        self.last = Some((index, segment));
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
        if self.filled >= self.per_bucket {
            self.close_bucket();
        }
    }

    fn close_bucket(&mut self) {
        for (d, c) in self.done.iter_mut().zip(self.current.iter_mut()) {
            d.push(c.take());
        }
        self.joints.push(Joint {
            break_before: std::mem::take(&mut self.current_break),
            straddles: false,
        });
        self.filled = 0;
        if self.joints.len() >= self.cap {
            for d in &mut self.done {
                let half = d.len() / 2;
                for i in 0..half {
                    d[i] = merge_opt(d[2 * i], d[2 * i + 1]);
                }
                d.truncate(half);
            }
            let half = self.joints.len() / 2;
            for i in 0..half {
                let (a, b) = (self.joints[2 * i], self.joints[2 * i + 1]);
                self.joints[i] = Joint {
                    break_before: a.break_before,
                    straddles: a.straddles || b.straddles || b.break_before,
                };
            }
            self.joints.truncate(half);
            self.per_bucket *= 2;
        }
    }

    /// Close the partial last bucket.
    fn finish(&mut self) {
        if self.filled > 0 {
            self.close_bucket();
        }
    }

    /// The decimated series as polylines (split at gaps and where a bucket had no finite
    /// value).
    fn polylines(&self, series: usize) -> Vec<Vec<(f64, f64)>> {
        let mut lines = Vec::new();
        let mut line = Vec::new();
        let end = |line: &mut Vec<(f64, f64)>, lines: &mut Vec<Vec<(f64, f64)>>| {
            if !line.is_empty() {
                lines.push(std::mem::take(line));
            }
        };
        for (b, joint) in self.done[series].iter().zip(&self.joints) {
            if joint.break_before || joint.straddles {
                end(&mut line, &mut lines);
            }
            if joint.straddles {
                // Data from both sides of a gap: its extremes as dots, joined to nothing.
                if let Some(b) = b {
                    lines.push(vec![(b.tmin, b.vmin)]);
                    if (b.tmax, b.vmax) != (b.tmin, b.vmin) {
                        lines.push(vec![(b.tmax, b.vmax)]);
                    }
                }
                continue;
            }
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
                None => end(&mut line, &mut lines),
            }
        }
        end(&mut line, &mut lines);
        lines
    }

    fn seen(&self) -> bool {
        self.t_first.is_some()
    }

    fn time_range(&self) -> (f64, f64) {
        match self.t_first {
            Some(a) if self.t_last > a => (a, self.t_last),
            Some(a) => (a - 0.5, a + 0.5),
            None => (0.0, 1.0),
        }
    }
}

/// Series indices in the row decimator.
const CURRENT: usize = 0;
const COMMAND: usize = 1;
const POSITION: usize = 2;
const X0_HAT: usize = 3;
const REACTION: usize = 4;
const DISTURBANCE: usize = 5;
const TARGET: usize = 6;
const COMMAND_LOGGED: usize = 7;
const FIXED: usize = 8;
/// Per chain mass `j ≥ 1`: position estimate, truth, error; velocity estimate.
fn mass_series(j: usize) -> [usize; 4] {
    let b = FIXED + 4 * (j - 1);
    [b, b + 1, b + 2, b + 3]
}
/// Series indices in the reference decimator: reaction force, its estimate at the same
/// sample, the error; then per mass `j ≥ 1` the reference velocity and the error.
const F_REF: usize = 0;
const F_HAT: usize = 1;
const F_ERR: usize = 2;
fn velocity_series(j: usize) -> [usize; 2] {
    let b = 3 + 2 * (j - 1);
    [b, b + 1]
}

/// Metres to millimetres, metres to micrometres, N to mN, m/s to mm/s.
const MM: f64 = 1e3;
const UM: f64 = 1e6;
const MN: f64 = 1e3;

struct PlotSink {
    dir: PathBuf,
    prefix: String,
    columns: ColumnSet,
    options: PlotOptions,
    decimator: Decimator,
    values: Vec<f64>,
    reference: Decimator,
    reference_values: Vec<f64>,
    /// Segment of the last row (the reference follows the rows' segments).
    segment: u64,
    any_force_reference: bool,
    /// Some row had a set-point (a control law), some a logged command.
    any_target: bool,
    any_command_logged: bool,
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

/// How a curve is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Look {
    /// A thin (1 px) line in the curve's colour.
    #[default]
    Line,
    /// Ground truth or a reference: a 5 px band in a light tint of the colour, drawn
    /// before (under) every line.
    Band,
}

/// A curve on a panel.
struct Curve<'a> {
    label: &'a str,
    color: RGBColor,
    look: Look,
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

/// The y range of the curves on a log axis: positive values only, padded by a factor.
fn log_range(curves: &[Curve<'_>]) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, v) in curves.iter().flat_map(|c| c.lines.iter().flatten()) {
        if *v > 0.0 {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.1, 10.0);
    }
    if hi <= lo * 1.01 {
        return (lo / 2.0, hi * 2.0);
    }
    (lo / 1.5, hi * 1.5)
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

/// A light tint of `c` (for bands).
fn tint(c: RGBColor) -> RGBColor {
    let t = |v: u8| (f64::from(v) + 0.62 * (255.0 - f64::from(v))).round() as u8;
    RGBColor(t(c.0), t(c.1), t(c.2))
}

/// Pixel offsets that turn a 1 px polyline into a ≈5 px band with no miter spikes (plotters
/// joins wider polylines with unbounded miters, which spike at the sharp turns of a
/// min/max envelope).
const BAND: [(i32, i32); 9] = [
    (0, 0),
    (0, -1),
    (0, 1),
    (0, -2),
    (0, 2),
    (-1, 0),
    (1, 0),
    (-2, 0),
    (2, 0),
];

/// Draw the curves in pixel space (bands first); the legend is drawn apart
/// ([`draw_legend`]).
fn draw_curves<DB: DrawingBackend>(
    screen: &DrawingArea<DB, Shift>,
    (xr, yr): (std::ops::Range<i32>, std::ops::Range<i32>),
    map: &dyn Fn((f64, f64)) -> (i32, i32),
    curves: &[Curve<'_>],
) -> Result<(), String> {
    let clampx = |x: i32| x.clamp(xr.start, xr.end.saturating_sub(1).max(xr.start));
    let clampy = |y: i32| y.clamp(yr.start, yr.end.saturating_sub(1).max(yr.start));
    let order = curves
        .iter()
        .filter(|c| c.look == Look::Band)
        .chain(curves.iter().filter(|c| c.look == Look::Line));
    for c in order {
        for line in &c.lines {
            let px: Vec<(i32, i32)> = line
                .iter()
                .map(|&p| {
                    let (x, y) = map(p);
                    (clampx(x), clampy(y))
                })
                .collect();
            let px = decimate_per_column(&px);
            if let [(x, y)] = px[..] {
                // A lone point (the extremes of a bucket that spans a gap): a dot.
                let size = if c.look == Look::Band { 2 } else { 1 };
                let color = if c.look == Look::Band {
                    tint(c.color)
                } else {
                    c.color
                };
                screen
                    .draw(&Rectangle::new(
                        [(x - size, y - size), (x + size, y + size)],
                        color.filled(),
                    ))
                    .map_err(|e| e.to_string())?;
                continue;
            }
            match c.look {
                Look::Line => {
                    screen
                        .draw(&PathElement::new(px, c.color.stroke_width(1)))
                        .map_err(|e| e.to_string())?;
                }
                Look::Band => {
                    let style = tint(c.color).stroke_width(1);
                    for (dx, dy) in BAND {
                        let moved: Vec<(i32, i32)> = px
                            .iter()
                            .map(|&(x, y)| (clampx(x + dx), clampy(y + dy)))
                            .collect();
                        screen
                            .draw(&PathElement::new(moved, style))
                            .map_err(|e| e.to_string())?;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Legend rows' height (px), swatch length and the gaps of a legend entry.
const LEGEND_ROW: i32 = 24;
const SWATCH: i32 = 32;
const LEGEND_GAP: i32 = 28;
/// Left edge of the plotting area within a panel (margin + y label area).
const PLOT_LEFT: i32 = 12 + 90;

/// Where each legend entry of `curves` goes in a strip `width` px wide (left to right,
/// wrapping), as `(x, row)`, and how many rows that takes.
fn legend_layout<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    curves: &[Curve<'_>],
    width: i32,
) -> (Vec<(i32, i32)>, i32) {
    let font: TextStyle = (FONT, 18).into();
    let (mut x, mut row) = (PLOT_LEFT, 0);
    let mut at = Vec::with_capacity(curves.len());
    for c in curves {
        let text_w = area
            .estimate_text_size(c.label, &font)
            .map_or(10 * c.label.len() as u32, |s| s.0) as i32;
        let w = SWATCH + 8 + text_w;
        if x > PLOT_LEFT && x + w > width - 12 {
            x = PLOT_LEFT;
            row += 1;
        }
        at.push((x, row));
        x += w + LEGEND_GAP;
    }
    let rows = if curves.is_empty() { 0 } else { row + 1 };
    (at, rows)
}

/// The legend in its own strip above the plotting area (never over a trace).
fn draw_legend<DB: DrawingBackend>(
    strip: &DrawingArea<DB, Shift>,
    curves: &[Curve<'_>],
    at: &[(i32, i32)],
) -> Result<(), String> {
    let font: TextStyle = (FONT, 18).into();
    for (c, &(x, row)) in curves.iter().zip(at) {
        let y = 2 + row * LEGEND_ROW + LEGEND_ROW / 2;
        let (lx0, lx1) = (x, x + SWATCH);
        match c.look {
            Look::Line => strip
                .draw(&PathElement::new(
                    vec![(lx0, y), (lx1, y)],
                    c.color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?,
            Look::Band => strip
                .draw(&Rectangle::new(
                    [(lx0, y - 3), (lx1, y + 3)],
                    tint(c.color).filled(),
                ))
                .map_err(|e| e.to_string())?,
        }
        let label = drawable(c.label);
        note_drawn(&label);
        strip
            .draw(&Text::new(label, (lx1 + 8, y - 10), font.clone()))
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// `text` with what the embedded font cannot draw spelled out: a letter with a combining
/// circumflex (and a subscript index) as `x0_hat`, subscript digits as digits. The labels
/// are written that way already; this keeps a caller's label (the report's) drawable.
fn drawable(text: &str) -> String {
    let sub = |c: char| match c {
        '\u{2080}'..='\u{2089}' => char::from_digit(c as u32 - 0x2080, 10),
        _ => None,
    };
    let chars: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if chars.get(i + 1) == Some(&'\u{302}') {
            out.push(c);
            i += 2;
            while let Some(d) = chars.get(i).copied().and_then(sub) {
                out.push(d);
                i += 1;
            }
            out.push_str("_hat");
            continue;
        }
        match sub(c) {
            Some(d) => out.push(d),
            None if c == '\u{302}' => {}
            None => out.push(c),
        }
        i += 1;
    }
    out
}

#[cfg(test)]
thread_local! {
    /// Every text the plots of this thread drew (the glyph test reads it).
    static DRAWN: std::cell::RefCell<Vec<String>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Note a text drawn (tests only).
fn note_drawn(_text: &str) {
    #[cfg(test)]
    DRAWN.with(|d| d.borrow_mut().push(_text.to_string()));
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    (x_desc, y_desc): (&str, &str),
    t_range: (f64, f64),
    curves: &[Curve<'_>],
    log_y: bool,
) -> Result<(), String> {
    let title = if curves.iter().any(|c| c.clipped) {
        format!("{title} [values beyond ±{CLIP:e} clipped]")
    } else {
        title.to_string()
    };
    let title = drawable(&title);
    note_drawn(&title);
    note_drawn(x_desc);
    note_drawn(y_desc);
    let (x_desc, y_desc) = (drawable(x_desc), drawable(y_desc));
    let area = area.titled(&title, (FONT, 26)).map_err(|e| e.to_string())?;
    let width = i32::try_from(area.dim_in_pixel().0).unwrap_or(i32::MAX);
    let (at, rows) = legend_layout(&area, curves, width);
    let (strip, area) = area.split_vertically(rows * LEGEND_ROW + 4);
    draw_legend(&strip, curves, &at)?;
    let mut builder = ChartBuilder::on(&area);
    builder
        .margin(12)
        .margin_top(4)
        .x_label_area_size(50)
        .y_label_area_size(90);
    // The mesh, then the curves through the chart's own mapping to pixels.
    macro_rules! finish {
        ($chart:expr, $curves:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(x_desc.as_str())
                .y_desc(y_desc.as_str())
                .x_label_formatter(&|v| tick_label(*v))
                .y_label_formatter(&|v| tick_label(*v))
                .label_style((FONT, 18))
                .axis_desc_style((FONT, 20))
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(|e| e.to_string())?;
            let pa = chart.plotting_area();
            let range = pa.get_pixel_range();
            let screen = pa.use_screen_coord();
            draw_curves(&screen, range, &|p| chart.backend_coord(&p), $curves)
        }};
    }
    if log_y {
        let (lo, hi) = log_range(curves);
        let floored: Vec<Curve<'_>> = curves
            .iter()
            .map(|c| Curve {
                label: c.label,
                color: c.color,
                look: c.look,
                lines: c
                    .lines
                    .iter()
                    .map(|l| l.iter().map(|&(x, y)| (x, y.max(lo))).collect())
                    .collect(),
                clipped: c.clipped,
            })
            .collect();
        finish!(
            builder
                .build_cartesian_2d(t_range.0..t_range.1, (lo..hi).log_scale())
                .map_err(|e| e.to_string())?,
            &floored
        )
    } else {
        let (y0, y1) = y_range(curves);
        finish!(
            builder
                .build_cartesian_2d(t_range.0..t_range.1, y0..y1)
                .map_err(|e| e.to_string())?,
            curves
        )
    }
}

const BLUE_EST: RGBColor = RGBColor(31, 119, 180);
const BLACK_TRUTH: RGBColor = RGBColor(20, 20, 20);
const RED_ERR: RGBColor = RGBColor(214, 39, 40);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
const GREEN: RGBColor = RGBColor(44, 160, 44);

/// One panel of a replay plot: title, y label, curves.
type PanelSpec<'a> = (String, &'static str, Vec<Curve<'a>>);

impl PlotSink {
    fn title(&self, what: &str) -> String {
        if self.options.title.is_empty() {
            what.to_string()
        } else {
            format!("{}: {what}", self.options.title)
        }
    }

    fn curve_of<'a>(
        d: &Decimator,
        label: &'a str,
        color: RGBColor,
        look: Look,
        series: usize,
    ) -> Curve<'a> {
        let mut lines = d.polylines(series);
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
            look,
            lines,
            clipped,
        }
    }

    fn curve<'a>(&self, label: &'a str, color: RGBColor, series: usize) -> Curve<'a> {
        Self::curve_of(&self.decimator, label, color, Look::Line, series)
    }

    fn band<'a>(&self, label: &'a str, color: RGBColor, series: usize) -> Curve<'a> {
        Self::curve_of(&self.decimator, label, color, Look::Band, series)
    }

    fn reference_curve<'a>(
        &self,
        label: &'a str,
        color: RGBColor,
        look: Look,
        series: usize,
    ) -> Curve<'a> {
        Self::curve_of(&self.reference, label, color, look, series)
    }

    /// The set-point line of a mass plot (mm), when the replay had a control law.
    fn set_point(&self) -> Option<Curve<'static>> {
        self.any_target
            .then(|| self.curve("set-point", GREEN, TARGET))
    }

    /// The actuator's current panel: the measured current, the logged command (an
    /// identification run's excitation, the logged law's command) when there is one, and
    /// the replayed law's command when there is a law or nothing was logged.
    fn command_curves(&self) -> Vec<Curve<'static>> {
        let mut curves = vec![self.band("measured current", BLACK_TRUTH, CURRENT)];
        if self.any_command_logged {
            curves.push(self.curve("command (logged)", GREEN, COMMAND_LOGGED));
        }
        if self.any_target || !self.any_command_logged {
            curves.push(self.curve("command (replayed law)", ORANGE, COMMAND));
        }
        curves
    }

    /// Draw one file with one panel per entry of `panels`.
    fn draw_file(&self, path: &Path, panels: &[PanelSpec<'_>]) -> Result<(), ExportError> {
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
            draw_panel(area, title, ("time (s)", y_desc), t_range, curves, false).map_err(err)?;
        }
        root.present().map_err(|e| err(e.to_string()))
    }
}

impl RowSink for PlotSink {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        check_row(&self.dir, &self.columns, row)?;
        let n = self.columns.n;
        let v = &mut self.values;
        v[CURRENT] = row.current;
        v[COMMAND] = row.command;
        v[POSITION] = MM * row.position;
        v[X0_HAT] = MM * row.estimate[0];
        v[REACTION] = row.reaction_force;
        v[DISTURBANCE] = row.disturbance;
        v[TARGET] = row.target.map_or(f64::NAN, |t| MM * t);
        v[COMMAND_LOGGED] = row.command_logged.map_or(f64::NAN, |(c, _)| c);
        self.any_target |= row.target.is_some();
        self.any_command_logged |= row.command_logged.is_some();
        for j in 1..=n {
            let [e, t, r, ve] = mass_series(j);
            let est = row.estimate[j];
            v[e] = MM * est;
            v[ve] = MM * row.estimate[n + 1 + j];
            match row.aux.filter(|_| self.columns.has_aux) {
                Some(aux) => {
                    v[t] = MM * aux[j - 1];
                    v[r] = UM * (aux[j - 1] - est);
                }
                None => {
                    v[t] = f64::NAN;
                    v[r] = f64::NAN;
                }
            }
        }
        self.decimator
            .push(row.index, row.segment, row.time_s, &self.values);
        self.segment = row.segment;
        if let Some(r) = &row.reference {
            let rv = &mut self.reference_values;
            match r.reaction_force {
                Some(f) => {
                    self.any_force_reference = true;
                    rv[F_REF] = f;
                    rv[F_HAT] = r.reaction_force_estimate;
                    rv[F_ERR] = MN * (f - r.reaction_force_estimate);
                }
                None => {
                    rv[F_REF] = f64::NAN;
                    rv[F_HAT] = f64::NAN;
                    rv[F_ERR] = f64::NAN;
                }
            }
            for j in 1..=n {
                let [vr, ve] = velocity_series(j);
                rv[vr] = MM * r.velocity[j];
                rv[ve] = MM * (r.velocity[j] - r.velocity_estimate[j]);
            }
            self.reference
                .push(r.index, self.segment, r.time_s, &self.reference_values);
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        self.decimator.finish();
        self.reference.finish();
        let n = self.columns.n;
        let files = plot_files(&self.dir, &self.prefix, &self.columns);
        for j in 1..=n {
            let [e, t, r, _] = mass_series(j);
            let mut panels = Vec::new();
            if self.columns.has_aux {
                let mut curves = vec![
                    self.band("truth (auxiliary encoder)", BLACK_TRUTH, t),
                    self.curve("estimate", BLUE_EST, e),
                ];
                curves.extend(self.set_point());
                panels.push((
                    self.title(&format!("mass {j}: position, estimate vs truth")),
                    "position (mm)",
                    curves,
                ));
                panels.push((
                    self.title(&format!("mass {j}: position error (truth − estimate)")),
                    "error (µm)",
                    vec![self.curve("error", RED_ERR, r)],
                ));
            } else {
                let mut curves = vec![self.curve("estimate", BLUE_EST, e)];
                curves.extend(self.set_point());
                panels.push((
                    self.title(&format!("mass {j}: position estimate")),
                    "position (mm)",
                    curves,
                ));
            }
            self.draw_file(&files[j - 1], &panels)?;
        }
        for j in 1..=n {
            let [_, _, _, ve] = mass_series(j);
            let [vr, verr] = velocity_series(j);
            let mut top = Vec::new();
            if self.reference.seen() {
                top.push(self.reference_curve(
                    "reference (encoders, central difference)",
                    BLACK_TRUTH,
                    Look::Band,
                    vr,
                ));
            }
            top.push(self.curve("estimate", BLUE_EST, ve));
            let mut panels = vec![(
                self.title(&format!("mass {j}: velocity, estimate vs reference")),
                "velocity (mm/s)",
                top,
            )];
            if self.reference.seen() {
                panels.push((
                    self.title(&format!("mass {j}: velocity error (reference − estimate)")),
                    "error (mm/s)",
                    vec![self.reference_curve("error", RED_ERR, Look::Line, verr)],
                ));
            }
            self.draw_file(&files[n + j - 1], &panels)?;
        }
        let actuator = vec![
            (
                self.title("actuator: current and command"),
                "current (A)",
                self.command_curves(),
            ),
            (
                self.title("actuator: position"),
                "position (mm)",
                vec![
                    self.band("encoder", BLACK_TRUTH, POSITION),
                    self.curve("estimate x0_hat", BLUE_EST, X0_HAT),
                ],
            ),
        ];
        self.draw_file(&files[2 * n], &actuator)?;
        let force = if self.any_force_reference {
            vec![
                (
                    self.title("reaction force: estimate vs reference"),
                    "force (N)",
                    vec![
                        self.reference_curve(
                            "reference k0 (x0 − x1) + b0 (v0 − v1) (encoders)",
                            BLACK_TRUTH,
                            Look::Band,
                            F_REF,
                        ),
                        self.reference_curve(
                            "reaction-force estimate f_hat",
                            BLUE_EST,
                            Look::Line,
                            F_HAT,
                        ),
                    ],
                ),
                (
                    self.title("reaction force error (reference − estimate)"),
                    "error (mN)",
                    vec![self.reference_curve("error", RED_ERR, Look::Line, F_ERR)],
                ),
                (
                    self.title("disturbance estimate"),
                    "force (N)",
                    vec![self.curve("disturbance estimate d_hat", GREEN, DISTURBANCE)],
                ),
            ]
        } else {
            vec![(
                self.title("reaction-force and disturbance estimates"),
                "force (N)",
                vec![
                    self.curve("reaction-force estimate f_hat", BLUE_EST, REACTION),
                    self.curve("disturbance estimate d_hat", GREEN, DISTURBANCE),
                ],
            )]
        };
        self.draw_file(&files[2 * n + 1], &force)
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
    /// `(x, y)` points; a non-finite `x` or `y` splits the line (see
    /// [`Series::from_samples`]).
    pub points: Vec<(f64, f64)>,
    /// Thin line or light band underneath ([`Look`]).
    pub look: Look,
}

impl Series {
    /// A thin line from its label, colour and points.
    pub fn new(label: impl Into<String>, color: usize, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            color,
            points,
            look: Look::Line,
        }
    }

    /// A wide light band drawn under the lines (ground truth, a reference).
    pub fn band(label: impl Into<String>, color: usize, points: Vec<(f64, f64)>) -> Self {
        Self {
            look: Look::Band,
            ..Self::new(label, color, points)
        }
    }

    /// A line from samples `(index, segment, x, y)`, broken where the data are
    /// ([`split_at_gaps`]).
    pub fn from_samples(
        label: impl Into<String>,
        color: usize,
        samples: &[(u64, u64, f64, f64)],
    ) -> Self {
        let mut points = Vec::with_capacity(samples.len() + 8);
        for (i, line) in split_at_gaps(samples).into_iter().enumerate() {
            if i > 0 {
                points.push((f64::NAN, f64::NAN));
            }
            points.extend(line);
        }
        Self::new(label, color, points)
    }

    /// The same series drawn as a band.
    pub fn as_band(self) -> Self {
        Self {
            look: Look::Band,
            ..self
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
    /// Logarithmic y axis (values ≤ 0 are drawn at its bottom).
    pub log_y: bool,
}

impl Panel {
    /// A panel with a linear y axis.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
        series: Vec<Series>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series,
            log_y: false,
        }
    }

    /// The same panel on a logarithmic y axis.
    pub fn log(self) -> Self {
        Self {
            log_y: true,
            ..self
        }
    }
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
                    look: s.look,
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
            p.log_y,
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
    let series = FIXED + 4 * columns.n;
    let reference_series = 3 + 2 * columns.n;
    Ok(Box::new(PlotSink {
        decimator: Decimator::new(series, options.buckets),
        reference: Decimator::new(reference_series, options.buckets),
        dir,
        prefix: prefix.to_string(),
        columns: *columns,
        options,
        values: vec![0.0; series],
        reference_values: vec![0.0; reference_series],
        segment: 0,
        any_force_reference: false,
        any_target: false,
        any_command_logged: false,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_are_spelled_in_glyphs_the_font_has() {
        assert_eq!(drawable("estimate x̂₀"), "estimate x0_hat");
        assert_eq!(drawable("f̂ and d̂"), "f_hat and d_hat");
        assert_eq!(drawable("k₀(x₀ − x₁)"), "k0(x0 − x1)");
    }

    #[test]
    fn every_drawn_glyph_is_in_the_embedded_font() {
        use ab_glyph::Font;
        let font = ab_glyph::FontRef::try_from_slice(epaint_default_fonts::UBUNTU_LIGHT).unwrap();
        let dir = std::env::temp_dir().join(format!("flexlab-glyphs-{}", std::process::id()));
        let columns = ColumnSet {
            n: 1,
            has_aux: true,
        };
        let mut sink = plot_writer(&dir, "g", &columns, PlotOptions::default()).unwrap();
        let (estimate, aux, velocity) = ([0.0; 4], [0.0; 1], [0.0; 2]);
        for k in 0..50u64 {
            let t = k as f64 * 1e-3;
            sink.push(&Row {
                index: k,
                time_s: t,
                current: t.sin(),
                position: t,
                velocity: 1.0,
                disturbance: 0.1,
                reaction_force: 0.2,
                command: 0.0,
                saturated: false,
                command_logged: Some((t.cos(), false)),
                estimate: &estimate,
                aux: Some(&aux),
                segment: 1,
                predicted: false,
                mode: "lqr",
                target: Some(0.01),
                reference: Some(crate::Reference {
                    index: k,
                    time_s: t,
                    velocity: &velocity,
                    velocity_estimate: &velocity,
                    reaction_force: Some(0.2),
                    reaction_force_estimate: 0.2,
                }),
            })
            .unwrap();
        }
        sink.finish().unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let drawn = DRAWN.with(|d| d.borrow().clone());
        assert!(drawn.iter().any(|t| t == "set-point"), "{drawn:?}");
        assert!(drawn.iter().any(|t| t == "command (logged)"), "{drawn:?}");
        for text in &drawn {
            for c in text.chars().filter(|c| !c.is_whitespace()) {
                assert_ne!(
                    font.glyph_id(c).0,
                    0,
                    "{c:?} (U+{:04X}) in {text:?}",
                    c as u32
                );
            }
        }
    }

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
            d.push(k, 1, t, &[v]);
        }
        d.finish();
        let buckets = &d.done[0];
        assert!(
            buckets.len() <= 101 && buckets.len() >= 50,
            "{}",
            buckets.len()
        );
        let lines = d.polylines(0);
        assert_eq!(lines.len(), 1, "no gap, one line");
        let pts: Vec<_> = lines.into_iter().flatten().collect();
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
            d.push(k, 1, k as f64, &[v]);
        }
        d.finish();
        assert_eq!(d.polylines(0).len(), 2);
    }

    /// No point of one polyline lies on both sides of `gap` (time).
    fn no_line_bridges(lines: &[Vec<(f64, f64)>], gap: (f64, f64)) -> bool {
        lines.iter().all(|l| {
            let before = l.iter().any(|p| p.0 <= gap.0);
            let after = l.iter().any(|p| p.0 >= gap.1);
            !(before && after)
        })
    }

    #[test]
    fn an_index_jump_or_a_new_segment_breaks_the_streamed_line() {
        // Few buckets, so buckets merge across the gap: still never bridged.
        for buckets in [4, 8, 1000] {
            let mut d = Decimator::new(1, buckets);
            for k in (0..500u64).chain(600..1000) {
                d.push(k, 1, k as f64, &[(k as f64).sin()]);
            }
            d.finish();
            let lines = d.polylines(0);
            assert!(lines.len() >= 2, "buckets {buckets}: {}", lines.len());
            assert!(no_line_bridges(&lines, (499.0, 600.0)), "buckets {buckets}");
            // Contiguous numbering but a new segment (a rig restart numbered on).
            let mut d = Decimator::new(1, buckets);
            for k in 0..1000u64 {
                d.push(k, if k < 500 { 1 } else { 2 }, k as f64, &[1.0]);
            }
            d.finish();
            let lines = d.polylines(0);
            assert!(no_line_bridges(&lines, (499.0, 500.0)), "buckets {buckets}");
        }
    }

    #[test]
    fn split_at_gaps_breaks_at_index_jumps_segments_and_non_finite_values() {
        let s = |i: u64, seg: u64, y: f64| (i, seg, i as f64, y);
        let samples = [
            s(0, 1, 0.0),
            s(1, 1, 1.0),
            s(2, 1, 2.0),
            // gap: 3..=4 missing
            s(5, 1, 5.0),
            s(6, 1, 6.0),
            // restart numbered on
            s(7, 2, 7.0),
            s(8, 2, f64::NAN),
            s(9, 2, 9.0),
            // index wraps at the end of u64: no overflow, a gap
            (u64::MAX, 2, 10.0, 10.0),
            (0, 2, 11.0, 11.0),
        ];
        let lines = split_at_gaps(&samples);
        let xs: Vec<Vec<f64>> = lines
            .iter()
            .map(|l| l.iter().map(|p| p.0).collect())
            .collect();
        assert_eq!(
            xs,
            vec![
                vec![0.0, 1.0, 2.0],
                vec![5.0, 6.0],
                vec![7.0],
                vec![9.0],
                vec![10.0],
                vec![11.0]
            ]
        );
        assert!(split_at_gaps(&[]).is_empty());
        // Series::from_samples separates the pieces with a non-finite point.
        let series = Series::from_samples("x", 0, &samples[..5]);
        assert_eq!(series.points.iter().filter(|p| p.0.is_nan()).count(), 1);
    }

    #[test]
    fn per_column_decimation_keeps_the_first_extremes_and_last() {
        let line: Vec<(i32, i32)> = (0..1000).map(|k| (k / 100, (k * 37) % 101)).collect();
        let d = decimate_per_column(&line);
        assert!(d.len() <= 40, "{}", d.len());
        for col in 0..10 {
            let pts: Vec<i32> = line.iter().filter(|p| p.0 == col).map(|p| p.1).collect();
            let kept: Vec<i32> = d.iter().filter(|p| p.0 == col).map(|p| p.1).collect();
            assert_eq!(kept.first(), pts.first());
            assert_eq!(kept.last(), pts.last());
            assert!(kept.contains(pts.iter().max().unwrap_or(&0)));
            assert!(kept.contains(pts.iter().min().unwrap_or(&0)));
        }
        assert!(decimate_per_column(&[]).is_empty());
        assert_eq!(decimate_per_column(&[(3, 4)]), vec![(3, 4)]);
    }
}
