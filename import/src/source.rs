//! What every source (CSV, Parquet, ROS 2 bag) yields: rows in input order, each with its
//! time relative to the first row and one value per mapped signal
//! ([`crate::mapping::Mapping::signals`] order; NaN where the input has none).

use crate::mapping::TimeBase;
use crate::ImportError;

/// One input row.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RawRow {
    /// Position in the input (1-based data row, or message number), for messages.
    pub row: u64,
    /// Time since the first row (ns).
    pub t_ns: f64,
    /// One value per mapped signal, converted to SI units; NaN where missing.
    pub values: Vec<f64>,
}

/// A source of rows.
pub trait Source {
    /// Fill `row` with the next row: `Ok(false)` at the end.
    fn next_row(&mut self, row: &mut RawRow) -> Result<bool, ImportError>;
    /// The sample index of the first row: a sample counter's first value, else 0.
    fn first_index(&self) -> u64;
    /// How row `row` is named in messages (`line 12`, `row 12`, `message 12 on /topic`).
    fn row_name(&self, row: u64) -> String;
    /// Per-source notes for the report (e.g. values a ROS 2 topic held over).
    fn notes(&self) -> Vec<String> {
        Vec::new()
    }
}

/// The time of a table row (CSV, Parquet) from its time base.
#[derive(Debug, Clone)]
pub(crate) enum TableClock {
    /// A time column, `unit_ns` ns per unit.
    Column { unit_ns: f64, first: Option<f64> },
    /// A sample counter at `period_ns`.
    Index { period_ns: f64, first: Option<u64> },
    /// Row k at k · period.
    Rate { period_ns: f64, rows: u64 },
}

impl TableClock {
    /// The clock of a table's time base; `rig_period_ns` is the rate of a counter without
    /// its own.
    pub(crate) fn new(
        base: &TimeBase,
        rig_period_ns: f64,
    ) -> Result<(Self, Option<String>), String> {
        Ok(match base {
            TimeBase::Column { column, unit_ns } => (
                Self::Column {
                    unit_ns: *unit_ns,
                    first: None,
                },
                Some(column.clone()),
            ),
            TimeBase::Index { column, rate_hz } => (
                Self::Index {
                    period_ns: rate_hz.map_or(rig_period_ns, |r| 1e9 / r),
                    first: None,
                },
                Some(column.clone()),
            ),
            TimeBase::Rate { rate_hz } => (
                Self::Rate {
                    period_ns: 1e9 / rate_hz,
                    rows: 0,
                },
                None,
            ),
            TimeBase::Stamp { .. } => {
                return Err(
                    "a ROS 2 stamp is no time base for a table: set `time.column`, \
                            `time.index_column` or `time.rate_hz`"
                        .into(),
                )
            }
        })
    }

    /// The row's time since the first row (ns) from its time-column value (`raw`, unused
    /// for a rate); an error says what is wrong with the value.
    #[inline]
    pub(crate) fn t_ns(&mut self, raw: f64) -> Result<f64, String> {
        match self {
            Self::Column { unit_ns, first } => {
                if !raw.is_finite() {
                    return Err(format!("time {raw} is not a finite number"));
                }
                let f = *first.get_or_insert(raw);
                Ok((raw - f) * *unit_ns)
            }
            Self::Index { period_ns, first } => {
                if !(raw.is_finite() && raw >= 0.0 && raw.fract() == 0.0 && raw < 9.0e15) {
                    return Err(format!("sample counter {raw} is not a whole number ≥ 0"));
                }
                let k = raw as u64;
                let f = *first.get_or_insert(k);
                Ok((raw - f as f64) * *period_ns)
            }
            Self::Rate { period_ns, rows } => {
                let t = *rows as f64 * *period_ns;
                *rows += 1;
                Ok(t)
            }
        }
    }

    /// The first sample index (a counter's first value, else 0).
    pub(crate) fn first_index(&self) -> u64 {
        match self {
            Self::Index { first, .. } => first.unwrap_or(0),
            _ => 0,
        }
    }
}
