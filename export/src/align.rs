//! Rows delayed until their own reference has come ([`align_references`]).

use std::collections::VecDeque;

use crate::{ExportError, Reference, Row, RowSink};

/// A row's data owned (the buffers are reused from row to row).
#[derive(Default)]
struct Held {
    index: u64,
    time_s: f64,
    current: f64,
    position: f64,
    velocity: f64,
    disturbance: f64,
    reaction_force: f64,
    command: f64,
    saturated: bool,
    command_logged: Option<(f64, bool)>,
    estimate: Vec<f64>,
    aux: Option<Vec<f64>>,
    segment: u64,
    predicted: bool,
    mode: String,
    target: Option<f64>,
    reference: Option<HeldReference>,
}

#[derive(Default)]
struct HeldReference {
    index: u64,
    time_s: f64,
    velocity: Vec<f64>,
    velocity_estimate: Vec<f64>,
    reaction_force: Option<f64>,
    reaction_force_estimate: f64,
}

impl HeldReference {
    fn set(&mut self, r: &Reference<'_>) {
        self.index = r.index;
        self.time_s = r.time_s;
        self.velocity.clear();
        self.velocity.extend_from_slice(r.velocity);
        self.velocity_estimate.clear();
        self.velocity_estimate
            .extend_from_slice(r.velocity_estimate);
        self.reaction_force = r.reaction_force;
        self.reaction_force_estimate = r.reaction_force_estimate;
    }
}

impl Held {
    fn set(&mut self, row: &Row<'_>) {
        self.index = row.index;
        self.time_s = row.time_s;
        self.current = row.current;
        self.position = row.position;
        self.velocity = row.velocity;
        self.disturbance = row.disturbance;
        self.reaction_force = row.reaction_force;
        self.command = row.command;
        self.saturated = row.saturated;
        self.command_logged = row.command_logged;
        self.estimate.clear();
        self.estimate.extend_from_slice(row.estimate);
        match (row.aux, &mut self.aux) {
            (Some(a), Some(held)) => {
                held.clear();
                held.extend_from_slice(a);
            }
            (Some(a), slot) => *slot = Some(a.to_vec()),
            (None, slot) => *slot = None,
        }
        self.segment = row.segment;
        self.predicted = row.predicted;
        self.mode.clear();
        self.mode.push_str(row.mode);
        self.target = row.target;
        self.reference = None;
    }

    fn row(&self) -> Row<'_> {
        Row {
            index: self.index,
            time_s: self.time_s,
            current: self.current,
            position: self.position,
            velocity: self.velocity,
            disturbance: self.disturbance,
            reaction_force: self.reaction_force,
            command: self.command,
            saturated: self.saturated,
            command_logged: self.command_logged,
            estimate: &self.estimate,
            aux: self.aux.as_deref(),
            segment: self.segment,
            predicted: self.predicted,
            mode: &self.mode,
            target: self.target,
            reference: self.reference.as_ref().map(|r| Reference {
                index: r.index,
                time_s: r.time_s,
                velocity: &r.velocity,
                velocity_estimate: &r.velocity_estimate,
                reaction_force: r.reaction_force,
                reaction_force_estimate: r.reaction_force_estimate,
            }),
        }
    }
}

struct Aligned {
    inner: Box<dyn RowSink>,
    lag: usize,
    pending: VecDeque<Held>,
    spare: Vec<Held>,
    spare_reference: Vec<HeldReference>,
}

impl Aligned {
    fn emit_front(&mut self) -> Result<(), ExportError> {
        if let Some(mut held) = self.pending.pop_front() {
            let r = self.inner.push(&held.row());
            if let Some(reference) = held.reference.take() {
                self.spare_reference.push(reference);
            }
            self.spare.push(held);
            r?;
        }
        Ok(())
    }
}

impl RowSink for Aligned {
    fn push(&mut self, row: &Row<'_>) -> Result<(), ExportError> {
        let mut held = self.spare.pop().unwrap_or_default();
        held.set(row);
        self.pending.push_back(held);
        if let Some(r) = &row.reference {
            if let Some(target) = self.pending.iter_mut().rev().find(|h| h.index == r.index) {
                let mut reference = self.spare_reference.pop().unwrap_or_default();
                reference.set(r);
                target.reference = Some(reference);
            }
        }
        while self.pending.len() > self.lag {
            self.emit_front()?;
        }
        Ok(())
    }

    fn finish(mut self: Box<Self>) -> Result<(), ExportError> {
        let mut first = Ok(());
        while !self.pending.is_empty() {
            let r = self.emit_front();
            if first.is_ok() {
                first = r;
            }
        }
        let r = self.inner.finish();
        first.and(r)
    }
}

/// `inner` given every row with the reference of that same sample: rows are held until
/// `lag` more have come (the replay forms sample `k`'s reference when sample `k + lag` comes,
/// `flexlab_replay::engine::REFERENCE_HALF_SPAN`), and a reference that comes with a later
/// row is moved to the row of its index. A row whose reference never comes (the first and
/// last `lag` samples of a segment, samples without auxiliary encoders) has none. The rows
/// keep their order; memory is `lag + 1` rows.
pub fn align_references(inner: Box<dyn RowSink>, lag: usize) -> Box<dyn RowSink> {
    Box::new(Aligned {
        inner,
        lag,
        pending: VecDeque::with_capacity(lag + 1),
        spare: Vec::new(),
        spare_reference: Vec::new(),
    })
}
