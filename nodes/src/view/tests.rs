use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};

use flexlab_schemas::{ActuatorEncoder, AuxEncoders, CurrentCommand, MotorCurrent, SessionEvent};
use prost::Message;

use super::*;
use crate::record::CountingSink;

/// What an output received: per entity, its (index, time, value) rows; the texts.
#[derive(Default)]
struct Received {
    declared: Vec<(String, String)>,
    rows: std::collections::BTreeMap<String, Vec<(u64, u64, f64)>>,
    texts: Vec<(String, u64, String)>,
    column_sends: usize,
    finished: bool,
}

#[derive(Clone, Default)]
struct Memory(Arc<Mutex<Received>>);

impl ViewOutput for Memory {
    fn declare(&mut self, entity: &str, label: &str) -> Result<(), String> {
        let mut r = self.0.lock().unwrap();
        r.declared.push((entity.to_string(), label.to_string()));
        Ok(())
    }
    fn scalars(
        &mut self,
        entity: &str,
        index: &[u64],
        time_ns: &[u64],
        values: &[f64],
    ) -> Result<(), String> {
        assert_eq!(index.len(), values.len());
        assert_eq!(time_ns.len(), values.len());
        let mut r = self.0.lock().unwrap();
        r.column_sends += 1;
        let rows = r.rows.entry(entity.to_string()).or_default();
        for i in 0..index.len() {
            rows.push((index[i], time_ns[i], values[i]));
        }
        Ok(())
    }
    fn text(&mut self, entity: &str, index: u64, _time_ns: u64, text: &str) -> Result<(), String> {
        let mut r = self.0.lock().unwrap();
        r.texts.push((entity.to_string(), index, text.to_string()));
        Ok(())
    }
    fn finish(&mut self) -> Result<(), String> {
        self.0.lock().unwrap().finished = true;
        Ok(())
    }
}

const MS: u64 = 1_000_000;

fn current(k: u64) -> Vec<u8> {
    MotorCurrent {
        index: k,
        time_ns: k * MS,
        current: Some(k as f64 * 0.5),
    }
    .encode_to_vec()
}

fn encoder(k: u64) -> Vec<u8> {
    ActuatorEncoder {
        index: k,
        time_ns: k * MS,
        position: Some(k as f64),
        velocity: Some(-(k as f64)),
    }
    .encode_to_vec()
}

fn aux(k: u64) -> Vec<u8> {
    AuxEncoders {
        index: k,
        time_ns: k * MS,
        positions: vec![k as f64 + 0.1, k as f64 + 0.2, k as f64 + 0.3],
    }
    .encode_to_vec()
}

fn command(k: u64) -> Vec<u8> {
    CurrentCommand {
        index: k,
        time_ns: k * MS,
        current: Some(1.0 / (k as f64 + 1.0)),
        saturated: k.is_multiple_of(3),
    }
    .encode_to_vec()
}

#[test]
fn decimation_by_sample_time_shows_every_fourth_sample_of_a_1_khz_rig_at_250_hz() {
    let mut d = Decimator::new(4 * MS);
    let shown: Vec<u64> = (0..20)
        .filter(|k| d.show(Topic::ActuatorCurrent, k * MS))
        .collect();
    assert_eq!(shown, [0, 4, 8, 12, 16]);
    // Each channel on its own, the same samples on each.
    let enc: Vec<u64> = (0..20)
        .filter(|k| d.show(Topic::ActuatorEncoder, k * MS))
        .collect();
    assert_eq!(enc, shown);
    // A restarted rig (time from 0 again) is shown at once.
    assert!(d.show(Topic::ActuatorCurrent, 0));
    assert!(!d.show(Topic::ActuatorCurrent, 3 * MS));
    assert!(d.show(Topic::ActuatorCurrent, 4 * MS));
    // Events are never left out; rate 0 shows everything.
    assert!((0..5).all(|k| d.show(Topic::Events, k)));
    let mut all = Decimator::new(0);
    assert!((0..100).all(|k| all.show(Topic::ActuatorCurrent, k * MS)));
    assert_eq!(ViewOptions::new(vec![]).period_ns(), 4 * MS);
}

#[test]
fn every_channel_reaches_the_output_in_columns_with_its_values() {
    let out = Memory::default();
    let mut opts = ViewOptions::new(vec!["lab1".into()]);
    opts.flush_interval = Duration::from_secs(3600); // only MAX_BATCH_ROWS and the end send
    let view = LiveView::start(out.clone(), &opts).unwrap();
    let mut inner = CountingSink::default();
    let mut tee = ViewTee::new(&mut inner, view.feed(0).unwrap());
    let n = 10_000u64;
    for k in 0..n {
        for (topic, p) in [
            (Topic::ActuatorCurrent, current(k)),
            (Topic::ActuatorEncoder, encoder(k)),
            (Topic::AuxEncoders, aux(k)),
            (Topic::CommandCurrent, command(k)),
        ] {
            tee.write_message(topic, "lab1", 0, k * MS, k, &p).unwrap();
        }
    }
    let event = SessionEvent {
        index: n,
        time_ns: n * MS,
        kind: "stop".into(),
        detail: "last_index=9999".into(),
    };
    tee.write_message(Topic::Events, "lab1", 0, n * MS, n, &event.encode_to_vec())
        .unwrap();
    drop(tee);
    assert_eq!(inner.messages, 4 * n + 1, "the recording got every message");
    let report = view.finish(Duration::from_secs(600));
    assert_eq!(report.error, None);

    let r = out.0.lock().unwrap();
    assert!(r.finished);
    let shown = n.div_ceil(4);
    // Every 4th sample, in order, with its own values, on every series.
    let expect = |entity: &str, f: &dyn Fn(u64) -> f64| {
        let rows = r.rows.get(entity).unwrap_or_else(|| panic!("no {entity}"));
        assert_eq!(rows.len() as u64, shown, "{entity}");
        for (i, &(k, t, v)) in rows.iter().enumerate() {
            assert_eq!(k, 4 * i as u64, "{entity}");
            assert_eq!(t, k * MS, "{entity}");
            assert_eq!(v.to_bits(), f(k).to_bits(), "{entity} at {k}");
        }
    };
    expect("/lab1/actuator/current", &|k| k as f64 * 0.5);
    expect("/lab1/actuator/position", &|k| k as f64);
    expect("/lab1/actuator/velocity", &|k| -(k as f64));
    expect("/lab1/mass1/position/truth", &|k| k as f64 + 0.1);
    expect("/lab1/mass3/position/truth", &|k| k as f64 + 0.3);
    expect("/lab1/actuator/command", &|k| 1.0 / (k as f64 + 1.0));
    expect("/lab1/actuator/saturated", &|k| {
        if k % 3 == 0 {
            1.0
        } else {
            0.0
        }
    });
    assert_eq!(r.rows.len(), 8);
    assert_eq!(r.declared.len(), 8, "each series named once");
    assert_eq!(
        r.texts,
        [(
            "/lab1/events".to_string(),
            n,
            "stop: last_index=9999".to_string()
        )]
    );
    // Columns, not rows: 2500 rows per channel in batches of MAX_BATCH_ROWS.
    let per_entity = (shown as usize).div_ceil(MAX_BATCH_ROWS);
    assert_eq!(r.column_sends, 8 * per_entity);
    // Every message accounted for.
    for c in &report.channels {
        assert_eq!(c.dropped, 0, "{}", c.key);
        assert_eq!(c.undecodable, 0, "{}", c.key);
        assert_eq!(c.offered, c.decimated + c.sent, "{}", c.key);
    }
    let cur = report
        .channels
        .iter()
        .find(|c| c.key == "flexlab/lab1/actuator/current")
        .unwrap();
    assert_eq!(
        (cur.offered, cur.sent, cur.decimated),
        (n, shown, n - shown)
    );
}

/// An output whose first `declare` waits until the test lets it go.
struct Stuck {
    entered: Sender<()>,
    release: Receiver<()>,
    inner: Memory,
}

impl ViewOutput for Stuck {
    fn declare(&mut self, entity: &str, label: &str) -> Result<(), String> {
        let _ = self.entered.send(());
        let _ = self.release.recv();
        self.inner.declare(entity, label)
    }
    fn scalars(&mut self, e: &str, i: &[u64], t: &[u64], v: &[f64]) -> Result<(), String> {
        self.inner.scalars(e, i, t, v)
    }
    fn text(&mut self, e: &str, i: u64, t: u64, s: &str) -> Result<(), String> {
        self.inner.text(e, i, t, s)
    }
    fn finish(&mut self) -> Result<(), String> {
        self.inner.finish()
    }
}

#[test]
fn a_viewer_that_cannot_keep_up_costs_view_samples_never_recorded_ones() {
    let (entered_tx, entered) = channel();
    let (release, release_rx) = channel();
    let out = Memory::default();
    let stuck = Stuck {
        entered: entered_tx,
        release: release_rx,
        inner: out.clone(),
    };
    let mut opts = ViewOptions::new(vec!["r".into()]);
    opts.rate_hz = 0.0;
    opts.queue = 4;
    let view = LiveView::start(stuck, &opts).unwrap();
    let mut inner = CountingSink::default();
    let mut tee = ViewTee::new(&mut inner, view.feed(0).unwrap());
    tee.write_message(Topic::ActuatorCurrent, "r", 0, 0, 0, &current(0))
        .unwrap();
    // The view thread holds sample 0 and is stuck in the output.
    entered.recv().unwrap();
    let n = 100u64;
    for k in 1..n {
        tee.write_message(Topic::ActuatorCurrent, "r", 0, k * MS, k, &current(k))
            .unwrap();
    }
    drop(tee);
    // Every one recorded, without waiting for the viewer (still stuck).
    assert_eq!(inner.messages, n);
    release.send(()).unwrap();
    let report = view.finish(Duration::from_secs(600));
    assert_eq!(report.error, None);
    let c = &report.channels[0];
    // Sample 0 taken, four queued, the rest dropped and counted.
    assert_eq!(
        (c.offered, c.sent, c.dropped, c.decimated),
        (n, 5, n - 5, 0)
    );
    let r = out.0.lock().unwrap();
    let ix: Vec<u64> = r.rows["/r/actuator/current"].iter().map(|x| x.0).collect();
    assert_eq!(ix, [0, 1, 2, 3, 4]);
}

#[test]
fn undecodable_messages_are_counted_and_rigs_stay_apart() {
    let out = Memory::default();
    let mut opts = ViewOptions::new(vec!["a".into(), "b".into()]);
    opts.rate_hz = 0.0;
    let view = LiveView::start(out.clone(), &opts).unwrap();
    assert!(view.feed(2).is_none(), "no such rig");
    let mut a = view.feed(0).unwrap();
    let mut b = view.feed(1).unwrap();
    a.offer(Topic::ActuatorCurrent, 0, 0, &[0xff, 0xff]);
    a.offer(Topic::ActuatorCurrent, 1, MS, &current(1));
    b.offer(Topic::ActuatorCurrent, 7, 7 * MS, &current(7));
    let report = view.finish(Duration::from_secs(600));
    a.offer(Topic::ActuatorCurrent, 2, 2 * MS, &current(2));
    let ca = &report.channels[0];
    assert_eq!((ca.rig.as_str(), ca.undecodable, ca.sent), ("a", 1, 1));
    let cb = &report.channels[1];
    assert_eq!((cb.rig.as_str(), cb.sent), ("b", 1));
    let r = out.0.lock().unwrap();
    assert_eq!(r.rows["/a/actuator/current"], [(1, MS, 0.5)]);
    assert_eq!(r.rows["/b/actuator/current"], [(7, 7 * MS, 3.5)]);
}

#[test]
fn a_viewer_that_never_takes_anything_does_not_hold_up_the_end() {
    let (entered_tx, entered) = channel();
    let (_never, release_rx) = channel();
    let stuck = Stuck {
        entered: entered_tx,
        release: release_rx,
        inner: Memory::default(),
    };
    let view = LiveView::start(stuck, &ViewOptions::new(vec!["r".into()])).unwrap();
    let mut feed = view.feed(0).unwrap();
    feed.offer(Topic::ActuatorCurrent, 0, 0, &current(0));
    entered.recv().unwrap();
    drop(feed);
    let report = view.finish(Duration::from_millis(100));
    let e = report.error.expect("reported");
    assert!(e.contains("did not take"), "{e}");
    assert_eq!(report.channels[0].sent, 0);
}
