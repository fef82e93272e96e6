//! `services/tracker/tracker.toml` holds exactly `TrackerConfig::default()`.

use std::path::Path;

use uuv_tracker::TrackerConfig;

#[test]
fn shipped_file_equals_the_default() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tracker.toml");
    assert_eq!(TrackerConfig::load(&path).unwrap(), TrackerConfig::default());
    let e = TrackerConfig::load(Path::new("/nonexistent/tracker.toml")).unwrap_err();
    assert!(e.to_string().starts_with("reading tracker config /nonexistent/tracker.toml"));
}
