//! The mapping file (TOML): which column, topic or field of a lab log is which flexlab
//! signal, how its values convert to SI units, what the time base is, what is done with
//! timing defects, and what experiment the log is. `docs/import.md` documents every key,
//! with an example per source under `docs/import/`.
//!
//! Unknown keys are refused, and every error names the mapping file and the key.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// A mapping error: the file and the key (`signals.current.scale`), or the TOML error
/// (which names line and column).
#[derive(Debug, thiserror::Error)]
pub enum MappingError {
    #[error("mapping {file}: {source}")]
    Toml {
        file: String,
        #[source]
        source: toml::de::Error,
    },
    #[error("mapping {file}: `{key}`: {what}")]
    Invalid {
        file: String,
        key: String,
        what: String,
    },
}

/// The kind of log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Format {
    /// Comma- (or `delimiter`-) separated text with a header row.
    Csv,
    /// Apache Parquet.
    Parquet,
    /// A rosbag2 in MCAP (`ros2msg` schemas, CDR payloads).
    Ros2,
}

impl Format {
    /// The format a file name implies (`.csv`, `.parquet`/`.pq`, `.mcap`).
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "csv" | "txt" => Some(Self::Csv),
            "parquet" | "pq" => Some(Self::Parquet),
            "mcap" => Some(Self::Ros2),
            _ => None,
        }
    }
}

/// `[source]`.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSpec {
    /// The format; by default from the input's extension.
    pub format: Option<Format>,
    /// CSV field separator (one ASCII character; default `,`).
    pub delimiter: Option<String>,
    /// CSV lines starting with this are skipped (default `#`).
    pub comment: Option<String>,
}

/// Unit of a time column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum TimeUnit {
    #[serde(rename = "s")]
    Seconds,
    #[serde(rename = "ms")]
    Milliseconds,
    #[serde(rename = "us")]
    Microseconds,
    #[serde(rename = "ns")]
    Nanoseconds,
}

impl TimeUnit {
    /// Nanoseconds per unit.
    pub fn ns(self) -> f64 {
        match self {
            Self::Seconds => 1e9,
            Self::Milliseconds => 1e6,
            Self::Microseconds => 1e3,
            Self::Nanoseconds => 1.0,
        }
    }
}

/// Which stamp of a ROS 2 message is its sample time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stamp {
    /// The MCAP message's log time (when the bag recorder received it).
    LogTime,
    /// The MCAP message's publish time.
    PublishTime,
    /// The message's own `header.stamp` (messages without a header cannot use it).
    Header,
}

/// `[time]`: exactly one time base.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeSpec {
    /// A time column (CSV, Parquet), in `unit`.
    pub column: Option<String>,
    /// Unit of `column` (default `s`).
    pub unit: Option<TimeUnit>,
    /// A sample-counter column (CSV, Parquet): sample k at `k / rate_hz` (`rate_hz`
    /// defaults to the rig's rate); the counter becomes the sample index.
    pub index_column: Option<String>,
    /// A sample rate (Hz): row k at `k / rate_hz` (without `column` and `index_column`),
    /// or the counter's rate (with `index_column`).
    pub rate_hz: Option<f64>,
    /// ROS 2: which stamp is the sample time.
    pub stamp: Option<Stamp>,
    /// ROS 2: the topic whose messages define the samples (default: the current's topic).
    pub topic: Option<String>,
    /// How far (fraction of the rig's period) a sample time may be off its slot on the
    /// rig's grid before it counts as jitter (default 0.1).
    pub jitter_tolerance: Option<f64>,
}

/// The time base, validated.
#[derive(Debug, Clone, PartialEq)]
pub enum TimeBase {
    /// A time column in a unit (ns per unit).
    Column { column: String, unit_ns: f64 },
    /// A sample counter at a rate (`None`: the rig's).
    Index {
        column: String,
        rate_hz: Option<f64>,
    },
    /// Row k at k / rate.
    Rate { rate_hz: f64 },
    /// A ROS 2 stamp of the messages of `topic`.
    Stamp { stamp: Stamp, topic: String },
}

/// What is done with timing defects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// The first defect (missing sample, jitter beyond tolerance, time not increasing, a
    /// missing value) fails the import, naming its row.
    Reject,
    /// Every sample at its slot with its measured time; missing samples stay gaps in the
    /// session (replay reports them, predicts through a short one and restarts after a
    /// long one, docs/method.md §7.2); defects are counted.
    Keep,
    /// Resample onto the rig's regular grid with `method`; how many samples were
    /// interpolated or filled is reported.
    Resample,
}

/// How [`Policy::Resample`] fills the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Linear between the input samples either side of a grid time.
    Linear,
    /// The last input sample at or before a grid time (zero-order hold).
    Hold,
}

/// `[timing]`: the policy is required (never a silent default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingSpec {
    pub policy: Option<Policy>,
    pub method: Option<Method>,
}

/// The timing policy, validated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimingPolicy {
    Reject,
    Keep,
    Resample(Method),
}

impl std::fmt::Display for TimingPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Reject => f.write_str("reject"),
            Self::Keep => f.write_str("keep"),
            Self::Resample(Method::Linear) => f.write_str("resample (linear)"),
            Self::Resample(Method::Hold) => f.write_str("resample (hold)"),
        }
    }
}

/// `[experiment]`: what the log is (flags override each key).
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ExperimentSpec {
    /// `actuator`, `rigid-move`, `excite` (what `identify` reads), `regulate`, `pid`,
    /// `track` (what `compare` judges), or another name.
    pub kind: Option<String>,
    /// Calibration mass clamped on the mover (kg; actuator runs).
    pub calibration_mass: Option<f64>,
    /// Whether the chain was attached (default: detached for `actuator`, else attached).
    pub chain_attached: Option<bool>,
    /// Set-point of the last mass (m).
    pub target: Option<f64>,
    /// The controller that ran (`lqr`, `pid`), for `compare`.
    pub controller: Option<String>,
}

/// One signal's source and conversion: `value = sign · (scale · raw + offset)`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SignalSpec {
    /// CSV / Parquet column.
    pub column: Option<String>,
    /// ROS 2 topic.
    pub topic: Option<String>,
    /// ROS 2 field path in the message: `data`, `position[0]`, `header.stamp.sec`.
    pub field: Option<String>,
    /// ROS 2 `sensor_msgs/JointState`: the joint whose element of `field` to take (found
    /// in the message's `name` array).
    pub joint: Option<String>,
    /// Factor to SI units (encoder counts → m: metres per count; mA → A: 1e-3).
    #[serde(default = "one")]
    pub scale: f64,
    /// Added after scaling (SI units).
    #[serde(default)]
    pub offset: f64,
    /// +1 or −1 (a sensor mounted the other way round).
    #[serde(default = "plus")]
    pub sign: i8,
}

fn one() -> f64 {
    1.0
}
fn plus() -> i8 {
    1
}

impl SignalSpec {
    /// Convert a raw value. The identity conversion is skipped so values pass through bit
    /// for bit (`-0.0 + 0.0` would be `+0.0`).
    #[inline]
    pub fn convert(&self, raw: f64) -> f64 {
        let mut v = raw;
        if self.scale != 1.0 {
            v *= self.scale;
        }
        if self.offset != 0.0 {
            v += self.offset;
        }
        if self.sign < 0 {
            v = -v;
        }
        v
    }
}

/// `[signals]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SignalsSpec {
    /// Motor current (A).
    pub current: Option<SignalSpec>,
    /// Actuator encoder position (m).
    pub position: Option<SignalSpec>,
    /// Drive velocity (m/s).
    pub velocity: Option<SignalSpec>,
    /// The current command (A), if logged.
    pub command: Option<SignalSpec>,
    /// Ground truth: the chain masses' positions (m), `x1 … xn` in order, if measured.
    #[serde(default)]
    pub truth: Vec<SignalSpec>,
}

/// The mapping file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappingFile {
    /// Rig configuration file (relative to the mapping file); `--rig`/`--preset` override.
    pub rig: Option<PathBuf>,
    /// Rig id the session's channels are named with (default: the rig's name).
    pub rig_id: Option<String>,
    #[serde(default)]
    pub source: SourceSpec,
    #[serde(default)]
    pub time: TimeSpec,
    pub timing: Option<TimingSpec>,
    #[serde(default)]
    pub experiment: ExperimentSpec,
    pub signals: Option<SignalsSpec>,
}

/// A named signal of the session, in the order every source yields values.
#[derive(Debug, Clone, PartialEq)]
pub struct Signal {
    /// Its key in the mapping (`signals.current`, `signals.truth[2]`).
    pub key: String,
    pub spec: SignalSpec,
}

/// A validated mapping.
#[derive(Debug, Clone)]
pub struct Mapping {
    /// The mapping file (for messages).
    pub file: String,
    /// The mapping's text (stored in the session).
    pub text: String,
    /// Rig file, resolved against the mapping's folder.
    pub rig: Option<PathBuf>,
    pub rig_id: Option<String>,
    pub format: Option<Format>,
    pub delimiter: u8,
    pub comment: Option<u8>,
    pub time: TimeBase,
    pub jitter_tolerance: f64,
    pub policy: TimingPolicy,
    pub experiment: ExperimentSpec,
    /// The mapped signals: `current` (if mapped), `position`, `velocity` (if mapped),
    /// `command` (if mapped), then `truth` in order ([`Mapping::layout`] says where each is).
    pub signals: Vec<Signal>,
    pub has_command: bool,
    pub truth: usize,
    /// Where each signal is in [`Mapping::signals`].
    pub layout: Layout,
}

/// Where each signal is in [`Mapping::signals`] (and so in a sample's values). The ones
/// before [`Layout::required`] must have a value in every row.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The measured current; `None`: the drive logs only its command, and the session's
    /// interval current of sample `k` is the command of sample `k − 1` (docs/import.md).
    pub current: Option<usize>,
    pub position: usize,
    /// The drive velocity; `None`: not logged, derived by replay and identification from
    /// the encoder as the drive would (docs/method.md §2).
    pub velocity: Option<usize>,
    pub command: Option<usize>,
    pub truth: std::ops::Range<usize>,
}

impl Layout {
    /// The signals every row must have: all but the truth.
    pub fn required(&self) -> usize {
        self.truth.start
    }

    fn of(current: bool, velocity: bool, command: bool, truth: usize) -> Self {
        let current_at = current.then_some(0);
        let position = usize::from(current);
        let velocity_at = velocity.then_some(position + 1);
        let next = position + 1 + usize::from(velocity);
        let command_at = command.then_some(next);
        let start = next + usize::from(command);
        Layout {
            current: current_at,
            position,
            velocity: velocity_at,
            command: command_at,
            truth: start..start + truth,
        }
    }
}

/// Largest mapping (or rig) file read, in bytes: a configuration file is a few kB
/// (docs/import.md, "What holds on hostile input").
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// A text configuration file of at most [`MAX_CONFIG_BYTES`], never reading more of it.
pub fn read_bounded(path: &Path) -> Result<String, String> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| format!("cannot read: {e}"))?;
    let mut bytes = Vec::new();
    f.take(MAX_CONFIG_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read: {e}"))?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(format!(
            "larger than {MAX_CONFIG_BYTES} bytes, the limit of a configuration file"
        ));
    }
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text: {e}"))
}

impl Mapping {
    /// Read and validate a mapping file.
    pub fn load(path: &Path) -> Result<Self, MappingError> {
        let file = path.display().to_string();
        let text = read_bounded(path).map_err(|what| MappingError::Invalid {
            file: file.clone(),
            key: "(file)".into(),
            what,
        })?;
        let mut m = Self::parse(&text, &file)?;
        if let Some(r) = &m.rig {
            if r.is_relative() {
                if let Some(dir) = path.parent() {
                    m.rig = Some(dir.join(r));
                }
            }
        }
        Ok(m)
    }

    /// Parse and validate mapping text; `file` names it in errors. The sections are
    /// checked in order — `[source]`, `rig_id`, `[signals]`, `[time]`, `[timing]`,
    /// `[experiment]` — and the first error is returned.
    pub fn parse(text: &str, file: &str) -> Result<Self, MappingError> {
        let raw: MappingFile = toml::from_str(text).map_err(|source| MappingError::Toml {
            file: file.to_string(),
            source,
        })?;
        let bad = |key: &str, what: String| invalid(file, key, what);
        let (delimiter, comment) = separators(&raw.source).map_err(|(k, w)| bad(k, w))?;
        if let Some(id) = &raw.rig_id {
            if id.is_empty() || id.contains(['/', '*', '$', '#', '?']) {
                return Err(bad(
                    "rig_id",
                    format!("`{id}` is not a rig id (no `/`, `*`, `$`, `#`, `?`)"),
                ));
            }
        }
        let signals_spec = raw
            .signals
            .ok_or_else(|| bad("signals", "missing: the mapping names no signal".into()))?;
        let ros2 = raw.source.format == Some(Format::Ros2)
            || (raw.source.format.is_none() && raw.time.stamp.is_some());
        let has_command = signals_spec.command.is_some();
        let truth = signals_spec.truth.len();
        let layout = Layout::of(
            signals_spec.current.is_some(),
            signals_spec.velocity.is_some(),
            has_command,
            truth,
        );
        let signals = signals(signals_spec, ros2).map_err(|(k, w)| bad(&k, w))?;
        let (time, jitter_tolerance) =
            time_base(&raw.time, raw.source.format, ros2, &signals).map_err(|(k, w)| bad(k, w))?;
        let policy = timing_policy(raw.timing.as_ref()).map_err(|(k, w)| bad(k, w))?;
        check_experiment(&raw.experiment).map_err(|(k, w)| bad(k, w))?;
        Ok(Self {
            file: file.to_string(),
            text: text.to_string(),
            rig: raw.rig,
            rig_id: raw.rig_id,
            format: raw.source.format,
            delimiter,
            comment,
            time,
            jitter_tolerance,
            policy,
            experiment: raw.experiment,
            signals,
            has_command,
            truth,
            layout,
        })
    }

    /// The signal at `i` of [`Mapping::signals`].
    pub fn signal(&self, i: usize) -> &Signal {
        &self.signals[i]
    }

    /// Index of the command in [`Mapping::signals`], if mapped.
    pub fn command_index(&self) -> Option<usize> {
        self.layout.command
    }

    /// First index of the truth in [`Mapping::signals`].
    pub fn truth_start(&self) -> usize {
        self.layout.truth.start
    }
}

/// A mapping error of `file` at `key`.
fn invalid(file: &str, key: &str, what: String) -> MappingError {
    MappingError::Invalid {
        file: file.to_string(),
        key: key.to_string(),
        what,
    }
}

/// What is wrong with a mapping, before it is named with its file: the key and what.
type KeyError<K> = (K, String);

/// `[source]`'s CSV field separator (default `,`, never empty) and comment character
/// (default `#`; empty: none).
fn separators(source: &SourceSpec) -> Result<(u8, Option<u8>), KeyError<&'static str>> {
    let one_char = |key: &'static str, s: &Option<String>, default: Option<u8>| match s.as_deref() {
        None => Ok(default),
        Some("") => Ok(None),
        Some(s) if s.len() == 1 && s.is_ascii() => Ok(Some(s.as_bytes()[0])),
        Some(s) => Err((key, format!("`{s}` is not one ASCII character"))),
    };
    let delimiter = one_char("source.delimiter", &source.delimiter, Some(b','))?
        .ok_or(("source.delimiter", "must not be empty".to_string()))?;
    let comment = one_char("source.comment", &source.comment, Some(b'#'))?;
    Ok((delimiter, comment))
}

/// The signals of `[signals]` in the order every source yields them ([`Mapping::signals`]):
/// the current (or, unmapped, the command in its place), the position (required), the
/// velocity if mapped, the command if mapped, the truth in order; each checked
/// ([`check_signal`]; `ros2`: the log is a ROS 2 bag).
fn signals(spec: SignalsSpec, ros2: bool) -> Result<Vec<Signal>, KeyError<String>> {
    let mut signals = Vec::new();
    let mut add = |key: String, s: SignalSpec| -> Result<(), KeyError<String>> {
        check_signal(&key, &s, ros2)?;
        signals.push(Signal { key, spec: s });
        Ok(())
    };
    if spec.current.is_none() && spec.command.is_none() {
        return Err((
            "signals.current".into(),
            "missing: replay needs the current, or — a drive in current or force mode that \
             logs only its command — `signals.command` (the applied current is then the \
             command)"
                .into(),
        ));
    }
    if let Some(c) = spec.current {
        add("signals.current".into(), c)?;
    }
    let Some(position) = spec.position else {
        return Err((
            "signals.position".into(),
            "missing: replay needs the actuator encoder".into(),
        ));
    };
    add("signals.position".into(), position)?;
    if let Some(v) = spec.velocity {
        add("signals.velocity".into(), v)?;
    }
    if let Some(c) = spec.command {
        add("signals.command".into(), c)?;
    }
    for (j, t) in spec.truth.into_iter().enumerate() {
        add(format!("signals.truth[{j}]"), t)?;
    }
    Ok(signals)
}

/// One signal `s` at `key`: a finite non-zero scale, a finite offset, a sign of ±1, and
/// one source — a non-empty column, or a topic with its field (a ROS 2 bag's signals,
/// `ros2`, name topics).
fn check_signal(key: &str, s: &SignalSpec, ros2: bool) -> Result<(), KeyError<String>> {
    if !s.scale.is_finite() || s.scale == 0.0 {
        return Err((
            format!("{key}.scale"),
            format!("{} is not a finite, non-zero factor", s.scale),
        ));
    }
    if !s.offset.is_finite() {
        return Err((
            format!("{key}.offset"),
            format!("{} is not finite", s.offset),
        ));
    }
    if s.sign != 1 && s.sign != -1 {
        return Err((
            format!("{key}.sign"),
            format!("{} is neither 1 nor -1", s.sign),
        ));
    }
    let whole = |what: &str| Err((key.to_string(), what.to_string()));
    match (&s.column, &s.topic) {
        (Some(_), Some(_)) => {
            return whole("names both a `column` and a `topic`: one source per signal")
        }
        (None, None) => {
            return whole("names no `column` (CSV, Parquet) nor `topic` + `field` (ROS 2)")
        }
        (Some(c), None) if c.is_empty() => return Err((format!("{key}.column"), "empty".into())),
        (None, Some(_)) if s.field.as_deref().unwrap_or("").is_empty() => {
            return Err((
                format!("{key}.field"),
                "missing: a topic signal names the message field (`data`, `position[0]`, …)".into(),
            ))
        }
        (Some(_), None) if s.field.is_some() || s.joint.is_some() => {
            return whole("`field` and `joint` belong to ROS 2 topics, not to columns")
        }
        _ => {}
    }
    if ros2 && s.topic.is_none() {
        return whole("a ROS 2 bag's signal names a `topic`");
    }
    Ok(())
}

/// `[time]`: exactly one time base (a time column, a sample counter, a ROS 2 stamp — of
/// `time.topic`, else the first signal's topic — or a rate alone), the keys that go with
/// it only, and the jitter tolerance (default 0.1 of the period, in (0, 0.5)). `format`
/// is `[source]`'s; `ros2`: the log is a ROS 2 bag, whose time base is a stamp.
fn time_base(
    t: &TimeSpec,
    format: Option<Format>,
    ros2: bool,
    signals: &[Signal],
) -> Result<(TimeBase, f64), KeyError<&'static str>> {
    let rate_ok = |r: f64| {
        if r.is_finite() && r > 0.0 && r <= 1e7 {
            Ok(r)
        } else {
            Err(("time.rate_hz", format!("{r} is not a rate in (0, 1e7] Hz")))
        }
    };
    let chosen = [
        t.column.is_some(),
        t.index_column.is_some(),
        t.stamp.is_some(),
    ]
    .iter()
    .filter(|x| **x)
    .count();
    if chosen > 1 {
        return Err((
            "time",
            "names more than one of `column`, `index_column`, `stamp`: one time base".into(),
        ));
    }
    let time = if let Some(c) = &t.column {
        if t.rate_hz.is_some() {
            return Err((
                "time.rate_hz",
                "a time column gives the times; `rate_hz` goes with `index_column` or alone".into(),
            ));
        }
        TimeBase::Column {
            column: c.clone(),
            unit_ns: t.unit.unwrap_or(TimeUnit::Seconds).ns(),
        }
    } else if let Some(c) = &t.index_column {
        TimeBase::Index {
            column: c.clone(),
            rate_hz: t.rate_hz.map(rate_ok).transpose()?,
        }
    } else if let Some(stamp) = t.stamp {
        let topic = t
            .topic
            .clone()
            .or_else(|| signals.first().and_then(|s| s.spec.topic.clone()))
            .ok_or(("time.topic", "missing".to_string()))?;
        TimeBase::Stamp { stamp, topic }
    } else if let Some(r) = t.rate_hz {
        TimeBase::Rate {
            rate_hz: rate_ok(r)?,
        }
    } else {
        return Err((
            "time",
            "no time base: set `column` (a time column), `index_column` (a sample \
             counter), `rate_hz` (a sample rate) or, for a ROS 2 bag, `stamp`"
                .into(),
        ));
    };
    if t.unit.is_some() && t.column.is_none() {
        return Err(("time.unit", "goes with `time.column`".into()));
    }
    if t.topic.is_some() && t.stamp.is_none() {
        return Err(("time.topic", "goes with `time.stamp` (ROS 2)".into()));
    }
    if ros2 && !matches!(time, TimeBase::Stamp { .. }) {
        return Err((
            "time.stamp",
            "missing: a ROS 2 bag's time base is a stamp (`log_time`, `publish_time`, \
             `header`)"
                .into(),
        ));
    }
    if !ros2 && matches!(time, TimeBase::Stamp { .. }) && format.is_some() {
        return Err(("time.stamp", "belongs to ROS 2 bags".into()));
    }
    let jitter_tolerance = t.jitter_tolerance.unwrap_or(0.1);
    if !(jitter_tolerance.is_finite() && jitter_tolerance > 0.0 && jitter_tolerance < 0.5) {
        return Err((
            "time.jitter_tolerance",
            format!("{jitter_tolerance} is not a fraction of the period in (0, 0.5)"),
        ));
    }
    Ok((time, jitter_tolerance))
}

/// `[timing]`: the policy is required (never a silent default), and a method goes with
/// `resample` only, which needs one.
fn timing_policy(timing: Option<&TimingSpec>) -> Result<TimingPolicy, KeyError<&'static str>> {
    let timing = timing.ok_or((
        "timing.policy",
        "missing: say what to do with timing defects: `reject`, `keep` or `resample` (with \
         `method = \"linear\"` or `\"hold\"`)"
            .to_string(),
    ))?;
    Ok(match (timing.policy, timing.method) {
        (None, _) => {
            return Err((
                "timing.policy",
                "missing: `reject`, `keep` or `resample`".into(),
            ))
        }
        (Some(Policy::Resample), Some(m)) => TimingPolicy::Resample(m),
        (Some(Policy::Resample), None) => {
            return Err((
                "timing.method",
                "missing: resampling names its method, `linear` or `hold`".into(),
            ))
        }
        (Some(_), Some(_)) => {
            return Err((
                "timing.method",
                "goes with `policy = \"resample\"` only".into(),
            ))
        }
        (Some(Policy::Reject), None) => TimingPolicy::Reject,
        (Some(Policy::Keep), None) => TimingPolicy::Keep,
    })
}

/// `[experiment]`: a calibration mass in [0, 100] kg, a set-point in [−10, 10] m, a kind
/// flexlab can name files with ([`check_kind`]).
fn check_experiment(e: &ExperimentSpec) -> Result<(), KeyError<&'static str>> {
    if let Some(m) = e.calibration_mass {
        if !(m.is_finite() && (0.0..=100.0).contains(&m)) {
            return Err((
                "experiment.calibration_mass",
                format!("{m} is not a mass in [0, 100] kg"),
            ));
        }
    }
    if let Some(r) = e.target {
        if !(r.is_finite() && r.abs() <= 10.0) {
            return Err((
                "experiment.target",
                format!("{r} is not a set-point in [-10, 10] m"),
            ));
        }
    }
    if let Some(k) = &e.kind {
        check_kind(k).map_err(|what| ("experiment.kind", what))?;
    }
    Ok(())
}

/// An experiment name flexlab can use in file names and tables.
pub fn check_kind(k: &str) -> Result<(), String> {
    if !k.is_empty()
        && k.len() <= 64
        && k.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.')
    {
        Ok(())
    } else {
        Err(format!(
            "`{k}` is not an experiment name (letters, digits, `-`, `_`, `.`; e.g. actuator, \
             excite, regulate)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV: &str = r#"
[time]
column = "t"
unit = "ms"
[timing]
policy = "reject"
[experiment]
kind = "excite"
[signals.current]
column = "i_mA"
scale = 1e-3
[signals.position]
column = "counts"
scale = 1e-6
sign = -1
[signals.velocity]
column = "v"
[[signals.truth]]
column = "x1"
"#;

    #[test]
    fn a_csv_mapping_validates() {
        let m = Mapping::parse(CSV, "m.toml").unwrap();
        assert_eq!(
            m.time,
            TimeBase::Column {
                column: "t".into(),
                unit_ns: 1e6
            }
        );
        assert_eq!(m.policy, TimingPolicy::Reject);
        assert_eq!(m.signals.len(), 4);
        assert_eq!(m.truth, 1);
        assert_eq!(m.signals[1].spec.convert(1000.0), -1e-3);
        // The identity conversion keeps −0.0.
        assert_eq!(
            m.signals[2].spec.convert(-0.0).to_bits(),
            (-0.0f64).to_bits()
        );
    }

    #[test]
    fn errors_name_the_key() {
        let cases = [
            (
                CSV.replace("sign = -1", "sign = 2"),
                "signals.position.sign",
            ),
            (
                CSV.replace("policy = \"reject\"", "policy = \"resample\""),
                "timing.method",
            ),
            (
                CSV.replace("[timing]\npolicy = \"reject\"", ""),
                "timing.policy",
            ),
            (
                CSV.replace("scale = 1e-3", "scale = 0.0"),
                "signals.current.scale",
            ),
            (CSV.replace("column = \"v\"", ""), "signals.velocity"),
            (
                CSV.replace("column = \"t\"", "column = \"t\"\nrate_hz = 1000.0"),
                "time.rate_hz",
            ),
            (
                CSV.replace("kind = \"excite\"", "kind = \"a b\""),
                "experiment.kind",
            ),
            (
                CSV.replace("[time]\ncolumn = \"t\"\nunit = \"ms\"", ""),
                "time",
            ),
        ];
        for (text, key) in cases {
            let e = Mapping::parse(&text, "m.toml").unwrap_err().to_string();
            assert!(e.contains(&format!("`{key}`")), "{key}: {e}");
            assert!(e.contains("m.toml"), "{e}");
        }
        // Unknown keys are refused by name.
        let e = Mapping::parse(&CSV.replace("scale = 1e-3", "scael = 1e-3"), "m.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("scael"), "{e}");
    }

    #[test]
    fn a_ros2_mapping_needs_topics_and_a_stamp() {
        let text = r#"
[source]
format = "ros2"
[time]
stamp = "header"
[timing]
policy = "keep"
[signals.current]
topic = "/motor/current"
field = "data"
[signals.position]
topic = "/joint_states"
field = "position"
joint = "slider"
[signals.velocity]
topic = "/joint_states"
field = "velocity[0]"
"#;
        let m = Mapping::parse(text, "r.toml").unwrap();
        assert_eq!(
            m.time,
            TimeBase::Stamp {
                stamp: Stamp::Header,
                topic: "/motor/current".into()
            }
        );
        let e = Mapping::parse(
            &text.replace("stamp = \"header\"", "rate_hz = 1000.0"),
            "r.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`time.stamp`"), "{e}");
        let e = Mapping::parse(&text.replace("field = \"data\"", ""), "r.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`signals.current.field`"), "{e}");
    }
}
