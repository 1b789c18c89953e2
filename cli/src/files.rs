//! Session-file arguments: a path as given, or a glob pattern (`'sessions/*.mcap'`, quoted
//! so that the shell leaves it alone, or where no shell expands it) expanded here, its
//! matches in sorted order.

use std::path::PathBuf;

use anyhow::{bail, Context};

/// The files `args` name: each existing path as it is; a pattern with `*`, `?` or `[` that
/// is not an existing path, expanded (an error when nothing matches); anything else as it
/// is (opening it then says what is wrong).
pub fn expand(args: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::with_capacity(args.len());
    for a in args {
        let text = a.to_string_lossy();
        if a.exists() || !text.contains(['*', '?', '[']) {
            files.push(a.clone());
            continue;
        }
        let mut matches = glob::glob(&text)
            .with_context(|| format!("{text}: not a valid file pattern"))?
            .collect::<Result<Vec<_>, _>>()
            .with_context(|| format!("{text}: reading the folders it names"))?;
        if matches.is_empty() {
            bail!("{text}: no file matches this pattern");
        }
        matches.sort();
        files.extend(matches);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_expand_sorted_and_plain_paths_stay() {
        let d = std::env::temp_dir().join(format!("flexlab-files-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        for f in ["b.mcap", "a.mcap", "c.txt"] {
            std::fs::write(d.join(f), b"").unwrap();
        }
        let got = expand(&[d.join("*.mcap"), d.join("c.txt"), d.join("missing.mcap")]).unwrap();
        assert_eq!(
            got,
            vec![
                d.join("a.mcap"),
                d.join("b.mcap"),
                d.join("c.txt"),
                d.join("missing.mcap")
            ]
        );
        let e = expand(&[d.join("*.parquet")]).unwrap_err().to_string();
        assert!(e.contains("no file matches"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
