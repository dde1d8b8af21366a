//! Planner data collection in rich views, where every collection thread writes the building's
//! textures into the texture cache at the same moment.

use std::process::Command;

#[test]
fn rich_collection_threads_share_a_fresh_texture_cache() {
    let root = std::env::temp_dir().join(format!("quadnav-collect-test-{}", std::process::id()));
    let (textures, out) = (root.join("textures"), root.join("data"));
    let _ = std::fs::remove_dir_all(&root);
    // Two walks of one building: with two cores or more, two collection threads generate it and
    // write its textures into the empty cache at about the same moment.
    let status = Command::new(env!("CARGO_BIN_EXE_quadnav"))
        .args(["planner", "collect", "--views", "rich", "--buildings", "1", "--trajectories", "2"])
        .arg("--out")
        .arg(&out)
        .env("QUADNAV_TEXTURES", &textures)
        .status()
        .unwrap();
    assert!(status.success(), "collection failed: {status}");
    let files: Vec<_> = std::fs::read_dir(&textures).unwrap().map(|e| e.unwrap().path()).collect();
    assert!(files.len() > 5, "only {} textures written", files.len());
    for file in &files {
        assert_eq!(file.extension().and_then(|e| e.to_str()), Some("png"), "{} left behind", file.display());
        image::open(file).unwrap_or_else(|e| panic!("{} does not decode: {e}", file.display()));
    }
    for walk in ["b00000_t000", "b00000_t001"] {
        let frames = std::fs::read_dir(out.join("quadnav_sim").join(walk)).unwrap().count();
        assert!(frames > 10, "{walk}: {frames} files");
    }
    std::fs::remove_dir_all(&root).unwrap();
}
