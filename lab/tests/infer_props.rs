//! Bad input for the `uuv-lab infer` line parsers (`uuv_lab::infer_input`: the policy form
//! of a version-1 and of a version-2 layout, and the raw form): arbitrary text, mutated valid
//! lines, wrong shapes and non-finite, negative or f32-overflowing numbers give `Ok` or an
//! error naming the field, never a panic.

use proptest::prelude::*;
use uuv_inference::prediction::InputLayout;
use uuv_lab::infer_input::{PolicyLines, parse_raw};

const H: usize = 80;
const T: usize = 10;

/// The poses of a vehicle going north at 4 m/s, and their times.
fn poses_and_times() -> String {
    let poses: Vec<String> = (0..T)
        .map(|k| format!("{{\"x_m\":{},\"y_m\":400.0,\"psi_rad\":0.0}}", 100 + 4 * k))
        .collect();
    let times: Vec<String> = (0..T).map(|k| format!("{}.5", 20 + k)).collect();
    format!(",\"poses\":[{}],\"sim_time_s\":[{}]", poses.join(","), times.join(","))
}

fn valid_line() -> String {
    let scan = format!("[{}]", ["50.5"; H].join(","));
    let sonar = format!("[{}]", vec![scan; T].join(","));
    let feedback = format!("[{}]", ["[0.01,4.1]"; T].join(","));
    format!(
        "{{\"sonar_m\":{sonar},\"target_bearing_rad\":0.2,\"target_distance_m\":900.0,\"feedback\":{feedback}}}"
    )
}

/// The valid line with poses and times (valid for both layouts).
fn valid_line_with_poses() -> String {
    let l = valid_line();
    format!("{}{}}}", &l[..l.len() - 1], poses_and_times())
}

fn check(r: anyhow::Result<()>, grid: &[f32], side: &[f32]) -> Result<(), String> {
    match r {
        Ok(()) => {
            assert!(grid.iter().chain(side).all(|v| v.is_finite()), "non-finite input passed");
            Ok(())
        }
        Err(e) => {
            let msg = shared_types::ipc::error_line(e.as_ref());
            assert!(!msg.trim().is_empty());
            Err(msg)
        }
    }
}

/// The policy form of the paper's layout.
fn parse(line: &str) -> Result<(), String> {
    let mut lines = PolicyLines::new(&InputLayout::standard()).unwrap();
    let (mut grid, mut side) = (vec![0.0f32; H * T], vec![0.0f32; 2 + 2 * T]);
    let r = lines.parse(line, &mut grid, &mut side);
    check(r, &grid, &side)
}

/// The policy form of a version-2 layout (4 predicted scans).
fn parse_v2(line: &str) -> Result<(), String> {
    let mut lines = PolicyLines::new(&InputLayout::predicted(&[4.0, 8.0, 12.0, 16.0])).unwrap();
    let (mut grid, mut side) = (vec![0.0f32; H * (T + 4)], vec![0.0f32; 2 + 2 * T]);
    let r = lines.parse(line, &mut grid, &mut side);
    check(r, &grid, &side)
}

/// The raw form of an 80 x 14 grid with 22 side inputs.
fn parse_raw_line(line: &str) -> Result<(), String> {
    let (mut grid, mut side) = (vec![0.0f32; H * 14], vec![0.0f32; 22]);
    let r = parse_raw(line, (H, 14, 22), &mut grid, &mut side);
    check(r, &grid, &side)
}

fn valid_raw_line() -> String {
    let row = format!("[{}]", ["50.5"; 14].join(","));
    format!("{{\"grid_m\":[{}],\"side\":[{}]}}", vec![row; H].join(","), ["0.5"; 22].join(","))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn arbitrary_text_never_panics(line in any::<String>()) {
        let _ = parse(&line);
        let _ = parse_v2(&line);
        let _ = parse_raw_line(&line);
    }

    #[test]
    fn mutated_valid_line_never_panics(form in 0usize..3, edits in proptest::collection::vec((0usize..8192, any::<u8>(), any::<bool>()), 1..6), cut in any::<Option<u16>>()) {
        let line = if form == 2 { valid_raw_line() } else { valid_line_with_poses() };
        let mut b = line.into_bytes();
        for (at, v, insert) in edits {
            let at = at % b.len();
            if insert { b.insert(at, v) } else { b[at] = v }
        }
        if let Some(n) = cut {
            b.truncate(n as usize % (b.len() + 1));
        }
        let text = String::from_utf8_lossy(&b);
        let _ = match form {
            0 => parse(&text),
            1 => parse_v2(&text),
            _ => parse_raw_line(&text),
        };
    }

    /// Any f64 written into any numeric slot of the policy form (version 2, poses and times
    /// included): accepted only if it is a finite f32 (a range in [0, 120], a distance >= 0,
    /// a finite pose, an increasing time); otherwise the error names the field, also when the
    /// number is not one JSON can hold (`NaN`, `inf`: the field it stands in is named).
    #[test]
    fn any_number_in_any_field(slot in 0usize..7, v in any::<f64>()) {
        let line = valid_line_with_poses();
        let text = format!("{v:e}");
        let (t, field, path) = match slot {
            0 => (line.replacen("50.5", &text, 1), "sonar_m[0][0]", "sonar_m[0][0]"),
            1 => (line.replacen("0.2", &text, 1), "target_bearing_rad", "target_bearing_rad"),
            2 => (line.replacen("900.0", &text, 1), "target_distance_m", "target_distance_m"),
            3 => (line.replacen("[0.01,4.1]", &format!("[0.01,{text}]"), 1), "feedback[0]", "feedback[0][1]"),
            4 => (line.replacen("\"y_m\":400.0", &format!("\"y_m\":{text}"), 1), "poses[0].y_m", "poses[0].y_m"),
            5 => (line.replacen("20.5", &text, 1), "sim_time_s[0]", "sim_time_s[0]"),
            _ => (line.replacen("29.5", &text, 1), "sim_time_s[9]", "sim_time_s[9]"),
        };
        let f = v as f32;
        let ok = match slot {
            0 => f.is_finite() && (0.0..=120.0).contains(&f),
            1 | 3 => f.is_finite(),
            2 => f.is_finite() && f >= 0.0,
            4 => v.is_finite(),
            5 => v.is_finite() && v < 21.5,
            _ => v.is_finite() && v > 28.5,
        };
        match parse_v2(&t) {
            Ok(()) => prop_assert!(ok, "{} = {} accepted", field, v),
            Err(msg) => {
                prop_assert!(!ok, "{} = {}: {}", field, v, msg);
                if v.is_finite() {
                    prop_assert!(msg.contains(&format!("`{field}`")), "{}", msg);
                } else {
                    prop_assert!(msg.contains(&format!("invalid JSON request in `{path}`")), "{}", msg);
                }
            }
        }
    }

    /// Wrong lengths of the arrays: an error naming the array and the length the model needs.
    #[test]
    fn wrong_shapes_name_the_array(scans in 0usize..14, beams in 0usize..90, pairs in 0usize..14) {
        let scan = format!("[{}]", vec!["1"; beams].join(","));
        let sonar = format!("[{}]", vec![scan; scans].join(","));
        let feedback = format!("[{}]", vec!["[0,1]"; pairs].join(","));
        let line = format!("{{\"sonar_m\":{sonar},\"target_bearing_rad\":0,\"target_distance_m\":1,\"feedback\":{feedback}}}");
        match parse(&line) {
            Ok(()) => prop_assert!(scans == T && beams == H && pairs == T),
            Err(msg) => {
                let named = if scans != T {
                    msg.contains("`sonar_m` has")
                } else if beams != H {
                    msg.contains("`sonar_m[0]` has")
                } else {
                    msg.contains("`feedback` has")
                };
                prop_assert!(named, "{}", msg);
            }
        }
    }

    /// A version-2 layout needs one pose per scan (times optional, one per scan if given).
    #[test]
    fn pose_and_time_counts_must_match_the_scans(poses in proptest::option::of(0usize..14), times in proptest::option::of(0usize..14)) {
        let l = valid_line();
        let mut extra = String::new();
        if let Some(n) = poses {
            let p: Vec<String> = (0..n).map(|k| format!("{{\"x_m\":{k},\"y_m\":0,\"psi_rad\":0}}")).collect();
            extra.push_str(&format!(",\"poses\":[{}]", p.join(",")));
        }
        if let Some(n) = times {
            let t: Vec<String> = (0..n).map(|k| format!("{k}")).collect();
            extra.push_str(&format!(",\"sim_time_s\":[{}]", t.join(",")));
        }
        let line = format!("{}{extra}}}", &l[..l.len() - 1]);
        let v1 = parse(&line);
        match parse_v2(&line) {
            Ok(()) => prop_assert!(poses == Some(T) && times.is_none_or(|n| n == T)),
            Err(msg) => {
                let named = match poses {
                    None => msg.contains("`poses` is missing"),
                    Some(n) if n != T => msg.contains(&format!("`poses` has {n} poses, `sonar_m` has {T} scans")),
                    _ => msg.contains(&format!("`sim_time_s` has {} times", times.unwrap())),
                };
                prop_assert!(named, "{}", msg);
            }
        }
        // The paper's layout needs no poses but checks any it is given.
        prop_assert_eq!(v1.is_ok(), poses.is_none_or(|n| n == T) && times.is_none_or(|n| n == T));
    }

    /// The raw form: the grid's rows and columns and the side length are the model's.
    #[test]
    fn raw_shapes_name_the_array(rows in 0usize..90, cols in 0usize..20, sides in 0usize..30) {
        let row = format!("[{}]", vec!["7.5"; cols].join(","));
        let line = format!("{{\"grid_m\":[{}],\"side\":[{}]}}", vec![row; rows].join(","), vec!["-3"; sides].join(","));
        match parse_raw_line(&line) {
            Ok(()) => prop_assert!(rows == H && cols == 14 && sides == 22),
            Err(msg) => {
                let named = if rows != H {
                    msg.contains(&format!("`grid_m` has {rows} rows, the model's grid is 80 x 14"))
                } else if cols != 14 {
                    msg.contains(&format!("`grid_m[0]` has {cols} values"))
                } else {
                    msg.contains(&format!("`side` has {sides} values, the model has 22"))
                };
                prop_assert!(named, "{}", msg);
            }
        }
    }
}

#[test]
fn shapes_and_values_the_json_layer_rejects() {
    assert!(parse(&valid_line()).is_ok());
    assert!(parse(&valid_line_with_poses()).is_ok() && parse_v2(&valid_line_with_poses()).is_ok());
    assert!(parse_raw_line(&valid_raw_line()).is_ok());
    for (from, to, want) in [
        (
            "\"target_distance_m\":900.0",
            "\"target_distance_m\":NaN",
            "invalid JSON request in `target_distance_m`",
        ),
        (
            "\"target_distance_m\":900.0",
            "\"target_distance_m\":\"900\"",
            "invalid JSON request: `target_distance_m`: invalid type",
        ),
        (
            "\"target_distance_m\":900.0",
            "\"target_distance_m\":null",
            "invalid JSON request: `target_distance_m`: invalid type: null",
        ),
        (
            "\"target_distance_m\":900.0",
            "\"target_distance_m\":900.0,\"extra\":1",
            "unknown field `extra`",
        ),
        ("[0.01,4.1]", "[0.01,4.1,3]", "invalid JSON request: `feedback`: invalid length 3"),
        ("[0.01,4.1]", "0.01", "invalid JSON request: `feedback`: invalid type"),
        ("\"target_distance_m\":900.0", "\"target_distance_m\":1e39", "`target_distance_m` = inf"),
        ("\"target_distance_m\":900.0", "\"target_distance_m\":1e999", "`target_distance_m`"),
        ("50.5", "-1e-3", "`sonar_m[0][0]` = -0.001 is not a range in [0, 120] m"),
        ("50.5", "120.5", "`sonar_m[0][0]` = 120.5 is not a range in [0, 120] m"),
    ] {
        let line = valid_line().replacen(from, to, 1);
        let msg = parse(&line).unwrap_err();
        assert!(msg.contains(want), "{to}: {msg}");
    }
    assert!(parse("").is_err() && parse("[]").is_err());
    assert!(parse("{}").unwrap_err().contains("`sonar_m` is missing"));
    assert!(parse_v2(&valid_line()).unwrap_err().contains("`poses` is missing"));
    let raw = valid_raw_line().replacen("7.5", "x", 1);
    assert!(parse_raw_line(&raw).is_ok());
    let raw = valid_raw_line().replacen("50.5", "-Infinity", 1);
    let msg = parse_raw_line(&raw).unwrap_err();
    assert!(msg.contains("invalid JSON request in `grid_m[0][0]`"), "{msg}");
    let raw = valid_raw_line().replacen("\"side\"", "\"sides\"", 1);
    assert!(parse_raw_line(&raw).unwrap_err().contains("unknown field `sides`"));
}
