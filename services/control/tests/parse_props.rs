//! Bad input for the controller configuration parser (`ControllerConfig::from_toml_str`):
//! arbitrary, truncated and mutated text gives `Ok` or an error naming the origin, never a
//! panic; a non-finite or huge number in any field of `config/control.toml` gives an error
//! naming that field (or is a documented acceptance).

#[path = "../../../tests/bad_input/sites.rs"]
mod sites;

use proptest::prelude::*;
use sites::{BAD_NUMBERS, mutated, numeric_sites, substitute};
use uuv_control::ControllerConfig;

const SHIPPED: &str = include_str!("../../../config/control.toml");

fn check(text: &str) {
    if let Err(e) = ControllerConfig::from_toml_str(text, "c.toml") {
        let msg = e.to_string();
        assert!(msg.starts_with("controller config c.toml: "), "{msg}");
        assert!(msg.len() > "controller config c.toml: ".len(), "{msg}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn arbitrary_text_never_panics(text in any::<String>()) {
        check(&text);
    }

    #[test]
    fn mutated_shipped_file_never_panics(bytes in mutated(SHIPPED.as_bytes().to_vec())) {
        check(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn any_value_of_any_key_never_panics(key in 0usize..13, v in any::<f64>()) {
        let sites = numeric_sites(SHIPPED);
        let (at, _, _) = &sites[key % sites.len()];
        // `{:?}` prints NaN and infinities as TOML does not: both branches are exercised
        check(&substitute(SHIPPED, at, &format!("{v:?}")));
    }
}

/// Every key is optional, so every truncation at a line end parses; a cut inside a line is an
/// error naming the file, or a shorter (still valid) number.
#[test]
fn every_truncation_is_an_error_naming_the_file_or_valid() {
    for n in 0..SHIPPED.len() {
        if let Err(e) = ControllerConfig::from_toml_str(&SHIPPED[..n], "c.toml") {
            assert!(e.to_string().starts_with("controller config c.toml: "), "{e}");
        }
    }
}

/// NaN, +-inf, +-1e308, 1e400 in each of the 13 fields: an error naming the field, except a
/// huge positive gain or limit, which validates (the controller clamps every command to the
/// vehicle's actuator limits and the turn rate to the moment limit, so it stays finite).
#[test]
fn bad_numbers_in_every_field_name_the_field() {
    let accepted_huge = [
        "heading_gain_per_s",
        "heading_integral_gain_per_s2",
        "heading_integral_zone_rad",
        "heading_integral_limit_rad_s",
        "max_turn_rate_rad_s",
        "speed_gain_per_s",
        "speed_integral_gain_per_s2",
        "speed_integral_limit_mps2",
        "speed_integral_zone_mps",
    ];
    let sites = numeric_sites(SHIPPED);
    assert_eq!(sites.len(), 13, "one number per field");
    for (at, key, _) in sites {
        for bad in BAD_NUMBERS {
            match ControllerConfig::from_toml_str(&substitute(SHIPPED, &at, bad), "c.toml") {
                Ok(_) => assert!(
                    bad == "1e308" && accepted_huge.contains(&key.as_str()),
                    "{key} = {bad} accepted"
                ),
                Err(e) => {
                    let msg = e.to_string();
                    // the field's check, or the TOML parser quoting the line (1e400)
                    let quoted = msg.contains(&format!("`{key} = {bad}`"));
                    assert!(
                        msg.contains(&format!("field `{key}`")) || quoted,
                        "{key} = {bad}: {msg}"
                    );
                }
            }
        }
    }
}
