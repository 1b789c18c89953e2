//! Text helpers shared by the report's pages and the terminal tables: figures, subscripts,
//! tables and HTML escapes.

/// A figure's value: integers (counts) without decimals, else 4 decimals or scientific.
pub fn fmt(v: f64) -> String {
    flexlab_pipeline::metrics::format_figure(v)
}

/// `j` in Unicode subscript digits (`x₃`, `k₀`).
pub fn subscript(j: usize) -> String {
    j.to_string()
        .chars()
        .map(|c| match c.to_digit(10) {
            Some(d) => char::from_u32(0x2080 + d).unwrap_or(c),
            None => c,
        })
        .collect()
}

/// A table: title, header, rows.
pub(crate) type Table = (String, Vec<String>, Vec<Vec<String>>);

pub(crate) fn strings<const N: usize>(v: [&str; N]) -> Vec<String> {
    v.map(String::from).to_vec()
}

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Prose for the HTML page: escaped, each `` `code` `` span as `<code>code</code>` (an
/// unpaired backtick stays as it is).
pub(crate) fn prose_html(s: &str) -> String {
    let parts: Vec<&str> = s.split('`').collect();
    let mut out = String::with_capacity(s.len() + 16);
    let paired = parts.len() - (1 - parts.len() % 2);
    for (i, part) in parts.iter().enumerate() {
        if i % 2 == 1 && i < paired {
            out.push_str("<code>");
            out.push_str(&esc(part));
            out.push_str("</code>");
        } else {
            if i % 2 == 1 {
                out.push('`');
            }
            out.push_str(&esc(part));
        }
    }
    out
}

pub(crate) fn backticks(s: &str) -> String {
    format!("`{s}`")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prose_renders_code_spans_and_no_backticks() {
        assert_eq!(
            prose_html("run `flexlab replay` on a<b"),
            "run <code>flexlab replay</code> on a&lt;b"
        );
        assert_eq!(prose_html("a `b` c `d"), "a <code>b</code> c `d");
        assert_eq!(prose_html("plain"), "plain");
    }

    #[test]
    fn counts_print_without_decimals_and_subscripts_are_unicode() {
        assert_eq!(fmt(3000.0), "3000");
        assert_eq!(fmt(0.0), "0");
        assert_eq!(fmt(0.0395), "0.0395");
        assert_eq!(fmt(101.36012), "101.3601");
        assert_eq!(fmt(4.999e-10), "4.9990e-10");
        assert_eq!(subscript(0), "₀");
        assert_eq!(subscript(12), "₁₂");
    }
}
