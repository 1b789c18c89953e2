//! CSV lines are bounded (docs/import.md, "What holds on hostile input"): a header line of
//! 100 MB is refused after reading 1 MiB of it, with an error that quotes 80 characters,
//! in bounded memory (before: 439 MB resident and the whole line in the message); a line
//! at the limit is read, one byte over it is refused, and a bad field is quoted short.

use std::io::Write;
use std::path::{Path, PathBuf};

use flexlab_import::csv::MAX_LINE_BYTES;
use flexlab_import::mapping::{ExperimentSpec, Mapping};
use flexlab_import::{import, ImportError, ImportOptions, ImportReport, Rig};

const MAPPING: &str = r#"
[time]
rate_hz = 1000.0
[timing]
policy = "reject"
[experiment]
kind = "regulate"
[signals.current]
column = "i"
[signals.position]
column = "x"
[signals.velocity]
column = "v"
"#;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "flexlab-import-csv-limits-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(csv: &Path) -> (Result<ImportReport, ImportError>, PathBuf) {
    let mapping = Mapping::parse(MAPPING, "limits.toml").unwrap();
    let opts = ImportOptions {
        rig: Rig::preset("lab").unwrap(),
        rig_id: None,
        experiment: ExperimentSpec::default(),
    };
    let out = csv.with_extension("o.mcap");
    (import(csv, &mapping, &opts, &out), out)
}

fn peak_rss_kb() -> u64 {
    let s = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = s.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn a_100_mb_header_line_is_refused_short_in_bounded_memory() {
    let d = dir("huge");
    let csv = d.join("huge.csv");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&csv).unwrap());
    // `i,x,v,` then 100 MB of column names, never a line break, then rows.
    f.write_all(b"i,x,v").unwrap();
    let block: Vec<u8> = b",column".iter().copied().cycle().take(1 << 20).collect();
    for _ in 0..100 {
        f.write_all(&block).unwrap();
    }
    f.write_all(b"\n1,2,3\n").unwrap();
    drop(f);
    let (r, out) = run(&csv);
    let e = r.unwrap_err().to_string();
    assert!(
        e.starts_with(&csv.display().to_string())
            && e.contains("line 1 is longer than 1048576 bytes")
            && e.contains("`i,x,v,column,column"),
        "{e}"
    );
    // The file's name, the words, 80 characters of the line.
    assert!(
        e.chars().count() < 200 + csv.display().to_string().len(),
        "{e}"
    );
    assert!(!out.exists());
    let peak = peak_rss_kb();
    eprintln!(
        "100 MB header line: refused, {} characters of error, peak RSS {peak} kB",
        e.len()
    );
    assert!(peak < 48 * 1024, "peak RSS {peak} kB");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_line_at_the_limit_is_read_and_one_byte_more_is_refused() {
    let d = dir("edge");
    // A data row padded with blanks to exactly the limit reads (the fields are trimmed).
    let mut row = b"0.5,0.25,0.125".to_vec();
    row.resize(MAX_LINE_BYTES, b' ');
    let mut text = b"i,x,v\r\n".to_vec();
    text.extend_from_slice(&row);
    text.extend_from_slice(b"\r\n0.5,0.25,0.125\n");
    let csv = d.join("edge.csv");
    std::fs::write(&csv, &text).unwrap();
    let (r, out) = run(&csv);
    assert_eq!(r.unwrap().timing.samples, 2);
    std::fs::remove_file(out).unwrap();
    // One byte more on line 2 (the last one, without a line break: the end of the file is
    // no way around the limit).
    row.push(b' ');
    let mut text = b"i,x,v\n0.5,0.25,0.125\n".to_vec();
    text.extend_from_slice(&row);
    std::fs::write(&csv, &text).unwrap();
    let (r, out) = run(&csv);
    let e = r.unwrap_err().to_string();
    assert!(e.contains("line 3 is longer than 1048576 bytes"), "{e}");
    assert!(!out.exists());
    // A field that is not a number is quoted to 80 characters.
    let mut text = b"i,x,v\n0.5,".to_vec();
    text.extend(std::iter::repeat_n(b'y', 100_000));
    text.extend_from_slice(b",0.125\n");
    std::fs::write(&csv, &text).unwrap();
    let (r, out) = run(&csv);
    let e = r.unwrap_err().to_string();
    let quoted = format!("`{}…` is not a number", "y".repeat(80));
    assert!(
        e.contains("line 2, column `x`") && e.contains(&quoted),
        "{e}"
    );
    assert!(e.len() < 300, "{} bytes", e.len());
    assert!(!out.exists());
    std::fs::remove_dir_all(&d).unwrap();
}
