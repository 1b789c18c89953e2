//! Write the ROS 2 bag the importer's tests mutate (uncompressed chunks, no CRCs; see
//! `flexlab_tests::ros2_bag`) to the path given, as a seed for the `import` and `reader`
//! fuzz targets: `cargo run -p flexlab-tests --example ros2_bag -- fuzz/corpus/import/bag.mcap`.

fn main() -> std::io::Result<()> {
    let Some(path) = std::env::args_os().nth(1) else {
        eprintln!("usage: ros2_bag OUT.mcap");
        std::process::exit(2);
    };
    let path = std::path::PathBuf::from(path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&path, flexlab_tests::ros2_bag::bag(300, 4096))
}
