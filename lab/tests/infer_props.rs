//! Bad input for the `uuv-lab infer` line parser (`uuv_lab::infer_input::parse_line`):
//! arbitrary text, mutated valid lines, wrong shapes and non-finite, negative or f32-overflowing
//! numbers give `Ok` or an error naming the field, never a panic.

use proptest::prelude::*;
use uuv_lab::infer_input::parse_line;

const H: usize = 80;
const T: usize = 10;

fn valid_line() -> String {
    let scan = format!("[{}]", ["50.5"; H].join(","));
    let sonar = format!("[{}]", vec![scan; T].join(","));
    let feedback = format!("[{}]", ["[0.01,4.1]"; T].join(","));
    format!(
        "{{\"sonar_m\":{sonar},\"target_bearing_rad\":0.2,\"target_distance_m\":900.0,\"feedback\":{feedback}}}"
    )
}

fn parse(line: &str) -> Result<(), String> {
    let (mut grid, mut side) = (vec![0.0f32; H * T], vec![0.0f32; 2 + 2 * T]);
    match parse_line(line, H, T, &mut grid, &mut side) {
        Ok(()) => {
            assert!(grid.iter().chain(&side).all(|v| v.is_finite()), "non-finite input passed");
            Ok(())
        }
        Err(e) => {
            let msg = shared_types::ipc::error_line(e.as_ref());
            assert!(!msg.trim().is_empty());
            Err(msg)
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn arbitrary_text_never_panics(line in any::<String>()) {
        let _ = parse(&line);
    }

    #[test]
    fn mutated_valid_line_never_panics(edits in proptest::collection::vec((0usize..4096, any::<u8>(), any::<bool>()), 1..6), cut in any::<Option<u16>>()) {
        let mut b = valid_line().into_bytes();
        for (at, v, insert) in edits {
            let at = at % b.len();
            if insert { b.insert(at, v) } else { b[at] = v }
        }
        if let Some(n) = cut {
            b.truncate(n as usize % (b.len() + 1));
        }
        let _ = parse(&String::from_utf8_lossy(&b));
    }

    /// Any f64 written into any numeric slot: accepted only if it is a finite f32 (and a
    /// range or distance >= 0); otherwise the error names the field.
    #[test]
    fn any_number_in_any_field(slot in 0usize..4, v in any::<f64>()) {
        let line = valid_line();
        let text = format!("{v:e}");
        let (t, field) = match slot {
            0 => (line.replacen("50.5", &text, 1), "sonar_m[0][0]"),
            1 => (line.replacen("0.2", &text, 1), "target_bearing_rad"),
            2 => (line.replacen("900.0", &text, 1), "target_distance_m"),
            _ => (line.replacen("[0.01,4.1]", &format!("[0.01,{text}]"), 1), "feedback[0]"),
        };
        let f = v as f32;
        let ok = f.is_finite() && (slot == 1 || slot == 3 || f >= 0.0);
        match parse(&t) {
            Ok(()) => prop_assert!(ok, "{} = {} accepted", field, v),
            Err(msg) => {
                prop_assert!(!ok, "{} = {}: {}", field, v, msg);
                if f.is_finite() {
                    prop_assert!(msg.contains(&format!("`{field}`")), "{}", msg);
                } else if v.is_finite() {
                    // serde_json refuses an f32 overflow itself, with the column
                    prop_assert!(msg.contains("invalid JSON request: number out of range at line 1 column"), "{}", msg);
                } else {
                    // `NaN`, `inf` are not JSON numbers
                    prop_assert!(msg.contains("invalid JSON request"), "{}", msg);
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
}

#[test]
fn shapes_and_values_the_json_layer_rejects() {
    assert!(parse(&valid_line()).is_ok());
    for (from, to, want) in [
        ("\"target_distance_m\":900.0", "\"target_distance_m\":NaN", "invalid JSON request"),
        ("\"target_distance_m\":900.0", "\"target_distance_m\":\"900\"", "invalid JSON request"),
        ("\"target_distance_m\":900.0", "\"target_distance_m\":null", "invalid JSON request"),
        (
            "\"target_distance_m\":900.0",
            "\"target_distance_m\":900.0,\"extra\":1",
            "unknown field `extra`",
        ),
        ("[0.01,4.1]", "[0.01,4.1,3]", "invalid JSON request"),
        ("[0.01,4.1]", "0.01", "invalid JSON request"),
        ("\"target_distance_m\":900.0", "\"target_distance_m\":1e39", "number out of range"),
        ("50.5", "-1e-3", "`sonar_m[0][0]`"),
    ] {
        let line = valid_line().replacen(from, to, 1);
        let msg = parse(&line).unwrap_err();
        assert!(msg.contains(want), "{to}: {msg}");
    }
    assert!(parse("").is_err() && parse("[]").is_err() && parse("{}").is_err());
}
