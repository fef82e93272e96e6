//! Bad input for the vehicle preset parser (`VehicleParams::from_toml_str`) and the thrust
//! table parser (`parse_thrust_table`): arbitrary, truncated and mutated text gives `Ok` or an
//! error naming the origin, never a panic; a non-finite or huge number in any field of a
//! shipped preset gives an error naming that field (or is a documented acceptance).

#[path = "../../../tests/bad_input/sites.rs"]
mod sites;

use proptest::prelude::*;
use sites::{BAD_NUMBERS, mutated, numeric_sites, substitute, truncated};
use uuv_dynamics::VehicleParams;
use uuv_dynamics::thrust_table::parse_thrust_table;

const PRESETS: [(&str, &str); 2] = [
    ("npsauv.toml", include_str!("../../../config/vehicles/npsauv.toml")),
    ("cybership2.toml", include_str!("../../../config/vehicles/cybership2.toml")),
];

const THRUST: &str = "t,tau_u,tau_r\n0,500,0\n10.5, 800 , -120\n\n20,0,1e3\n";

fn check_vehicle(text: &str) {
    if let Err(e) = VehicleParams::from_toml_str(text, "v.toml") {
        let msg = e.to_string();
        assert!(msg.starts_with("vehicle preset v.toml: "), "{msg}");
        assert!(msg.len() > "vehicle preset v.toml: ".len(), "{msg}");
    }
}

fn check_thrust(text: &str) {
    if let Err(e) = parse_thrust_table(text, "thrust.csv") {
        let msg = e.to_string();
        assert!(msg.starts_with("thrust.csv:"), "{msg}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn vehicle_arbitrary_text_never_panics(text in any::<String>()) {
        check_vehicle(&text);
    }

    #[test]
    fn vehicle_truncated_or_mutated_presets_never_panic(
        which in 0usize..2,
        bytes in mutated(PRESETS[0].1.as_bytes().to_vec()),
        cut in truncated(PRESETS[1].1.as_bytes().to_vec()),
    ) {
        let b = if which == 0 { bytes } else { cut };
        check_vehicle(&String::from_utf8_lossy(&b));
    }

    #[test]
    fn thrust_arbitrary_text_never_panics(text in any::<String>()) {
        check_thrust(&text);
    }

    #[test]
    fn thrust_lines_of_numberish_text_never_panic(
        lines in proptest::collection::vec("[-+0-9.eE, a-z]{0,24}", 0..8),
    ) {
        check_thrust(&format!("t,tau_u,tau_r\n{}", lines.join("\n")));
    }

    #[test]
    fn thrust_truncated_or_mutated_table_never_panics(bytes in mutated(THRUST.as_bytes().to_vec())) {
        check_thrust(&String::from_utf8_lossy(&bytes));
    }
}

/// A truncated preset lacks a key or a value: always an error naming the file.
#[test]
fn vehicle_every_truncation_is_an_error_or_the_whole_file() {
    for (name, text) in PRESETS {
        let full = VehicleParams::from_toml_str(text, name).expect("shipped preset");
        for n in 0..text.len() {
            if !text.is_char_boundary(n) {
                continue;
            }
            match VehicleParams::from_toml_str(&text[..n], name) {
                Ok(p) => assert_eq!(p, full, "{name} cut at {n} parsed differently"),
                Err(e) => assert!(e.to_string().contains(name), "{e}"),
            }
        }
    }
}

/// Every numeric field of both presets, replaced by NaN, +-inf, +-1e308 or 1e400: an error
/// naming that field. Accepted: none of the 17 fields takes a non-finite value; a huge finite
/// value is accepted only where the model stays finite (listed below).
#[test]
fn vehicle_bad_numbers_in_every_field_name_the_field() {
    // Huge finite values that validate: coupling terms with no sign constraint, and inertias
    // and limits that only make the vehicle sluggish or strong (none divides by them).
    let accepted_huge = [
        "m11",
        "m23",
        "m22",
        "m33",
        "d22",
        "d23",
        "d32",
        "d33",
        "c23",
        "c32",
        "tau_u_max_n",
        "tau_r_max_nm",
        "hull_radius_m",
        "length_m",
    ];
    let mut checked = 0;
    for (name, text) in PRESETS {
        for (at, key, _) in numeric_sites(text) {
            for bad in BAD_NUMBERS {
                let t = substitute(text, &at, bad);
                checked += 1;
                match VehicleParams::from_toml_str(&t, name) {
                    Ok(_) => assert!(
                        bad.contains("1e308") && accepted_huge.contains(&key.as_str()),
                        "{name}: {key} = {bad} accepted"
                    ),
                    Err(e) => {
                        let msg = e.to_string();
                        // the field itself, or (a combined condition) the field it breaks
                        assert!(
                            msg.contains(key.as_str()) || msg.contains("field `"),
                            "{name}: {key} = {bad}: {msg}"
                        );
                        if bad != "1e308" && bad != "-1e308" {
                            // the field's check, or the TOML parser quoting the line (1e400)
                            let quoted = msg.contains(&format!("`{key} = {bad}`"));
                            assert!(
                                msg.contains(&format!("`{key}`")) || quoted,
                                "{name}: {key} = {bad}: {msg}"
                            );
                        }
                    }
                }
            }
        }
    }
    assert!(checked >= 2 * 17 * BAD_NUMBERS.len(), "{checked}");
}

/// Non-finite, huge and non-numeric values in each thrust column: an error naming line and column.
#[test]
fn thrust_bad_numbers_name_line_and_column() {
    for (col, name) in ["t", "tau_u", "tau_r"].iter().enumerate() {
        for bad in ["nan", "NaN", "inf", "-inf", "1e400", "-1e400", "x", "", "1,2"] {
            let mut row = ["5", "1", "2"];
            row[col] = bad;
            let text = format!("t,tau_u,tau_r\n0,0,0\n{}\n", row.join(","));
            let msg = parse_thrust_table(&text, "th.csv").unwrap_err().to_string();
            assert!(msg.starts_with("th.csv:3: "), "{bad}: {msg}");
            if !bad.contains(',') {
                assert!(msg.contains(&format!("column `{name}`")), "{bad}: {msg}");
            }
        }
        // huge finite values are legitimate table entries (the integrator saturates the thrust)
        let mut row = ["5", "1", "2"];
        row[col] = "1e308";
        let text = format!("t,tau_u,tau_r\n0,0,0\n{}\n", row.join(","));
        assert!(parse_thrust_table(&text, "th.csv").is_ok(), "{name} = 1e308");
    }
}
