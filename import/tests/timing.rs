//! Timing defects in a CSV log: missing rows and a jittered row are counted under `keep`
//! (the missing samples stay gaps of the session), fail `reject` naming the first bad
//! line, and `resample` gives a regular session saying how many samples it interpolated.

mod common;
use common::*;

use std::fmt::Write;
use std::path::Path;

const MAPPING: &str = r#"
[time]
column = "t_ms"
unit = "ms"
[timing]
policy = "keep"
[experiment]
kind = "excite"
[signals.current]
column = "i_mA"
scale = 1e-3
[signals.position]
column = "x0_um"
scale = 1e-6
[signals.velocity]
column = "v0"
[[signals.truth]]
column = "x1"
[[signals.truth]]
column = "x2"
[[signals.truth]]
column = "x3"
"#;

/// A lab-style CSV (mA, µm, ms) of `rows` without the indexes in `drop`, row `late`
/// stamped 0.3 ms late.
fn write_csv(path: &Path, rows: &[Row], drop: &[u64], late: Option<u64>) {
    let mut s = String::from("# exported by the lab logger\nt_ms,i_mA,x0_um,v0,x1,x2,x3\n");
    for r in rows.iter().filter(|r| !drop.contains(&r.index)) {
        let t = r.time_ns as f64 * 1e-6 + if late == Some(r.index) { 0.3 } else { 0.0 };
        let _ = writeln!(
            s,
            "{t},{},{},{},{},{},{}",
            r.current * 1e3,
            r.position * 1e6,
            r.velocity,
            r.aux[0],
            r.aux[1],
            r.aux[2]
        );
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn missing_rows_and_jitter_are_reported_rejected_or_resampled() {
    let d = temp_dir("timing");
    let orig = d.join("orig.mcap");
    let rows = original(&orig, 400);
    let csv = d.join("run.csv");
    write_csv(&csv, &rows, &[50, 51, 52], Some(80));
    let out = d.join("s.mcap");

    // keep: counted, the gap stays a gap.
    let r = import_with(&csv, MAPPING, rig_of(&orig), &out).unwrap();
    let t = &r.timing;
    assert_eq!((t.rows, t.samples), (397, 397));
    assert_eq!((t.missing, t.jittered), (3, 1));
    assert_eq!(t.missing_ranges, vec![(50, 52)]);
    assert!(
        (t.max_deviation_s - 0.3e-3).abs() < 1e-9,
        "{}",
        t.max_deviation_s
    );
    assert!(
        t.first_defects.iter().any(|d| d.contains("line 80")),
        "{:?}",
        t.first_defects
    );
    assert_eq!(replay(&out).gaps, vec![(50, 52)]);
    // Units converted: mA → A, µm → m.
    let got = rows_of(&out);
    assert!((got[10].current - rows[10].current).abs() <= 1e-15 * rows[10].current.abs().max(1.0));

    // reject: exit with the first bad line (a comment and the header first: index 53, the 51st row, is on line 53).
    let reject = MAPPING.replace("\"keep\"", "\"reject\"");
    let e = import_with(&csv, &reject, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run.csv line 53") && e.contains("3 sample(s) missing"),
        "{e}"
    );
    assert!(!out.exists());
    write_csv(&csv, &rows, &[], Some(80));
    let e = import_with(&csv, &reject, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 83") && e.contains("off its slot"), "{e}");

    // resample: a regular session, the interpolated samples counted.
    write_csv(&csv, &rows, &[50, 51, 52], Some(80));
    let lin = MAPPING.replace(
        "policy = \"keep\"",
        "policy = \"resample\"\nmethod = \"linear\"",
    );
    let r = import_with(&csv, &lin, rig_of(&orig), &out).unwrap();
    assert_eq!(r.timing.samples, 400);
    assert_eq!((r.timing.interpolated, r.timing.filled), (4, 3));
    let rep = replay(&out);
    assert!(rep.gaps.is_empty());
    assert_eq!(rep.summary.frames, 400);
    let got = rows_of(&out);
    assert!(got
        .iter()
        .enumerate()
        .all(|(k, r)| r.index == k as u64 && r.time_ns == k as u64 * 1_000_000));
}

fn rows_of(p: &Path) -> Vec<Row> {
    rows(p)
}

#[test]
fn bad_values_and_columns_are_named() {
    let d = temp_dir("bad");
    let orig = d.join("orig.mcap");
    let rows = original(&orig, 50);
    let csv = d.join("run.csv");
    write_csv(&csv, &rows, &[], None);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut f: Vec<&str> = lines[7].split(',').collect();
    f[2] = "12abc";
    lines[7] = f.join(",");
    std::fs::write(&csv, lines.join("\n")).unwrap();
    let out = d.join("s.mcap");
    let e = import_with(&csv, MAPPING, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("run.csv line 8, column `x0_um`") && e.contains("`12abc`"),
        "{e}"
    );
    let e = import_with(
        &csv,
        &MAPPING.replace("\"v0\"", "\"vel\""),
        rig_of(&orig),
        &out,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("no column `vel`") && e.contains("signals.velocity.column"),
        "{e}"
    );
    // Two truth columns for a rig of three masses.
    let two = MAPPING.replace("[[signals.truth]]\ncolumn = \"x3\"\n", "");
    let e = import_with(&csv, &two, rig_of(&orig), &out)
        .unwrap_err()
        .to_string();
    assert!(e.contains("`signals.truth` names 2 chain masses"), "{e}");
}
