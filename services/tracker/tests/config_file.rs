//! `services/tracker/tracker.toml` holds exactly `TrackerConfig::default()`; `robust.toml` the
//! default with the edge-and-occlusion options on.

use std::path::Path;

use uuv_tracker::TrackerConfig;

#[test]
fn shipped_file_equals_the_default() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tracker.toml");
    assert_eq!(TrackerConfig::load(&path).unwrap(), TrackerConfig::default());
    let e = TrackerConfig::load(Path::new("/nonexistent/tracker.toml")).unwrap_err();
    assert!(e.to_string().starts_with("reading tracker config /nonexistent/tracker.toml"));
}

/// `services/tracker/robust.toml` is the default with the four edge-and-occlusion options on
/// (docs/tracker.md, "Truncation and occlusion").
#[test]
fn robust_file_is_the_default_with_the_truncation_options_on() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("robust.toml");
    let robust = TrackerConfig::load(&path).unwrap();
    let expected = TrackerConfig {
        tentative_coast_s: 8.0,
        reanchor_span_factor: 1.0,
        coast_gate_sigmas: 2.0,
        occlusion_over_span: true,
        ..TrackerConfig::default()
    };
    assert_eq!(robust, expected);
    let e = TrackerConfig::from_toml_str("tentative_coast_s = -1.0\n", "t").unwrap_err();
    assert!(e.to_string().contains("`tentative_coast_s`"), "{e}");
}
