//! The report's pages: `report.json`, `report.md` and `report.html` in the output folder,
//! laid out as a lab reads it — the targets, then one section per experiment set
//! (identification, estimation, regulation, the set-point sequence), each with its tables,
//! its figures and its sessions, and the links to every export — and the short summary the
//! demo prints.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::content::{DemoReport, Section};
use crate::error::{Context, Result};
use crate::tables::{section_intro, section_tables, targets_table};
use crate::text::{backticks, esc, fmt, prose_html, Table};

/// The first line: `code` marks the names of files and rigs (backticks in the terminal and
/// in Markdown, `<code>` in HTML).
fn intro(d: &DemoReport, code: &dyn Fn(&str) -> String) -> String {
    let passed = d.checks.iter().filter(|c| c.pass).count();
    format!(
        "Rig {} (simulated), zenoh on {}, {:.1} s. {} of {} figures meet their target. \
         Parameters identified from the logs: {}.",
        code(&d.rig),
        code(&d.endpoint),
        d.elapsed_s,
        passed,
        d.checks.len(),
        code(&d.params_file)
    )
}

fn md_table(md: &mut String, (title, head, rows): &Table) {
    let _ = writeln!(md, "### {title}\n");
    let _ = writeln!(md, "| {} |", head.join(" | "));
    let _ = writeln!(md, "|{}|", vec!["---"; head.len()].join("|"));
    for r in rows {
        let cells: Vec<String> = r.iter().map(|c| c.replace('|', "\\|")).collect();
        let _ = writeln!(md, "| {} |", cells.join(" | "));
    }
    md.push('\n');
}

fn html_table(h: &mut String, (title, head, rows): &Table) {
    let _ = writeln!(h, "<h3>{}</h3>\n<table><tr>", esc(title));
    for c in head {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr>\n");
    for r in rows {
        h.push_str("<tr>");
        for c in r {
            let class = if c == "pass" || c == "FAIL" {
                format!(" class=\"{c}\"")
            } else {
                String::new()
            };
            let _ = write!(h, "<td{class}>{}</td>", esc(c));
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n");
}

/// Write `report.json`, `report.md` and `report.html` into `out`; returns the HTML path.
pub fn write(d: &DemoReport, out: &Path) -> Result<PathBuf> {
    let json = out.join("report.json");
    let text = serde_json::to_string_pretty(d).context(|| "serialising the report".into())?;
    write_file(&json, &text)?;
    let targets = targets_table(d);
    write_file(&out.join("report.md"), &markdown(d, &targets))?;
    let html = out.join("report.html");
    write_file(&html, &page_html(d, &targets))?;
    Ok(html)
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).context(|| format!("writing {}", path.display()))
}

/// `report.md`: the page as Markdown.
fn markdown(d: &DemoReport, targets: &Table) -> String {
    let figures_of = |s: Section| d.figures.iter().filter(move |f| f.section == s.key());
    let mut md = String::new();
    let _ = writeln!(md, "# flexlab demo report\n\n{}\n", intro(d, &backticks));
    md_table(&mut md, targets);
    for s in Section::ALL {
        let _ = writeln!(md, "## {}\n\n{}\n", s.heading(), section_intro(d, s));
        for t in section_tables(d, s) {
            if !t.2.is_empty() {
                md_table(&mut md, &t);
            }
        }
        for f in figures_of(s) {
            let _ = writeln!(
                md,
                "### {}\n\n![{}]({})\n\n{}\n",
                f.title, f.title, f.file, f.caption
            );
        }
    }
    let _ = writeln!(md, "## Files\n");
    for e in &d.experiments {
        let _ = writeln!(md, "- session `{}`: [{}]({})", e.name, e.file, e.file);
    }
    for g in &d.replay_outputs {
        let links: Vec<String> = g.files.iter().map(|f| format!("[{f}]({f})")).collect();
        let _ = writeln!(md, "- replay `{}`: {}", g.stem, links.join(", "));
    }
    let _ = writeln!(md, "- parameters: [{}]({})", d.params_file, d.params_file);
    let _ = writeln!(md, "- figures as JSON: [report.json](report.json)");
    md
}

/// `report.html`: the page, one `<section>` per experiment set.
fn page_html(d: &DemoReport, targets: &Table) -> String {
    let figures_of = |s: Section| d.figures.iter().filter(move |f| f.section == s.key());
    let mut h = String::new();
    h.push_str(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>flexlab demo report</title>\n<style>\
         body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}\
         table{border-collapse:collapse;margin:0.5em 0 1.5em}\
         th,td{border:1px solid #ccc;padding:0.25em 0.6em;text-align:right}\
         th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}\
         .pass{color:#176f2c;font-weight:600}.FAIL{color:#b00020;font-weight:700}\
         img{max-width:100%;border:1px solid #ddd}code{background:#f5f5f5;padding:0 0.2em}\
         section{border-top:3px solid #444;margin-top:3em;padding-top:0.5em}\
         nav a{margin-right:1.2em}figure{margin:1em 0 2em}figcaption{max-width:60em}\
         @media print{section{break-before:page}}\
         </style></head><body>\n<h1>flexlab demo report</h1>\n",
    );
    let code = |s: &str| format!("<code>{}</code>", esc(s));
    let _ = writeln!(h, "<p>{}</p>", intro(d, &code));
    h.push_str("<nav>");
    for s in Section::ALL {
        let _ = write!(h, "<a href=\"#{}\">{}</a>", s.key(), esc(s.heading()));
    }
    h.push_str("<a href=\"#files\">Files</a></nav>\n");
    html_table(&mut h, targets);
    for s in Section::ALL {
        let _ = writeln!(
            h,
            "<section id=\"{}\">\n<h2>{}</h2>\n<p>{}</p>",
            s.key(),
            esc(s.heading()),
            prose_html(&section_intro(d, s))
        );
        for t in section_tables(d, s) {
            if !t.2.is_empty() {
                html_table(&mut h, &t);
            }
        }
        for f in figures_of(s) {
            let _ = writeln!(
                h,
                "<figure>\n<h3>{}</h3>\n<a href=\"{f1}\"><img src=\"{f1}\" alt=\"{}\"></a>\n\
                 <figcaption>{}</figcaption>\n</figure>",
                esc(&f.title),
                esc(&f.title),
                prose_html(&f.caption),
                f1 = esc(&f.file)
            );
        }
        h.push_str("</section>\n");
    }
    h.push_str("<section id=\"files\">\n<h2>Files</h2>\n<ul>\n");
    for e in &d.experiments {
        let _ = writeln!(
            h,
            "<li>session <code>{}</code>: <a href=\"{f}\">{f}</a> (open in Foxglove, or \
             <code>flexlab inspect {f}</code>)</li>",
            esc(&e.name),
            f = esc(&e.file)
        );
    }
    for g in &d.replay_outputs {
        let links: Vec<String> = g
            .files
            .iter()
            .map(|f| format!("<a href=\"{0}\">{0}</a>", esc(f)))
            .collect();
        let _ = writeln!(
            h,
            "<li>replay <code>{}</code>: {}</li>",
            esc(&g.stem),
            links.join(", ")
        );
    }
    let _ = writeln!(
        h,
        "<li>parameters: <a href=\"{0}\">{0}</a></li>\n<li>figures as JSON: \
         <a href=\"report.json\">report.json</a>; this page as Markdown: \
         <a href=\"report.md\">report.md</a></li>\n</ul>\n<p>The Parquet and CSV files carry \
         the units: the CSV header as <code>name [unit]</code>, the Parquet file as the \
         metadata <code>flexlab.units</code> (a JSON object from column to unit).</p>\n\
         </section>\n</body></html>",
        esc(&d.params_file)
    );
    h
}

/// The short summary printed at the end.
pub fn summary(d: &DemoReport) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "{}", intro(d, &backticks));
    // The name column as wide as its longest name (counted in characters: `ⱼ`, `x̂`).
    let width = d
        .checks
        .iter()
        .map(|c| c.name.chars().count())
        .max()
        .unwrap_or(0);
    for c in &d.checks {
        let pad = width.saturating_sub(c.name.chars().count());
        let _ = writeln!(
            o,
            "  [{}] {}{} {:>12} (target {})",
            if c.pass { "pass" } else { "FAIL" },
            c.name,
            " ".repeat(pad),
            fmt(c.value),
            c.target
        );
    }
    o
}
