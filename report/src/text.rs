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

pub(crate) fn backticks(s: &str) -> String {
    format!("`{s}`")
}

#[cfg(test)]
mod tests {
    use super::*;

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
